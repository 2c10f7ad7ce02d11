"""Demonstration datasets on disk: a zarr store laid out like Diffusion Policy's ReplayBuffer.

Layout::

    <name>.zarr/
      data/<key>          time axis first, all episodes concatenated (e.g. data/img_front
                          (N, H, W, 3) uint8, data/qpos (N, J), data/ee_pos (N, A, 3),
                          data/gripper (N, A), data/action (N, action_dim))
      meta/episode_ends   (E,) int64, exclusive end index of every episode
      meta/episode_seeds  (E,) int64, the environment seed of every episode (-1: unknown)
      .attrs              format, env, task, robot spec name and joint order, image size,
                          camera calibrations {name: Camera.to_dict()}, counts,
                          ``episode_configs`` (every episode's initial object/goal positions
                          {name: [x, y, z]}, or None where unknown), and
                          ``checksums`` {array path: {file: [bytes, sha256]}} of every file
                          of every array (chunks and array metadata)

Writing is atomic: episodes are buffered and the store is written to a temporary folder beside
the target, which is renamed into place only when complete (``attrs["complete"] = True``). An
interrupted collection never leaves a dataset that looks complete. Every chunk is written, even
one that holds only zeros, so a missing chunk file is always damage.

Opening verifies the store (``verify=True``): every chunk file present and matching its checksum,
every array as long as ``meta/episode_ends`` says; an error names the key and the file.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import replace_folder, temporary_folder_beside
from ..exceptions import GeoPropError

FORMAT = "geoprop-demos/2"
#: Formats this reader opens (version 1 has no checksums and no episode seeds).
READABLE_FORMATS = ("geoprop-demos/1", FORMAT)
#: Data keys that hold joint states in ``attrs["joint_names"]`` order (checked against the limits).
JOINT_STATE_KEYS = ("qpos",)
#: Attributes two stores must share before episodes of one may be appended to the other.
APPEND_COMPATIBLE_ATTRS = (
    "env",
    "task",
    "robot",
    "joint_names",
    "ee_links",
    "image_size",
    "cameras",
    "action",
    "marker",
)


class DatasetError(GeoPropError):
    """A dataset is missing, incomplete, empty, damaged or lacks a key."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _array_files(array_dir: Path) -> dict[str, list[Any]]:
    """{file relative to the array folder: [bytes, sha256]} for every file of one array."""
    files = sorted(p for p in array_dir.rglob("*") if p.is_file())
    return {p.relative_to(array_dir).as_posix(): [p.stat().st_size, _sha256(p)] for p in files}


class EpisodeWriter:
    """Buffer episodes, then :meth:`save` them atomically.

    Args:
        path: the dataset to write (``<name>.zarr``).
        attrs: self-describing attributes (env, task, robot, joint_names, cameras, ...).
        overwrite: replace an existing dataset at ``path``; without it :meth:`save` refuses.
    """

    def __init__(self, path: str | Path, attrs: dict[str, Any], overwrite: bool = False) -> None:
        self.path = Path(path)
        self.attrs = dict(attrs)
        self.overwrite = overwrite
        self.episodes: list[dict[str, np.ndarray]] = []
        self.seeds: list[int] = []
        self.configs: list[dict[str, list[float]] | None] = []
        self.used_seeds: set[int] = set()  # seeds an appended-to dataset already tried

    @classmethod
    def appending(cls, path: str | Path) -> EpisodeWriter:
        """A writer that starts with every episode of the (verified) dataset at ``path``;
        :meth:`save` replaces it atomically with the old and the new episodes."""
        store = EpisodeStore(path, check_limits=False)
        attrs = {k: v for k, v in store.attrs.items() if k not in ("checksums", "format", "complete")}
        writer = cls(path, attrs, overwrite=True)
        arrays = {key: store.array(key) for key in store.keys}
        seeds, configs = store.episode_seeds, store.episode_configs
        writer.used_seeds = store.used_seeds()
        for e, sl in enumerate(store.episode_slices()):
            writer.add_episode({k: v[sl] for k, v in arrays.items()}, seed=int(seeds[e]), initial_config=configs[e])
        return writer

    def add_episode(
        self, steps: dict[str, np.ndarray], seed: int = -1, initial_config: dict[str, Any] | None = None
    ) -> None:
        """One episode: key -> array with the time axis first (all keys the same length);
        ``seed``: the environment seed it was recorded with (-1: unknown); ``initial_config``:
        its initial object/goal positions {name: [x, y, z]} (None: unknown)."""
        lengths = {k: len(v) for k, v in steps.items()}
        if len(set(lengths.values())) != 1 or not lengths or next(iter(lengths.values())) == 0:
            raise DatasetError(f"an episode needs non-empty arrays of one length per key, got lengths {lengths}")
        if self.episodes and set(steps) != set(self.episodes[0]):
            raise DatasetError(
                f"episode keys {sorted(steps)} differ from the first episode's {sorted(self.episodes[0])}"
            )
        self.episodes.append({k: np.asarray(v) for k, v in steps.items()})
        self.seeds.append(int(seed))
        self.configs.append(
            None if initial_config is None else {k: [float(x) for x in v] for k, v in initial_config.items()}
        )

    def save(self) -> Path:
        if not self.episodes:
            raise DatasetError(f"no episodes to write to {self.path}")
        if self.path.exists() and not self.overwrite:
            raise DatasetError(f"{self.path} already exists; pass overwrite=True to replace it")
        import zarr

        tmp = temporary_folder_beside(self.path)
        try:
            root = zarr.open_group(str(tmp), mode="w")
            data = root.create_group("data")
            always_write = {"write_empty_chunks": True}  # a missing chunk file is then always damage
            for key in self.episodes[0]:
                arr = np.concatenate([ep[key] for ep in self.episodes])
                chunks = (min(len(arr), 256 if arr.ndim <= 2 else 32), *arr.shape[1:])
                data.create_array(key, data=arr, chunks=chunks, config=always_write)
            ends = np.cumsum([len(next(iter(ep.values()))) for ep in self.episodes]).astype(np.int64)
            meta = root.create_group("meta")
            meta.create_array("episode_ends", data=ends, config=always_write)
            meta.create_array("episode_seeds", data=np.asarray(self.seeds, dtype=np.int64), config=always_write)
            checksums = {
                f"{group}/{key}": _array_files(tmp / group / key)
                for group, keys in (("data", list(self.episodes[0])), ("meta", ["episode_ends", "episode_seeds"]))
                for key in keys
            }
            root.attrs.update(
                {
                    **self.attrs,
                    "format": FORMAT,
                    "n_episodes": len(self.episodes),
                    "n_steps": int(ends[-1]),
                    "episode_configs": self.configs,
                    "checksums": checksums,
                    "complete": True,
                }
            )
            replace_folder(tmp, self.path)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return self.path


class EpisodeTable:
    """What every episode source derives from its ``episode_ends`` (E,) and ``attrs``."""

    episode_ends: np.ndarray
    attrs: dict[str, Any]

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1])

    def episode_slices(self) -> list[slice]:
        starts = np.r_[0, self.episode_ends[:-1]]
        return [slice(int(s), int(e)) for s, e in zip(starts, self.episode_ends, strict=True)]

    def robot_model(self) -> Any:
        """The dataset's robot (``attrs["robot"]``, a shipped spec), or None when it is not one."""
        from ..kinematics import RobotModel, available_specs

        name = self.attrs.get("robot")
        return RobotModel.from_spec(name) if name in available_specs() else None


class EpisodeStore(EpisodeTable):
    """Read a dataset written by :class:`EpisodeWriter` (arrays are loaded on demand).

    Args:
        path: the dataset (``<name>.zarr``).
        verify: check every chunk file against the checksums written at collection time, and
            every array's length against ``meta/episode_ends`` (on by default; see
            :meth:`verify`).
        check_limits: check the joint-state keys against the robot's joint limits (margin
            ``limit_margin``); :class:`~geoprop_fk.exceptions.JointInputError` names how many
            values are outside. Skipped for robots that are not a spec in ``robots/``
            (MetaWorld's Sawyer is an MJCF model of the simulator, which this layer does not
            import; ``geoprop-fk inspect`` counts those through the environment).

    Raises:
        DatasetError: naming the key and file that is missing, short or damaged.
    """

    def __init__(
        self, path: str | Path, verify: bool = True, check_limits: bool = True, limit_margin: float = 0.1
    ) -> None:
        import zarr

        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"dataset not found: {self.path}")
        try:
            self.root = zarr.open_group(str(self.path), mode="r")
        except Exception as err:  # zarr raises assorted errors for non-stores
            raise DatasetError(f"{self.path} is not a zarr dataset: {err}") from err
        self.attrs = dict(self.root.attrs)
        if not self.attrs.get("complete"):
            raise DatasetError(f"{self.path} is incomplete (an interrupted collection?): attrs['complete'] is not set")
        fmt = self.attrs.get("format", READABLE_FORMATS[0])
        if fmt not in READABLE_FORMATS:
            raise DatasetError(f"{self.path}: unknown dataset format {fmt!r}; this reader knows {READABLE_FORMATS}")
        for group in ("data", "meta"):
            if group not in self.root:
                raise DatasetError(f"{self.path}: missing group '{group}'")
        if "episode_ends" not in self.root["meta"]:
            raise DatasetError(f"{self.path}: missing key 'meta/episode_ends'")
        self._arrays: dict[str, np.ndarray] = {}
        if verify:
            self.verify_chunks()
        self.episode_ends = self._read("meta/episode_ends").astype(np.int64)
        if len(self.episode_ends) == 0 or self.episode_ends[-1] == 0:
            raise DatasetError(f"{self.path}: the dataset is empty (no episodes)")
        if verify:
            self.verify_lengths()
            self.verify_checksums()
        if check_limits:
            self.check_joint_limits(limit_margin)

    # ------------------------------------------------------------------ verification
    def _array_dir(self, name: str) -> Path:
        return self.path / name

    def verify(self) -> None:
        """All checks of ``verify=True``: chunks present, lengths, checksums."""
        self.verify_chunks()
        self.verify_lengths()
        self.verify_checksums()

    def verify_chunks(self) -> None:
        """Every chunk file of every array present (format 2 writes every chunk, zeros too)."""
        if self.attrs.get("format", READABLE_FORMATS[0]) == READABLE_FORMATS[0]:
            return  # format 1 skipped all-zero chunks when writing
        names = [f"data/{k}" for k in self.keys] + [f"meta/{k}" for k in sorted(self.root["meta"].keys())]
        for name in names:
            arr = self.root[name]
            # zarr reads a missing chunk as fill_value (zeros): look for every chunk file first.
            for coords in np.ndindex(*arr.cdata_shape):
                chunk = arr.metadata.encode_chunk_key(coords)
                if not (self._array_dir(name) / chunk).is_file():
                    raise DatasetError(
                        f"{self.path}: key '{name}' is missing chunk file {name}/{chunk} "
                        f"(chunk {coords} of {arr.cdata_shape}); the dataset is damaged: re-collect or restore it"
                    )

    def verify_checksums(self) -> None:
        """Every file of every array matching the size and sha256 recorded at write time."""
        checksums: dict[str, dict[str, list[Any]]] = self.attrs.get("checksums", {})
        for name, files in checksums.items():
            if name not in self.root:
                raise DatasetError(f"{self.path}: key '{name}' has checksums but is missing from the store")
            for rel, (size, sha) in files.items():
                file = self._array_dir(name) / rel
                if not file.is_file():
                    raise DatasetError(f"{self.path}: key '{name}' is missing file {name}/{rel}")
                actual_size = file.stat().st_size
                if actual_size != size:
                    raise DatasetError(
                        f"{self.path}: key '{name}': file {name}/{rel} has {actual_size} bytes, expected {size} "
                        f"(truncated or replaced); the dataset is damaged: re-collect or restore it"
                    )
                if _sha256(file) != sha:
                    raise DatasetError(
                        f"{self.path}: key '{name}': file {name}/{rel} does not match its sha256 checksum "
                        f"(corrupted bytes); the dataset is damaged: re-collect or restore it"
                    )

    def verify_lengths(self) -> None:
        """Increasing ``episode_ends``; every data array (and the seeds) as long as they say."""
        ends = self.episode_ends
        if np.any(np.diff(np.r_[0, ends]) <= 0):
            raise DatasetError(f"{self.path}: meta/episode_ends must be strictly increasing, got {ends.tolist()}")
        for key in self.keys:
            n = self.root["data"][key].shape[0]
            if n != ends[-1]:
                raise DatasetError(
                    f"{self.path}: key 'data/{key}' has {n} steps but meta/episode_ends says {int(ends[-1])} "
                    f"({len(ends)} episodes)"
                )
        if "episode_seeds" in self.root["meta"] and self.root["meta/episode_seeds"].shape[0] != len(ends):
            raise DatasetError(
                f"{self.path}: key 'meta/episode_seeds' has {self.root['meta/episode_seeds'].shape[0]} entries "
                f"but there are {len(ends)} episodes"
            )

    # ------------------------------------------------------------------ joint limits
    def _joint_states(self, robot: Any) -> list[tuple[str, Any]]:
        """[(key, q (N, J) numpy, in ``robot.joint_names`` order)] for the joint-state keys present."""
        stored = list(self.attrs.get("joint_names", robot.joint_names))
        missing = [n for n in robot.joint_names if n not in stored]
        if missing:
            raise DatasetError(f"{self.path}: attrs['joint_names'] {stored} lacks the robot's joints {missing}")
        order = [stored.index(n) for n in robot.joint_names]
        out = []
        for key in JOINT_STATE_KEYS:
            if key in self.keys:
                q = self.array(key)
                if q.ndim != 2 or q.shape[1] != len(stored):
                    raise DatasetError(
                        f"{self.path}: key 'data/{key}' has shape {q.shape}, expected (N, {len(stored)}) "
                        f"for the joints {stored}"
                    )
                out.append((key, q[:, order]))
        return out

    def check_joint_limits(self, margin: float = 0.1, robot: Any = None) -> None:
        """Raise JointInputError when joint states lie more than ``margin`` outside the limits."""
        robot = robot if robot is not None else self.robot_model()
        if robot is None:
            return
        for key, q in self._joint_states(robot):
            robot.check_limits(q, margin=margin, what=f"dataset '{self.path}' data/{key}")

    def count_outside_limits(self, robot: Any = None, margin: float = 0.0) -> tuple[int, int, str]:
        """(values outside the limits, values checked, what was checked) over the joint-state keys."""
        robot = robot if robot is not None else self.robot_model()
        if robot is None:
            return 0, 0, f"not checked: robot {self.attrs.get('robot')!r} is not a spec in robots/"
        outside = total = 0
        keys = []
        for key, q in self._joint_states(robot):
            mask = robot.outside_limits(q, margin=margin)
            outside += int(mask.sum())
            total += mask.numel()
            keys.append(f"data/{key}")
        return outside, total, f"{', '.join(keys) or 'no joint-state keys'} against {robot.name}'s limits"

    # ------------------------------------------------------------------ reading
    def _read(self, name: str) -> np.ndarray:
        try:
            return np.asarray(self.root[name][:])
        except Exception as err:  # codec errors ("Zstd decompression error") name no file
            raise DatasetError(
                f"{self.path}: key '{name}' cannot be read ({type(err).__name__}: {err}); a chunk is damaged - "
                f"open with verify=True to find the file"
            ) from err

    @property
    def keys(self) -> list[str]:
        return sorted(self.root["data"].keys())

    def array(self, key: str) -> np.ndarray:
        """The whole ``data/<key>`` array (N, ...), read once and cached."""
        if key not in self.root["data"]:
            raise DatasetError(f"{self.path}: missing key 'data/{key}'; keys: {self.keys}")
        if key not in self._arrays:
            self._arrays[key] = self._read(f"data/{key}")
        return self._arrays[key]

    @property
    def episode_seeds(self) -> np.ndarray:
        """(E,) int64 seed of every episode; -1 where unknown (format-1 stores)."""
        if "episode_seeds" in self.root["meta"]:
            return self._read("meta/episode_seeds").astype(np.int64)
        return np.full(self.n_episodes, -1, dtype=np.int64)

    @property
    def episode_configs(self) -> list[dict[str, list[float]] | None]:
        """Every episode's initial object/goal positions {name: [x, y, z]}; None where unknown
        (stores collected before they were recorded)."""
        configs = self.attrs.get("episode_configs")
        return list(configs) if configs is not None else [None] * self.n_episodes

    def used_seeds(self) -> set[int]:
        """Seeds already tried for this dataset: its episodes' and its failed attempts'."""
        used = {int(s) for s in self.episode_seeds if s >= 0}
        used.update(int(s) for s in self.attrs.get("failed_seeds", []))
        if not used and "seed" in self.attrs:  # format 1: seeds seed .. seed + n_attempts - 1
            first = int(self.attrs["seed"])
            used.update(range(first, first + int(self.attrs.get("n_attempts", self.n_episodes))))
        return used
