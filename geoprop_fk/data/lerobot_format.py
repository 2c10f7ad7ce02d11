"""Our demonstration stores as LeRobotDatasets, and LeRobotDatasets as episode sources.

Writing (:func:`write_lerobot_dataset`) goes through LeRobot's own
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``; reading
(:class:`LeRobotEpisodeSource`) through ``LeRobotDataset(repo_id, root=path)`` and LeRobot's
``decode_video_frames``. Key correspondence (zarr key -> LeRobot feature)::

    img_<camera>   (N, H, W, 3) uint8    -> observation.images.<camera>  video (H, W, 3)
    qpos           (N, J) radians        -> observation.state  float32 (J,), names and units
                                            from the robot spec's ``lerobot`` section
    action         (N, J) joint targets  -> action  float32, mapped like the state (tabletop);
                   other actions            written as they are, names action_0 ..
    <key>          (N, *shape) low-dim   -> observation.<key>  float32 (prod(shape),), flattened
    state          MetaWorld's obs vector -> observation.environment_state (LeRobot's name)

The task string is LeRobot's per-frame ``task``. Our metadata goes into ``meta/geoprop.json``
(:data:`METADATA_FILE`): the store's attributes (env, task, robot, joint_names, ee_links,
image_size, control_hz, action, ``cameras`` {name: ``Camera.to_dict()``}), the robot spec (name,
joint names, EE links, the spec YAML text), the name/unit map, the key correspondence with the
original shapes and dtypes, and the episode seeds. LeRobot ignores the extra file.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import replace_folder, temporary_folder_beside
from ..exceptions import GeoPropError
from .layout import camera_of_image_key, image_key
from .lerobot_names import StateMappingError, StateNameMap
from .store import DatasetError, EpisodeStore, EpisodeTable

#: Our metadata file inside a LeRobotDataset (relative to its root).
METADATA_FILE = "meta/geoprop.json"
#: Version of the metadata layout.
METADATA_FORMAT = "geoprop-lerobot/1"
STATE_FEATURE = "observation.state"
ACTION_FEATURE = "action"
ENV_STATE_FEATURE = "observation.environment_state"
IMAGE_FEATURE_PREFIX = "observation.images."
#: Video codec of written datasets (LeRobot's default, AV1; measured error in the round-trip test).
DEFAULT_VCODEC = "libsvtav1"
INSTALL_HINT = "pip install -e '.[lerobot]'"


def require_lerobot() -> Any:
    """The ``LeRobotDataset`` class; a GeoPropError with the install line when lerobot is missing."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as err:
        raise GeoPropError(
            f"LeRobot datasets need the lerobot package ({err}); install it with: {INSTALL_HINT}"
        ) from err
    return LeRobotDataset


def video_backend(requested: str | None = None) -> str:
    """The video decoder to use: ``requested``, else LeRobot's default (torchcodec) when it loads,
    else ``pyav`` (torchcodec needs the system's FFmpeg libraries; PyAV ships its own)."""
    if requested is not None:
        return requested
    try:
        import torchcodec.decoders  # noqa: F401  (loads the FFmpeg libraries)
    except Exception:  # not installed, or RuntimeError "Could not load libtorchcodec" without system FFmpeg
        return "pyav"
    return "torchcodec"


def is_lerobot_dataset(path: str | Path) -> bool:
    """A folder with LeRobot's ``meta/info.json``."""
    return (Path(path) / "meta" / "info.json").is_file()


def _state_map(attrs: Mapping[str, Any]) -> StateNameMap:
    """The name/unit map of a store's robot: its spec's, or the identity over ``joint_names``."""
    from ..kinematics import available_specs

    robot = attrs.get("robot")
    names = list(attrs.get("joint_names") or [])
    if robot in available_specs():
        state_map = StateNameMap.from_spec(robot)
        if names and names != state_map.joint_names:
            raise DatasetError(
                f"the store's joint_names {names} differ from robot spec {robot!r}'s {state_map.joint_names}"
            )
        return state_map
    if not names:
        raise DatasetError(f"the store names no joints (attrs['joint_names']) for robot {robot!r}")
    J = len(names)
    return StateNameMap(str(robot), names, names, np.ones(J), np.zeros(J), ["rad"] * J)


def _spec_record(robot: str | None) -> dict[str, Any] | None:
    """Name, joint names, EE links and the YAML text of a shipped robot spec (None otherwise)."""
    from ..kinematics import available_specs, load_spec

    if robot not in available_specs():
        return None
    spec = load_spec(robot)
    return {
        "name": spec.name,
        "joint_names": list(spec.joint_names or []),
        "ee_links": [arm.ee_link for arm in spec.arms],
        "yaml": Path(spec.source).read_text() if spec.source else None,
    }


def write_lerobot_dataset(
    store_or_path: EpisodeStore | str | Path,
    out_dir: str | Path,
    repo_id: str | None = None,
    fps: int | None = None,
    vcodec: str = DEFAULT_VCODEC,
    overwrite: bool = False,
) -> Path:
    """Convert one of our zarr stores into a LeRobotDataset at ``out_dir``.

    Args:
        store_or_path: an open :class:`EpisodeStore` or its path.
        out_dir: the dataset's root folder (written atomically: a temporary folder beside it is
            renamed into place when complete).
        repo_id: the dataset's id (``local/<out_dir name>`` by default).
        fps: frames per second (the store's ``control_hz`` by default).
        vcodec: LeRobot's video codec (``libsvtav1``, ``h264``, ``hevc``).
        overwrite: replace an existing ``out_dir``.

    Returns:
        ``out_dir``.

    Raises:
        DatasetError: ``out_dir`` exists (without ``overwrite``), or the store cannot be mapped.
        GeoPropError: lerobot is not installed.
    """
    LeRobotDataset = require_lerobot()
    store = store_or_path if isinstance(store_or_path, EpisodeStore) else EpisodeStore(store_or_path)
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise DatasetError(f"{out_dir} already exists; pass overwrite=True (--overwrite) to replace it")
    attrs = store.attrs
    fps = int(fps if fps is not None else attrs.get("control_hz", 20))
    state_map = _state_map(attrs)
    keys: dict[str, dict[str, Any]] = {}  # our key -> {feature, shape, dtype, kind}
    features: dict[str, dict[str, Any]] = {}
    for key in store.keys:
        arr = store.array(key)
        shape, dtype = list(arr.shape[1:]), str(arr.dtype)
        camera = camera_of_image_key(key)
        if camera is not None:
            feature, kind = IMAGE_FEATURE_PREFIX + camera, "video"
            if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
                raise DatasetError(
                    f"{store.path}: image key {key!r} must be uint8 (N, H, W, 3), got {arr.dtype} {arr.shape}"
                )
            features[feature] = {"dtype": "video", "shape": tuple(shape), "names": ["height", "width", "channels"]}
        elif key == "qpos" and arr.shape[1:] == (len(state_map.joint_names),):
            feature, kind = STATE_FEATURE, "joint_state"
            features[feature] = {
                "dtype": "float32",
                "shape": (len(state_map.feature_names),),
                "names": state_map.feature_names,
            }
        elif key == "action":
            feature = ACTION_FEATURE
            joint_targets = str(attrs.get("action", "")).startswith("joint targets")
            if joint_targets and arr.shape[1:] == (len(state_map.joint_names),):
                kind, names = "joint_state", state_map.feature_names
            else:
                kind, names = "raw", [f"action_{i}" for i in range(int(np.prod(shape)))]
            features[feature] = {"dtype": "float32", "shape": (len(names),), "names": names}
        else:  # MetaWorld's full observation vector 'state' is LeRobot's environment state
            feature, kind = ENV_STATE_FEATURE if key == "state" else f"observation.{key}", "raw"
            size = int(np.prod(shape))
            names = [key] if not shape else [f"{key}_{i}" for i in range(size)]
            features[feature] = {"dtype": "float32", "shape": (size,), "names": names}
        if any(info["feature"] == feature for info in keys.values()):
            raise DatasetError(f"{store.path}: key {key!r} would be written as {feature!r}, which another key uses")
        keys[key] = {"feature": feature, "shape": shape, "dtype": dtype, "kind": kind}
    if "action" not in keys:
        raise DatasetError(f"{store.path}: missing key 'data/action'; keys: {store.keys}")

    def frame_value(key: str, rows: np.ndarray) -> np.ndarray:
        info, arr = keys[key], store.array(key)[rows]
        if info["kind"] == "video":
            return arr
        if info["kind"] == "joint_state":
            return state_map.from_robot(arr.astype(np.float64))[0].astype(np.float32)
        return arr.reshape(len(arr), -1).astype(np.float32)

    tmp_parent = temporary_folder_beside(out_dir)
    tmp = tmp_parent / out_dir.name  # LeRobotDataset.create makes the root itself
    try:
        dataset = LeRobotDataset.create(
            repo_id=repo_id or f"local/{out_dir.name}",
            fps=fps,
            features=features,
            root=tmp,
            robot_type=str(attrs.get("robot")) if attrs.get("robot") is not None else None,
            use_videos=True,
            vcodec=vcodec,
        )
        task = str(attrs.get("task", ""))
        for sl in store.episode_slices():
            rows = np.arange(sl.start, sl.stop)
            episode = {key: frame_value(key, rows) for key in keys}
            for t in range(len(rows)):
                frame = {keys[key]["feature"]: episode[key][t] for key in keys}
                dataset.add_frame({**frame, "task": task})
            dataset.save_episode()
        dataset.finalize()
        frames_dir = tmp / "images"  # LeRobot's temporary PNG folders, empty once the videos are encoded
        if frames_dir.is_dir() and not any(p.is_file() for p in frames_dir.rglob("*")):
            shutil.rmtree(frames_dir)
        metadata = {
            "format": METADATA_FORMAT,
            "source": str(store.path),
            "attrs": {k: v for k, v in attrs.items() if k not in ("checksums", "complete", "format")},
            "robot_spec": _spec_record(attrs.get("robot")),
            "state_map": state_map.to_dict(),
            "keys": keys,
            "episode_seeds": [int(s) for s in store.episode_seeds],
        }
        (tmp / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
        replace_folder(tmp, out_dir)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return out_dir


class LeRobotEpisodeSource(EpisodeTable):
    """A local LeRobotDataset behind the interface :class:`EpisodeStore` offers the training code.

    ``keys``, ``array(key)`` (images decoded once into uint8 (N, H, W, 3), joint states and
    joint-target actions in robot units via the name/unit map, low-dimensional keys in their
    original shapes), ``attrs`` (env, task, robot, joint_names, ee_links, image_size, cameras, ...),
    ``episode_slices()``, ``n_episodes``, ``n_steps``, ``episode_seeds``, ``path``.

    Args:
        path: the dataset's root folder (with ``meta/info.json``).
        repo_id: the id to open it under (``local/<folder name>`` by default; nothing is downloaded).
        robot: the robot spec (name or YAML path) of a dataset without our metadata (a real one);
            it declares the feature names and units.
        cameras: {camera name: Camera or camera file} for a dataset without our metadata.
        check_limits: check the joint states against the robot's limits (margin ``limit_margin``).
        video_backend: LeRobot's decoder (``torchcodec``/``pyav``; LeRobot's default when None).

    Raises:
        DatasetError: the folder is not a LeRobotDataset, or (a dataset without our metadata)
            the robot spec or the camera calibration is not given, naming what is missing.
        StateMappingError: the state/action feature names do not map to the robot spec.
    """

    def __init__(
        self,
        path: str | Path,
        repo_id: str | None = None,
        robot: str | Path | None = None,
        cameras: Mapping[str, Any] | None = None,
        check_limits: bool = True,
        limit_margin: float = 0.1,
        video_backend: str | None = None,
    ) -> None:
        self.path = Path(path)
        if not is_lerobot_dataset(self.path):
            raise DatasetError(f"{self.path} is not a LeRobotDataset (no meta/info.json)")
        LeRobotDataset = require_lerobot()
        self.dataset = LeRobotDataset(
            repo_id or f"local/{self.path.name}",
            root=self.path,
            video_backend=globals()["video_backend"](video_backend),
        )
        meta_file = self.path / METADATA_FILE
        self.metadata: dict[str, Any] | None = json.loads(meta_file.read_text()) if meta_file.is_file() else None
        self.attrs: dict[str, Any] = dict(self.metadata["attrs"]) if self.metadata else {}
        self._keys = self._key_table(robot, cameras)
        episodes = self.dataset.meta.episodes
        starts = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
        self.episode_ends = np.asarray(episodes["dataset_to_index"], dtype=np.int64)
        if len(self.episode_ends) == 0 or starts[0] != 0 or np.any(starts[1:] != self.episode_ends[:-1]):
            raise DatasetError(f"{self.path}: episodes must be contiguous from frame 0, got starts {starts.tolist()}")
        self._arrays: dict[str, np.ndarray] = {}
        if check_limits:
            self.check_joint_limits(limit_margin)

    # ------------------------------------------------------------------ metadata
    def _key_table(self, robot: str | Path | None, cameras: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
        features = self.dataset.meta.features
        if self.metadata is not None:
            if robot is not None and Path(str(robot)).stem != self.attrs.get("robot"):
                raise DatasetError(f"{self.path} was written for robot {self.attrs.get('robot')!r}, not {robot!r}")
            self.state_map = StateNameMap(**self.metadata["state_map"])  # as StateNameMap.to_dict wrote it
            if cameras:
                self.attrs["cameras"] = {**self.attrs.get("cameras", {}), **_camera_dicts(cameras)}
            return dict(self.metadata["keys"])
        missing = []
        if robot is None:
            missing.append("the robot spec (robot=<spec name or YAML>, its 'lerobot' section names the state features)")
        video_cams = [k[len(IMAGE_FEATURE_PREFIX) :] for k in self.dataset.meta.camera_keys]
        if not cameras:
            missing.append(f"the camera calibration of {video_cams} (cameras={{name: Camera or camera file}})")
        if missing:
            raise DatasetError(
                f"{self.path} has no {METADATA_FILE} (not written by geoprop-fk); give " + " and ".join(missing)
            )
        from ..kinematics import load_spec

        spec = load_spec(robot)
        self.state_map = StateNameMap.from_spec(spec)
        camera_dicts = _camera_dicts(cameras or {})
        unknown = [c for c in camera_dicts if c not in video_cams]
        if unknown:
            raise DatasetError(f"{self.path}: cameras {unknown} are not in the dataset, which has {video_cams}")
        first = camera_dicts[next(iter(camera_dicts))]
        self.attrs = {
            "env": "lerobot",
            "task": None,
            "robot": spec.name,
            "joint_names": list(self.state_map.joint_names),
            "ee_links": [arm.ee_link for arm in spec.arms],
            "image_size": [int(first["width"]), int(first["height"])],
            "cameras": camera_dicts,
            "control_hz": self.dataset.meta.fps,
            "action": "joint targets (robot.joint_names order)",
        }
        keys: dict[str, dict[str, Any]] = {}
        for name, ft in features.items():
            if name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
                continue
            shape = list(ft["shape"])
            if ft["dtype"] in ("video", "image") and name.startswith(IMAGE_FEATURE_PREFIX):
                keys[image_key(name[len(IMAGE_FEATURE_PREFIX) :])] = {
                    "feature": name,
                    "shape": shape,
                    "dtype": "uint8",
                    "kind": ft["dtype"],
                }
            elif name in (STATE_FEATURE, ACTION_FEATURE):
                self.state_map.order(_feature_names(ft, name, self.path))  # refuse unmappable names early
                key = "qpos" if name == STATE_FEATURE else "action"
                keys[key] = {
                    "feature": name,
                    "shape": [len(self.state_map.joint_names)],
                    "dtype": "float64",
                    "kind": "joint_state",
                }
            elif name.startswith("observation."):
                keys[name[len("observation.") :]] = {"feature": name, "shape": shape, "dtype": "float32", "kind": "raw"}
        for required in ("qpos", "action"):
            if required not in keys:
                raise DatasetError(
                    f"{self.path}: no '{STATE_FEATURE if required == 'qpos' else ACTION_FEATURE}' feature; features: {sorted(features)}"
                )
        return keys

    # ------------------------------------------------------------------ EpisodeStore interface
    @property
    def keys(self) -> list[str]:
        return sorted(self._keys)

    @property
    def episode_seeds(self) -> np.ndarray:
        """(E,) int64 seed of every episode; -1 where unknown."""
        seeds = (self.metadata or {}).get("episode_seeds")
        return np.asarray(seeds if seeds is not None else [-1] * self.n_episodes, dtype=np.int64)

    def check_joint_limits(self, margin: float = 0.1) -> None:
        """Raise JointInputError when joint states lie more than ``margin`` outside the limits."""
        robot = self.robot_model()
        if robot is not None and "qpos" in self._keys and list(robot.joint_names) == self.state_map.joint_names:
            robot.check_limits(self.array("qpos"), margin=margin, what=f"dataset '{self.path}' {STATE_FEATURE}")

    def array(self, key: str) -> np.ndarray:
        """The whole array of our ``key`` (N, ...), read (and decoded) once and cached."""
        if key not in self._keys:
            raise DatasetError(f"{self.path}: missing key {key!r}; keys: {self.keys}")
        if key not in self._arrays:
            info = self._keys[key]
            self._arrays[key] = (
                self._decode_video(info["feature"]) if info["kind"] in ("video", "image") else self._column(key, info)
            )
        return self._arrays[key]

    def _column(self, key: str, info: dict[str, Any]) -> np.ndarray:
        feature = info["feature"]
        hf = self.dataset.hf_dataset.with_format("numpy")
        values = np.stack(hf[feature]).astype(np.float64).reshape(self.n_steps, -1)
        if info["kind"] == "joint_state":
            names = _feature_names(self.dataset.meta.features[feature], feature, self.path)
            return self.state_map.to_robot(values, names)
        return values.reshape(self.n_steps, *info["shape"]).astype(info.get("dtype", "float32"))

    def _decode_video(self, feature: str) -> np.ndarray:
        """All frames of one camera, uint8 (N, H, W, 3), through LeRobot's ``decode_video_frames``."""
        if self.dataset.meta.features[feature]["dtype"] == "image":
            hf = self.dataset.hf_dataset.with_format("numpy")
            return np.stack([np.asarray(im) for im in hf[feature]]).astype(np.uint8)
        from lerobot.datasets.video_utils import decode_video_frames

        meta, frames = self.dataset.meta, []
        timestamps = np.asarray(self.dataset.hf_dataset.with_format("numpy")["timestamp"], dtype=np.float64).reshape(-1)
        for e, sl in enumerate(self.episode_slices()):
            ep = meta.episodes[e]
            start = float(ep[f"videos/{feature}/from_timestamp"])
            video = self.path / meta.get_video_file_path(e, feature)
            query = [start + float(t) for t in timestamps[sl]]
            decoded = decode_video_frames(video, query, self.dataset.tolerance_s, self.dataset.video_backend)
            frames.append(decoded.reshape(-1, *decoded.shape[-3:]))  # (T, 3, H, W) float in [0, 1]
        chw = np.concatenate([f.numpy() for f in frames])
        return np.clip(np.rint(chw * 255.0), 0, 255).astype(np.uint8).transpose(0, 2, 3, 1).copy()


def _feature_names(feature: Mapping[str, Any], name: str, path: Path) -> list[str]:
    names = feature.get("names")
    if isinstance(names, dict):  # older layouts: {"motors": [...]}
        names = next(iter(names.values()), None)
    if not isinstance(names, list) or len(names) != int(np.prod(feature["shape"])):
        raise StateMappingError(
            f"{path}: feature {name!r} carries no per-entry names (names={names!r}); cannot map it by name"
        )
    return [str(n) for n in names]


def _camera_dicts(cameras: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    from ..camera import Camera

    return {
        str(name): (cam if isinstance(cam, Camera) else Camera.from_file(cam)).to_dict()
        for name, cam in cameras.items()
    }


def open_episode_source(path: str | Path | Any, **kwargs: Any) -> Any:
    """An open :class:`EpisodeStore` (zarr) or :class:`LeRobotEpisodeSource` (a folder with
    ``meta/info.json``) for ``path``; an already open source is returned as it is. ``kwargs`` go to
    the LeRobot source (robot, cameras, repo_id, ...) or the store (verify, check_limits)."""
    if isinstance(path, EpisodeStore | LeRobotEpisodeSource):
        return path
    if is_lerobot_dataset(path):
        return LeRobotEpisodeSource(path, **kwargs)
    allowed = {k: v for k, v in kwargs.items() if k in ("verify", "check_limits", "limit_margin")}
    return EpisodeStore(path, **allowed)
