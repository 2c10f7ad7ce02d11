"""Camera: projection vs OpenCV, gradients, image transforms, files, rig and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera, CameraRig, look_at, read_camera
from geoprop_fk.exceptions import CameraError

CALIB = Path(__file__).resolve().parent.parent / "calib"
DISTORTIONS = {
    "none": None,
    "k4": [0.05, -0.1, 0.001, -0.002],
    "plumb_bob": [0.05, -0.1, 0.001, -0.002, 0.03],
    "rational": [0.05, -0.1, 0.001, -0.002, 0.03, 0.01, -0.02, 0.005],
    "thin_prism": [0.05, -0.1, 0.001, -0.002, 0.03, 0.01, -0.02, 0.005, 1e-3, -2e-3, 5e-4, 1e-4],
}


def make_camera(dist: list[float] | None = None, name: str = "front") -> Camera:
    T = look_at([1.3, 0.1, 0.9], [0.45, 0.0, 0.25])
    K = np.array([[610.0, 0.0, 321.3], [0.0, 605.0, 238.9], [0.0, 0.0, 1.0]])  # cv2 ignores skew
    return Camera(K, T, 640, 480, dist=dist, name=name)


def workspace_points(n: int = 200, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform([0.1, -0.5, 0.0], [0.9, 0.5, 0.8], (n, 3))


@pytest.mark.parametrize("dist_name", list(DISTORTIONS))
def test_projection_matches_opencv(dist_name: str) -> None:
    dist = DISTORTIONS[dist_name]
    cam = make_camera(dist)
    pts = workspace_points()
    uv, depth, visible = cam.project(pts)
    T = cam.T_cam_world.numpy()
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    uv_cv, _ = cv2.projectPoints(pts, rvec, T[:3, 3], cam.K.numpy(), np.asarray(dist or [], dtype=np.float64))
    assert np.abs(uv - uv_cv[:, 0]).max() <= 1e-6
    assert np.allclose(depth, (pts @ T[:3, :3].T + T[:3, 3])[:, 2])
    assert visible.mean() > 0.5


def test_torch_and_numpy_and_shapes() -> None:
    cam = make_camera(DISTORTIONS["plumb_bob"])
    pts = workspace_points(24).reshape(2, 3, 4, 3)
    uv_np, d_np, v_np = cam.project(pts)
    uv_t, d_t, v_t = cam.project(torch.as_tensor(pts, dtype=torch.float32))
    assert isinstance(uv_np, np.ndarray) and isinstance(uv_t, torch.Tensor)
    assert uv_t.shape == (2, 3, 4, 2) and d_t.shape == (2, 3, 4) and v_t.shape == (2, 3, 4)
    assert uv_t.dtype == torch.float32
    assert np.allclose(uv_t.numpy(), uv_np, atol=1e-3)
    assert (v_t.numpy() == v_np).all()


def test_points_behind_or_on_the_camera_plane_stay_finite() -> None:
    cam = make_camera(DISTORTIONS["rational"])
    T_world_cam = np.linalg.inv(cam.T_cam_world.numpy())
    centre, forward = T_world_cam[:3, 3], T_world_cam[:3, 2]
    right = T_world_cam[:3, 0]
    pts = np.stack(
        [
            centre,
            centre - forward,
            centre + right * 0.3,
            centre - 1e-9 * forward + 0.2 * right,
            centre + 1e-12 * forward,
        ]
    )
    pts_t = torch.as_tensor(pts, dtype=torch.float32).requires_grad_(True)
    uv, depth, visible = cam.project(pts_t)
    assert torch.isfinite(uv).all() and torch.isfinite(depth).all()
    assert not visible.any()
    uv.sum().backward()
    assert torch.isfinite(pts_t.grad).all()


def test_visibility_is_the_image_rectangle() -> None:
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 29.5], [0, 0, 1]])
    cam = Camera(K, np.eye(4), 100, 60)
    # u = 100 x / z + 49.5: the image spans u in [-0.5, 99.5].
    xs = np.array([-0.5001, -0.4999, 0.4999, 0.5001]) * 1.0
    pts = np.stack([xs, np.zeros(4), np.ones(4)], -1)
    _, _, vis = cam.project(pts)
    assert vis.tolist() == [False, True, True, False]


def test_gradients_wrt_points_intrinsics_and_extrinsics() -> None:
    base = make_camera(DISTORTIONS["plumb_bob"])
    K = base.K.clone().requires_grad_(True)
    T = base.T_cam_world.clone().requires_grad_(True)
    dist = base.dist.clone().requires_grad_(True)
    pts = torch.as_tensor(workspace_points(5), dtype=torch.float64).requires_grad_(True)

    def f(p: torch.Tensor, K_: torch.Tensor, T_: torch.Tensor, d_: torch.Tensor) -> torch.Tensor:
        # Build the camera from the tensors so the check covers Camera.project itself.
        cam = Camera.__new__(Camera)
        cam.__dict__.update(base.__dict__)
        cam.K, cam._T_cam_world, cam.dist, cam._cache = K_, T_, d_, {}
        return cam.project(p)[0]

    assert torch.autograd.gradcheck(f, (pts, K, T, dist))
    # a Camera built the usual way carries the same gradients to its K, extrinsics and distortion
    cam = Camera(K, T, 640, 480, dist=dist)
    cam.project(pts)[0].sum().backward()
    expected = torch.autograd.grad(f(pts, K, T, dist).sum(), (K, T, dist))
    for got, want in zip((K.grad, T.grad, dist.grad), expected, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def _blob_image(width: int, height: int, uv: np.ndarray, sigma: float = 6.0) -> torch.Tensor:
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    img = np.exp(-((xs - uv[0]) ** 2 + (ys - uv[1]) ** 2) / (2 * sigma**2))
    return torch.as_tensor(img, dtype=torch.float32)[None]


def _centroid(img: torch.Tensor) -> np.ndarray:
    w = img[0].double().numpy()
    w = np.where(w > 0.05 * w.max(), w, 0.0)
    ys, xs = np.mgrid[0 : w.shape[0], 0 : w.shape[1]]
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])


@pytest.mark.parametrize("transform", ["resize", "crop", "policy"])
def test_image_transforms_keep_the_content_aligned(transform: str) -> None:
    """Draw a blob at a projected point, transform the image with torchvision, find the blob."""
    from torchvision.transforms import v2 as T

    cam = make_camera()
    point = np.array([0.5, 0.15, 0.3])
    uv, _, vis = cam.project(point)
    assert vis
    img = _blob_image(cam.width, cam.height, uv)
    if transform == "resize":
        new_cam, out = cam.resized(224, 224), T.Resize((224, 224), antialias=True)(img)
    elif transform == "crop":
        new_cam, out = cam.cropped(100, 50, 400, 300), img[:, 50:350, 100:500]
    else:
        new_cam = cam.for_policy_input(224)
        out = T.CenterCrop(224)(T.Resize(224, antialias=True)(img))
    assert (new_cam.width, new_cam.height) == (out.shape[2], out.shape[1])
    uv_new, _, _ = new_cam.project(point)
    assert np.abs(uv_new - _centroid(out)).max() < 0.1


def test_for_policy_input_matches_torchvision_geometry() -> None:
    cam = make_camera()  # 640x480 -> Resize(224) gives 298x224, CenterCrop(224) drops 37 columns
    out = cam.for_policy_input(224)
    assert out.size == (224, 224)
    assert np.isclose(out.fx, cam.fx * 298 / 640) and np.isclose(out.fy, cam.fy * 224 / 480)
    assert np.isclose(out.cx, (cam.cx + 0.5) * 298 / 640 - 0.5 - 37)


def test_from_mujoco_matches_rendered_centroids() -> None:
    """Marker spheres and a sphere on the Panda's TCP, segmentation-rendered at 224x224."""
    from geoprop_fk.sim.marker_check import panda_marker_check

    check = panda_marker_check(224, 224)
    assert len(check.errors_px) >= 15
    assert np.isfinite(check.ee_error_px) and check.ee_error_px <= 1.0
    assert check.median_px <= 0.5 and check.max_px <= 1.0, check.errors_px


def test_ros_files_refuse_unsupported_distortion_models(tmp_path: Path) -> None:
    path = make_camera(DISTORTIONS["plumb_bob"]).save(tmp_path / "ros.yaml", fmt="ros")
    path.write_text(path.read_text().replace("distortion_model: plumb_bob", "distortion_model: equidistant"))
    with pytest.raises(CameraError, match="distortion_model 'equidistant' is not supported"):
        Camera.from_file(path)
    with pytest.raises(CameraError, match="no model for 12 distortion coefficients"):
        make_camera(DISTORTIONS["thin_prism"]).save(tmp_path / "prism.yaml", fmt="ros")


def test_sensorsize_cameras_are_refused() -> None:
    import mujoco

    xml = '<mujoco><worldbody><camera name="c" sensorsize="0.006 0.004" focal="0.004 0.004" resolution="640 480"/></worldbody></mujoco>'
    model = mujoco.MjModel.from_xml_string(xml)
    with pytest.raises(CameraError, match="sensorsize/focal"):
        Camera.from_mujoco(model, mujoco.MjData(model), "c", 640, 480)


def test_unknown_mujoco_camera_lists_cameras() -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><camera name="a"/></worldbody></mujoco>')
    with pytest.raises(CameraError, match=r"no camera 'b'; cameras: \['a'\]"):
        Camera.from_mujoco(model, mujoco.MjData(model), "b", 64, 64)


# ---------------------------------------------------------------- files
@pytest.mark.parametrize("fmt", ["json", "opencv", "ros"])
@pytest.mark.parametrize("dist_name", ["none", "plumb_bob", "rational"])
def test_file_round_trip_is_exact(tmp_path: Path, fmt: str, dist_name: str) -> None:
    cam = make_camera(DISTORTIONS[dist_name], name="front_cam")
    path = tmp_path / ("cam.json" if fmt == "json" else "cam.yaml")
    cam.save(path, fmt=fmt)
    back = Camera.from_file(path)
    assert back.allclose(cam, atol=0.0)
    assert back.name == "front_cam" and back.size == cam.size


def test_shipped_example_camera_loads() -> None:
    for path in sorted(CALIB.glob("*.json")) + sorted(CALIB.glob("*.yaml")):
        if path.name.endswith(".extrinsics.yaml") or "board" in path.name:
            continue
        cam = read_camera(path)
        assert cam.width > 0 and cam.fx > 0


def _json_camera(tmp_path: Path, **changes: object) -> Path:
    data = {"format": "geoprop-camera/1", **make_camera().to_dict()}
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"K": [[1.0, 0.0], [0.0, 1.0]]}, r"'K' must have shape \(3, 3\)"),
        ({"K": [[float("nan"), 0, 1], [0, 1, 1], [0, 0, 1]]}, "'K' has non-finite values"),
        ({"K": [[-500.0, 0, 1], [0, 500, 1], [0, 0, 1]]}, "focal lengths must be positive"),
        ({"width": 0}, "'width' must be a positive integer"),
        ({"height": None}, "missing key 'height'"),
        ({"T_cam_world": [[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "not orthonormal"),
        ({"T_cam_world": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, r"'T_cam_world' must have shape \(4, 4\)"),
        ({"dist": [0.1, 0.2, 0.3]}, "distortion needs 4, 5, 8 or 12"),
    ],
)
def test_bad_json_files_are_named(tmp_path: Path, changes: dict, message: str) -> None:
    path = _json_camera(tmp_path, **changes)
    with pytest.raises(CameraError, match=rf"bad\.json.*{message}"):
        Camera.from_file(path)


def test_bad_opencv_and_ros_files(tmp_path: Path) -> None:
    cam = make_camera()
    cv_path = cam.save(tmp_path / "cv.yaml")
    text = cv_path.read_text()
    start = text.index("camera_matrix")
    end = text.index("distortion_coefficients")
    (tmp_path / "nokey.yaml").write_text(text[:start] + text[end:])
    with pytest.raises(CameraError, match=r"nokey\.yaml: missing key 'camera_matrix'"):
        Camera.from_file(tmp_path / "nokey.yaml")
    ros_path = cam.save(tmp_path / "ros.yaml", fmt="ros")
    (tmp_path / "ros.extrinsics.yaml").write_text("T_cam_world: [[1, 0, 0], [0, 1, 0]]\n")
    with pytest.raises(CameraError, match=r"ros\.extrinsics\.yaml: 'T_cam_world' must have shape \(4, 4\)"):
        Camera.from_file(ros_path)
    (tmp_path / "junk.yaml").write_text("just: text\n")
    with pytest.raises(CameraError, match=r"junk\.yaml: unrecognised camera file"):
        Camera.from_file(tmp_path / "junk.yaml")
    with pytest.raises(CameraError, match="camera file not found"):
        Camera.from_file(tmp_path / "missing.json")


def test_save_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = make_camera(name="old").save(tmp_path / "cam.json")
    before = path.read_text()

    def boom(*_: object, **__: object) -> str:
        raise RuntimeError("disk full")

    monkeypatch.setattr(json, "dumps", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        make_camera(name="new").save(path)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["cam.json"]


# ---------------------------------------------------------------- rig and validation
def test_camera_rig(tmp_path: Path) -> None:
    rig = CameraRig([make_camera(name="front"), make_camera(name="side").perturbed(translation_m=(0.1, 0, 0))])
    assert list(rig) == ["front", "side"]
    out = rig.project(torch.tensor([[0.5, 0.0, 0.3]], dtype=torch.float64))
    assert set(out) == {"front", "side"} and out["front"][0].shape == (1, 2)
    back = CameraRig.from_file(rig.save(tmp_path / "rig.json"))
    assert all(back[n].allclose(rig[n], atol=0.0) for n in rig)
    drifted = rig.perturbed("side", rotation_deg=(1.0, 0.0, 0.0))
    assert drifted["front"] is rig["front"] and not drifted["side"].allclose(rig["side"])
    with pytest.raises(CameraError, match="unique"):
        CameraRig([make_camera(name="a"), make_camera(name="a")])
    with pytest.raises(KeyError, match="no camera 'top'"):
        rig["top"]


def test_bad_points_shape() -> None:
    with pytest.raises(CameraError, match=r"points must have shape \(\.\.\., 3\), got \(4, 2\)"):
        make_camera().project(np.zeros((4, 2)))


def test_points_past_the_distortion_fold_over_are_not_visible() -> None:
    K = np.array([[300.0, 0, 319.5], [0, 300.0, 239.5], [0, 0, 1]])
    cam = Camera(K, np.eye(4), 640, 480, dist=[-0.3, 0.08, 0.0, 0.0, -0.01])
    folded = np.array([[2.0, 0.0, 1.0]])  # 63 deg off axis: the polynomial maps it back inside
    uv, _, vis = cam.project(folded)
    assert 0 <= uv[0, 0] <= 640 and not vis[0]
    assert cam.project(np.array([[0.5, 0.2, 1.0]]))[2][0]  # within the valid radius
