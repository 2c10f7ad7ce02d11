"""The drift-robustness study (the paper's calibration-drift figure): sweep test-time extrinsic
drifts for one policy into a tidy table, find where GeoProp falls below the baselines, and draw
the two-panel figure and the qualitative overlay.

Drifts are along / about the camera's own OpenCV axes (:mod:`geoprop_fk.camera.drift`):
translation along x (right), y (down), z (depth, the optical axis); rotation roll (about z),
pitch (about x), yaw (about y). Magnitudes are in cm and degrees; the rendered images stay the
same, only the policy's calibration moves (:class:`~geoprop_fk.evaluation.drift.DriftSetting`).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import write_json_atomically
from ..camera import FeatureGrid
from ..exceptions import GeoPropError
from .drift import DriftSetting
from .result import METRICS

#: The paper's sweep: translation per camera axis (cm) and rotation per axis (degrees).
TRANSLATIONS_CM = (0.0, 0.5, 1.0, 1.5, 2.5, 5.0)
ROTATIONS_DEG = (0.0, 0.5, 1.0, 1.5, 3.0)
#: Axis name -> index into (dx, dy, dz) / (roll, pitch, yaw).
TRANSLATION_AXES = {"x": 0, "y": 1, "z (depth)": 2}
ROTATION_AXES = {"roll": 0, "pitch": 1, "yaw": 2}
KINDS = {"translation": ("cm", TRANSLATION_AXES), "rotation": ("deg", ROTATION_AXES)}
#: The first columns of the table :func:`sweep_drifts` returns, the point; the evaluation's
#: :data:`~geoprop_fk.evaluation.result.METRICS` follow (``outcomes``: "S"/"F" per episode in seed
#: order, the same episodes at every point: the pairing; letters, so a CSV reader keeps a string).
POINT_COLUMNS = ("policy", "kind", "axis", "magnitude", "unit")
#: Columns of :func:`paired_drift_differences`: success at the point minus the reference's, on
#: the same episodes, with its 95% bootstrap interval (fractions, not points).
DIFFERENCE_COLUMNS = (*POINT_COLUMNS, "reference", "diff", "diff_lo", "diff_hi")


@dataclass(frozen=True)
class DriftPoint:
    """One point of the sweep: a single-axis drift of ``magnitude`` (cm or degrees)."""

    kind: str  # "translation" | "rotation"
    axis: str  # a key of TRANSLATION_AXES / ROTATION_AXES
    magnitude: float

    def __post_init__(self) -> None:
        if isinstance(self.magnitude, (bool, str)) or not isinstance(self.magnitude, (int, float, np.number)):
            raise GeoPropError(f"drift magnitude must be a number (cm or deg), got {self.magnitude!r}")
        if self.kind not in KINDS:
            raise GeoPropError(f"drift kind must be one of {sorted(KINDS)}, got {self.kind!r}")
        axes = KINDS[self.kind][1]
        if self.axis not in axes:
            raise GeoPropError(f"{self.kind} axis must be one of {list(axes)}, got {self.axis!r}")
        if not (math.isfinite(self.magnitude) and self.magnitude >= 0):
            raise GeoPropError(f"drift magnitude must be finite and >= 0, got {self.magnitude}")

    @property
    def unit(self) -> str:
        return KINDS[self.kind][0]

    def setting(self) -> DriftSetting:
        """The :class:`DriftSetting` of this point (metres and degrees)."""
        vector = [0.0, 0.0, 0.0]
        vector[KINDS[self.kind][1][self.axis]] = (
            self.magnitude / 100.0 if self.kind == "translation" else self.magnitude
        )
        if self.kind == "translation":
            return DriftSetting(translation_m=tuple(vector))  # type: ignore[arg-type]
        return DriftSetting(rotation_deg=tuple(vector))  # type: ignore[arg-type]


def drift_grid(
    translations_cm: Sequence[float] = TRANSLATIONS_CM,
    rotations_deg: Sequence[float] = ROTATIONS_DEG,
    translation_axes: Sequence[str] = tuple(TRANSLATION_AXES),
    rotation_axes: Sequence[str] = tuple(ROTATION_AXES),
) -> list[DriftPoint]:
    """Every (kind, axis, magnitude) of the sweep (zero drift once per axis; evaluated once)."""
    return [DriftPoint("translation", a, float(m)) for a in translation_axes for m in translations_cm] + [
        DriftPoint("rotation", a, float(m)) for a in rotation_axes for m in rotations_deg
    ]


def projection_shift(camera: Any, points_world: Any, point: DriftPoint) -> np.ndarray:
    """|pixel with the drifted camera - pixel with ``camera``| of every point, (N,) px.

    ``points_world``: (N, 3) EE positions (e.g. a dataset's), projected with the camera the policy
    is given (its crop's camera, whose pixels are the feature grid's)."""
    import torch

    pts = torch.as_tensor(np.asarray(points_world, dtype=np.float64).reshape(-1, 3))
    drifted = point.setting().cameras(camera)[0]
    uv0, _, _ = camera.project(pts)
    uv1, _, _ = drifted.project(pts)
    return (uv1 - uv0).norm(dim=-1).numpy()


def drift_grid_in_cells(
    camera: Any,
    points_world: Any,
    stride: float,
    cells: Sequence[float] = (0.5, 1.0, 2.0, 3.0),
    translation_axes: Sequence[str] = tuple(TRANSLATION_AXES),
    rotation_axes: Sequence[str] = tuple(ROTATION_AXES),
    max_translation_cm: float = 50.0,
    max_rotation_deg: float = 30.0,
) -> list[DriftPoint]:
    """A sweep whose magnitudes move the projected EE by ``cells`` feature cells (median over
    ``points_world``), per axis: a drift that moves the point a cell hurts the grounding alike
    on every axis, whatever centimetres or degrees it takes (the depth axis needs far more than
    the others). Magnitudes are found by bisection on the measured median shift and rounded to
    two significant digits; each axis starts with its zero. Axes that cannot reach a target
    within the caps stop at the cap.

    Args:
        camera: the camera the policy is given (its crop's, whose pixels are the feature grid's).
        points_world: (N, 3) EE positions in metres, N >= 1 (e.g. a dataset's).
        stride: the feature grid's cell size in that camera's pixels (> 0).
        cells: target shifts in cells (> 0).
    """
    pts = np.asarray(points_world, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
        raise GeoPropError(f"points_world must be finite (N >= 1, 3) positions in metres, got shape {pts.shape}")
    if not (isinstance(stride, (int, float, np.number)) and math.isfinite(stride) and stride > 0):
        raise GeoPropError(f"stride must be the feature cell size in px (> 0), got {stride!r}")
    if not len(cells) or not all(math.isfinite(c) and c > 0 for c in cells):
        raise GeoPropError(f"cells must be target shifts in feature cells, each > 0, got {tuple(cells)!r}")
    if not (max_translation_cm > 0 and max_rotation_deg > 0):
        raise GeoPropError(
            f"the caps must be > 0, got max_translation_cm={max_translation_cm!r}, max_rotation_deg={max_rotation_deg!r}"
        )
    points_world = pts
    out: list[DriftPoint] = []
    for kind, axes, cap in (
        ("translation", translation_axes, max_translation_cm),
        ("rotation", rotation_axes, max_rotation_deg),
    ):
        for axis in axes:
            out.append(DriftPoint(kind, axis, 0.0))

            def median_cells(m: float, kind: str = kind, axis: str = axis) -> float:
                return float(np.median(projection_shift(camera, points_world, DriftPoint(kind, axis, m)))) / stride

            magnitudes: list[float] = []
            for target in cells:
                lo, hi = 0.0, cap
                if median_cells(hi) < target:
                    magnitudes.append(cap)
                    break
                for _ in range(40):
                    mid = (lo + hi) / 2
                    lo, hi = (mid, hi) if median_cells(mid) < target else (lo, mid)
                magnitudes.append(float(f"{hi:.2g}"))  # two significant digits
            out += [DriftPoint(kind, axis, m) for m in dict.fromkeys(magnitudes)]
    return out


def policy_fingerprint(policy: Any) -> str:
    """SHA-256 (hex, 16 characters) of a policy's weights and config: names the exact policy a
    saved drift result belongs to (a retrained policy gets another one unless it is bit-identical)."""
    import torch

    digest = hashlib.sha256()
    config = getattr(policy, "config", None)
    if config is not None and hasattr(config, "to_dict"):
        digest.update(json.dumps(config.to_dict(), sort_keys=True, default=str).encode())
    for name, tensor in sorted(policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())  # any dtype
    return digest.hexdigest()[:16]


def fingerprint_matches(policy: Any, saved: str | None) -> bool:
    """Whether a saved fingerprint names ``policy`` (same config and bit-identical weights)."""
    return saved is not None and saved == policy_fingerprint(policy)


def point_file_name(setting: DriftSetting) -> str:
    """``drift_t<dx>_<dy>_<dz>mm_r<roll>_<pitch>_<yaw>mdeg.json`` (integers: mm and millidegrees)."""
    t = [round(1000 * float(v)) for v in np.asarray(setting.translation_m, dtype=float).reshape(-1)[:3]]
    r = [round(1000 * float(v)) for v in np.asarray(setting.rotation_deg, dtype=float).reshape(-1)[:3]]
    return f"drift_t{'_'.join(map(str, t))}mm_r{'_'.join(map(str, r))}mdeg.json"


def _load_point(path: Path, request: dict[str, Any]) -> Any | None:
    """A saved point's EvaluationResult, None if absent; refuses one made for another request."""
    from .result import EvaluationResult

    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
        result = EvaluationResult.from_dict(saved["result"])
        saved_request = dict(saved["request"])
    except (ValueError, KeyError, TypeError, GeoPropError) as err:
        raise GeoPropError(
            f"{path} is not a drift-sweep result ({err}); remove it to evaluate the point again"
        ) from err
    now = json.loads(json.dumps(request))  # as it would be saved (tuples -> lists)
    diff = [
        f"{k}: saved {saved_request.get(k, '(absent)')!r}, now {now.get(k, '(absent)')!r}"
        for k in sorted(set(saved_request) | set(now))
        if saved_request.get(k) != now.get(k)
    ]
    if diff:
        raise GeoPropError(
            f"{path} was made for another policy or setting ({'; '.join(diff)}); refusing to mix it in. "
            "Use another results_dir, or remove the file to evaluate the point again"
        )
    return result


def _point_request(
    label: str, fingerprint: str, env_kind: str, task: str, n_episodes: int, evaluate_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """What a saved point was made for (refused when it differs), as JSON values."""
    kwargs = {k: v for k, v in sorted(evaluate_kwargs.items()) if k != "progress"}
    request = {"label": label, "policy": fingerprint, "env": env_kind, "task": task, "n_episodes": n_episodes, **kwargs}
    try:
        json.dumps(request)
    except TypeError as err:
        raise GeoPropError(
            f"with results_dir, the evaluation arguments must be JSON values (they are saved with each point): {err}"
        ) from err
    return request


def sweep_drifts(
    policy: Any,
    env_kind: str,
    task: str,
    points: Sequence[DriftPoint],
    n_episodes: int,
    label: str = "GeoProp",
    evaluate: Callable[..., Any] | None = None,
    results_dir: str | Path | None = None,
    fingerprint: str | None = None,
    **evaluate_kwargs: Any,
) -> Any:
    """Evaluate ``policy`` at every drift point -> a DataFrame of :data:`POINT_COLUMNS` and ``METRICS``.

    Identical drifts (every axis's zero) are evaluated once and share their row values. Every
    point uses the same evaluation seeds, so differences are the drift's, not the episodes'.

    With ``results_dir`` the sweep is resumable: each distinct drift's evaluation is written
    atomically to ``results_dir/<point_file_name>`` as soon as it finishes, with what it was
    made for (the policy's fingerprint, env, task, episodes, evaluation arguments), and a later
    call reuses it instead of evaluating again. A saved point made for another policy or setting
    is refused (:class:`GeoPropError`), never mixed in.

    Args:
        policy: a DiffusionPolicy or a saved policy directory.
        points: from :func:`drift_grid` (or a few, e.g. for a baseline).
        label: the ``policy`` column (e.g. "GeoProp", "Vanilla").
        evaluate: the evaluation function (default :func:`geoprop_fk.evaluation.evaluate_policy`).
        results_dir: folder of the per-point result files (None: nothing saved).
        fingerprint: what identifies the policy in the saved files (default
            :func:`policy_fingerprint` of ``policy``).
        evaluate_kwargs: passed on (``seed``, ``n_envs``, ``max_steps``, ``progress``, ...).

    Returns:
        DataFrame, one row per point: success rate and its 95% Wilson interval (lo, hi).
    """
    import pandas as pd

    if evaluate is None:
        from .rollout import evaluate_policy as evaluate
    if n_episodes < 1:
        raise GeoPropError(f"n_episodes must be >= 1, got {n_episodes}")
    points = list(points)
    for point in points:
        if not isinstance(point, DriftPoint):
            raise GeoPropError(
                f"points must be DriftPoints (drift_grid, drift_grid_in_cells, or DriftPoint('translation', 'x', "
                f"2.5) for 2.5 cm), got {type(point).__name__} {point!r}"
            )
    if "drift" in evaluate_kwargs:
        raise GeoPropError("sweep_drifts sets each evaluation's drift= from points; do not pass drift=")
    if isinstance(policy, (str, Path)):
        from .evaluated_policy import load_policy

        policy = load_policy(policy)
    request: dict[str, Any] = {}
    if results_dir is not None:
        fingerprint = fingerprint if fingerprint is not None else policy_fingerprint(policy)
        request = _point_request(label, fingerprint, env_kind, task, n_episodes, evaluate_kwargs)
    cache: dict[tuple[float, ...], Any] = {}
    rows = []
    for point in points:
        setting = point.setting()
        key = (
            *np.round(np.asarray(setting.translation_m, float), 12),
            *np.round(np.asarray(setting.rotation_deg, float), 12),
        )
        if key not in cache:
            path = Path(results_dir) / point_file_name(setting) if results_dir is not None else None
            point_request = {**request, "drift": setting.to_dict()}  # two drifts sharing a rounded name differ here
            saved = _load_point(path, point_request) if path is not None else None
            if saved is None:
                saved = evaluate(policy, env_kind, task, n_episodes, drift=setting, **evaluate_kwargs)
                if path is not None:
                    write_json_atomically(path, {"request": point_request, "result": saved.to_dict()})
            cache[key] = saved
        res = cache[key]
        where = {"policy": label, "kind": point.kind, "axis": point.axis, "magnitude": point.magnitude}
        rows.append({**where, "unit": point.unit, **res.metrics()})
    return pd.DataFrame(rows, columns=[*POINT_COLUMNS, *METRICS])


def _outcomes(row: Any) -> np.ndarray:
    text = str(row["outcomes"])
    if not text or set(text) - {"S", "F"}:
        raise GeoPropError(
            f"{row['policy']} {row['kind']} {row['axis']} {row['magnitude']}: no per-episode outcomes in the table "
            f"(a table from before the 'outcomes' column?), got {text[:20]!r}"
        )
    return np.frombuffer(text.encode(), dtype=np.uint8) == ord("S")


def paired_drift_differences(
    table: Any, policy: str = "GeoProp", reference: str | None = None, n_boot: int = 10_000
) -> Any:
    """Success of ``policy`` at every drift point minus a reference on the same episodes, with a
    95% bootstrap interval over the episodes (:func:`~geoprop_fk.evaluation.stats.paired_difference`).

    The reference is ``policy``'s own zero-drift row (``reference=None``: what the drift costs)
    or another policy's zero-drift row (e.g. the better baseline: where GeoProp falls below it).
    Every row of the table must have been evaluated on the same episodes (:func:`sweep_drifts`
    uses the same seeds at every point). Returns a DataFrame with :data:`DIFFERENCE_COLUMNS`.
    """
    import pandas as pd

    from .stats import paired_difference

    ours = table[table["policy"] == policy]
    if ours.empty:
        raise GeoPropError(f"no rows for policy {policy!r}; policies in the table: {sorted(set(table['policy']))}")
    ref_label = reference if reference is not None else policy
    ref_rows = table[(table["policy"] == ref_label) & (table["magnitude"] == 0.0)]
    if ref_rows.empty:
        raise GeoPropError(
            f"no zero-drift row for the reference {ref_label!r}; policies in the table: {sorted(set(table['policy']))}"
        )
    ref = _outcomes(ref_rows.iloc[0])
    rows = []
    for _, row in ours.iterrows():
        at = _outcomes(row)
        if at.shape != ref.shape:
            raise GeoPropError(
                f"{policy} {row['kind']} {row['axis']} {row['magnitude']}: {at.size} episodes against the reference's "
                f"{ref.size}; paired differences need the same episodes"
            )
        d = paired_difference(at, ref, n_boot=n_boot)
        where = {c: row[c] for c in POINT_COLUMNS}  # "policy" is ``policy``: ``ours`` holds its rows only
        rows.append(
            {**where, "reference": f"{ref_label} at zero drift", "diff": d.diff, "diff_lo": d.low, "diff_hi": d.high}
        )
    return pd.DataFrame(rows, columns=list(DIFFERENCE_COLUMNS))


def crossings_with_intervals(differences: Any) -> Any:
    """Per (kind, axis) of a :func:`paired_drift_differences` table against a baseline: the
    smallest drift whose difference is below 0 (``below``, the point estimate) and the smallest
    whose whole 95% interval is below 0 (``surely_below``), NaN where none is; with the
    difference and interval at ``below``. -> DataFrame (kind, axis, unit, below, diff, diff_lo,
    diff_hi, surely_below)."""
    import pandas as pd

    rows = []
    for (kind, axis), group in differences.groupby(["kind", "axis"], sort=False):
        group = group.sort_values("magnitude")
        below = group[group["diff"] < 0]
        surely = group[group["diff_hi"] < 0]
        first = below.iloc[0] if not below.empty else None
        rows.append(
            {
                "kind": kind,
                "axis": axis,
                "unit": group["unit"].iloc[0],
                "below": float(first["magnitude"]) if first is not None else float("nan"),
                "diff": float(first["diff"]) if first is not None else float("nan"),
                "diff_lo": float(first["diff_lo"]) if first is not None else float("nan"),
                "diff_hi": float(first["diff_hi"]) if first is not None else float("nan"),
                "surely_below": float(surely["magnitude"].iloc[0]) if not surely.empty else float("nan"),
            }
        )
    return pd.DataFrame(rows, columns=["kind", "axis", "unit", "below", "diff", "diff_lo", "diff_hi", "surely_below"])


def nominal_success(table: Any, policy: str) -> float:
    """The success rate of ``policy`` at zero drift in ``table``."""
    rows = table[(table["policy"] == policy) & (table["magnitude"] == 0.0)]
    if rows.empty:
        raise GeoPropError(
            f"no zero-drift row for policy {policy!r}; policies in the table: {sorted(set(table['policy']))}"
        )
    return float(rows["success"].iloc[0])


def first_drift_below(table: Any, reference: float, policy: str = "GeoProp") -> Any:
    """Per (kind, axis): the smallest magnitude where ``policy``'s success is below ``reference``
    (e.g. the better baseline's rate), NaN where it never is -> DataFrame (kind, axis,
    magnitude, unit)."""
    import pandas as pd

    rows = []
    ours = table[table["policy"] == policy]
    if ours.empty:
        raise GeoPropError(f"no rows for policy {policy!r} in the table")
    for (kind, axis), group in ours.groupby(["kind", "axis"], sort=False):
        group = group.sort_values("magnitude")
        below = group[group["success"] < reference]
        rows.append(
            {
                "kind": kind,
                "axis": axis,
                "magnitude": float(below["magnitude"].iloc[0]) if not below.empty else float("nan"),
                "unit": group["unit"].iloc[0],
            }
        )
    return pd.DataFrame(rows, columns=["kind", "axis", "magnitude", "unit"])


def describe_crossings(crossings: Any, reference: float, reference_label: str = "the better baseline") -> str:
    """One sentence per kind naming the drift at which the policy falls below the reference."""
    lines = []
    for kind, group in crossings.groupby("kind", sort=False):
        hit = group.dropna(subset=["magnitude"])
        unit = group["unit"].iloc[0]
        if hit.empty:
            lines.append(
                f"{kind}: does not fall below {reference_label} ({100 * reference:.0f}%) at any swept drift in this run"
            )
            continue
        parts = ", ".join(f"{r.axis} at {r.magnitude:g} {unit}" for r in hit.itertuples())
        never = [r.axis for r in group.itertuples() if math.isnan(r.magnitude)]
        tail = f"; {', '.join(never)} never" if never else ""
        first = hit["magnitude"].min()
        lines.append(
            f"{kind}: first below {reference_label} ({100 * reference:.0f}%) at {first:g} {unit} ({parts}{tail})"
        )
    return "\n".join(lines)


def plot_drift_curves(
    table: Any,
    baselines: Mapping[str, tuple[float, float, float]],
    title: str = "",
    path: str | Path | None = None,
    policy: str = "GeoProp",
) -> Any:
    """The two-panel figure: success vs translation (per axis) and vs rotation (per axis) for
    ``policy``, 95% intervals shaded; ``baselines`` {label: (rate, lo, hi)} as dashed horizontal
    lines with their interval as a light band. When the table has a ``cells`` column (the
    median shift of the projected EE in feature cells, as the drift notebook adds it), a second
    row plots the same points against it, so axes of very different cm or degrees compare on
    the grounding grid. Legends sit under the panels, never over the data. Saved as PNG when
    ``path`` is given.

    Returns:
        the matplotlib Figure.
    """
    import matplotlib.pyplot as plt

    by_cells = "cells" in table.columns
    rows_of_panels = 2 if by_cells else 1
    fig, axes = plt.subplots(rows_of_panels, 2, figsize=(13, 4.2 * rows_of_panels), sharey=True, squeeze=False)
    styles = ["--", "-.", ":"]
    for row, x in enumerate(["magnitude", "cells"][:rows_of_panels]):
        for ax, kind in zip(axes[row], KINDS, strict=True):
            rows = table[(table["policy"] == policy) & (table["kind"] == kind)]
            for axis, group in rows.groupby("axis", sort=False):
                group = group.sort_values("magnitude")
                (line,) = ax.plot(group[x], 100 * group["success"], "o-", label=f"{policy} {axis}")
                ax.fill_between(group[x], 100 * group["lo"], 100 * group["hi"], color=line.get_color(), alpha=0.15)
            for i, (label, (rate, lo, hi)) in enumerate(baselines.items()):
                colour = f"C{7 + i % 3}"
                ax.axhline(100 * rate, color=colour, ls=styles[i % len(styles)], lw=1.5, label=label)
                ax.axhspan(100 * lo, 100 * hi, color=colour, alpha=0.07)
            unit = KINDS[kind][0]
            ax.set_xlabel(
                f"{kind} drift ({unit})" if x == "magnitude" else f"{kind} drift (feature cells the EE moves)"
            )
            ax.set_title(f"{kind} drift" + (" in feature cells (median shift)" if x == "cells" else ""))
            ax.set_ylim(-3, 103)
            ax.grid(alpha=0.3)
        axes[row, 0].set_ylabel("success (%), 95% Wilson interval shaded")
    for ax in axes[-1]:  # each column's legend under its lowest panel, off the data
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")
    return fig


# ---------------------------------------------------------------------------- qualitative overlay
NOMINAL_DOT, DRIFTED_DOT = (230, 20, 20), (30, 60, 240)  # red, blue
NOMINAL_CELL, DRIFTED_CELL, BOTH_CELLS = (255, 140, 0), (0, 220, 230), (150, 40, 200)  # orange, cyan, purple


def _cell_mask(grid: FeatureGrid, uv_px: np.ndarray, shape: tuple[int, int], scale: int) -> np.ndarray:
    """Bool (H*scale, W*scale) of the aligned cell of pixel ``uv_px`` (2,) on the upscaled image."""
    import torch

    cell = grid.aligned_cell(torch.as_tensor(np.asarray(uv_px, dtype=np.float64)))
    cu, cv = grid.to_pixels(cell.double()).tolist()
    half = grid.stride / 2.0
    mask = np.zeros((shape[0] * scale, shape[1] * scale), dtype=bool)
    x0, x1 = int(round((cu - half + 0.5) * scale)), int(round((cu + half + 0.5) * scale))
    y0, y1 = int(round((cv - half + 0.5) * scale)), int(round((cv + half + 0.5) * scale))
    mask[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = True
    return mask


def draw_drift_comparison(
    image_rgb: np.ndarray,
    uv_nominal: np.ndarray,
    uv_drifted: np.ndarray,
    grid: FeatureGrid,
    scale: int = 1,
    alpha: float = 0.45,
) -> np.ndarray:
    """The paper's qualitative drift figure on one frame: EE projected with the calibrated camera
    (red dot) and with the drifted one (blue dot); their grounding cells on ``grid`` (orange and
    cyan, translucent; where they overlap, purple).

    Args:
        image_rgb: uint8 (H, W, 3); uv_nominal / uv_drifted: (2,) pixels of that image.
        scale: nearest upscale applied first, so small images stay legible.

    Returns:
        uint8 (H*scale, W*scale, 3).
    """
    import cv2

    image = np.asarray(image_rgb)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise GeoPropError(f"image must be uint8 (H, W, 3), got {image.dtype} {image.shape}")
    H, W = image.shape[:2]
    out = np.repeat(np.repeat(image, scale, 0), scale, 1).astype(np.float64)
    a = _cell_mask(grid, uv_nominal, (H, W), scale)
    b = _cell_mask(grid, uv_drifted, (H, W), scale)
    for mask, colour in ((a & ~b, NOMINAL_CELL), (b & ~a, DRIFTED_CELL), (a & b, BOTH_CELLS)):
        out[mask] = (1 - alpha) * out[mask] + alpha * np.asarray(colour, dtype=np.float64)
    out = np.ascontiguousarray(out.round().astype(np.uint8))
    for uv, colour in ((uv_nominal, NOMINAL_DOT), (uv_drifted, DRIFTED_DOT)):
        u, v = np.asarray(uv, dtype=np.float64)
        centre = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
        cv2.circle(out, centre, max(2, scale), colour, -1)
    return out
