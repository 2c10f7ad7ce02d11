"""Observation preprocessing inside the policy: uint8 HWC images -> normalised float CHW,
resize, and Diffusion Policy's crop augmentation done right for a geometric method.

A crop at (x0, y0) is the camera with its principal point moved by (-x0, -y0). Training takes a
random crop per sample (the same for all To frames of the sample) and returns each sample's
intrinsics, so the projected EE stays on the EE in the cropped image; inference takes the
centre crop, whose camera is the policy's nominal camera.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..camera import Camera
from ..camera.camera import center_crop_offset
from ..exceptions import GeoPropError

#: ImageNet statistics (the usual normalisation of torchvision/timm backbones).
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


def policy_camera(raw: Camera, image_size: tuple[int, int] | None, crop_size: tuple[int, int] | None) -> Camera:
    """The nominal camera of the policy's input: ``raw`` resized to ``image_size``, centre-cropped."""
    cam = raw.resized(*image_size) if image_size is not None and raw.size != tuple(image_size) else raw
    return cam.center_cropped(*crop_size) if crop_size is not None else cam


def to_float_images(images: torch.Tensor | np.ndarray) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float32 (..., 3, H, W) in [0, 1] (float CHW input passes through)."""
    x = torch.as_tensor(images)
    if x.dtype == torch.uint8:
        if x.shape[-1] != 3:
            raise GeoPropError(f"uint8 images must be (..., H, W, 3), got {tuple(x.shape)}")
        return x.movedim(-1, -3).float().div_(255.0)
    if not x.is_floating_point() or x.shape[-3] != 3:
        raise GeoPropError(
            f"images must be uint8 (..., H, W, 3) or float (..., 3, H, W), got {x.dtype} {tuple(x.shape)}"
        )
    return x.float()


class ImagePreprocessor:
    """uint8 (B, To, H, W, 3) -> normalised (B, To, 3, h, w), and per-sample K for random crops.

    Args:
        camera: the nominal camera of the output (see :func:`policy_camera`).
        image_size: (W, H) to resize to first (None: keep the recorded size).
        crop_size: (W, H) of the crop (None: no crop).
    """

    def __init__(self, image_size: tuple[int, int] | None, crop_size: tuple[int, int] | None) -> None:
        self.image_size = tuple(image_size) if image_size is not None else None
        self.crop_size = tuple(crop_size) if crop_size is not None else None
        self.mean = torch.tensor(IMAGE_MEAN).view(3, 1, 1)
        self.std = torch.tensor(IMAGE_STD).view(3, 1, 1)

    def __call__(
        self,
        images: torch.Tensor | np.ndarray,
        nominal: Camera | None,
        train: bool,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """-> images (B, To, 3, h, w), per-sample intrinsics (B, 3, 3) (None unless a random crop).

        ``nominal``: the camera of the centre-cropped output; the random crops' K are derived
        from it by shifting the principal point.
        """
        x = to_float_images(images)
        if x.dim() == 4:
            x = x[:, None]
        B, To, C, H, W = x.shape
        x = x.reshape(B * To, C, H, W)
        if self.image_size is not None and (W, H) != self.image_size:
            x = F.interpolate(x, size=(self.image_size[1], self.image_size[0]), mode="bilinear", antialias=True)
            H, W = x.shape[-2:]
        K = None
        if self.crop_size is not None:
            cw, ch = self.crop_size
            if cw > W or ch > H:
                raise GeoPropError(f"crop {cw}x{ch} is larger than the images ({W}x{H})")
            cx0, cy0 = center_crop_offset((W, H), (cw, ch))
            if train:
                x0 = torch.randint(0, W - cw + 1, (B,), generator=generator)
                y0 = torch.randint(0, H - ch + 1, (B,), generator=generator)
                frames = x.view(B, To, C, H, W)
                x = torch.stack([frames[b, :, :, y0[b] : y0[b] + ch, x0[b] : x0[b] + cw] for b in range(B)]).flatten(
                    0, 1
                )
                if nominal is not None:
                    K = nominal.K.to(device=x.device, dtype=torch.float32).expand(B, 3, 3).clone()
                    K[:, 0, 2] -= (x0 - cx0).float().to(x.device)
                    K[:, 1, 2] -= (y0 - cy0).float().to(x.device)
            else:
                x = x[..., cy0 : cy0 + ch, cx0 : cx0 + cw]
        x = (x - self.mean.to(x)) / self.std.to(x)
        return x.reshape(B, To, C, *x.shape[-2:]).contiguous(), K
