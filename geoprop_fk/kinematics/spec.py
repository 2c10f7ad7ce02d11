"""Robot specs: the YAML files in ``robots/`` that say which URDF, which EE links, which gripper
joints and which joint order a policy sends.

Example (``robots/panda.yaml``)::

    name: panda
    urdf: example-robot-data://panda_description/urdf/panda.urdf
    joint_names: [panda_joint1, ..., panda_joint7, panda_finger_joint1]
    home: [0, -0.785, 0, -2.356, 0, 1.571, 0.785, 0.04]          # optional: a ready pose
    base_pose: {position: [0, 0, 0], quat_wxyz: [1, 0, 0, 0]}   # optional: T_world_base
    arms:
      - name: arm
        ee_link: panda_hand_tcp
        gripper: {joint: panda_finger_joint1, open: 0.04, closed: 0.0}   # optional

Exactly one of ``urdf`` / ``mjcf`` is given; paths are ``example-robot-data://...``, absolute, or
relative to the spec file.

Optional ``lerobot`` section: how LeRobot datasets name and scale the joints (their
``observation.state`` / ``action`` feature names and units), one entry per ``joint_names`` entry::

    lerobot:
      state:
        - {joint: shoulder_pan, name: shoulder_pan.pos, unit: deg}
        - {joint: gripper, name: gripper.pos, unit: percent, range: [-0.174533, 1.74533]}

Units: ``rad``, ``deg``, ``m`` (robot value = value [converted to rad] + ``offset``, offset in
robot units, 0 by default), ``percent`` (0..100 over ``range`` [lo, hi] in robot units, LeRobot's
``range_0_100``) and ``signed_percent`` (-100..100 over ``range``, LeRobot's ``range_m100_100``).
Without the section a dataset's feature names are the joint names and its values radians/metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..assets import ROBOTS_DIR, resolve_asset_path
from ..exceptions import RobotSpecError


@dataclass(frozen=True)
class GripperSpec:
    """A gripper joint and its joint values when fully open and fully closed."""

    joint: str
    open: float
    closed: float


@dataclass(frozen=True)
class ArmSpec:
    """One arm: its EE link and optional gripper."""

    name: str
    ee_link: str
    gripper: GripperSpec | None = None


#: Units a ``lerobot.state`` entry may declare.
LEROBOT_UNITS = ("rad", "deg", "m", "percent", "signed_percent")


@dataclass(frozen=True)
class LeRobotFeature:
    """One joint as a LeRobot dataset stores it: robot value = ``scale * value + shift``.

    Attributes:
        joint: the spec's joint name.
        name: the dataset's feature name (e.g. ``shoulder_pan.pos``).
        unit: one of :data:`LEROBOT_UNITS`.
        range: (lo, hi) in robot units that 0..100 (``percent``) or -100..100
            (``signed_percent``) span; None for the other units.
        offset: robot value at dataset value 0 (``rad``/``deg``/``m`` only).
    """

    joint: str
    name: str
    unit: str
    range: tuple[float, float] | None = None
    offset: float = 0.0

    @property
    def scale(self) -> float:
        """d(robot value) / d(dataset value)."""
        if self.unit == "deg":
            return float(np.pi / 180.0)
        if self.unit in ("rad", "m"):
            return 1.0
        assert self.range is not None
        lo, hi = self.range
        return (hi - lo) / (100.0 if self.unit == "percent" else 200.0)

    @property
    def shift(self) -> float:
        """Robot value at dataset value 0."""
        if self.unit in ("deg", "rad", "m"):
            return self.offset
        assert self.range is not None
        lo, hi = self.range
        return lo if self.unit == "percent" else (lo + hi) / 2.0


@dataclass(frozen=True)
class RobotSpec:
    """A parsed robot spec (see module docstring)."""

    name: str
    description_path: Path
    description_format: str  # "urdf" or "mjcf"
    arms: tuple[ArmSpec, ...]
    joint_names: tuple[str, ...] | None
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    source: Path | None = None
    home: tuple[float, ...] | None = None
    #: LeRobot feature names and units, in ``joint_names`` order (None: no ``lerobot`` section).
    lerobot: tuple[LeRobotFeature, ...] | None = None


def available_specs() -> list[str]:
    """Names of the specs shipped in ``robots/``."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.yaml"))


def pose_to_matrix(pose: dict[str, Any], where: str) -> np.ndarray:
    """``{position: [x, y, z], quat_wxyz: [w, x, y, z]}`` -> 4x4 float64 ``T``."""
    from .tree import _pose

    try:
        pos = np.asarray(pose.get("position", [0.0, 0.0, 0.0]), dtype=np.float64)
        quat = np.asarray(pose.get("quat_wxyz", [1.0, 0.0, 0.0, 0.0]), dtype=np.float64)
    except (TypeError, ValueError, AttributeError) as err:
        raise RobotSpecError(f"{where}: base_pose must be {{position: [x,y,z], quat_wxyz: [w,x,y,z]}}") from err
    if pos.shape != (3,) or quat.shape != (4,) or not (np.isfinite(pos).all() and np.isfinite(quat).all()):
        raise RobotSpecError(f"{where}: base_pose needs a finite 3-vector position and 4-vector quat_wxyz, got {pose}")
    if np.linalg.norm(quat) < 1e-9:
        raise RobotSpecError(f"{where}: base_pose quat_wxyz {quat.tolist()} has zero norm")
    return _pose(pos, quat)


def _require(mapping: dict[str, Any], key: str, where: str) -> Any:
    if not isinstance(mapping, dict) or key not in mapping:
        raise RobotSpecError(f"{where}: missing required key '{key}'")
    return mapping[key]


def _parse_lerobot(section: Any, joint_names: list[str] | None, where: str) -> tuple[LeRobotFeature, ...]:
    """The ``lerobot`` section -> one :class:`LeRobotFeature` per joint, in ``joint_names`` order."""
    where = f"{where}: lerobot"
    if not joint_names:
        raise RobotSpecError(f"{where}: needs 'joint_names' (the joints the names map to)")
    entries = _require(section, "state", where)
    if not isinstance(entries, list):
        raise RobotSpecError(f"{where}.state must be a list of {{joint, name, unit}} entries, got {entries!r}")
    by_joint: dict[str, LeRobotFeature] = {}
    for i, entry in enumerate(entries):
        at = f"{where}.state[{i}]"
        joint, name, unit = (str(_require(entry, key, at)) for key in ("joint", "name", "unit"))
        if joint not in joint_names:
            raise RobotSpecError(f"{at}: joint {joint!r} is not in joint_names {joint_names}")
        if joint in by_joint:
            raise RobotSpecError(f"{at}: joint {joint!r} is listed twice")
        if unit not in LEROBOT_UNITS:
            raise RobotSpecError(f"{at}: unit {unit!r} for joint {joint!r}; expected one of {LEROBOT_UNITS}")
        span = None
        if unit in ("percent", "signed_percent"):
            raw = _require(entry, "range", at)
            try:
                lo, hi = (float(v) for v in raw)
            except (TypeError, ValueError) as err:
                raise RobotSpecError(f"{at}: range must be [lo, hi] in robot units, got {raw!r}") from err
            if not (np.isfinite([lo, hi]).all() and lo != hi):
                raise RobotSpecError(f"{at}: range must be two different finite numbers, got {raw!r}")
            span = (lo, hi)
        elif "range" in entry:
            raise RobotSpecError(f"{at}: 'range' applies to percent units only, not to unit {unit!r}")
        offset = float(entry.get("offset", 0.0))
        if offset and span is not None:
            raise RobotSpecError(f"{at}: 'offset' applies to rad/deg/m only; put the span into 'range'")
        by_joint[joint] = LeRobotFeature(joint, name, unit, span, offset)
    missing = [j for j in joint_names if j not in by_joint]
    if missing:
        raise RobotSpecError(f"{where}.state lacks the joints {missing}; it must list every joint of {joint_names}")
    names = [f.name for f in by_joint.values()]
    if len(set(names)) != len(names):
        raise RobotSpecError(f"{where}.state: feature names must be distinct, got {names}")
    return tuple(by_joint[j] for j in joint_names)


def load_spec(name_or_path: str | Path) -> RobotSpec:
    """Read a spec by name (``"panda"`` -> ``robots/panda.yaml``) or by path."""
    text = str(name_or_path)
    path = Path(text).expanduser()
    if not path.suffix and not path.exists():
        path = ROBOTS_DIR / f"{text}.yaml"
        if not path.is_file():
            raise RobotSpecError(f"unknown robot spec '{text}'; shipped specs: {available_specs()}")
    if not path.is_file():
        raise RobotSpecError(f"robot spec file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise RobotSpecError(f"{path}: invalid YAML: {err}") from err
    where = str(path)
    if not isinstance(data, dict):
        raise RobotSpecError(f"{where}: expected a mapping at the top level, got {type(data).__name__}")
    name = _require(data, "name", where)
    if ("urdf" in data) == ("mjcf" in data):
        raise RobotSpecError(f"{where}: give exactly one of the keys 'urdf' or 'mjcf'")
    fmt = "urdf" if "urdf" in data else "mjcf"
    description = resolve_asset_path(str(data[fmt]), path.parent)
    if not description.is_file():
        raise RobotSpecError(f"{where}: {fmt} file {description} does not exist")
    arms_raw = _require(data, "arms", where)
    if not isinstance(arms_raw, list) or not arms_raw:
        raise RobotSpecError(f"{where}: 'arms' must be a non-empty list")
    arms = []
    for i, arm in enumerate(arms_raw):
        arm_where = f"{where}: arms[{i}]"
        ee_link = _require(arm, "ee_link", arm_where)
        gripper = None
        if arm.get("gripper") is not None:
            g = arm["gripper"]
            joint = _require(g, "joint", arm_where + ".gripper")
            open_v = float(_require(g, "open", arm_where + ".gripper"))
            closed_v = float(_require(g, "closed", arm_where + ".gripper"))
            if open_v == closed_v:
                raise RobotSpecError(f"{arm_where}.gripper: open and closed are both {open_v}")
            gripper = GripperSpec(str(joint), open_v, closed_v)
        arms.append(ArmSpec(str(arm.get("name", f"arm{i}")), str(ee_link), gripper))
    joint_names = data.get("joint_names")
    if joint_names is not None and (not isinstance(joint_names, list) or not joint_names):
        raise RobotSpecError(f"{where}: 'joint_names' must be a non-empty list of joint names")
    T = pose_to_matrix(data["base_pose"], where) if data.get("base_pose") is not None else np.eye(4)
    home = data.get("home")
    if home is not None:
        if not isinstance(home, list) or not joint_names or len(home) != len(joint_names):
            raise RobotSpecError(f"{where}: 'home' must list one value per entry of 'joint_names'")
        home = tuple(float(v) for v in home)
    lerobot = _parse_lerobot(data["lerobot"], joint_names, where) if data.get("lerobot") is not None else None
    return RobotSpec(
        name=str(name),
        description_path=description,
        description_format=fmt,
        arms=tuple(arms),
        joint_names=tuple(str(j) for j in joint_names) if joint_names else None,
        T_world_base=T,
        source=path,
        home=home,
        lerobot=lerobot,
    )
