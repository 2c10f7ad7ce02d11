"""Map a LeRobot dataset's state/action features to a robot spec's joints, by name, with units.

A LeRobotDataset names the entries of ``observation.state`` and ``action`` (SO-101:
``shoulder_pan.pos``, ..., ``gripper.pos``, arm joints in degrees, the gripper 0..100). The robot
spec's optional ``lerobot`` section (see :mod:`geoprop_fk.kinematics.spec`) declares the name and
unit of every joint; without it the feature names are the joint names and the values radians.
Every unit is affine: robot value = ``scale * dataset value + shift``.

Example::

    names = StateNameMap.from_spec("so101")
    q = names.to_robot(state, dataset_names)   # (..., 6) dataset units -> (..., 6) radians
    state, feature_names = names.from_robot(q)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..exceptions import GeoPropError
from .store import DatasetError


class StateMappingError(DatasetError):
    """A dataset's feature names cannot be mapped to the robot spec's joints."""


class StateNameMap:
    """Feature names and units of a robot's joints in LeRobot datasets.

    Args:
        robot: the spec's name (for messages).
        joint_names: the spec's joint names, J, in the policy's order.
        feature_names: the dataset feature name of every joint (J,).
        scale, shift: robot value = ``scale * dataset value + shift`` per joint (J,).
        units: the unit of every joint (J,), for messages and metadata.
    """

    def __init__(
        self,
        robot: str,
        joint_names: Sequence[str],
        feature_names: Sequence[str],
        scale: Sequence[float],
        shift: Sequence[float],
        units: Sequence[str],
    ) -> None:
        self.robot = robot
        self.joint_names = [str(j) for j in joint_names]
        self.feature_names = [str(n) for n in feature_names]
        self.scale = np.asarray(scale, dtype=np.float64)
        self.shift = np.asarray(shift, dtype=np.float64)
        self.units = [str(u) for u in units]
        J = len(self.joint_names)
        if not (len(self.feature_names) == len(self.units) == J and self.scale.shape == self.shift.shape == (J,)):
            raise GeoPropError(
                f"StateNameMap needs one feature name, unit, scale and shift per joint ({J}: {self.joint_names}), "
                f"got {len(self.feature_names)} names, {len(self.units)} units, scale {self.scale.shape}, "
                f"shift {self.shift.shape}"
            )

    @classmethod
    def from_spec(cls, spec: Any) -> StateNameMap:
        """The map of a robot spec (a :class:`~geoprop_fk.kinematics.RobotSpec`, a spec name such as
        ``"so101"`` or a YAML path); the identity map (names = joint names, radians) without a
        ``lerobot`` section."""
        from ..kinematics.spec import RobotSpec, load_spec

        if not isinstance(spec, RobotSpec):
            spec = load_spec(spec)
        if not spec.joint_names:
            raise StateMappingError(f"robot spec {spec.name!r} lists no joint_names, so no feature names map to it")
        if spec.lerobot is None:
            J = len(spec.joint_names)
            return cls(spec.name, spec.joint_names, spec.joint_names, np.ones(J), np.zeros(J), ["rad"] * J)
        features = spec.lerobot
        return cls(
            spec.name,
            spec.joint_names,
            [f.name for f in features],
            [f.scale for f in features],
            [f.shift for f in features],
            [f.unit for f in features],
        )

    def __repr__(self) -> str:
        pairs = ", ".join(
            f"{n}[{u}]->{j}" for n, u, j in zip(self.feature_names, self.units, self.joint_names, strict=True)
        )
        return f"StateNameMap({self.robot}: {pairs})"

    @property
    def is_identity(self) -> bool:
        """Names equal the joint names and values are robot units."""
        return (
            self.feature_names == self.joint_names
            and bool(np.all(self.scale == 1.0))
            and bool(np.all(self.shift == 0.0))
        )

    def order(self, names: Sequence[str]) -> list[int]:
        """Column of every joint (spec order) in a dataset whose features are ``names``.

        Raises:
            StateMappingError: when ``names`` is not exactly the expected feature set, listing the
                dataset's names, the expected feature names and the spec's joint names.
        """
        names = [str(n) for n in names]
        missing = [n for n in self.feature_names if n not in names]
        extra = [n for n in names if n not in self.feature_names]
        if missing or extra or len(set(names)) != len(names):
            raise StateMappingError(
                f"cannot map the dataset's features {names} to robot {self.robot!r}: expected the feature names "
                f"{self.feature_names} (joints {self.joint_names}, units {self.units})"
                + (f"; missing {missing}" if missing else "")
                + (f"; not in the robot spec {extra}" if extra else "")
                + ("; the dataset repeats a name" if len(set(names)) != len(names) else "")
                + ". Declare the names in the spec's 'lerobot' section (robots/so101.yaml shows how)."
            )
        return [names.index(n) for n in self.feature_names]

    def _coefficients(self, like: Any) -> tuple[Any, Any]:
        if _is_tensor(like):
            import torch

            dtype = like.dtype if like.is_floating_point() else torch.float32
            return (
                torch.as_tensor(self.scale, dtype=dtype, device=like.device),
                torch.as_tensor(self.shift, dtype=dtype, device=like.device),
            )
        dtype = like.dtype if np.issubdtype(like.dtype, np.floating) else np.float64
        return self.scale.astype(dtype), self.shift.astype(dtype)

    def to_robot(self, values: Any, names: Sequence[str] | None = None) -> Any:
        """Dataset values (..., N) with feature ``names`` (the expected ones, in order, by default)
        -> joint values (..., J) in robot units (radians / metres), spec ``joint_names`` order.

        Works on numpy arrays and torch tensors (dtype and device kept; integers become float).
        """
        values = values if _is_tensor(values) else np.asarray(values)
        cols = self.order(names) if names is not None else list(range(len(self.feature_names)))
        if values.shape[-1] != (len(names) if names is not None else len(self.feature_names)):
            raise StateMappingError(
                f"values have {values.shape[-1]} entries in the last axis but the names are "
                f"{list(names) if names is not None else self.feature_names}"
            )
        scale, shift = self._coefficients(values)
        picked = values[..., cols]
        return picked * scale + shift

    def from_robot(self, q: Any) -> tuple[Any, list[str]]:
        """Joint values (..., J) in robot units, spec order -> (dataset values (..., J), feature names)."""
        q = q if _is_tensor(q) else np.asarray(q)
        if q.shape[-1] != len(self.joint_names):
            raise StateMappingError(
                f"joint values have {q.shape[-1]} entries in the last axis; robot {self.robot!r} has "
                f"{len(self.joint_names)} joints {self.joint_names}"
            )
        scale, shift = self._coefficients(q)
        return (q - shift) / scale, list(self.feature_names)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (for dataset metadata)."""
        return {
            "robot": self.robot,
            "joint_names": self.joint_names,
            "feature_names": self.feature_names,
            "units": self.units,
            "scale": self.scale.tolist(),
            "shift": self.shift.tolist(),
        }


def _is_tensor(x: Any) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "is_floating_point")
