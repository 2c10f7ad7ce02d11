"""What a policy's observation encoder is given (images of one camera as the policy sees it,
the state window, the proprio vector and its range), built the same way by the native
:class:`~geoprop_fk.policy.DiffusionPolicy` and the LeRobot plugin's policy."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from ..camera import Camera
from ..exceptions import GeoPropError
from .preprocess import ImagePreprocessor, policy_camera


class PolicyView:
    """One recorded camera as the policy's encoder sees it.

    Args:
        camera: calibration of the recorded images (their raw size).
        image_size: (W, H) the images are resized to (None: the recorded size).
        crop_size: (W, H) of the crop (None: no crop; random in training, centred at inference).
    """

    def __init__(self, camera: Camera, image_size: tuple[int, int] | None, crop_size: tuple[int, int] | None) -> None:
        self.camera = camera
        self.preprocess = ImagePreprocessor(image_size, crop_size)
        #: the camera of the centre-cropped input (what the encoder projects with)
        self.nominal_camera = policy_camera(camera, image_size, crop_size)

    def encoder_images(
        self,
        images: torch.Tensor | np.ndarray,
        obs_horizon: int,
        train: bool,
        camera: Camera | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Recorded frames (B, T >= To, ...) -> (images (B, To, 3, h, w), the encoder's ``camera`` and
        ``intrinsics`` keywords).

        ``camera``: a calibration of the recorded images to use instead of the trained one (a
        drifted camera; the images stay the same). ``train``: a random crop per sample, whose
        intrinsics (B, 3, 3) are the nominal camera's with the principal point moved.
        """
        cfg = self.preprocess
        nominal = self.nominal_camera if camera is None else policy_camera(camera, cfg.image_size, cfg.crop_size)
        frames = torch.as_tensor(images)[:, -obs_horizon:]
        if device is not None:
            frames = frames.to(device)  # uint8 moves, not float
        out, K = self.preprocess(frames, nominal, train, generator)
        return out, {"camera": nominal if camera is not None else None, "intrinsics": K}


def camera_replacements(
    views: Mapping[str, PolicyView], camera: Camera | Mapping[str, Camera] | None
) -> dict[str, Camera]:
    """A per-call calibration -> {camera name: Camera}: a Camera replaces a one-camera policy's
    camera, or with several the one of its name; a mapping replaces the cameras it names."""
    if camera is None:
        return {}
    names = list(views)
    if isinstance(camera, Camera):
        camera = {names[0] if len(names) == 1 else camera.name: camera}
    unknown = sorted(set(camera) - set(names))
    if unknown:
        raise GeoPropError(f"no camera {unknown} in the policy; its cameras: {names}")
    return dict(camera)


def encoder_images_of_views(
    views: Mapping[str, PolicyView],
    frames_of: Callable[[str], torch.Tensor | np.ndarray],
    obs_horizon: int,
    train: bool,
    camera: Camera | Mapping[str, Camera] | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor | dict[str, torch.Tensor], dict[str, Any]]:
    """Every camera's recorded frames (``frames_of(name)``, (B, T, ...)) -> (the encoder's images,
    its ``camera`` and ``intrinsics`` keywords): as :meth:`PolicyView.encoder_images` gives them
    for one camera, mappings camera name -> value for several (``camera`` as
    :func:`camera_replacements` takes it)."""
    replacements = camera_replacements(views, camera)
    per_camera = {
        name: view.encoder_images(frames_of(name), obs_horizon, train, replacements.get(name), generator, device)
        for name, view in views.items()
    }
    if len(per_camera) == 1:
        return next(iter(per_camera.values()))
    moved = {name: kw["camera"] for name, (_, kw) in per_camera.items() if kw["camera"] is not None}
    intrinsics = {name: kw["intrinsics"] for name, (_, kw) in per_camera.items()}
    return {name: x for name, (x, _) in per_camera.items()}, {"camera": moved or None, "intrinsics": intrinsics}


def state_tail(window: torch.Tensor | np.ndarray, frames: int, name: str, hint: str = "") -> torch.Tensor:
    """The newest ``frames`` frames (B, frames, ...) float32 of a state window (B, T, ...)."""
    x = torch.as_tensor(window)
    if x.dim() < 2 or x.shape[1] < frames:
        got = x.shape[1] if x.dim() >= 2 else "no"
        raise GeoPropError(f"{name!r} has {got} frames per sample but the encoder needs {frames}{hint}")
    return x[:, -frames:].float()


def cartesian_proprio(
    position: torch.Tensor, quat_wxyz: torch.Tensor, gripper: torch.Tensor, batch_dims: int
) -> torch.Tensor:
    """EE positions (*L, [A,] 3), wxyz quaternions (*L, [A,] 4) and gripper openings (*L, [A]) -> the
    proprio vector (*L, A, 8) of ``cartesian`` state mode (the layout FK's ``proprio`` gives), where
    L are the first ``batch_dims`` dimensions (B, Th for a batch of windows, N for dataset frames)."""
    lead = position.shape[:batch_dims]
    return torch.cat(
        (position.reshape(*lead, -1, 3), quat_wxyz.reshape(*lead, -1, 4), gripper.reshape(*lead, -1, 1)), -1
    )


def proprio_range(proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Min and max (A*8,) of proprio vectors (N, A, 8) over a dataset's frames."""
    flat = proprio.detach().reshape(len(proprio), -1)
    return flat.amin(0), flat.amax(0)
