"""Camera files: OpenCV FileStorage YAML, ROS camera_info YAML (+ extrinsics beside it), JSON.

- OpenCV (``%YAML:1.0``, written by ``cv2.FileStorage``, e.g. by OpenCV's calibration sample):
  ``image_width``, ``image_height``, ``camera_matrix`` (3x3), ``distortion_coefficients`` (1xN),
  optional ``T_cam_world`` (4x4) and ``camera_name``. The same keys in plain YAML (nested lists)
  are read too.
- ROS camera_info (as ``camera_calibration`` writes it: ``camera_name``, ``camera_matrix: {rows,
  cols, data}``, ``distortion_model``, ...): intrinsics only, as ROS defines it; the extrinsics,
  when known, live beside it in ``<stem>.extrinsics.yaml`` (``T_cam_world``: 4x4 list of rows,
  ``parent_frame``, ``child_frame``).
- JSON (``"format": "geoprop-camera/1"``): ``name``, ``width``, ``height``, ``K``, ``dist``,
  ``T_cam_world`` (``null`` for intrinsics only) and, for a camera fixed to a robot link
  (eye-in-hand), ``mount: {link, T_link_cam}`` - the dict of :meth:`Camera.to_dict`. Only JSON
  carries a mount: the OpenCV and ROS writers refuse a mounted camera.

A file without extrinsics gives an intrinsics-only camera (``camera.has_extrinsics`` is False).

``read_camera`` picks the format from the content. Writes go to a temporary file in the same
folder and are renamed into place, so an existing file is never half-overwritten.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from ..atomic_files import write_file_atomically, write_json_atomically, write_text_atomically
from ..exceptions import CameraError
from .mount import CameraMount

if TYPE_CHECKING:
    from .camera import Camera

#: What a reader returns: the keyword arguments of ``Camera`` (K, T_cam_world, width, height, dist,
#: name). :meth:`Camera.from_file` and :meth:`Camera.from_dict` build the camera from them; this
#: module knows the file formats and nothing of the camera model (so it sits below ``camera.py``).
CameraFields = dict[str, Any]

JSON_FORMAT = "geoprop-camera/1"


def extrinsics_path(ros_path: Path) -> Path:
    """Where the extrinsics of a ROS camera_info file live: ``<stem>.extrinsics.yaml``."""
    return ros_path.with_name(ros_path.stem + ".extrinsics.yaml")


def _matrix(value: Any, shape: tuple[int, int], key: str, path: str | Path) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CameraError(f"{path}: '{key}' must be a numeric matrix of shape {shape}") from err
    if arr.shape != shape:
        if arr.size == shape[0] * shape[1] and arr.ndim == 1:
            arr = arr.reshape(shape)
        else:
            raise CameraError(f"{path}: '{key}' must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise CameraError(f"{path}: '{key}' has non-finite values")
    return arr


def _size(data: dict[str, Any], key: str, path: str | Path) -> int:
    if key not in data:
        raise CameraError(f"{path}: missing key '{key}'")
    value = data[key]
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value <= 0:
        raise CameraError(f"{path}: '{key}' must be a positive integer, got {value!r}")
    return int(value)


def _need(data: dict[str, Any], key: str, path: str | Path) -> Any:
    if key not in data:
        raise CameraError(f"{path}: missing key '{key}'")
    return data[key]


# ---------------------------------------------------------------- JSON and dicts
def camera_fields_from_dict(data: dict[str, Any], source: str | Path = "camera dict") -> CameraFields:
    """The camera fields of a :meth:`Camera.to_dict` dict; ``T_cam_world`` None or absent = intrinsics only.

    ``source`` names the dict in error messages (a file path, a dataset attribute).
    """
    if not isinstance(data, dict):
        raise CameraError(f"{source}: expected a mapping with K, width, height, got {type(data).__name__}")
    return _fields(data, source)


def _fields(
    data: dict[str, Any],
    source: str | Path,
    K: str = "K",
    width: str = "width",
    height: str = "height",
    dist: str = "dist",
    name: str = "name",
) -> CameraFields:
    """The camera fields of ``data``, whose keys for them are the arguments (ours, or OpenCV's)."""
    T = data.get("T_cam_world")
    extra = {"mount": CameraMount.from_dict(data["mount"], str(source))} if data.get("mount") is not None else {}
    return extra | dict(
        K=_matrix(_need(data, K, source), (3, 3), K, source),
        T_cam_world=None if T is None else _matrix(T, (4, 4), "T_cam_world", source),
        width=_size(data, width, source),
        height=_size(data, height, source),
        dist=_dist(data.get(dist), dist, source),
        name=data.get(name),
    )


def _dist(value: Any, key: str, path: str | Path) -> np.ndarray | None:
    if value is None or (isinstance(value, (list, tuple)) and len(value) == 0):
        return None
    try:
        return np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise CameraError(f"{path}: '{key}' must be a list of numbers, got {value!r}") from err


def _read_json(path: Path, text: str) -> CameraFields:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise CameraError(f"{path}: invalid JSON: {err}") from err
    if not isinstance(data, dict):
        raise CameraError(f"{path}: expected a JSON object")
    return camera_fields_from_dict(data, path)


def _write_json(camera: Camera, path: Path) -> None:
    data = {"format": JSON_FORMAT, **camera.to_dict()}
    write_json_atomically(path, data)


# ---------------------------------------------------------------- OpenCV FileStorage
def _read_opencv(path: Path) -> CameraFields:
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CameraError(f"{path}: OpenCV cannot open the file")

        def mat(key: str, shape: tuple[int, int] | None) -> np.ndarray | None:
            node = fs.getNode(key)
            if node.empty():
                return None
            value = node.mat()
            if value is None:
                raise CameraError(f"{path}: '{key}' is not an OpenCV matrix")
            return _matrix(value, shape, key, path) if shape else np.asarray(value, dtype=np.float64).reshape(-1)

        def integer(key: str) -> int:
            node = fs.getNode(key)
            if node.empty():
                raise CameraError(f"{path}: missing key '{key}'")
            value = node.real()
            if not float(value).is_integer() or value <= 0:
                raise CameraError(f"{path}: '{key}' must be a positive integer, got {value}")
            return int(value)

        K = mat("camera_matrix", (3, 3))
        if K is None:
            raise CameraError(f"{path}: missing key 'camera_matrix'")
        T = mat("T_cam_world", (4, 4))  # None: intrinsics only (OpenCV calibration output)
        dist = mat("distortion_coefficients", None)
        name_node = fs.getNode("camera_name")
        name = name_node.string() if not name_node.empty() else None
        return dict(
            K=K, T_cam_world=T, width=integer("image_width"), height=integer("image_height"), dist=dist, name=name
        )
    finally:
        fs.release()


def _write_opencv(camera: Camera, path: Path) -> None:
    import cv2

    def write(tmp: Path) -> None:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        fs.write("camera_name", camera.name)
        fs.write("image_width", camera.width)
        fs.write("image_height", camera.height)
        fs.write("camera_matrix", camera.K.detach().numpy())
        dist = camera.dist.detach().numpy() if camera.dist is not None else np.zeros(5)
        fs.write("distortion_coefficients", dist.reshape(1, -1))
        if camera.has_extrinsics:
            fs.write("T_cam_world", camera.T_cam_world.detach().numpy())
        fs.release()

    write_file_atomically(path, write)


# ---------------------------------------------------------------- ROS camera_info
def _ros_matrix(data: dict[str, Any], key: str, shape: tuple[int, int] | None, path: Path) -> np.ndarray:
    node = _need(data, key, path)
    if not isinstance(node, dict) or "data" not in node:
        raise CameraError(f"{path}: '{key}' must be a mapping with rows, cols and data")
    if shape is None:
        arr = np.asarray(node["data"], dtype=np.float64).reshape(-1)
        if not np.isfinite(arr).all():
            raise CameraError(f"{path}: '{key}' has non-finite values")
        return arr
    return _matrix(node["data"], shape, key, path)


def _read_ros(path: Path, data: dict[str, Any]) -> CameraFields:
    K = _ros_matrix(data, "camera_matrix", (3, 3), path)
    dist = _ros_matrix(data, "distortion_coefficients", None, path) if "distortion_coefficients" in data else None
    model = data.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise CameraError(f"{path}: distortion_model {model!r} is not supported; use plumb_bob or rational_polynomial")
    ext_path = extrinsics_path(path)
    T = None  # camera_info holds intrinsics only; the extrinsics file beside it is optional
    if ext_path.is_file():
        try:
            ext = yaml.safe_load(ext_path.read_text())
        except yaml.YAMLError as err:
            raise CameraError(f"{ext_path}: invalid YAML: {err}") from err
        if not isinstance(ext, dict):
            raise CameraError(f"{ext_path}: expected a mapping with 'T_cam_world'")
        T = _matrix(_need(ext, "T_cam_world", ext_path), (4, 4), "T_cam_world", ext_path)
    return dict(
        K=K,
        T_cam_world=T,
        width=_size(data, "image_width", path),
        height=_size(data, "image_height", path),
        dist=dist,
        name=data.get("camera_name"),
    )


def _write_ros(camera: Camera, path: Path) -> None:
    dist = camera.dist.detach().tolist() if camera.dist is not None else [0.0] * 5
    if len(dist) > 8:
        raise CameraError(
            f"ROS camera_info has no model for {len(dist)} distortion coefficients (plumb_bob: 5, rational_polynomial: 8); save as JSON or OpenCV YAML"
        )
    K = camera.K.detach().numpy()
    P = np.hstack((K, np.zeros((3, 1))))
    info = {
        "image_width": camera.width,
        "image_height": camera.height,
        "camera_name": camera.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
        "distortion_model": "plumb_bob" if len(dist) <= 5 else "rational_polynomial",
        "distortion_coefficients": {"rows": 1, "cols": len(dist), "data": dist},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).reshape(-1).tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P.reshape(-1).tolist()},
    }
    if camera.has_extrinsics:
        ext = {
            "parent_frame": "world",
            "child_frame": camera.name,
            "convention": "T_cam_world maps world points into the OpenCV camera frame (x right, y down, z forward)",
            "T_cam_world": camera.T_cam_world.detach().tolist(),
        }
        write_text_atomically(extrinsics_path(path), yaml.safe_dump(ext, sort_keys=False))
    elif extrinsics_path(path).exists():  # a stale sidecar would give the file extrinsics it no longer has
        extrinsics_path(path).unlink()
    write_text_atomically(path, yaml.safe_dump(info, sort_keys=False))


def _read_plain_yaml(path: Path, data: dict[str, Any]) -> CameraFields:
    """OpenCV's keys written as plain YAML (nested lists), as many calibration scripts do."""
    return _fields(data, path, "camera_matrix", "image_width", "image_height", "distortion_coefficients", "camera_name")


# ---------------------------------------------------------------- dispatch
def read_camera_fields(path: str | Path) -> CameraFields:
    """Read a camera file, detecting the format from its content (``Camera.from_file`` builds the camera)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise CameraError(f"camera file not found: {path}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise CameraError(f"cannot read camera file {path}: {err}") from err
    head = text.lstrip()
    if head.startswith("{"):
        return _read_json(path, text)
    if head.startswith("%YAML"):
        return _read_opencv(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise CameraError(f"{path}: neither JSON nor valid YAML: {err}") from err
    if isinstance(data, dict) and isinstance(data.get("camera_matrix"), dict):
        return _read_ros(path, data)
    if isinstance(data, dict) and isinstance(data.get("camera_matrix"), list):
        return _read_plain_yaml(path, data)
    raise CameraError(
        f"{path}: unrecognised camera file; expected OpenCV FileStorage YAML (%YAML:1.0 with "
        "camera_matrix), ROS camera_info YAML (camera_matrix: {rows, cols, data}) or geoprop JSON"
    )


def write_camera(camera: Camera, path: str | Path, fmt: str | None = None) -> Path:
    """Write ``camera``; ``fmt`` in {"json", "opencv", "ros"}, default from the suffix."""
    path = Path(path).expanduser()
    if fmt is None:
        fmt = "json" if path.suffix == ".json" else "opencv" if path.suffix in (".yaml", ".yml") else ""
    writers = {"json": _write_json, "opencv": _write_opencv, "ros": _write_ros}
    if fmt not in writers:
        raise CameraError(f"unknown camera file format {fmt!r} for {path}; use one of {sorted(writers)}")
    if camera.mount is not None and fmt != "json":
        raise CameraError(
            f"camera {camera.name!r} is mounted on {camera.mount.link!r}: only JSON camera files carry a mount; "
            f"write {path.with_suffix('.json')} instead of the {fmt} format"
        )
    writers[fmt](camera, path)
    return path
