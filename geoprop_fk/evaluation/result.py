"""``EvaluationResult``: per-episode outcomes, success rate with its Wilson interval, JSON."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import write_json_atomically
from ..exceptions import GeoPropError
from .stats import wilson_interval


@dataclass(frozen=True)
class EpisodeResult:
    """One rollout: its env seed, whether it succeeded, the env steps it took, the index of the
    drifted camera it used (0 without drift or with one fixed drift), where the end
    effector(s) ended, ``final_ee_pos`` (A, 3) in metres (world frame), the episode's initial
    configuration, ``initial_config`` {object or goal: [x, y, z]} (None: not recorded), and with
    online calibration its ``calibration``: at the episode's end, the error against the
    rendering camera of the calibration the policy would have used without it
    (``uncorrected_error_mm``/``_deg``) and of the tracked one (``final_error_mm``/``_deg``), the
    updates taken and whether the drift alarm was up."""

    seed: int
    success: bool
    steps: int
    drift_index: int = 0
    final_ee_pos: list[list[float]] = field(default_factory=list)
    initial_config: dict[str, list[float]] | None = None
    calibration: dict[str, Any] | None = None


@dataclass
class EvaluationResult:
    """Outcome of :func:`geoprop_fk.evaluation.evaluate_policy`.

    Attributes:
        env, task, encoder: what was evaluated.
        episodes: per-episode results in seed order.
        n_envs: parallel envs used; wall_s: wall time of the whole evaluation (env start-up included).
        max_steps: the episode length limit.
        drift: :meth:`DriftSetting.to_dict` of the test-time drift, or None (trained camera).
        drift_label: the drift as the summary prints it.
        policy: where the policy was loaded from (if known).
    """

    env: str
    task: str
    encoder: str
    episodes: list[EpisodeResult]
    n_envs: int
    wall_s: float
    max_steps: int
    drift: dict[str, Any] | None = None
    drift_label: str = "no drift"
    policy: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return self.successes / self.n_episodes if self.episodes else 0.0

    def interval(self, confidence: float = 0.95) -> tuple[float, float]:
        """Wilson interval (low, high) of the success rate."""
        return wilson_interval(self.successes, self.n_episodes, confidence)

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.n_episodes / self.wall_s if self.wall_s > 0 else float("inf")

    def summary(self) -> str:
        """One line: ``task: k/n = p% [low, high] (95% Wilson), n episodes in s, drift ...``."""
        low, high = self.interval()
        return (
            f"{self.task}: {self.successes}/{self.n_episodes} = {100 * self.success_rate:.1f}% "
            f"[{100 * low:.1f}, {100 * high:.1f}] (95% Wilson), {self.n_episodes} episodes in "
            f"{self.wall_s:.0f} s, {self.drift_label}"
        )

    def metrics(self) -> dict[str, Any]:
        """:data:`METRICS` of this evaluation (name -> value)."""
        return {name: value(self) for name, value in METRICS.items()}

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        low, high = self.interval()
        out = asdict(self)
        out.update(
            successes=self.successes,
            n_episodes=self.n_episodes,
            success_rate=self.success_rate,
            wilson_95=[low, high],
            summary=self.summary(),
            metrics=self.metrics(),
        )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EvaluationResult:
        """The result :meth:`to_dict` wrote (its derived entries are ignored)."""
        given = {f.name: data[f.name] for f in fields(cls) if f.name in data}
        try:
            given.update(n_envs=int(data["n_envs"]), wall_s=float(data["wall_s"]), max_steps=int(data["max_steps"]))
            return cls(**{**given, "episodes": [EpisodeResult(**e) for e in data["episodes"]]})
        except (KeyError, TypeError) as err:
            raise GeoPropError(f"not an evaluation result: {err}") from err

    def to_json(self, path: str | Path) -> Path:
        """Write the result as JSON (atomically; creates the folder)."""
        return write_json_atomically(path, self.to_dict())

    @classmethod
    def from_json(cls, path: str | Path) -> EvaluationResult:
        path = Path(path)
        if not path.is_file():
            raise GeoPropError(f"evaluation result not found: {path}")
        return cls.from_dict(json.loads(path.read_text()))


def _outcomes(result: EvaluationResult) -> str:
    return "".join("S" if e.success else "F" for e in sorted(result.episodes, key=lambda e: e.seed))


#: What the tables of an evaluation show, name -> its value: eval.json (``metrics``), the drift
#: tables' columns (after :data:`~geoprop_fk.evaluation.drift_study.POINT_COLUMNS`), the study's result files
#: and its report all take them from here, so a metric added here reaches every one of them.
METRICS: dict[str, Callable[[EvaluationResult], Any]] = {
    "successes": lambda r: r.successes,
    "episodes": lambda r: r.n_episodes,
    "success": lambda r: r.success_rate,
    "lo": lambda r: r.interval()[0],
    "hi": lambda r: r.interval()[1],
    "mean_steps": lambda r: float(np.mean([e.steps for e in r.episodes])) if r.episodes else float("nan"),
    "wall_s": lambda r: r.wall_s,
    "outcomes": _outcomes,  # "SF..." per episode in seed order (paired comparisons read it)
}
