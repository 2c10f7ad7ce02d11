"""Camera dicts, intrinsics-only camera files (ROS camera_info, OpenCV calibration output) and the
principal-point check at construction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera, CameraRig, look_at
from geoprop_fk.exceptions import CameraError

T_FRONT = look_at([1.3, 0.1, 0.9], [0.45, 0.0, 0.25])
K_VGA = np.array([[610.0, 0.0, 321.3], [0.0, 605.0, 238.9], [0.0, 0.0, 1.0]])
DIST = [0.05, -0.1, 0.001, -0.002, 0.03]

# As ROS camera_calibration's `cameracalibrator.py` writes ost.yaml (camera_info_manager format).
ROS_CAMERA_INFO = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [610.0, 0.0, 321.3, 0.0, 605.0, 238.9, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.05, -0.1, 0.001, -0.002, 0.03]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [610.0, 0.0, 321.3, 0.0, 0.0, 605.0, 238.9, 0.0, 0.0, 0.0, 1.0, 0.0]
"""

# As OpenCV's calibration sample (samples/cpp/calibration.cpp) writes it with cv::FileStorage.
OPENCV_CALIBRATION = """\
%YAML:1.0
---
calibration_time: "Sun 13 Dec 2026 10:00:00 UTC"
nframes: 20
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 610., 0., 321.3, 0., 605., 238.9, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0.05, -0.1, 0.001, -0.002, 0.03 ]
avg_reprojection_error: 1.2e-01
"""


def _assert_intrinsics(cam: Camera) -> None:
    np.testing.assert_allclose(cam.K.numpy(), K_VGA, atol=1e-12)
    np.testing.assert_allclose(cam.dist.numpy(), DIST, atol=1e-12)
    assert cam.size == (640, 480)


# ---------------------------------------------------------------- A: dicts
@pytest.mark.parametrize("dist", [None, DIST])
@pytest.mark.parametrize("with_extrinsics", [True, False])
def test_from_dict_reads_back_to_dict(dist: list[float] | None, with_extrinsics: bool) -> None:
    cam = Camera(K_VGA, T_FRONT if with_extrinsics else None, 640, 480, dist=dist, name="front")
    data = json.loads(json.dumps(cam.to_dict()))  # as a dataset attribute stores it
    back = Camera.from_dict(data)
    assert back.allclose(cam, atol=0.0) and back.name == "front" and back.has_extrinsics == with_extrinsics


def test_from_dict_names_bad_values() -> None:
    data = Camera(K_VGA, T_FRONT, 640, 480).to_dict()
    with pytest.raises(CameraError, match="missing key 'width'"):
        Camera.from_dict({k: v for k, v in data.items() if k != "width"})
    with pytest.raises(CameraError, match=r"'T_cam_world' must have shape \(4, 4\)"):
        Camera.from_dict({**data, "T_cam_world": [[1, 0, 0]]})
    with pytest.raises(CameraError, match="expected a mapping"):
        Camera.from_dict([1, 2])  # type: ignore[arg-type]


def test_rig_keeps_intrinsics_only_cameras(tmp_path: Path) -> None:
    rig = CameraRig([Camera(K_VGA, T_FRONT, 640, 480, name="a"), Camera(K_VGA, None, 640, 480, DIST, "b")])
    back = CameraRig.from_file(rig.save(tmp_path / "rig.json"))
    assert back["a"].allclose(rig["a"], atol=0.0) and back["b"].allclose(rig["b"], atol=0.0)
    assert not back["b"].has_extrinsics


# ---------------------------------------------------------------- B: principal point
def test_principal_point_outside_the_image_is_refused() -> None:
    K_1080p = np.array([[1380.0, 0.0, 959.5], [0.0, 1380.0, 539.5], [0.0, 0.0, 1.0]])
    with pytest.raises(CameraError, match=r"\(cx, cy\) = \(959\.50, 539\.50\).*640x480.*resized.*for_policy_input"):
        Camera(K_1080p, T_FRONT, 640, 480)
    full = Camera(K_1080p, T_FRONT, 1920, 1080)
    assert full.resized(640, 360).cx == pytest.approx(319.5)
    with pytest.raises(CameraError, match="outside its 200x200 image"):
        full.cropped(0, 0, 200, 200)  # a corner crop cannot hold the principal point


def _policy_input_size(size: int) -> tuple[int, int]:
    """(W, H) torchvision's Resize(size) makes of a 640x480 image (its own rounding)."""
    from torchvision.transforms import functional as TF

    h, w = TF.resize(torch.zeros(1, 480, 640), size, antialias=False).shape[-2:]
    return int(w), int(h)


def _pixel_map(sx: float, sy: float, x0: float, y0: float) -> object:
    """A resize by (sx, sy) about pixel corners, then a crop at (x0, y0), in pixel-centre coordinates."""
    return lambda uv: np.stack([(uv[:, 0] + 0.5) * sx - 0.5 - x0, (uv[:, 1] + 0.5) * sy - 0.5 - y0], -1)


@pytest.mark.parametrize(
    ("transform", "pixel_map"),
    [
        (lambda c: c.resized(320, 240), _pixel_map(0.5, 0.5, 0, 0)),
        (lambda c: c.resized(1280, 720), _pixel_map(2.0, 1.5, 0, 0)),
        (
            lambda c: c.for_policy_input(224),
            lambda uv: _pixel_map(
                _policy_input_size(224)[0] / 640, 224 / 480, round((_policy_input_size(224)[0] - 224) / 2), 0
            )(uv),
        ),
        (lambda c: c.center_cropped(480, 480), _pixel_map(1, 1, 80, 0)),
        (lambda c: c.cropped(30, 20, 560, 440), _pixel_map(1, 1, 30, 20)),  # off-centre: the principal point moves
        (lambda c: c.cropped(321, 238, 100, 100), _pixel_map(1, 1, 321, 238)),  # principal point on its first pixel
    ],
)
def test_transforms_of_valid_cameras_map_pixels_as_the_image_operation(transform: object, pixel_map: object) -> None:
    """The transformed camera projects every point where resizing / cropping the image moves its
    pixel (computed here from the image operation, not from the camera's K)."""
    original = Camera(K_VGA, T_FRONT, 640, 480)
    cam = transform(original)  # type: ignore[operator]
    rng = np.random.default_rng(0)
    points = rng.uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.4], (20, 3))
    uv, _, _ = original.project(points)
    expected = pixel_map(np.asarray(uv))  # type: ignore[operator]
    np.testing.assert_allclose(np.asarray(cam.project(points)[0]), expected, atol=1e-9)


def test_principal_point_on_the_image_border_is_accepted() -> None:
    for cx, cy in [(-0.5, -0.5), (639.5, 479.5)]:
        Camera(np.array([[600.0, 0, cx], [0, 600.0, cy], [0, 0, 1]]), None, 640, 480)
    with pytest.raises(CameraError, match=r"cx in \[-0\.5, 639\.5\]"):
        Camera(np.array([[600.0, 0, 639.6], [0, 600.0, 200.0], [0, 0, 1]]), None, 640, 480)


# ---------------------------------------------------------------- C: intrinsics-only files
@pytest.mark.parametrize("kind", ["ros", "opencv", "json"])
def test_intrinsics_only_files_are_read(tmp_path: Path, kind: str) -> None:
    if kind == "ros":
        path = tmp_path / "ost.yaml"
        path.write_text(ROS_CAMERA_INFO)
    elif kind == "opencv":
        path = tmp_path / "out_camera_data.yml"
        path.write_text(OPENCV_CALIBRATION)
    else:
        path = tmp_path / "cam.json"
        path.write_text(json.dumps({"format": "geoprop-camera/1", **Camera(K_VGA, None, 640, 480, DIST).to_dict()}))
    cam = Camera.from_file(path)
    _assert_intrinsics(cam)
    assert not cam.has_extrinsics and "intrinsics only" in repr(cam)
    with pytest.raises(CameraError, match=r"has intrinsics only.*with_extrinsics.*calibrate handeye"):
        cam.project(np.zeros((2, 3)))
    with pytest.raises(CameraError, match="has intrinsics only"):
        cam.perturbed(translation_m=(0.01, 0, 0))
    posed = Camera.from_file(path, T_cam_world=T_FRONT)
    reference = Camera(K_VGA, T_FRONT, 640, 480, DIST)
    assert posed.allclose(reference, atol=1e-12) and cam.with_extrinsics(T_FRONT).allclose(reference, atol=1e-12)
    points = np.random.default_rng(0).uniform([0.2, -0.3, 0.0], [0.7, 0.3, 0.5], (10, 3))
    np.testing.assert_allclose(posed.project(points)[0], reference.project(points)[0], atol=1e-9)
    assert cam.resized(320, 240).fx == pytest.approx(305.0)  # image transforms need no extrinsics


@pytest.mark.parametrize("fmt", ["json", "opencv", "ros"])
def test_intrinsics_only_round_trip(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / ("cam.json" if fmt == "json" else "cam.yaml")
    if fmt == "ros":  # a stale extrinsics file beside it must not give the camera extrinsics back
        Camera(K_VGA, T_FRONT, 640, 480).save(path, fmt="ros")
    cam = Camera(K_VGA, None, 640, 480, DIST, "wrist")
    back = Camera.from_file(cam.save(path, fmt=fmt))
    assert back.allclose(cam, atol=0.0) and not back.has_extrinsics and back.name == "wrist"


def test_plain_yaml_with_opencv_keys(tmp_path: Path) -> None:
    path = tmp_path / "calib.yaml"
    path.write_text(
        f"image_width: 640\nimage_height: 480\ncamera_matrix: {K_VGA.tolist()}\ndistortion_coefficients: [{DIST}]\n"
    )
    _assert_intrinsics(Camera.from_file(path))


def test_extrinsics_argument_must_be_a_pose(tmp_path: Path) -> None:
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_CAMERA_INFO)
    with pytest.raises(CameraError, match=r"T_cam_world must have shape \(4, 4\)"):
        Camera.from_file(path, T_cam_world=np.eye(3))
