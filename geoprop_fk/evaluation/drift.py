"""Test-time camera drift settings of an evaluation (the paper's protocol).

The policy gets a perturbed calibration of the raw env images while the rendered images stay
the same: one fixed drift (translation per camera axis, rotation per roll/pitch/yaw; see
:mod:`geoprop_fk.camera.drift` for the axes), or ``samples`` random drifts of one magnitude
(:func:`geoprop_fk.camera.drift.sample_drifts`), episode ``i`` using drift ``i % samples``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import Camera
from ..exceptions import GeoPropError


def parse_triple(text: str, what: str) -> tuple[float, float, float]:
    """``"0,0,0.02"`` -> (0.0, 0.0, 0.02); a clear error naming ``what`` otherwise."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise GeoPropError(f"{what} must be three finite numbers separated by commas (e.g. 0,0,0.02), got {text!r}")
    return values  # type: ignore[return-value]


def _fmt(values: Sequence[float]) -> str:
    return "(" + ",".join(f"{v:g}" for v in values) + ")"


@dataclass(frozen=True)
class DriftSetting:
    """A drift of the policy's camera at evaluation time.

    Attributes:
        translation_m: (dx, dy, dz) along the camera axes (fixed drift), or the norm of every
            random drift's translation (``samples`` > 0).
        rotation_deg: (roll, pitch, yaw) (fixed drift), or the angle of every random drift.
        samples: 0 for one fixed drift; K > 0 for K random drifts of the given magnitudes.
        seed: seed of the random drifts.
    """

    translation_m: tuple[float, float, float] | float = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] | float = (0.0, 0.0, 0.0)
    samples: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        """Checks the values and stores them as floats: three per vector for a fixed drift, one
        magnitude >= 0 each for random drifts."""
        if isinstance(self.samples, bool) or not isinstance(self.samples, (int, np.integer)) or self.samples < 0:
            raise GeoPropError(f"DriftSetting samples must be an int >= 0 (0: one fixed drift), got {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise GeoPropError(f"DriftSetting seed must be an int, got {self.seed!r}")
        object.__setattr__(self, "samples", int(self.samples))
        object.__setattr__(self, "seed", int(self.seed))
        for name, unit in (("translation_m", "m"), ("rotation_deg", "deg")):
            value = getattr(self, name)
            object.__setattr__(
                self, name, self._magnitude(name, value, unit) if self.samples else self._vector(name, value, unit)
            )

    @staticmethod
    def _vector(name: str, value: Any, unit: str) -> tuple[float, float, float]:
        example = "(0, 0, 0.02)" if unit == "m" else "(0, 1.5, 0)"
        try:
            values = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            values = ()
        if len(values) != 3 or not all(math.isfinite(v) for v in values) or isinstance(value, str):
            raise GeoPropError(
                f"DriftSetting {name} of a fixed drift (samples=0) must be three finite numbers in {unit} "
                f"along the camera axes, e.g. {example}, got {value!r}; for random drifts of one magnitude "
                "use DriftSetting.random"
            )
        return values  # type: ignore[return-value]

    @staticmethod
    def _magnitude(name: str, value: Any, unit: str) -> float:
        if isinstance(value, (bool, str)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise GeoPropError(
                f"DriftSetting {name} of random drifts (samples > 0) must be one number in {unit}, got {value!r}"
            )
        if not (math.isfinite(value) and value >= 0):
            raise GeoPropError(f"DriftSetting {name} of random drifts must be finite and >= 0 {unit}, got {value!r}")
        return float(value)

    @classmethod
    def random(cls, translation_m: float, rotation_deg: float, samples: int, seed: int = 0) -> DriftSetting:
        """``samples`` random drifts, each ``translation_m`` metres and ``rotation_deg`` degrees."""
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise GeoPropError(f"random drifts need samples >= 1 (an int), got {samples!r}")
        return cls(translation_m, rotation_deg, samples, seed)

    def cameras(self, camera: Camera) -> list[Camera]:
        """The drifted copies of ``camera`` (one per sample; one for a fixed drift)."""
        if self.samples:
            from ..camera.drift import sample_drifts

            drifts = sample_drifts(self.samples, float(self.translation_m), float(self.rotation_deg), seed=self.seed)  # type: ignore[arg-type]
            return [d.apply(camera) for d in drifts]
        return [camera.perturbed(translation_m=self.translation_m, rotation_deg=self.rotation_deg)]

    def label(self) -> str:
        if self.samples:
            return (
                f"drift random |t|={self.translation_m:g} m |r|={self.rotation_deg:g} deg "
                f"x{self.samples} (seed {self.seed})"
            )
        return f"drift t={_fmt(self.translation_m)} m r={_fmt(self.rotation_deg)} deg"  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        t, r = self.translation_m, self.rotation_deg
        return {
            "translation_m": list(t) if isinstance(t, tuple) else t,
            "rotation_deg": list(r) if isinstance(r, tuple) else r,
            "samples": self.samples,
            "seed": self.seed,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DriftSetting:
        t, r = data["translation_m"], data["rotation_deg"]
        return cls(
            tuple(t) if isinstance(t, list) else t,  # type: ignore[arg-type]
            tuple(r) if isinstance(r, list) else r,  # type: ignore[arg-type]
            int(data.get("samples", 0)),
            int(data.get("seed", 0)),
        )
