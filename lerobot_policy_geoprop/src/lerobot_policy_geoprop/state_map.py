"""Glue to geoprop-fk's LeRobot dataset conventions: the name/unit map of a robot spec bound to a
dataset's feature names, and what geoprop-fk's writer stores in ``meta/geoprop.json``."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from geoprop_fk.camera import Camera
from geoprop_fk.data.lerobot_format import METADATA_FILE
from geoprop_fk.data.lerobot_names import StateNameMap


class BoundStateMap:
    """A robot spec's :class:`StateNameMap` for one dataset's feature names.

    Args:
        robot: robot spec name or YAML path.
        names: the dataset's feature names (``observation.state`` or ``action``), in column order.

    Raises:
        StateMappingError: the names cannot be mapped (the message lists both sides).
    """

    def __init__(self, robot: str | Path, names: Sequence[str]) -> None:
        self.map = StateNameMap.from_spec(str(robot))
        self.names = [str(n) for n in names]
        self.map.order(self.names)  # refuse now, not at the first batch

    @property
    def joint_names(self) -> list[str]:
        return self.map.joint_names

    def to_robot(self, values: Any) -> Any:
        """Dataset values (..., S) -> joint values (..., J) in radians/metres, spec order."""
        return self.map.to_robot(values, self.names)

    def from_robot(self, q: Any) -> Any:
        """Joint values (..., J) -> dataset values (..., S) in this dataset's column order."""
        values, feature_names = self.map.from_robot(q)
        columns = [feature_names.index(n) for n in self.names]
        return values[..., columns]


def dataset_metadata(meta: Any) -> dict[str, Any] | None:
    """geoprop-fk's ``meta/geoprop.json`` of a LeRobotDatasetMetadata (None when absent)."""
    root = getattr(meta, "root", None)
    path = Path(root) / METADATA_FILE if root is not None else None
    if path is None or not path.is_file():
        return None
    return json.loads(path.read_text())


def dataset_camera(meta: Any, camera: str) -> Camera | None:
    """The calibration of ``camera`` stored by geoprop-fk's LeRobot writer (None when absent)."""
    data = dataset_metadata(meta)
    cameras = (data or {}).get("attrs", {}).get("cameras") or {}
    return Camera.from_dict(cameras[camera]) if camera in cameras else None


def dataset_robot(meta: Any) -> str | None:
    """The robot spec name stored by geoprop-fk's LeRobot writer (None when absent)."""
    data = dataset_metadata(meta)
    robot = (data or {}).get("attrs", {}).get("robot")
    return str(robot) if robot else None
