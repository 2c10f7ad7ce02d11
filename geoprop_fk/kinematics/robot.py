"""``RobotModel``: differentiable forward kinematics of a robot's end effectors, in torch.

Joint values enter in the user's (policy's) joint order, are mapped by name onto the kinematic
tree (mimic joints follow their master: ``q = multiplier * q_master + offset``), and come out as
end-effector poses in the world frame: ``T_world_ee = T_world_base @ T_base_ee(q)``.

The FK kernel is plain torch autograd over float64-exact constants, so first AND second
derivatives are correct (pytorch-kinematics' default analytic backward gets second derivatives
silently wrong) and any leading batch shape works. Only the joints on the paths to the EE links
are evaluated; an EE reached through fixed joints only has a constant pose (with the batch
shape, and a zero gradient rather than no graph).

The default joint list is every joint on the EE paths, a mimic joint replaced by the joint that
drives it (possibly off the path: a fingertip that follows the other finger). ``outside_limits``
and ``check_limits`` compare joint values with the description's position limits.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterator, Mapping, Sequence
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from ..exceptions import JointInputError, RobotDescriptionError, RobotSpecError
from .spec import GripperSpec, RobotSpec, load_spec
from .tree import PRISMATIC, REVOLUTE, KinematicTree, mjcf_tree, mjcf_tree_from_model, urdf_tree

_CHUNK = 4096  # batch rows per FK pass on large batches


class EEPoses:
    """End-effector poses of every arm; unpacks as ``position, quat_wxyz, matrix``.

    Attributes:
        matrix: ``T_world_ee`` (..., A, 4, 4).
        position: (..., A, 3).
        quat_wxyz: (..., A, 4), unit, w >= 0 (computed on first access).
    """

    def __init__(self, matrix: torch.Tensor) -> None:
        self.matrix = matrix

    @property
    def position(self) -> torch.Tensor:
        return self.matrix[..., :3, 3]

    @property
    def rotation(self) -> torch.Tensor:
        """Rotation matrices (..., A, 3, 3)."""
        return self.matrix[..., :3, :3]

    @cached_property
    def quat_wxyz(self) -> torch.Tensor:
        # pytorch-kinematics' (pytorch3d's) conversion; imported here because importing
        # pytorch_kinematics also imports mujoco, which the kinematics alone does not need.
        from pytorch_kinematics.transforms.rotation_conversions import (
            matrix_to_quaternion,
            standardize_quaternion,
        )

        return standardize_quaternion(matrix_to_quaternion(self.rotation))

    def __iter__(self) -> Iterator[torch.Tensor]:
        return iter((self.position, self.quat_wxyz, self.matrix))


def _base_pose(T_world_base: np.ndarray | torch.Tensor) -> np.ndarray:
    """A validated float64 ``T_world_base`` (4, 4)."""
    T = np.asarray(
        T_world_base.detach().cpu().double() if isinstance(T_world_base, torch.Tensor) else T_world_base,
        dtype=np.float64,
    )
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise RobotSpecError(f"T_world_base must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class RobotModel(torch.nn.Module):
    """Differentiable FK from joint values (user order) to EE poses, per arm.

    Build with :meth:`from_spec`, :meth:`from_urdf` or :meth:`from_mjcf`. ``.to(device, dtype)``
    moves everything; constants are re-derived from float64 masters, so float64 FK is exact
    (agrees with MuJoCo to ~1e-15 m) even after a float32 round trip.

    Attributes:
        joint_names: the order of the last axis of ``q``.
        ee_links: EE frame per arm.
        arm_names: a name per arm.
        description: ``("urdf" | "mjcf", source)`` it was built from (a path, XML text or an
            ``MjModel``; set by the ``from_*`` constructors, used by :meth:`link_model`).
    """

    def __init__(
        self,
        tree: KinematicTree,
        ee_links: Sequence[str],
        joint_names: Sequence[str] | None = None,
        grippers: Sequence[GripperSpec | None] | None = None,
        T_world_base: np.ndarray | torch.Tensor | None = None,
        arm_names: Sequence[str] | None = None,
        name: str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.name = name or Path(tree.source).stem
        self.tree = tree
        self.ee_links = [ee_links] if isinstance(ee_links, str) else list(ee_links)
        self.arm_names = list(arm_names) if arm_names else [f"arm{i}" for i in range(len(self.ee_links))]
        self.grippers = list(grippers) if grippers is not None else [None] * len(self.ee_links)
        if len(self.grippers) != len(self.ee_links) or len(self.arm_names) != len(self.ee_links):
            raise RobotSpecError(
                f"{tree.source}: got {len(self.ee_links)} EE links, {len(self.grippers)} grippers and "
                f"{len(self.arm_names)} arm names; expected one of each per arm"
            )
        self.joint_names = self._resolve_joint_names(joint_names)
        self._build_constants(T_world_base, dtype)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        ee_links: Sequence[str],
        joint_names: Sequence[str] | None = None,
        grippers: Sequence[GripperSpec | None] | None = None,
        T_world_base: np.ndarray | torch.Tensor | None = None,
        arm_names: Sequence[str] | None = None,
        name: str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> RobotModel:
        """Build from a URDF file path or XML string.

        Raises:
            RobotDescriptionError: unreadable/malformed URDF, no joints, unknown EE link,
                floating/planar joint on an EE path.
            RobotSpecError: joint names that the URDF does not have.
        """
        links = [ee_links] if isinstance(ee_links, str) else list(ee_links)
        model = cls(urdf_tree(urdf, links), links, joint_names, grippers, T_world_base, arm_names, name, dtype)
        model.description = ("urdf", urdf)
        return model

    @classmethod
    def from_mjcf(
        cls,
        mjcf: str | Path | object,
        ee_links: Sequence[str],
        joint_names: Sequence[str] | None = None,
        grippers: Sequence[GripperSpec | None] | None = None,
        T_world_base: np.ndarray | torch.Tensor | None = None,
        arm_names: Sequence[str] | None = None,
        name: str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> RobotModel:
        """Build from an MJCF file path, XML string or compiled ``mujoco.MjModel``.

        ``ee_links`` are body or site names. Needs the ``mujoco`` package.
        """
        links = [ee_links] if isinstance(ee_links, str) else list(ee_links)
        tree = mjcf_tree(mjcf, links) if isinstance(mjcf, (str, Path)) else mjcf_tree_from_model(mjcf, links)
        model = cls(tree, links, joint_names, grippers, T_world_base, arm_names, name, dtype)
        model.description = ("mjcf", mjcf)
        return model

    @classmethod
    def from_spec(cls, spec: str | Path | RobotSpec, dtype: torch.dtype = torch.float32) -> RobotModel:
        """Build from a robot spec: a name in ``robots/`` (``"panda"``), a YAML path, or a RobotSpec."""
        if not isinstance(spec, RobotSpec):
            spec = load_spec(spec)
        build = cls.from_urdf if spec.description_format == "urdf" else cls.from_mjcf
        try:
            model = build(
                spec.description_path,
                [arm.ee_link for arm in spec.arms],
                joint_names=spec.joint_names,
                grippers=[arm.gripper for arm in spec.arms],
                T_world_base=spec.T_world_base,
                arm_names=[arm.name for arm in spec.arms],
                name=spec.name,
                dtype=dtype,
            )
        except RobotDescriptionError as err:
            raise RobotSpecError(f"robot spec {spec.source}: {err}") from err
        model.spec = spec
        return model

    def _mimic_source(self, joint: str, driven: Collection[str]) -> tuple[str, float, float]:
        """Follow ``<mimic>`` from ``joint`` to the first joint in ``driven`` (or to the end of the chain).

        Returns ``(source, multiplier, offset)`` with ``q_joint = multiplier * q_source + offset``.
        """
        mult, offset, name, seen = 1.0, 0.0, joint, [joint]
        while name not in driven and name in self.tree.mimics:
            master, m, o = self.tree.mimics[name]
            mult, offset, name = mult * m, mult * o + offset, master
            if name in seen:
                raise RobotDescriptionError(f"{self.tree.source}: the mimic joints {seen} mimic each other in a cycle")
            seen.append(name)
        return name, mult, offset

    def _resolve_joint_names(self, joint_names: Sequence[str] | None) -> list[str]:
        tree, source = self.tree, self.tree.source
        gripper_joints = [g.joint for g in self.grippers if g is not None]
        if joint_names is None:
            # every joint on the EE paths, a mimic joint replaced by the joint that drives it (its
            # master, which may lie off the path: a fingertip that follows the other finger)
            wanted = {self._mimic_source(j.name, ())[0] for j in tree.joints} | set(gripper_joints)
            return [n for n in tree.all_joint_names if n in wanted]
        names = [str(n) for n in joint_names]
        unknown = [n for n in names if n not in tree.all_joint_names]
        if unknown:
            raise RobotSpecError(f"{source}: unknown joint name(s) {unknown}; movable joints: {tree.all_joint_names}")
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise RobotSpecError(f"{source}: joint name(s) {dupes} listed more than once")
        missing_grip = [g for g in gripper_joints if g not in names]
        if missing_grip:
            raise RobotSpecError(f"{source}: gripper joint(s) {missing_grip} are not in joint_names {names}")
        return names

    def _build_constants(self, T_world_base: np.ndarray | torch.Tensor | None, dtype: torch.dtype) -> None:
        tree = self.tree
        self._parents = [j.parent for j in tree.joints]
        user = {n: i for i, n in enumerate(self.joint_names)}
        src, mult, offset = [], [], []
        for joint in tree.joints:
            source, m, o = self._mimic_source(joint.name, user)
            if source not in user:
                needed_by = [
                    f for f, info in tree.frames.items() if self._depends_on(info.joint, tree.joints.index(joint))
                ]
                follows = f" (it mimics '{source}')" if source != joint.name else ""
                raise RobotSpecError(
                    f"{tree.source}: joint '{joint.name}' on the path to {needed_by}{follows} is not in "
                    f"joint_names {self.joint_names}"
                )
            src.append(user[source])
            mult.append(m)
            offset.append(o + joint.q_offset)
        n = len(tree.joints)
        # Joint j's local transform T_parent_origin @ motion(q) is affine in (sin q, 1 - cos q, q):
        #   revolute  (Rodrigues, pivot p): R = I + s K + (1 - c) K^2,  t = -(s K p + (1 - c) K^2 p)
        #   prismatic:                      R = I,                       t = axis * q
        # so T_local = A0 + s A1 + (1 - c) A2 + q_prismatic A3 with constant 4x4 matrices A0..A3.
        # This keeps the per-call work to a few elementwise ops and one small matmul per joint.
        A = np.zeros((n, 4, 4, 4))
        for i, j in enumerate(tree.joints):
            T_o = j.T_parent_origin
            R_o = T_o[:3, :3]
            K = _skew(j.axis)
            A[i, 0] = T_o
            if j.kind == REVOLUTE:
                A[i, 1, :3, :3] = R_o @ K
                A[i, 1, :3, 3] = -R_o @ K @ j.pivot
                A[i, 2, :3, :3] = R_o @ K @ K
                A[i, 2, :3, 3] = -R_o @ K @ K @ j.pivot
            else:
                A[i, 3, :3, 3] = R_o @ j.axis
        self._has_prismatic = any(j.kind == PRISMATIC for j in tree.joints)
        # mimic multipliers/offsets or MJCF joint refs: q_tree = mult * q_user + offset
        self._affine_joint_map = bool(np.any(np.array(mult) != 1.0) or np.any(np.array(offset) != 0.0))
        T_world_base = _base_pose(np.eye(4) if T_world_base is None else T_world_base)
        self._base_is_identity = bool(np.array_equal(T_world_base, np.eye(4)))  # forward skips the product
        self._masters: dict[str, np.ndarray] = {
            "mimic_mult": np.array(mult, dtype=np.float64),
            "mimic_offset": np.array(offset, dtype=np.float64),
            "is_revolute": np.array([j.kind == REVOLUTE for j in tree.joints], dtype=np.float64),
            "is_prismatic": np.array([j.kind == PRISMATIC for j in tree.joints], dtype=np.float64),
            "A0": A[:, 0].reshape(n, 1, 16),
            "A_coef": A[:, 1:].reshape(n, 3, 16) if self._has_prismatic else A[:, 1:3].reshape(n, 2, 16),
            "T_joint_ee": np.array([tree.frames[f].T_joint_frame for f in self.ee_links]),
            "T_world_base": T_world_base,
            "eye3": np.eye(3),
            "one": np.array(1.0),  # 1 - cos as a tensor op: a Python 1.0 would be converted at every call
        }
        grips = self.grippers  # per arm; an arm without a gripper: index 0, open 1, closed 0, mask 0
        grip_idx = [user[g.joint] if g is not None else 0 for g in grips]
        self._masters.update(
            gripper_open=np.array([g.open if g is not None else 1.0 for g in grips]),
            gripper_closed=np.array([g.closed if g is not None else 0.0 for g in grips]),
            gripper_mask=np.array([1.0 if g is not None else 0.0 for g in grips]),
        )
        self.register_buffer("src_index", torch.tensor(src, dtype=torch.long), persistent=False)
        # the chain's joints as one run of the user's columns (a serial arm's usual case): a slice,
        # a view, instead of an index op at every call
        contiguous = bool(src) and src == list(range(src[0], src[0] + len(src)))
        self._src_slice = slice(src[0], src[0] + len(src)) if contiguous else None
        self.register_buffer("gripper_index", torch.tensor(grip_idx, dtype=torch.long), persistent=False)
        self._ee_joint = [tree.frames[f].joint for f in self.ee_links]
        lim = np.array([tree.joint_limits[nm] for nm in self.joint_names], dtype=np.float64)
        self._masters["joint_limits"] = lim.reshape(len(self.joint_names), 2)
        hard = [tree.position_limits.get(nm, (-np.inf, np.inf)) for nm in self.joint_names]
        self._masters["position_limits"] = np.array(hard, dtype=np.float64).reshape(len(self.joint_names), 2)
        self._joint_is_revolute = np.array([tree.joint_kinds.get(nm) == REVOLUTE for nm in self.joint_names], bool)
        self._joint_is_prismatic = np.array([tree.joint_kinds.get(nm) == PRISMATIC for nm in self.joint_names], bool)
        for key, value in self._masters.items():
            self.register_buffer(key, torch.as_tensor(value, dtype=dtype), persistent=False)

    def _depends_on(self, joint_idx: int, target: int) -> bool:
        while joint_idx >= 0:
            if joint_idx == target:
                return True
            joint_idx = self._parents[joint_idx]
        return False

    def _apply(self, fn, recurse: bool = True):  # noqa: ANN001 - torch's signature
        super()._apply(fn, recurse)
        # Re-derive float constants from the float64 masters so a float32 -> float64 move is exact.
        probe = self.eye3
        for key, value in self._masters.items():
            setattr(self, key, torch.as_tensor(value, dtype=probe.dtype, device=probe.device))
        return self

    # ------------------------------------------------------------------ properties
    @property
    def dtype(self) -> torch.dtype:
        return self.eye3.dtype

    @property
    def device(self) -> torch.device:
        return self.eye3.device

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_arms(self) -> int:
        return len(self.ee_links)

    def link_model(self, links: Sequence[str]) -> RobotModel:
        """The same robot (description, joint order, base pose, dtype) with ``links`` as its
        frames: ``link_model(links)(q).position`` is (..., len(links), 3), the named links' origins
        (URDF links; MJCF bodies or sites) in the world: the keypoints a markerless detector finds.
        """
        spec = getattr(self, "spec", None)
        kind, source = getattr(self, "description", (None, None))  # from_spec goes through from_urdf/from_mjcf
        if source is None:
            raise RobotSpecError(f"{self.name}: link_model needs a robot built by from_spec, from_urdf or from_mjcf")
        links = [str(link) for link in links]
        if not links:
            raise RobotSpecError(f"{self.name}: link_model needs at least one link name")
        build = RobotModel.from_urdf if kind == "urdf" else RobotModel.from_mjcf
        try:
            model = build(
                source,
                links,
                joint_names=self.joint_names,
                T_world_base=self._masters["T_world_base"],
                arm_names=links,
                name=self.name,
                dtype=self.dtype,
            )
        except RobotDescriptionError as err:
            raise RobotSpecError(f"{spec.source if spec is not None else self.name}: {err}") from err
        if spec is not None:
            model.spec = spec
        return model.to(self.device)

    def set_base_pose(self, T_world_base: np.ndarray | torch.Tensor) -> None:
        """Replace the robot's base pose in the world (4x4)."""
        T = _base_pose(T_world_base)
        self._masters["T_world_base"] = T
        self._base_is_identity = bool(np.array_equal(T, np.eye(4)))
        self.T_world_base = torch.as_tensor(T, dtype=self.dtype, device=self.device)

    # ------------------------------------------------------------------ inputs
    def q_from_dict(self, values: Mapping[str, float]) -> torch.Tensor:
        """Joint values by name -> tensor (J,) in :attr:`joint_names` order."""
        unknown = sorted(set(values) - set(self.joint_names))
        missing = [n for n in self.joint_names if n not in values]
        if unknown or missing:
            raise JointInputError(
                f"joint values by name: unknown {unknown}, missing {missing}; expected {self.joint_names}"
            )
        return torch.tensor([float(values[n]) for n in self.joint_names], dtype=self.dtype, device=self.device)

    def home(self) -> torch.Tensor:
        """The spec's ready pose (J,), or zeros when it names none."""
        spec = getattr(self, "spec", None)
        values = spec.home if spec is not None and spec.home is not None else [0.0] * self.num_joints
        return torch.tensor(values, dtype=self.dtype, device=self.device)

    def sample_configurations(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` random joint configurations within the joint limits, (n, J)."""
        u = torch.rand(n, self.num_joints, generator=generator, dtype=torch.float64)
        lim = torch.as_tensor(self._masters["joint_limits"])
        q = lim[:, 0] + u * (lim[:, 1] - lim[:, 0])
        return q.to(dtype=self.dtype, device=self.device)

    def check_q(self, q: torch.Tensor | np.ndarray | Sequence[float]) -> torch.Tensor:
        """Validate joint values (..., J); returns a tensor on the model's device and dtype.

        Raises:
            JointInputError: wrong last-axis size, non-float or mismatched dtype, non-finite values.
        """
        if not isinstance(q, torch.Tensor):
            try:
                q = torch.as_tensor(np.asarray(q, dtype=np.float64), dtype=self.dtype, device=self.device)
            except (TypeError, ValueError) as err:
                raise JointInputError(f"joint values must be numeric, got {type(q).__name__}") from err
        if q.dim() == 0 or q.shape[-1] != self.num_joints:
            raise JointInputError(
                f"{self.name}: expected joint values of shape (..., {self.num_joints}) in the order "
                f"{self.joint_names}, got shape {tuple(q.shape)}"
            )
        if not q.is_floating_point():
            raise JointInputError(f"joint values must be a float tensor, got {q.dtype}")
        if q.dtype != self.dtype:
            raise JointInputError(
                f"joint values are {q.dtype} but {self.name}'s model is {self.dtype}; "
                f"convert one of them (model.to({q.dtype}) or q.to({self.dtype}))"
            )
        if q.device != self.device:
            raise JointInputError(f"joint values are on {q.device} but the model is on {self.device}")
        if not math.isfinite(float(q.detach().sum())):  # one reduction; details only on failure
            finite = torch.isfinite(q)
            bad = (~finite).reshape(-1, self.num_joints).any(0).nonzero().flatten().tolist()
            raise JointInputError(
                f"non-finite joint values (nan/inf) for joint(s) {[self.joint_names[i] for i in bad]}"
            )
        return q

    # ------------------------------------------------------------------ joint limits
    def _q_float64(self, q: torch.Tensor | np.ndarray | Sequence[float]) -> torch.Tensor:
        """Joint values (..., J) of any numeric type as float64 (on q's device; CPU for MPS: no float64)."""
        try:
            if isinstance(q, torch.Tensor):
                q64 = (q.detach().cpu() if q.device.type == "mps" else q.detach()).to(torch.float64)
            else:
                q64 = torch.as_tensor(np.asarray(q, dtype=np.float64))
        except (TypeError, ValueError) as err:
            raise JointInputError(f"joint values must be numeric, got {type(q).__name__}") from err
        if q64.dim() == 0 or q64.shape[-1] != self.num_joints:
            raise JointInputError(
                f"{self.name}: expected joint values of shape (..., {self.num_joints}) in the order "
                f"{self.joint_names}, got shape {tuple(q64.shape)}"
            )
        return q64

    def outside_limits(self, q: torch.Tensor | np.ndarray | Sequence[float], margin: float = 0.0) -> torch.Tensor:
        """Where joint values lie outside the description's position limits.

        Args:
            q: joint values (..., J) in :attr:`joint_names` order; torch (any dtype and device) or numpy.
            margin: tolerance on both sides, in each joint's units (rad or m).

        Returns:
            bool (..., J), on q's device (CPU for MPS): True where ``q < lower - margin`` or ``q > upper + margin``.
            Joints without limits (continuous, or no valid ``<limit>``) are never outside; NaN is
            never outside either (``check_q`` refuses non-finite values).
        """
        if not math.isfinite(margin):
            raise JointInputError(f"margin must be a finite number (rad or m), got {margin}")
        q64 = self._q_float64(q)
        lim = torch.as_tensor(self._masters["position_limits"], device=q64.device)
        return (q64 < lim[:, 0] - margin) | (q64 > lim[:, 1] + margin)

    def check_limits(
        self, q: torch.Tensor | np.ndarray | Sequence[float], margin: float = 0.1, what: str = "q"
    ) -> None:
        """Refuse joint values outside the position limits (see :meth:`outside_limits`).

        Args:
            q: joint values (..., J) in :attr:`joint_names` order.
            margin: tolerance on both sides, in each joint's units (rad or m).
            what: what ``q`` is, for the message (e.g. ``"dataset 'demo.zarr' data/qpos"``).

        Raises:
            JointInputError: some value is outside; the message counts them, names the worst joint
                with its value and limits, and hints at degrees or millimetres when they fit.
        """
        q64 = self._q_float64(q)
        outside = self.outside_limits(q64, margin)
        n_out = int(outside.sum())
        if n_out == 0:
            return
        lim = torch.as_tensor(self._masters["position_limits"], device=q64.device)
        excess = torch.where(outside, torch.maximum(lim[:, 0] - q64, q64 - lim[:, 1]), -math.inf)
        index = tuple(int(i) for i in np.unravel_index(int(excess.argmax()), tuple(q64.shape)))
        j = index[-1]
        at = f" at batch index {index[:-1]}" if len(index) > 1 else ""
        lo, hi = (float(v) for v in lim[j])
        raise JointInputError(
            f"{what}: {n_out} of {q64.numel()} joint values are outside the joint limits of {self.name} "
            f"(margin {margin:g}); worst: '{self.joint_names[j]}' = {float(q64[index]):.6g}{at}, limits "
            f"[{lo:.6g}, {hi:.6g}]{self._unit_hint(q64, outside, margin)}"
        )

    def _unit_hint(self, q64: torch.Tensor, outside: torch.Tensor, margin: float) -> str:
        """'; degrees instead of radians?' (or millimetres) when rescaled values fit the limits."""
        lim = torch.as_tensor(self._masters["position_limits"], device=q64.device)
        limited = torch.isfinite(lim).all(-1)
        hints = []
        for kinds, scale, too_big, unit in (
            (self._joint_is_revolute, math.pi / 180.0, lambda _: 2 * math.pi, "degrees instead of radians"),
            (self._joint_is_prismatic, 1e-3, lambda bound: 50.0 * bound, "millimetres instead of metres"),
        ):
            cols = torch.as_tensor(kinds, device=q64.device) & limited
            bad_cols = cols & outside.reshape(-1, self.num_joints).any(0)
            if not bad_cols.any():
                continue
            biggest = float(q64[..., cols].abs().max())
            if biggest <= too_big(float(lim[cols].abs().max())):
                continue
            rescaled = torch.where(cols, q64 * scale, q64)
            if not self.outside_limits(rescaled, margin)[..., bad_cols].any():
                hints.append(f"values up to {biggest:.4g}: {unit}?")
        return "; " + "; ".join(hints) if hints else ""

    # ------------------------------------------------------------------ FK
    def base_to_ee(self, q: torch.Tensor) -> torch.Tensor:
        """``T_base_ee`` (..., A, 4, 4) for validated joint values ``q`` (..., J). No checks."""
        batch_shape = q.shape[:-1]
        q_flat = q.reshape(math.prod(batch_shape), q.shape[-1])  # not -1: J may be 0
        if q_flat.shape[0] > 2 * _CHUNK:  # keep intermediates cache-sized on large batches
            chunks = [self.base_to_ee(c) for c in q_flat.split(_CHUNK)]
            return torch.cat(chunks).view(*batch_shape, self.num_arms, 4, 4)
        if not self._parents:  # every EE hangs from the root through fixed joints: constant poses
            T = self.T_joint_ee.expand(q_flat.shape[0], self.num_arms, 4, 4)
            # + an exact 0 that depends on q, so backward through a constant pose gives 0, not an error
            T = T + q_flat[:, :0].sum(-1)[:, None, None, None]
            return T.view(*batch_shape, self.num_arms, 4, 4)
        qc = (q_flat[:, self._src_slice] if self._src_slice is not None else q_flat[:, self.src_index]).T  # (Jc, N)
        if self._affine_joint_map:
            qc = qc * self.mimic_mult[:, None] + self.mimic_offset[:, None]
        q_rev = qc * self.is_revolute[:, None] if self._has_prismatic else qc
        coef = [torch.sin(q_rev), self.one - torch.cos(q_rev)]
        if self._has_prismatic:
            coef.append(qc * self.is_prismatic[:, None])
        # One batched matmul over joints: (Jc, N, C) @ (Jc, C, 16) + A0 -> (Jc, N, 16).
        local = torch.baddbmm(self.A0, torch.stack(coef, -1), self.A_coef).view(-1, qc.shape[1], 4, 4).unbind(0)
        # torch.bmm, not @: matmul's broadcasting dispatch costs more than a 4x4 product at batch 1
        world: list[torch.Tensor] = []
        for j, parent in enumerate(self._parents):
            world.append(local[j] if parent < 0 else torch.bmm(world[parent], local[j]))
        n = qc.shape[1]
        ee = [
            torch.bmm(world[j], self.T_joint_ee[a].expand(n, 4, 4)) if j >= 0 else self.T_joint_ee[a].expand(n, 4, 4)
            for a, j in enumerate(self._ee_joint)
        ]
        stacked = ee[0].unsqueeze(-3) if len(ee) == 1 else torch.stack(ee, -3)  # a view for one arm
        return stacked.view(*batch_shape, len(ee), 4, 4)

    def forward(self, q: torch.Tensor, T_world_base: torch.Tensor | None = None) -> EEPoses:
        """EE poses in the world frame.

        Args:
            q: joint values (..., J) in :attr:`joint_names` order (radians / metres).
            T_world_base: optional base pose (4, 4) or (..., 4, 4) overriding the model's;
                pass a tensor that requires grad to differentiate w.r.t. the base pose.

        Returns:
            :class:`EEPoses` with ``position`` (..., A, 3), ``quat_wxyz`` (..., A, 4) and
            ``matrix`` (..., A, 4, 4); unpacks as ``pos, quat, T = model(q)``.
        """
        q = self.check_q(q)
        T_base = self.T_world_base if T_world_base is None else T_world_base
        if T_base.shape[-2:] != (4, 4):
            raise JointInputError(f"T_world_base must have shape (..., 4, 4), got {tuple(T_base.shape)}")
        T_base_ee = self.base_to_ee(q)
        if T_world_base is None and self._base_is_identity:
            return EEPoses(T_base_ee)
        if T_base.dim() > 2:
            return EEPoses(T_base[..., None, :, :] @ T_base_ee)
        n = T_base_ee.numel() // 16  # one base pose for every row: a bmm (cheaper than @ at batch 1)
        return EEPoses(torch.bmm(T_base.expand(n, 4, 4), T_base_ee.reshape(n, 4, 4)).view(T_base_ee.shape))

    def gripper_opening(self, q: torch.Tensor) -> torch.Tensor:
        """Normalised gripper opening per arm in [0, 1] (1 = open), (..., A); 0 for arms without one."""
        q = self.check_q(q)
        if self.num_joints == 0:  # EE links behind fixed joints only: no gripper joint to read
            return torch.zeros((*q.shape[:-1], self.num_arms), dtype=q.dtype, device=q.device)
        g = (q[..., self.gripper_index] - self.gripper_closed) / (self.gripper_open - self.gripper_closed)
        return g.clamp(0.0, 1.0) * self.gripper_mask

    def proprio(self, q: torch.Tensor, gripper: torch.Tensor | None = None) -> torch.Tensor:
        """Proprio vector ``p = [x, y, z, qw, qx, qy, qz, g]`` per arm, (..., A, 8).

        Args:
            q: joint values (..., J).
            gripper: optional normalised opening (..., A) overriding the one read from ``q``.
        """
        poses = self.forward(q)
        g = (
            self.gripper_opening(q)
            if gripper is None
            else torch.as_tensor(gripper, dtype=self.dtype, device=self.device)
        )
        if g.shape != poses.position.shape[:-1]:
            raise JointInputError(f"gripper must have shape {tuple(poses.position.shape[:-1])}, got {tuple(g.shape)}")
        return torch.cat((poses.position, poses.quat_wxyz, g[..., None]), -1)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, joints={self.num_joints}, arms={self.ee_links}, dtype={self.dtype}"


def description_kind(robot: str | Path) -> str:
    """What a robot reference names: ``"urdf"`` (URDF XML or file), ``"mjcf"`` (MJCF XML or
    file) or ``"spec"`` (a spec name or YAML file). An existing file is read, whatever its
    suffix (``robot.URDF``, a copy without one); a missing one goes by its suffix.

    Raises:
        RobotSpecError: a xacro file (it must be expanded to a URDF first).
    """
    text = str(robot)
    head = text.lstrip()
    if head.startswith("<"):
        return "mjcf" if head.startswith("<mujoco") or "<mujoco" in head[:2000] else "urdf"
    path = Path(text).expanduser()
    suffix = path.suffix.lower()
    if suffix == ".xacro":
        raise RobotSpecError(f"{path} is a xacro file; expand it to a URDF first (xacro {path.name} > robot.urdf)")
    if suffix in (".yaml", ".yml"):
        return "spec"
    if path.is_file():
        with open(path, "rb") as file:
            start = file.read(4096).decode("utf-8", errors="replace")
        if "<mujoco" in start:
            return "mjcf"
        if "<robot" in start:
            return "urdf"
    if suffix == ".urdf":
        return "urdf"
    if suffix == ".xml":
        return "mjcf"
    return "spec"


def as_robot_model(robot: RobotModel | str | Path, **kwargs: object) -> RobotModel:
    """Accept a RobotModel, a spec name/path, or a URDF/MJCF path or XML (then ``ee_links=`` is
    required). ``ee_links=`` with a spec replaces its arms' EE links; with a RobotModel it must
    be the model's own."""
    links = kwargs.get("ee_links")
    links = [links] if isinstance(links, str) else list(links) if links is not None else None  # type: ignore[call-overload]
    if isinstance(robot, RobotModel):
        if links is not None and links != list(robot.ee_links):
            raise RobotSpecError(
                f"ee_links={links} but the RobotModel given ends at {list(robot.ee_links)}; build the model "
                "with those links (RobotModel.from_urdf(urdf, ee_links=...)) or leave ee_links out"
            )
        return robot
    kind = description_kind(robot)
    text = str(robot)
    if kind in ("urdf", "mjcf"):
        if links is None:
            what = "link" if kind == "urdf" else "body/site"
            raise RobotSpecError(
                f"building from a{'' if kind == 'urdf' else 'n'} {kind.upper()} needs ee_links=[...] (the EE {what} per arm)"
            )
        build = RobotModel.from_urdf if kind == "urdf" else RobotModel.from_mjcf
        return build(text, **{**kwargs, "ee_links": links})  # type: ignore[arg-type]
    if links is None:
        return RobotModel.from_spec(text, **kwargs)  # type: ignore[arg-type]
    from dataclasses import replace

    from .spec import load_spec

    spec = load_spec(text)
    if len(links) != len(spec.arms):
        raise RobotSpecError(
            f"ee_links={links} names {len(links)} link(s) but robot spec {spec.name!r} has {len(spec.arms)} arm(s) "
            f"({[arm.name for arm in spec.arms]}): give one EE link per arm"
        )
    arms = tuple(replace(arm, ee_link=link) for arm, link in zip(spec.arms, links, strict=True))
    rest = {k: v for k, v in kwargs.items() if k != "ee_links"}
    return RobotModel.from_spec(replace(spec, arms=arms), **rest)  # type: ignore[arg-type]
