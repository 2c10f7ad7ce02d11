"""``CameraRig``: several named cameras passed around as one object (multi-view, bimanual)."""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import torch

from ..atomic_files import write_json_atomically
from ..exceptions import CameraError
from .camera import Camera


class CameraRig(Mapping[str, Camera]):
    """An ordered, immutable mapping ``name -> Camera``."""

    def __init__(self, cameras: Sequence[Camera] | Mapping[str, Camera]) -> None:
        items = list(cameras.items()) if isinstance(cameras, Mapping) else [(c.name, c) for c in cameras]
        if not items:
            raise CameraError("a CameraRig needs at least one camera")
        names = [n for n, _ in items]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise CameraError(f"camera names must be unique in a rig, repeated: {dupes}")
        self._cameras = dict(items)

    def __getitem__(self, name: str) -> Camera:
        try:
            return self._cameras[name]
        except KeyError as err:
            raise KeyError(f"no camera {name!r} in the rig; cameras: {list(self._cameras)}") from err

    def __iter__(self) -> Iterator[str]:
        return iter(self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)

    def project(self, points_world: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Project (..., 3) world points with every camera: name -> (uv, depth, visible)."""
        return {name: cam.project(points_world) for name, cam in self._cameras.items()}

    def replace(self, name: str, camera: Camera) -> CameraRig:
        """A rig with camera ``name`` swapped (e.g. for a drifted copy)."""
        self[name]  # noqa: B018 - raises a clear KeyError for unknown names
        return CameraRig({**self._cameras, name: camera})

    def perturbed(self, name: str, **drift: object) -> CameraRig:
        """A rig where camera ``name`` is drifted (arguments as :meth:`Camera.perturbed`)."""
        return self.replace(name, self[name].perturbed(**drift))  # type: ignore[arg-type]

    def save(self, path: str | Path) -> Path:
        """Write all cameras into one JSON file."""
        from .files import JSON_FORMAT

        path = Path(path)
        data = {"format": JSON_FORMAT + "-rig", "cameras": [c.to_dict() for c in self._cameras.values()]}
        return write_json_atomically(path, data)

    @classmethod
    def from_file(cls, path: str | Path) -> CameraRig:
        """Read a rig JSON (as written by :meth:`save`)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
            entries = data["cameras"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
            raise CameraError(f"{path}: not a camera rig file (JSON with a 'cameras' list): {err}") from err
        cams = []
        for i, entry in enumerate(entries):
            entry = {"name": f"cam{i}", **entry} if isinstance(entry, dict) else entry
            cams.append(Camera.from_dict(entry, f"{path}: cameras[{i}]"))
        return cls(cams)
