"""Programmatic MuJoCo tabletop scenes (MjSpec) built from a robot spec.

The robot comes from its URDF (collision meshes kept, visual .dae meshes dropped), mounted at
the world origin on a table whose top is the plane z = 0. Every robot joint of the spec gets a
position actuator (joint-position control: the policy sends joint targets, the gripper too),
robot bodies are gravity-compensated, mimic joints are tied by equality constraints, and a
``home`` keyframe holds the spec's ready pose. Fixed cameras look at the workspace; their
calibration comes from :meth:`Camera.from_mujoco`.

Where a robot works on the table (:class:`TabletopLayout`: the region objects are placed in, the
expert's hover height and tool-down yaw) is the Panda's unless the robot spec has a ``tabletop``
section (robots/so101.yaml: the SO-101 reaches ~0.3 m with its tool pointing down).

Collision groups: the robot does not collide with itself (contype 2 / conaffinity 1), while
robot-world and world-world pairs do (world geoms: contype 1 / conaffinity 3).
Works on mujoco 3.3.0 and newer (only MjSpec features 3.3.0 has are used).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import mujoco
import numpy as np
import yaml

from ..camera import look_at
from ..camera.transforms import invert_T
from ..exceptions import RobotSpecError
from ..kinematics import RobotModel, load_spec
from ..markers import ArucoMarker
from .urdf_import import urdf_to_mujoco_xml

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """A rotation matrix (3, 3) -> MuJoCo's unit quaternion (4,) wxyz (``mju_mat2Quat``)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(R, dtype=np.float64).reshape(-1))
    return quat


def mujoco_camera_quat(T_cam_world: np.ndarray) -> np.ndarray:
    """MuJoCo camera orientation (wxyz) for an OpenCV ``T_cam_world`` (MuJoCo looks along -z, y up)."""
    return mat_to_quat(T_cam_world[:3, :3].T @ np.diag([1.0, -1.0, -1.0]))


@dataclass(frozen=True)
class CameraSpec:
    """A camera: position, look-at target and vertical field of view; fixed in the world, or with
    ``link`` fixed to that robot link (eye-in-hand), ``eye`` and ``target`` then in the link's
    frame. ``up``: the direction the image's top points towards (look_at's)."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fovy_deg: float = 50.0
    link: str | None = None
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @property
    def T_link_cam(self) -> np.ndarray:
        """(4, 4) the camera's pose (OpenCV axes) in its link's frame (or the world's)."""
        return invert_T(look_at(self.eye, self.target, self.up))


DEFAULT_CAMERAS = {
    "front": CameraSpec((1.2, 0.0, 0.95), (0.42, 0.0, 0.12), 55.0),
    "side": CameraSpec((0.55, -0.85, 0.75), (0.45, 0.0, 0.1), 60.0),
}


@dataclass(frozen=True)
class TabletopLayout:
    """Where a robot works on the table (world = robot base frame, metres).

    Attributes:
        workspace_x: (lo, hi) x range objects are placed in.
        workspace_y: (lo, hi) y range objects are placed in.
        hover_height: how far above an object the experts approach it.
        push_height: TCP height while pushing the puck (lower for the SO-101, whose narrow jaw
            tip otherwise rides over the 2 cm puck).
        press_open: press the button with the gripper open (the SO-101: its closed moving jaw
            reaches past the fixed jaw's tip and lands on the button housing beside the cap).
        down_yaw_deg: yaw about the world z axis of the experts' tool-down orientation
            (0: TCP x along world x; the SO-101's wrist cannot roll to it and holds 180).
        cameras: the scene's cameras by name (None: :data:`DEFAULT_CAMERAS`, which frame the
            Panda's workspace).
        marker: the ArUco marker a scene built with ``marker=True`` puts on the gripper (None:
            the robot has none; robots/panda.yaml places one on the hand's front face).
        wrist_camera: the eye-in-hand camera a scene built with ``wrist_camera=True`` has,
            ``CameraSpec.link`` its mount (None: the robot has none).
    """

    workspace_x: tuple[float, float] = (0.42, 0.62)
    workspace_y: tuple[float, float] = (-0.18, 0.18)
    hover_height: float = 0.08
    push_height: float = 0.015
    press_open: bool = False
    down_yaw_deg: float = 0.0
    cameras: dict[str, CameraSpec] | None = None
    marker: ArucoMarker | None = None
    wrist_camera: CameraSpec | None = None

    @property
    def camera_specs(self) -> dict[str, CameraSpec]:
        """The layout's cameras, or :data:`DEFAULT_CAMERAS` (a copy)."""
        return dict(self.cameras if self.cameras is not None else DEFAULT_CAMERAS)

    def tool_down(self) -> np.ndarray:
        """R_world_tcp (3, 3): TCP z axis pointing at the table, x axis at ``down_yaw_deg``."""
        a = np.deg2rad(self.down_yaw_deg)
        R_z = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        return R_z @ np.diag([1.0, -1.0, -1.0])


def _vector(value: Any, n: int, what: str) -> tuple[float, ...]:
    if not (isinstance(value, list) and len(value) == n and all(isinstance(v, (int, float)) for v in value)):
        raise RobotSpecError(f"{what} must be a list of {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _camera_from_section(name: str, section: Any, where: str, what: str | None = None) -> CameraSpec:
    what = what or f"{where}: tabletop.cameras.{name}"
    keys = {"eye", "target", "fovy_deg", "link", "up"}
    if not isinstance(section, dict) or not {"eye", "target"} <= set(section) <= keys:
        raise RobotSpecError(
            f"{what} must be {{eye: [x, y, z], target: [x, y, z], fovy_deg: deg, link: name, up: [x, y, z]}} "
            f"(link and up optional), got {section!r}"
        )
    eye, target = _vector(section["eye"], 3, f"{what}.eye"), _vector(section["target"], 3, f"{what}.target")
    up = _vector(section.get("up", [0.0, 0.0, 1.0]), 3, f"{what}.up")
    link = section.get("link")
    if link is not None and not (isinstance(link, str) and link):
        raise RobotSpecError(f"{what}.link must be the name of a robot link, got {link!r}")
    return CameraSpec(eye, target, float(section.get("fovy_deg", 50.0)), link, up)  # type: ignore[arg-type]


def _layout_from_section(section: Any, where: str) -> TabletopLayout:
    known = {f.name for f in fields(TabletopLayout)}
    if not isinstance(section, dict) or set(section) - known:
        raise RobotSpecError(f"{where}: tabletop must be a mapping with keys from {sorted(known)}, got {section!r}")
    values: dict[str, Any] = {}
    for key, value in section.items():
        if key.startswith("workspace_"):
            lo, hi = _vector(value, 2, f"{where}: tabletop.{key}")
            if not lo < hi:
                raise RobotSpecError(f"{where}: tabletop.{key} must be [lo, hi] with lo < hi, got {value!r}")
            values[key] = (lo, hi)
        elif key == "press_open":
            if not isinstance(value, bool):
                raise RobotSpecError(f"{where}: tabletop.press_open must be true or false, got {value!r}")
            values[key] = value
        elif key == "cameras":
            if not isinstance(value, dict) or not value:
                raise RobotSpecError(f"{where}: tabletop.cameras must map camera names to cameras, got {value!r}")
            values[key] = {str(n): _camera_from_section(str(n), c, where) for n, c in value.items()}
        elif key == "marker":
            values[key] = ArucoMarker.from_dict(value, f"{where}: tabletop.marker")
        elif key == "wrist_camera":
            values[key] = _camera_from_section("wrist", value, where, f"{where}: tabletop.wrist_camera")
            if values[key].link is None:
                raise RobotSpecError(f"{where}: tabletop.wrist_camera needs the link it is mounted on (link: name)")
        else:
            values[key] = float(value)
    return TabletopLayout(**values)


def tabletop_layout(robot: str | RobotModel) -> TabletopLayout:
    """The robot spec's ``tabletop`` section (spec name, path or RobotModel) as a
    :class:`TabletopLayout`; the Panda's layout without one."""
    if isinstance(robot, RobotModel):
        source = getattr(getattr(robot, "spec", None), "source", None)
    else:
        source = load_spec(robot).source
    if source is None:
        return TabletopLayout()
    section = (yaml.safe_load(source.read_text()) or {}).get("tabletop")
    return TabletopLayout() if section is None else _layout_from_section(section, str(source))


def tabletop_cameras(robot: str | RobotModel) -> dict[str, CameraSpec]:
    """The cameras the tabletop scene of ``robot`` has by default (its layout's)."""
    return tabletop_layout(robot).camera_specs


@dataclass
class ActuatorGains:
    """Position-servo gains: stiffness kp and damping kv per joint kind."""

    kp_arm: float = 800.0
    kv_arm: float = 80.0
    kp_gripper: float = 300.0
    kv_gripper: float = 20.0
    armature: float = 0.1


@dataclass
class SceneInfo:
    """What the environment needs to know about a compiled scene."""

    robot: RobotModel
    camera_names: list[str]
    joint_qpos_adr: list[int] = field(default_factory=list)
    joint_dof_adr: list[int] = field(default_factory=list)
    actuator_ids: list[int] = field(default_factory=list)


def add_robot(spec: mujoco.MjSpec, robot: RobotModel, gains: ActuatorGains) -> None:
    """Attach actuators, gravity compensation, collision groups and mimic equalities."""
    gripper_joints = {g.joint for g in robot.grippers if g is not None}
    limits = robot.joint_limits.double().numpy()
    for i, name in enumerate(robot.joint_names):
        joint = spec.joint(name)
        joint.armature = gains.armature
        grip = name in gripper_joints
        kp, kv = (gains.kp_gripper, gains.kv_gripper) if grip else (gains.kp_arm, gains.kv_arm)
        spec.add_actuator(  # a position servo: force = kp (target - q) - kv dq
            name=f"act_{name}",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            gainprm=[kp] + [0.0] * 9,
            biasprm=[0.0, -kp, -kv] + [0.0] * 7,
            ctrllimited=True,
            ctrlrange=limits[i],
        )
    for name, (master, mult, offset) in robot.tree.mimics.items():
        if master in robot.joint_names:
            data = [offset, mult] + [0.0] * 9  # q = offset + mult q_master
            spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=name, name2=master, data=data)
    for body in spec.bodies:
        if body.name and body.name != "world":
            body.gravcomp = 1.0
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
    for link in robot.ee_links:  # the EE site: a small marker sphere, hidden by default (group 4)
        site_name = "ee_marker" if robot.num_arms == 1 else f"ee_marker_{link}"
        sphere = mujoco.mjtGeom.mjGEOM_SPHERE
        spec.body(link).add_site(name=site_name, type=sphere, size=[0.006, 0, 0], rgba=[1, 0, 0, 1], group=4)


def add_marker(spec: mujoco.MjSpec, robot: RobotModel, marker: ArucoMarker, thickness_m: float = 0.002) -> None:
    """The printed ``marker`` on its EE link: a white plate (one cell of quiet zone around the
    marker) and a thin black box per black cell, their front faces on the marker plane (z = 0 of
    the marker frame). Visual only: no collisions, no mass."""
    if not 0 <= marker.arm < robot.num_arms:
        raise RobotSpecError(f"the marker's arm {marker.arm} is not one of the robot's {robot.num_arms} arms")
    body = spec.body(robot.ee_links[marker.arm])
    cells = marker.cells()
    n = cells.shape[0]
    cell = marker.size_m / n
    T = marker.T_ee_marker()
    quat = mat_to_quat(T[:3, :3]).tolist()

    def box(
        name: str, centre_marker: tuple[float, float, float], half: tuple[float, float, float], grey: float
    ) -> None:
        pos = T[:3, :3] @ np.asarray(centre_marker) + T[:3, 3]
        geom = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=pos.tolist(), quat=quat)
        geom.contype = geom.conaffinity = 0
        geom.mass, geom.rgba = 0.0, [grey, grey, grey, 1.0]

    plate = (n + 2) * cell / 2.0
    box("marker_plate", (0.0, 0.0, -thickness_m / 2 - 0.0002), (plate, plate, thickness_m / 2), 1.0)
    for r, c in zip(*np.nonzero(cells), strict=True):  # row r from the top, column c from the left
        centre = ((c + 0.5) * cell - marker.size_m / 2, marker.size_m / 2 - (r + 0.5) * cell, -0.0001)
        box(f"marker_cell_{r}_{c}", centre, (cell / 2, cell / 2, 0.0001), 0.0)


def add_world(spec: mujoco.MjSpec, cameras: dict[str, CameraSpec]) -> None:
    """Table, floor, lights and cameras."""
    world = spec.worldbody
    table = world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.45, 0.6, 0.02], pos=[0.45, 0.0, -0.02])
    table.rgba, table.friction = [0.62, 0.55, 0.45, 1.0], [1.0, 0.005, 0.0001]
    table.contype, table.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.1], pos=[0.0, 0.0, -0.75])
    floor.rgba = [0.3, 0.32, 0.35, 1.0]
    for pos, diffuse in (([0.4, 0.0, 2.0], 0.7), ([1.5, -1.0, 1.5], 0.4)):
        direction = -np.asarray(pos) / np.linalg.norm(pos)
        world.add_light(pos=pos, dir=direction, diffuse=[diffuse] * 3, castshadow=False)
    for name, cam in cameras.items():
        add_camera(spec, name, cam)


def add_camera(spec: mujoco.MjSpec, name: str, cam: CameraSpec) -> None:
    """Camera ``name`` in the world, or in the body of its ``link`` (the robot must be in ``spec``)."""
    parent = spec.worldbody if cam.link is None else spec.body(cam.link)
    quat = mujoco_camera_quat(look_at(cam.eye, cam.target, cam.up)).tolist()
    parent.add_camera(name=name, pos=list(cam.eye), quat=quat, fovy=cam.fovy_deg)


DISTRACTOR_PARKED = (0.0, 0.0, -5.0)  # below the floor: out of every camera's view


def add_distractors(spec: mujoco.MjSpec, count: int) -> None:
    """``count`` visual-only boxes ``distractor_<i>`` in the world, parked below the floor: a
    renderer moves, resizes and colours them (``model.geom_pos``, ``geom_size``, ``geom_rgba``,
    ``geom_type``) to clutter randomised training images. No collisions, no mass."""
    for i in range(count):
        geom = spec.worldbody.add_geom(
            name=f"distractor_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.02, 0.02], pos=list(DISTRACTOR_PARKED)
        )
        geom.contype = geom.conaffinity = 0
        geom.mass = 0.0


def build_scene(
    robot: str | RobotModel = "panda",
    cameras: dict[str, CameraSpec] | None = None,
    gains: ActuatorGains | None = None,
    timestep: float = 0.002,
    marker: ArucoMarker | None = None,
    distractors: int = 0,
) -> tuple[mujoco.MjSpec, RobotModel]:
    """An MjSpec with the robot on the table and the cameras (objects are added by tasks),
    ``marker`` on the gripper when given and ``distractors`` parked distractor boxes."""
    model = robot if isinstance(robot, RobotModel) else RobotModel.from_spec(robot, dtype=__import__("torch").float64)
    spec = mujoco.MjSpec.from_string(urdf_to_mujoco_xml(model.spec.description_path, kinematics_only=False))
    # URDF <visual> elements were removed already; keep our own visual-only geoms (targets,
    # boards, markers), which discardvisual would drop.
    spec.compiler.discardvisual = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.noslip_iterations = 3
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    add_robot(spec, model, gains or ActuatorGains())
    if marker is not None:
        add_marker(spec, model, marker)
    add_world(spec, cameras or DEFAULT_CAMERAS)
    add_distractors(spec, distractors)
    return spec, model


def add_home_keyframe(spec: mujoco.MjSpec, compiled: mujoco.MjModel, robot: RobotModel) -> None:
    """A ``home`` keyframe with the spec's ready pose (and matching actuator targets)."""
    qpos = compiled.qpos0.copy()
    home = robot.home().double().numpy()
    for name, value in zip(robot.joint_names, home, strict=True):
        qpos[compiled.joint(name).qposadr[0]] = value
    for name, (master, mult, offset) in robot.tree.mimics.items():
        if master in robot.joint_names:
            qpos[compiled.joint(name).qposadr[0]] = mult * home[robot.joint_names.index(master)] + offset
    spec.add_key(name="home", qpos=qpos.tolist(), ctrl=home.tolist())


def scene_info(model: mujoco.MjModel, robot: RobotModel, camera_names: list[str]) -> SceneInfo:
    return SceneInfo(
        robot=robot,
        camera_names=camera_names,
        joint_qpos_adr=[int(model.joint(n).qposadr[0]) for n in robot.joint_names],
        joint_dof_adr=[int(model.joint(n).dofadr[0]) for n in robot.joint_names],
        actuator_ids=[int(model.actuator(f"act_{n}").id) for n in robot.joint_names],
    )
