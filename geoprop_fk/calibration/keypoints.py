"""Markerless: a keypoint network finds robot links in the image, so the robot calibrates its
camera with nothing attached to it.

- :func:`default_keypoint_links`: the EE link and up to four links along its chain whose origins
  lie apart (for a robot spec that names none).
- :class:`KeypointDetector`: a trained :class:`~geoprop_fk.nn.keypoint_net.KeypointNet` with
  what it was trained for (robot, links, camera, image size); ``detect(image)`` gives a
  :class:`~geoprop_fk.markers.Detection` like the marker detector's; ``save(dir)`` /
  ``KeypointDetector.load(dir)`` (``keypoints.json`` + ``model.safetensors``).
- :func:`train_keypoints`: randomised renders (:mod:`geoprop_fk.sim.keypoint_renders`) -> a
  detector, with a held-out validation set (renders from other seeds) and its pixel errors.

The detector runs on images of the size it was trained at; a larger image of the same aspect is
resized down first (``cv2.INTER_AREA``) and the pixels scaled back.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from ..atomic_files import replace_folder, temporary_folder_beside, write_json_atomically
from ..exceptions import CalibrationError
from ..kinematics import RobotModel
from ..markers import Detection
from ..nn.keypoint_net import KeypointNet, decode_heatmaps, heatmap_loss

CONFIG_FILE, WEIGHTS_FILE = "keypoints.json", "model.safetensors"
VALIDATION_SEED = 10_000_000  # validation renders are drawn from seeds from here on; training from 0


def _parent_links(robot: RobotModel) -> dict[str, str]:
    """Child link -> parent link of the robot's description (URDF links or MJCF bodies)."""
    kind, source = getattr(robot, "description", (None, None))
    if kind == "urdf":
        from ..kinematics.tree import read_urdf

        urdf, _ = read_urdf(source)
        return {j.child: j.parent for j in urdf.joints}
    if kind == "mjcf":
        import mujoco

        model = source
        if not isinstance(model, mujoco.MjModel):
            model = (
                mujoco.MjModel.from_xml_path(str(source))
                if Path(str(source)).is_file()
                else mujoco.MjModel.from_xml_string(str(source))
            )
        return {model.body(b).name: model.body(int(model.body_parentid[b])).name for b in range(1, model.nbody)}
    raise CalibrationError(f"{robot.name}: no description to read links from; name the links (--links)")


def default_keypoint_links(
    robot: RobotModel, count: int = 4, min_separation_m: float = 0.08, q: torch.Tensor | None = None
) -> list[str]:
    """The first arm's EE link, then up to ``count`` links of its chain (from the EE towards the
    base) whose origins, at ``q`` (default the ready pose), lie at least ``min_separation_m``
    from every link kept so far; more than ``count`` candidates are thinned evenly along the chain."""
    parent = _parent_links(robot)
    ee = robot.ee_links[0]
    chain, link = [], ee
    while link in parent and parent[link] != "world":
        link = parent[link]
        chain.append(link)
    q = robot.home() if q is None else q
    origins = robot.link_model([ee, *chain])(q).position.double().numpy()
    kept = [0]
    for i in range(1, len(origins)):
        if min(np.linalg.norm(origins[i] - origins[k]) for k in kept) >= min_separation_m:
            kept.append(i)
    others = kept[1:]
    if len(others) > count:
        others = [others[round(j * (len(others) - 1) / (count - 1))] for j in range(count)] if count > 1 else others[:1]
    return [ee] + [chain[i - 1] for i in others]


@dataclass
class KeypointTraining:
    """How :func:`train_keypoints` trains (the defaults fit in about 25 minutes on 2 CPU cores)."""

    train_images: int = 24_000
    val_images: int = 1_000
    epochs: int = 12
    batch_size: int = 64
    lr: float = 3e-3
    weight_decay: float = 1e-4
    width: int = 16
    seed: int = 0


@dataclass
class KeypointInfo:
    """What a detector was trained for and how well it did (saved in keypoints.json)."""

    robot: str
    links: list[str]
    camera: str
    image_size: tuple[int, int]
    task: str
    width: int = 16
    scene: str = "tabletop"  # or "metaworld" (robot "sawyer", task the MetaWorld task)
    val_error_px: dict[str, float] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)


class KeypointDetector:
    """Find a robot's keypoint links in an image.

    Args:
        net: the trained network (K heatmaps).
        info: what it was trained for.
        min_confidence: a keypoint whose heatmap mass near its peak is lower is reported unseen.
    """

    def __init__(self, net: KeypointNet, info: KeypointInfo, min_confidence: float = 0.2) -> None:
        if net.num_points != len(info.links):
            raise CalibrationError(
                f"the network has {net.num_points} heatmaps for {len(info.links)} links {info.links}"
            )
        self.net, self.info, self.min_confidence = net.eval(), info, float(min_confidence)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.info.links)

    @property
    def image_size(self) -> tuple[int, int]:
        return (int(self.info.image_size[0]), int(self.info.image_size[1]))

    @property
    def pixel_error_px(self) -> float:
        """The validation renders' median keypoint error (pixels of the trained image size)."""
        return float(self.info.val_error_px.get("median", float("nan")))

    def _batch(self, images: np.ndarray) -> tuple[torch.Tensor, float]:
        images = np.asarray(images)
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            raise CalibrationError(
                f"the keypoint detector takes uint8 (H, W, 3) RGB images, got {images.dtype} {images.shape[1:]}"
            )
        W, H = self.image_size
        h, w = images.shape[1:3]
        if (w, h) != (W, H):
            if abs(w / h - W / H) > 1e-9 or w < W:
                raise CalibrationError(
                    f"the keypoint detector was trained on {W}x{H} images; got {w}x{h} (a larger image must keep the aspect)"
                )
            images = np.stack([cv2.resize(im, (W, H), interpolation=cv2.INTER_AREA) for im in images])
        x = torch.from_numpy(images).permute(0, 3, 1, 2).float().div_(255.0)
        return x, w / W

    def detect_batch(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, H, W, 3) uint8 -> uv_px (B, K, 2) (NaN where unseen) and confidence (B, K)."""
        x, scale = self._batch(images)
        with torch.inference_mode():
            uv, conf = decode_heatmaps(self.net(x))
        uv = (uv.double().numpy() + 0.5) * scale - 0.5
        conf = conf.double().numpy()
        uv[conf < self.min_confidence] = np.nan
        conf[conf < self.min_confidence] = 0.0
        return uv, conf

    def detect(self, image: np.ndarray) -> Detection:
        """Keypoints in one uint8 (H, W, 3) RGB image."""
        uv, conf = self.detect_batch(np.asarray(image)[None])
        return Detection(self.names, uv[0], conf[0])

    # ------------------------------------------------------------------ files
    def save(self, directory: str | Path) -> Path:
        """Write keypoints.json and model.safetensors to ``directory`` (replaced atomically)."""
        from safetensors.torch import save_file

        tmp = temporary_folder_beside(directory)
        save_file({k: v.contiguous() for k, v in self.net.state_dict().items()}, str(tmp / WEIGHTS_FILE))
        write_json_atomically(tmp / CONFIG_FILE, asdict(self.info))
        return replace_folder(tmp, directory)

    @classmethod
    def load(cls, directory: str | Path, min_confidence: float = 0.2) -> KeypointDetector:
        from safetensors.torch import load_file

        src = Path(directory)
        if not (src / CONFIG_FILE).is_file() or not (src / WEIGHTS_FILE).is_file():
            raise CalibrationError(
                f"{src} is not a saved keypoint detector (it needs {CONFIG_FILE} and {WEIGHTS_FILE})"
            )
        raw = json.loads((src / CONFIG_FILE).read_text())
        info = KeypointInfo(**{**raw, "image_size": tuple(raw["image_size"])})
        net = KeypointNet(len(info.links), width=info.width)
        net.load_state_dict(load_file(str(src / WEIGHTS_FILE)))
        return cls(net, info, min_confidence)


def _augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Brightness, contrast and per-channel gain jitter plus pixel noise on (B, 3, H, W) in [0, 1]."""
    B = x.shape[0]
    gain = 1.0 + 0.25 * (torch.rand(B, 1, 1, 1, generator=gen) * 2 - 1)
    channel = 1.0 + 0.08 * (torch.rand(B, 3, 1, 1, generator=gen) * 2 - 1)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    contrast = 1.0 + 0.25 * (torch.rand(B, 1, 1, 1, generator=gen) * 2 - 1)
    x = (x - mean) * contrast + mean
    x = x * gain * channel + 0.02 * torch.randn(x.shape, generator=gen)
    return x.clamp_(0.0, 1.0)


def keypoint_errors_px(uv_px: np.ndarray, truth_px: np.ndarray, in_view: np.ndarray) -> dict[str, float]:
    """Median, 90th percentile and share within 1 px of the errors of the in-view keypoints
    (NaN detections count as misses: infinite error)."""
    err = np.linalg.norm(uv_px - truth_px, axis=-1)[in_view]
    if err.size == 0:  # no keypoint in view: nothing to measure
        return {"median": float("nan"), "p90": float("nan"), "within_1px": float("nan"), "missed": float("nan")}
    err = np.where(np.isfinite(err), err, np.inf)
    return {
        "median": float(np.median(err)),
        "p90": float(np.percentile(err, 90, method="higher")),  # no interpolation with a miss (inf)
        "within_1px": float(np.mean(err <= 1.0)),
        "missed": float(np.mean(~np.isfinite(err))),
    }


def train_keypoints(
    robot: str,
    out: str | Path,
    links: Sequence[str] | None = None,
    camera: str = "front",
    image_size: tuple[int, int] = (64, 64),
    task: str = "press_button",
    settings: KeypointTraining | None = None,
    progress: bool = True,
    scene: str = "tabletop",
) -> KeypointDetector:
    """Render randomised training and validation images of ``robot`` in ``scene``, train a
    :class:`KeypointNet` on them and save the detector to ``out``.

    Args:
        robot: robot spec name (tabletop); ``sawyer`` for MetaWorld.
        out: the detector's folder (written at the end; the renders are not kept).
        links: the keypoint links (default :func:`default_keypoint_links`).
        camera: the camera (its pose is randomised around the scene's).
        image_size: (W, H), multiples of 16: the images the detector will see.
        task: the task whose scene and expert motion the renders show (tabletop or MetaWorld).
        settings: sizes and optimiser.
        scene: ``tabletop`` or ``metaworld``.
    """
    from tqdm.auto import tqdm

    from ..sim.keypoint_renders import KeypointRenderer

    s = settings or KeypointTraining()
    W, H = int(image_size[0]), int(image_size[1])
    if W % 16 or H % 16 or W < 32 or H < 32:
        raise CalibrationError(f"image_size must be multiples of 16 and at least 32 px, got {W}x{H}")
    if scene == "metaworld":
        if robot != "sawyer":
            raise CalibrationError(f"MetaWorld's robot is the Sawyer: give robot='sawyer', not {robot!r}")
        from ..sim.metaworld_env import MetaWorldEnv

        probe = MetaWorldEnv(task, image_size=(W, H), camera_name=camera, render_images=False)
        q_home = torch.as_tensor(probe.reset(seed=0)[0]["qpos"])  # the arm's pose at reset
        links = list(links) if links else default_keypoint_links(probe.robot, q=q_home)
        probe.close()
        renderer = KeypointRenderer(task, links, camera, (W, H), randomisation=None, scene="metaworld")
    else:
        model = RobotModel.from_spec(robot, dtype=torch.float64)
        links = list(links) if links else default_keypoint_links(model)
        renderer = KeypointRenderer(robot, links, camera, (W, H), task)
    t0 = time.perf_counter()
    try:
        train = renderer.renders(range(s.seed * s.train_images, (s.seed + 1) * s.train_images), progress=progress)
        val = renderer.renders(range(VALIDATION_SEED, VALIDATION_SEED + s.val_images), progress=progress)
    finally:
        renderer.close()
    render_s = time.perf_counter() - t0
    gen = torch.Generator().manual_seed(s.seed)
    torch.manual_seed(s.seed)
    net = KeypointNet(len(links), width=s.width)
    opt = torch.optim.AdamW(net.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    steps_per_epoch = math.ceil(len(train.images) / s.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=s.lr, total_steps=s.epochs * steps_per_epoch, pct_start=0.1)
    images = torch.from_numpy(train.images)
    uv, in_view = torch.from_numpy(train.uv_px), torch.from_numpy(train.in_view)
    losses: list[float] = []
    bar = tqdm(total=s.epochs * steps_per_epoch, desc="training keypoints", unit="step", disable=not progress)
    t1 = time.perf_counter()
    for _epoch in range(s.epochs):
        net.train()
        order = torch.randperm(len(images), generator=gen)
        for b in range(steps_per_epoch):
            idx = order[b * s.batch_size : (b + 1) * s.batch_size]
            x = _augment(images[idx].permute(0, 3, 1, 2).float().div(255.0), gen)
            loss = heatmap_loss(net(x), uv[idx], in_view[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
            bar.update()
            bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}")
    bar.close()
    train_s = time.perf_counter() - t1
    info = KeypointInfo(robot, links, camera, (W, H), task, width=s.width, scene=scene)
    detector = KeypointDetector(net, info)
    found, _ = detector.detect_batch(val.images)
    info.val_error_px = keypoint_errors_px(found, val.uv_px, val.in_view)
    info.training = {
        **asdict(s),
        "render_s": round(render_s, 1),
        "train_s": round(train_s, 1),
        "loss_first_last": [round(float(np.mean(losses[:50])), 4), round(float(np.mean(losses[-50:])), 4)],
    }
    detector.save(out)
    return detector
