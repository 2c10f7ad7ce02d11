"""Kinematic trees parsed from URDF (via yourdfpy) or MJCF (via MuJoCo), in float64.

A :class:`KinematicTree` keeps only what forward kinematics needs for a set of target frames
(end-effector links): the movable joints on the paths from the root to those frames, in
topological order, each with

- ``T_parent_origin``: the fixed transform from the parent movable joint's moving frame (or the
  root) to this joint's frame before motion (4x4, float64, exact as in the file);
- ``axis`` (unit, in the joint frame) and ``pivot`` (the axis' anchor point; 0 for URDF,
  MuJoCo's ``jnt_pos`` for MJCF);
- the joint type (revolute or prismatic; continuous counts as revolute);

and for every target frame the movable joint it hangs from plus the fixed offset (a frame
reached through fixed joints only hangs from the root: joint -1). A URDF with links but no
joints is a rigid body.

``<mimic>`` tags are kept as written (``mimics``: joint -> (master, multiplier, offset)); a mimic
of a joint the file does not have (or of a fixed joint) is dropped with a warning and the joint is
then an independent joint, as MuJoCo treats every mimic joint.

Why not pytorch-kinematics' parser: it stores origins in float32 (FK off by ~1e-7 m in float64),
ignores ``<mimic>`` and orders joints depth-first. yourdfpy keeps float64 origins and reads mimic
tags; MuJoCo gives MJCF bodies exactly as its own compiler sees them.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..exceptions import RobotDescriptionError

REVOLUTE = 0
PRISMATIC = 1
_MOVABLE_URDF = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}
_UNSUPPORTED_URDF = {"floating", "planar"}


@dataclass
class JointInfo:
    """One movable joint of a kinematic tree (all arrays float64)."""

    name: str
    kind: int  # REVOLUTE or PRISMATIC
    parent: int  # index of the parent movable joint in the tree, -1 for the root
    T_parent_origin: np.ndarray  # (4, 4)
    axis: np.ndarray  # (3,), unit
    pivot: np.ndarray  # (3,)
    q_offset: float = 0.0  # added to the joint value before the motion (MJCF: -qpos0, the joint's ref)


@dataclass
class FrameInfo:
    """A named frame (link, body or site) rigidly attached after a movable joint."""

    name: str
    joint: int  # index of the movable joint it hangs from, -1 if attached to the root
    T_joint_frame: np.ndarray  # (4, 4)


@dataclass
class KinematicTree:
    """The part of a robot that forward kinematics to some frames needs."""

    joints: list[JointInfo]
    frames: dict[str, FrameInfo]
    all_joint_names: list[str]  # every movable joint of the description, in file order
    joint_limits: dict[str, tuple[float, float]] = field(default_factory=dict)  # sampling ranges
    # the description's position limits; (-inf, inf) for continuous / unlimited joints
    position_limits: dict[str, tuple[float, float]] = field(default_factory=dict)
    joint_kinds: dict[str, int] = field(default_factory=dict)  # REVOLUTE or PRISMATIC per movable joint
    mimics: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    source: str = "<string>"


def _unit(axis: np.ndarray, joint: str, source: str) -> np.ndarray:
    norm = float(np.linalg.norm(axis))
    if not np.isfinite(norm) or norm < 1e-12:
        raise RobotDescriptionError(f"{source}: joint '{joint}' has a zero or invalid axis {axis}")
    return np.asarray(axis, dtype=np.float64) / norm


def read_urdf(urdf: str | Path) -> tuple[object, str]:
    """Parse a URDF file path or XML string with yourdfpy (no meshes).

    Returns the yourdfpy ``Robot`` and a printable source name.
    """
    from lxml import etree

    text = str(urdf)
    is_xml = text.lstrip().startswith("<")
    source = "<URDF string>" if is_xml else text
    if not is_xml:
        path = Path(text).expanduser()
        if not path.is_file():
            raise RobotDescriptionError(f"URDF file not found: {path}")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise RobotDescriptionError(f"cannot read URDF file {path}: {err}") from err
    try:
        return _parse_kinematics(text), source
    except etree.XMLSyntaxError as err:
        raise RobotDescriptionError(f"malformed XML in {source}: {err}") from err
    except Exception as err:  # yourdfpy raises assorted errors on invalid URDF
        raise RobotDescriptionError(f"invalid URDF in {source}: {err}") from err


_NON_KINEMATIC = ("visual", "collision", "inertial")


@lru_cache(maxsize=16)
def _parse_kinematics(text: str) -> object:
    """yourdfpy ``Robot`` of a URDF's links and joints (geometry and inertia dropped, cached).

    Parsing geometry is most of yourdfpy's time on large URDFs and FK needs none of it. The
    cached object is shared: callers must not modify it.
    """
    import yourdfpy
    from lxml import etree

    root = etree.fromstring(text.encode())
    for link in root.iter("link"):
        for child in [c for c in link if c.tag in _NON_KINEMATIC]:
            link.remove(child)
    return yourdfpy.URDF.load(
        io.BytesIO(etree.tostring(root)),
        build_scene_graph=False,
        load_meshes=False,
        build_collision_scene_graph=False,
    ).robot


def urdf_tree(urdf: str | Path, frames: list[str]) -> KinematicTree:
    """Build the kinematic tree of a URDF for the given target frames (link names)."""
    robot, source = read_urdf(urdf)
    links = [link.name for link in robot.links]
    if not links:
        raise RobotDescriptionError(f"{source}: the URDF has no links")
    joint_of_child = {}
    for joint in robot.joints:
        if joint.child in joint_of_child:
            raise RobotDescriptionError(f"{source}: link '{joint.child}' has two parent joints")
        joint_of_child[joint.child] = joint
    roots = [name for name in links if name not in joint_of_child]
    if len(roots) != 1:
        raise RobotDescriptionError(f"{source}: expected one root link, found {roots}")

    all_movable = [j.name for j in robot.joints if j.type in _MOVABLE_URDF]
    limits, position_limits, mimics, dangling = {}, {}, {}, {}
    for j in robot.joints:
        if j.type in _MOVABLE_URDF:
            span = np.pi if j.type != "prismatic" else 0.1  # default sampling range: rad or m
            has_lower = j.limit is not None and j.limit.lower is not None
            has_upper = j.limit is not None and j.limit.upper is not None
            lo = float(j.limit.lower) if has_lower else -span
            hi = float(j.limit.upper) if has_upper else span
            limits[j.name] = (-span, span) if j.type == "continuous" or lo >= hi else (lo, hi)
            # position limits as written (one-sided allowed); none for continuous or empty ranges
            lower = float(j.limit.lower) if has_lower else -np.inf
            upper = float(j.limit.upper) if has_upper else np.inf
            unlimited = j.type == "continuous" or lower >= upper
            position_limits[j.name] = (-np.inf, np.inf) if unlimited else (lower, upper)
            if j.mimic is not None and j.mimic.joint in all_movable:
                mimics[j.name] = (
                    j.mimic.joint,
                    float(j.mimic.multiplier if j.mimic.multiplier is not None else 1.0),
                    float(j.mimic.offset if j.mimic.offset is not None else 0.0),
                )
            elif j.mimic is not None:
                dangling[j.name] = j.mimic.joint

    unknown = [f for f in frames if f not in links]
    if unknown:
        raise RobotDescriptionError(
            f"{source}: unknown end-effector link(s) {unknown}; available links: {sorted(links)}"
        )

    # Walk from each target frame up to the root, collecting the joints on the way.
    def path_to_root(link: str) -> list[object]:
        path = []
        while link in joint_of_child:
            joint = joint_of_child[link]
            path.append(joint)
            link = joint.parent
        return path[::-1]

    joint_index: dict[str, int] = {}
    joints: list[JointInfo] = []
    frame_infos: dict[str, FrameInfo] = {}
    for target in frames:
        parent_idx, T_acc = -1, np.eye(4)
        for joint in path_to_root(target):
            if joint.type in _UNSUPPORTED_URDF:
                raise RobotDescriptionError(
                    f"{source}: joint '{joint.name}' on the path to '{target}' has type "
                    f"'{joint.type}'; supported: fixed, revolute, continuous, prismatic"
                )
            origin = np.asarray(joint.origin if joint.origin is not None else np.eye(4), dtype=np.float64)
            if joint.type == "fixed":
                T_acc = T_acc @ origin
                continue
            if joint.type not in _MOVABLE_URDF:
                raise RobotDescriptionError(f"{source}: joint '{joint.name}' has unknown type '{joint.type}'")
            if joint.name not in joint_index:
                if joint.name in dangling:
                    warnings.warn(
                        f"{source}: joint '{joint.name}' mimics '{dangling[joint.name]}', which is not a "
                        "movable joint of the URDF; it is treated as an independent joint",
                        UserWarning,
                        stacklevel=3,
                    )
                axis = joint.axis if joint.axis is not None else np.array([1.0, 0.0, 0.0])
                joint_index[joint.name] = len(joints)
                joints.append(
                    JointInfo(
                        name=joint.name,
                        kind=_MOVABLE_URDF[joint.type],
                        parent=parent_idx,
                        T_parent_origin=T_acc @ origin,
                        axis=_unit(np.asarray(axis, dtype=np.float64), joint.name, source),
                        pivot=np.zeros(3),
                    )
                )
            parent_idx, T_acc = joint_index[joint.name], np.eye(4)
        frame_infos[target] = FrameInfo(target, parent_idx, T_acc)
    kinds = {j.name: _MOVABLE_URDF[j.type] for j in robot.joints if j.type in _MOVABLE_URDF}
    return KinematicTree(joints, frame_infos, all_movable, limits, position_limits, kinds, mimics, source)


def _quat_wxyz_to_matrix(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _pose(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _quat_wxyz_to_matrix(quat_wxyz)
    T[:3, 3] = pos
    return T


def mjcf_tree(mjcf: str | Path, frames: list[str]) -> KinematicTree:
    """Build the kinematic tree of an MJCF model for target frames (body or site names).

    Needs the ``mujoco`` package. Bodies' ``pos``/``quat`` and joints' ``pos``/``axis`` are read
    from the compiled model, so FK agrees with MuJoCo's ``mj_kinematics`` to rounding.
    Free and ball joints on a path to a target frame are refused.
    """
    try:
        import mujoco
    except ImportError as err:
        raise RobotDescriptionError("reading MJCF needs the 'mujoco' package (pip install mujoco)") from err
    text = str(mjcf)
    is_xml = text.lstrip().startswith("<")
    source = "<MJCF string>" if is_xml else text
    try:
        model = mujoco.MjModel.from_xml_string(text) if is_xml else mujoco.MjModel.from_xml_path(text)
    except ValueError as err:
        raise RobotDescriptionError(f"cannot load MJCF {source}: {err}") from err
    return mjcf_tree_from_model(model, frames, source)


def mjcf_tree_from_model(model: object, frames: list[str], source: str = "<MjModel>") -> KinematicTree:
    """Like :func:`mjcf_tree` for an already compiled ``mujoco.MjModel``."""
    import mujoco

    def name(obj_type: int, idx: int) -> str:
        return mujoco.mj_id2name(model, obj_type, idx) or f"#{idx}"

    kinds = {
        int(mujoco.mjtJoint.mjJNT_HINGE): REVOLUTE,
        int(mujoco.mjtJoint.mjJNT_SLIDE): PRISMATIC,
    }
    all_movable = [name(mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt) if int(model.jnt_type[j]) in kinds]
    if not all_movable:
        raise RobotDescriptionError(f"{source}: the model has no hinge or slide joints")
    limits, position_limits, joint_kinds = {}, {}, {}
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in kinds:
            jname = name(mujoco.mjtObj.mjOBJ_JOINT, j)
            joint_kinds[jname] = kinds[int(model.jnt_type[j])]
            lo, hi = (float(v) for v in model.jnt_range[j])
            if not model.jnt_limited[j] or lo >= hi:
                span = np.pi if joint_kinds[jname] == REVOLUTE else 0.1
                limits[jname], position_limits[jname] = (-span, span), (-np.inf, np.inf)
            else:
                limits[jname] = position_limits[jname] = (lo, hi)

    bodies = {name(mujoco.mjtObj.mjOBJ_BODY, b): b for b in range(model.nbody)}
    sites = {name(mujoco.mjtObj.mjOBJ_SITE, s): s for s in range(model.nsite)}
    unknown = [f for f in frames if f not in bodies and f not in sites]
    if unknown:
        raise RobotDescriptionError(
            f"{source}: unknown end-effector frame(s) {unknown}; available bodies: "
            f"{sorted(bodies)}; sites: {sorted(sites)}"
        )

    joint_index: dict[int, int] = {}
    joints: list[JointInfo] = []
    frame_infos: dict[str, FrameInfo] = {}
    for target in frames:
        if target in bodies:
            body, T_tail = bodies[target], np.eye(4)
        else:
            s = sites[target]
            body, T_tail = int(model.site_bodyid[s]), _pose(model.site_pos[s], model.site_quat[s])
        chain = []
        b = body
        while b != 0:
            chain.append(b)
            b = int(model.body_parentid[b])
        parent_idx, T_acc = -1, np.eye(4)
        for b in reversed(chain):
            T_acc = T_acc @ _pose(model.body_pos[b], model.body_quat[b])
            for j in range(int(model.body_jntadr[b]), int(model.body_jntadr[b]) + int(model.body_jntnum[b])):
                jname = name(mujoco.mjtObj.mjOBJ_JOINT, j)
                if int(model.jnt_type[j]) not in kinds:
                    raise RobotDescriptionError(
                        f"{source}: joint '{jname}' on the path to '{target}' is a free or ball "
                        "joint; supported: hinge, slide"
                    )
                if j not in joint_index:
                    joint_index[j] = len(joints)
                    joints.append(
                        JointInfo(
                            name=jname,
                            kind=kinds[int(model.jnt_type[j])],
                            parent=parent_idx,
                            T_parent_origin=T_acc,
                            axis=_unit(np.array(model.jnt_axis[j], dtype=np.float64), jname, source),
                            pivot=np.array(model.jnt_pos[j], dtype=np.float64),
                            q_offset=-float(model.qpos0[model.jnt_qposadr[j]]),
                        )
                    )
                parent_idx, T_acc = joint_index[j], np.eye(4)
        frame_infos[target] = FrameInfo(target, parent_idx, T_acc @ T_tail)
    return KinematicTree(joints, frame_infos, all_movable, limits, position_limits, joint_kinds, {}, source)
