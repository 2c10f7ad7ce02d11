"""The drift study's sweep table, crossing, figure and qualitative overlay (a fake evaluator
whose success falls with the drift stands in for rollouts)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera, FeatureGrid
from geoprop_fk.evaluation import DriftSetting, EpisodeResult, EvaluationResult, wilson_interval
from geoprop_fk.evaluation.drift_study import (
    BOTH_CELLS,
    DRIFTED_CELL,
    DRIFTED_DOT,
    NOMINAL_CELL,
    NOMINAL_DOT,
    ROTATIONS_DEG,
    TRANSLATIONS_CM,
    DriftPoint,
    crossings_with_intervals,
    describe_crossings,
    draw_drift_comparison,
    drift_grid,
    drift_grid_in_cells,
    first_drift_below,
    nominal_success,
    paired_drift_differences,
    plot_drift_curves,
    projection_shift,
    sweep_drifts,
)
from geoprop_fk.exceptions import GeoPropError

N_EPISODES = 20


def fake_rate(drift: DriftSetting) -> float:
    """Success falls linearly with the drift: 10 points per cm (depth axis twice as fast), 20 per degree."""
    t = np.abs(np.asarray(drift.translation_m)) * 100.0
    r = np.abs(np.asarray(drift.rotation_deg))
    return max(0.0, 0.8 - 0.1 * (t[0] + t[1] + 2 * t[2]) - 0.2 * r.sum())


class FakeEvaluate:
    def __init__(self) -> None:
        self.calls: list[DriftSetting] = []

    def __call__(
        self, policy: object, env_kind: str, task: str, n: int, drift: DriftSetting, **_: object
    ) -> EvaluationResult:
        self.calls.append(drift)
        k = round(fake_rate(drift) * n)
        episodes = [EpisodeResult(seed=i, success=i < k, steps=10) for i in range(n)]
        return EvaluationResult(env_kind, task, "geoprop", episodes, 1, 1.0, 10, drift=drift.to_dict())


@pytest.mark.parametrize("degrees", [0.5, 3.0, 20.0])
def test_rotation_drifts_turn_the_camera_axes_as_written_by_hand(degrees: float) -> None:
    """The drifted camera's axes in the world, from cos and sin of the old ones (x right, y down,
    z forward): roll turns x towards y about z, pitch turns z towards -y (the camera looks up)
    about x, yaw turns z towards x (it looks right) about y; the centre stays."""
    from geoprop_fk.assets import CALIB_DIR

    camera = Camera.from_file(CALIB_DIR / "panda_front.json")
    x, y, z = camera.T_cam_world.double().numpy()[:3, :3]  # rows: the camera axes in the world
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    expected = {
        "roll": (c * x + s * y, -s * x + c * y, z),
        "pitch": (x, c * y + s * z, -s * y + c * z),
        "yaw": (c * x - s * z, y, s * x + c * z),
    }
    for axis, axes in expected.items():
        moved = DriftPoint("rotation", axis, degrees).setting().cameras(camera)[0]
        np.testing.assert_allclose(moved.T_cam_world.double().numpy()[:3, :3], np.stack(axes), atol=1e-12, err_msg=axis)
        np.testing.assert_allclose(moved.position_world.numpy(), camera.position_world.numpy(), atol=1e-12)
    # a point on the optical axis 1 m ahead: pitching up moves it down the image by fy tan(angle)
    ahead = camera.position_world.double().numpy() + z
    uv0 = np.asarray(camera.project(ahead[None])[0][0])
    pitched = DriftPoint("rotation", "pitch", degrees).setting().cameras(camera)[0]
    uv1 = np.asarray(pitched.project(ahead[None])[0][0])
    np.testing.assert_allclose(uv1 - uv0, [0.0, camera.fy * math.tan(math.radians(degrees))], atol=1e-6)


def test_drift_sweep_in_cells_moves_the_projected_points_by_those_cells() -> None:
    """projection_shift against fy tan(angle) for a point on the optical axis; each magnitude of
    drift_grid_in_cells moves the median point by its target in cells (two significant digits),
    every axis starts at zero, and the depth axis needs more centimetres than x for one cell."""
    from geoprop_fk.assets import CALIB_DIR

    camera = Camera.from_file(CALIB_DIR / "panda_front.json")
    z = camera.T_cam_world.double().numpy()[2, :3]
    ahead = camera.position_world.double().numpy() + z
    shift = projection_shift(camera, ahead[None], DriftPoint("rotation", "pitch", 2.0))
    np.testing.assert_allclose(shift, [camera.fy * math.tan(math.radians(2.0))], rtol=1e-9)

    rng = np.random.default_rng(0)
    points = np.array([0.45, 0.0, 0.25]) + rng.uniform(-0.15, 0.15, (40, 3))  # around the tabletop's workspace
    stride, targets = 8.0, (0.5, 1.0, 2.0)
    grid = drift_grid_in_cells(camera, points, stride, cells=targets)
    for kind, axes in (("translation", ("x", "y", "z (depth)")), ("rotation", ("roll", "pitch", "yaw"))):
        for axis in axes:
            mags = [p.magnitude for p in grid if p.kind == kind and p.axis == axis]
            assert mags[0] == 0.0 and mags == sorted(mags) and len(mags) == 1 + len(targets), (axis, mags)
            for target, m in zip(targets, mags[1:], strict=True):
                cells = np.median(projection_shift(camera, points, DriftPoint(kind, axis, m))) / stride
                assert cells == pytest.approx(target, rel=0.06), (axis, m, cells)
    one_cell = {a: [p.magnitude for p in grid if p.axis == a and p.magnitude > 0][1] for a in ("x", "z (depth)")}
    assert one_cell["z (depth)"] > 2 * one_cell["x"], one_cell


def test_drift_points_are_single_axis_drifts_in_metres_and_degrees() -> None:
    from geoprop_fk.assets import CALIB_DIR

    camera = Camera.from_file(CALIB_DIR / "panda_front.json")
    points = drift_grid()
    assert len(points) == 3 * len(TRANSLATIONS_CM) + 3 * len(ROTATIONS_DEG)
    for point in points:
        moved = point.setting().cameras(camera)[0]
        vector = [0.0, 0.0, 0.0]
        if point.kind == "translation":
            vector[["x", "y", "z (depth)"].index(point.axis)] = point.magnitude / 100.0
            expected = camera.perturbed(translation_m=vector)
            shift_m = float(np.linalg.norm(moved.position_world.numpy() - camera.position_world.numpy()))
            assert math.isclose(shift_m, point.magnitude / 100.0, abs_tol=1e-9)
        else:
            vector[["roll", "pitch", "yaw"].index(point.axis)] = point.magnitude
            expected = camera.perturbed(rotation_deg=vector)
        assert moved.allclose(expected, atol=1e-12)
    z = DriftPoint("translation", "z (depth)", 1.0).setting().cameras(camera)[0]  # depth = along the optical axis
    R_world_cam = camera.T_cam_world.numpy()[:3, :3].T
    np.testing.assert_allclose(
        z.position_world.numpy() - camera.position_world.numpy(), 0.01 * R_world_cam[:, 2], atol=1e-9
    )
    with pytest.raises(GeoPropError, match="axis must be one of"):
        DriftPoint("rotation", "x", 1.0)
    with pytest.raises(GeoPropError, match="magnitude"):
        DriftPoint("translation", "x", -1.0)


def test_sweep_table_evaluates_shared_zero_once_with_wilson_intervals() -> None:
    evaluate = FakeEvaluate()
    points = drift_grid()
    table = sweep_drifts(object(), "tabletop", "press_button", points, N_EPISODES, evaluate=evaluate, progress=False)
    assert len(table) == len(points)
    assert len(evaluate.calls) == len(points) - 5  # the six axes share one zero-drift evaluation
    zero = table[table["magnitude"] == 0.0]
    assert len(zero) == 6 and zero["success"].nunique() == 1
    for row in table.itertuples():
        assert (row.lo, row.hi) == pytest.approx(wilson_interval(row.successes, row.episodes))
        assert row.lo <= row.success <= row.hi
        assert row.unit == ("cm" if row.kind == "translation" else "deg")
    assert nominal_success(table, "GeoProp") == pytest.approx(0.8)
    with pytest.raises(GeoPropError, match="no zero-drift row"):
        nominal_success(table, "Vanilla")


def test_paired_drift_differences_and_crossings_with_intervals() -> None:
    """Per-episode outcomes in the table; each point minus nominal (or a baseline's nominal) on the
    same episodes, with an interval that holds the difference; crossings agree with
    first_drift_below, and the interval's crossing never comes before the point estimate's."""
    import pandas as pd

    n = 40
    table = sweep_drifts(object(), "tabletop", "press_button", drift_grid(), n, evaluate=FakeEvaluate())
    assert all(len(o) == n and o.count("S") == k for o, k in zip(table["outcomes"], table["successes"], strict=True))
    own = paired_drift_differences(table, "GeoProp")
    merged = own.merge(table[table["policy"] == "GeoProp"], on=["kind", "axis", "magnitude"])
    np.testing.assert_allclose(merged["diff"], (merged["successes"] - round(0.8 * n)) / n, atol=1e-12)
    assert ((own["diff_lo"] <= own["diff"]) & (own["diff"] <= own["diff_hi"])).all()
    assert (own[own["magnitude"] == 0.0]["diff"] == 0.0).all()
    # 3 degrees of pitch: 0.8 -> 0.2, 24 of 40 episodes lost: far outside the interval's reach of 0
    pitch3 = own[(own["axis"] == "pitch") & (own["magnitude"] == 3.0)].iloc[0]
    assert pitch3["diff"] == pytest.approx(-0.6) and pitch3["diff_hi"] < -0.4

    # a baseline at 50% on the same episodes (the odd seeds succeed)
    baseline = pd.DataFrame(
        [
            {
                "policy": "Vanilla",
                "kind": "translation",
                "axis": "x",
                "magnitude": 0.0,
                "unit": "cm",
                "successes": n // 2,
                "episodes": n,
                "success": 0.5,
                "lo": 0.0,
                "hi": 1.0,
                "wall_s": 0.0,
                "outcomes": "FS" * (n // 2),
            }
        ]
    )
    both = pd.concat([table, baseline], ignore_index=True)
    against = paired_drift_differences(both, "GeoProp", reference="Vanilla")
    assert (against["reference"] == "Vanilla at zero drift").all()
    crossings = crossings_with_intervals(against)
    expected = first_drift_below(both, 0.5)
    pd.testing.assert_series_equal(crossings["below"], expected["magnitude"], check_names=False)
    hit = crossings.dropna(subset=["below"])
    assert len(hit) == 6 and (hit["surely_below"].isna() | (hit["surely_below"] >= hit["below"])).all()
    assert (hit["diff"] < 0).all() and (hit["diff_lo"] <= hit["diff"]).all()

    with pytest.raises(GeoPropError, match="no zero-drift row for the reference 'No-Proprio'"):
        paired_drift_differences(both, "GeoProp", reference="No-Proprio")
    with pytest.raises(GeoPropError, match="no rows for policy 'Heatmap'"):
        paired_drift_differences(both, "Heatmap")
    short = both.copy()
    short.loc[short["policy"] == "Vanilla", "outcomes"] = "FS"
    with pytest.raises(GeoPropError, match="40 episodes against the reference's 2"):
        paired_drift_differences(short, "GeoProp", reference="Vanilla")


def test_sweep_with_results_dir_resumes_and_refuses_other_policies(tmp_path: Path) -> None:
    points = drift_grid()

    def sweep(evaluate: FakeEvaluate, n: int = 8, results_dir: Path = tmp_path, **changed: object) -> object:
        kwargs = {"fingerprint": "abc", "seed": 10000, "max_steps": 50, **changed}
        return sweep_drifts(
            object(), "tabletop", "press_button", points, n, evaluate=evaluate, results_dir=results_dir, **kwargs
        )

    first = FakeEvaluate()
    table = sweep(first)
    files = sorted(tmp_path.glob("drift_*.json"))
    assert len(files) == len(first.calls) == len(points) - 5  # one file per distinct drift, zero once
    assert (tmp_path / "drift_t0_0_50mm_r0_0_0mdeg.json").is_file()  # 5 cm along depth
    # a rerun (e.g. the same command started again later) evaluates nothing and gives the same table
    again = FakeEvaluate()
    same = sweep(again, progress=False)
    assert again.calls == [] and same.drop(columns="wall_s").equals(table.drop(columns="wall_s"))
    # an interrupted sweep: only the missing point is evaluated
    (tmp_path / "drift_t0_0_50mm_r0_0_0mdeg.json").unlink()
    partial = FakeEvaluate()
    sweep(partial)
    assert [d.to_dict() for d in partial.calls] == [DriftPoint("translation", "z (depth)", 5.0).setting().to_dict()]
    # another policy, seed or episode count is refused, naming the file and the difference
    with pytest.raises(GeoPropError, match="policy: saved 'abc', now 'xyz'"):
        sweep(FakeEvaluate(), fingerprint="xyz")
    with pytest.raises(GeoPropError, match="seed: saved 10000, now 7"):
        sweep(FakeEvaluate(), seed=7)
    with pytest.raises(GeoPropError, match="n_episodes: saved 8, now 9"):
        sweep(FakeEvaluate(), n=9)
    with pytest.raises(GeoPropError, match=r"max_steps: saved 50, now '\(absent\)'"):  # left out: the default
        sweep_drifts(
            object(),
            "tabletop",
            "press_button",
            points,
            8,
            evaluate=FakeEvaluate(),
            results_dir=tmp_path,
            fingerprint="abc",
            seed=10000,
        )
    # tuples are saved as lists and still match; a sub-millimetre drift sharing a rounded file name is refused
    tuples = tmp_path / "tuples"
    sweep(FakeEvaluate(), results_dir=tuples, image_size=(64, 64))
    again = FakeEvaluate()
    sweep(again, results_dir=tuples, image_size=(64, 64))
    assert again.calls == []
    near = [DriftPoint("translation", "x", 0.5), DriftPoint("translation", "x", 0.50004)]
    with pytest.raises(GeoPropError, match="drift: saved"):
        sweep_drifts(
            object(),
            "tabletop",
            "press_button",
            near,
            8,
            evaluate=FakeEvaluate(),
            results_dir=tmp_path / "n",
            fingerprint="abc",
        )
    files[0].write_text("{not json")
    with pytest.raises(GeoPropError, match="not a drift-sweep result"):
        sweep(FakeEvaluate())
    with pytest.raises(GeoPropError, match="JSON values"):
        sweep(FakeEvaluate(), results_dir=tmp_path / "b", camera=object())


def test_policy_fingerprint_names_the_weights() -> None:
    from geoprop_fk.evaluation.drift_study import policy_fingerprint

    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    b.load_state_dict(a.state_dict())
    assert policy_fingerprint(a) == policy_fingerprint(b) and len(policy_fingerprint(a)) == 16
    with torch.no_grad():
        b.bias[0] += 1e-6
    assert policy_fingerprint(a) != policy_fingerprint(b)


def test_a_fingerprint_names_one_config_and_its_exact_weights() -> None:
    from geoprop_fk.evaluation.drift_study import fingerprint_matches, policy_fingerprint
    from geoprop_fk.policy import PolicyConfig

    class Policy(torch.nn.Module):
        def __init__(self, config: PolicyConfig) -> None:
            super().__init__()
            self.config, self.head = config, torch.nn.Linear(3, 2)

    policy = Policy(PolicyConfig())
    saved = policy_fingerprint(policy)
    assert fingerprint_matches(policy, saved) and not fingerprint_matches(policy, None)
    other = Policy(PolicyConfig(global_pool_level=0))
    other.load_state_dict(policy.state_dict())
    assert not fingerprint_matches(other, saved)  # pooling another level is another policy
    with torch.no_grad():
        other = Policy(PolicyConfig())
        other.load_state_dict(policy.state_dict())
        other.head.bias[0] += 1e-7
    assert not fingerprint_matches(other, saved)  # one weight off by one rounding step


def test_first_drift_below_is_computed_from_the_table() -> None:
    table = sweep_drifts(object(), "tabletop", "press_button", drift_grid(), N_EPISODES, evaluate=FakeEvaluate())
    reference = 0.55
    crossings = first_drift_below(table, reference)
    assert len(crossings) == 6
    for row in crossings.itertuples():
        point_rates = [
            (m, fake_rate(DriftPoint(row.kind, row.axis, m).setting()))
            for m in (TRANSLATIONS_CM if row.kind == "translation" else ROTATIONS_DEG)
        ]
        expected = next((m for m, rate in point_rates if round(rate * N_EPISODES) / N_EPISODES < reference), math.nan)
        assert (math.isnan(row.magnitude) and math.isnan(expected)) or row.magnitude == expected
    depth = crossings[crossings["axis"] == "z (depth)"]["magnitude"].item()
    x = crossings[crossings["axis"] == "x"]["magnitude"].item()
    assert depth < x  # the fake hurts depth most: the crossing says so
    text = describe_crossings(crossings, reference)
    assert "translation: first below" in text and "rotation: first below" in text
    never = describe_crossings(first_drift_below(table, 0.0), 0.0)
    assert never.count("does not fall below") == 2


def test_drift_figure_is_written(tmp_path: Path) -> None:
    table = sweep_drifts(object(), "tabletop", "press_button", drift_grid(), 4, evaluate=FakeEvaluate())
    fig = plot_drift_curves(table, {"Vanilla": (0.5, 0.3, 0.7), "No-Proprio": (0.4, 0.2, 0.6)}, "t", tmp_path / "d.png")
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [len(ax.get_lines()) for ax in fig.axes] == [3 + 2, 3 + 2]  # three axes + two dashed baselines per panel
    table["cells"] = table["magnitude"] / 2.0  # a sweep table with each point's shift in feature cells
    fig = plot_drift_curves(table, {"Vanilla": (0.5, 0.3, 0.7)}, "t", tmp_path / "cells.png")
    assert [len(ax.get_lines()) for ax in fig.axes] == [3 + 1] * 4  # a second row against feature cells
    assert "feature cells" in fig.axes[2].get_xlabel() and "cm" in fig.axes[0].get_xlabel()
    x_cells = fig.axes[2].get_lines()[0].get_xdata()
    assert np.allclose(x_cells, np.asarray(fig.axes[0].get_lines()[0].get_xdata()) / 2.0)


def _pixels_of(image: np.ndarray, colour: tuple[int, int, int], tol: int = 40) -> int:
    return int((np.abs(image.astype(int) - np.asarray(colour)).max(-1) < tol).sum())


def test_qualitative_overlay_colours_cells_and_dots() -> None:
    grid = FeatureGrid.resnet(16, 64, 64)  # 4 x 4 cells of 16 px
    image = np.full((64, 64, 3), 255, dtype=np.uint8)
    same = draw_drift_comparison(image, np.array([20.0, 20.0]), np.array([22.0, 18.0]), grid, alpha=1.0)
    assert _pixels_of(same, BOTH_CELLS, 5) > 150 and _pixels_of(same, NOMINAL_CELL, 5) == 0
    assert _pixels_of(same, DRIFTED_CELL, 5) == 0
    apart = draw_drift_comparison(image, np.array([20.0, 20.0]), np.array([50.0, 40.0]), grid, scale=2, alpha=1.0)
    assert apart.shape == (128, 128, 3)
    assert _pixels_of(apart, NOMINAL_CELL, 5) > 500 and _pixels_of(apart, DRIFTED_CELL, 5) > 500
    assert _pixels_of(apart, BOTH_CELLS, 5) == 0
    cell = grid.aligned_cell(torch.tensor([20.0, 20.0])).tolist()
    assert cell == [1, 1]  # the orange cell is centred on pixel 16
    assert tuple(apart[2 * 16, 2 * 16]) == NOMINAL_CELL  # a cell pixel away from the dots
    assert tuple(apart[2 * 20, 2 * 20]) == NOMINAL_DOT and tuple(apart[2 * 40, 2 * 50]) == DRIFTED_DOT
    with pytest.raises(GeoPropError, match="uint8"):
        draw_drift_comparison(image.astype(float), np.zeros(2), np.zeros(2), grid)


def test_a_metric_added_in_one_place_reaches_every_table(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """One entry in METRICS reaches eval.json, the drift table, and the study's pooled entries and
    report (through the result files' ``metrics``, or the cell's eval.json for older files)."""
    from geoprop_fk.evaluation import METRICS

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import study_report

    monkeypatch.setitem(METRICS, "first_seed", lambda r: float(min(e.seed for e in r.episodes)))
    res = FakeEvaluate()(object(), "tabletop", "press_button", 4, DriftSetting())
    assert res.to_dict()["metrics"]["first_seed"] == 0.0
    assert EvaluationResult.from_dict(res.to_dict()).metrics() == res.metrics()
    table = sweep_drifts(
        object(), "tabletop", "press_button", [DriftPoint("translation", "x", 0.0)], 4, evaluate=res_of(res)
    )
    assert table["first_seed"].tolist() == [0.0] and table["mean_steps"].tolist() == [10.0]
    rows = [
        {
            "seed": s,
            "success": 1,
            "n": 4,
            "train_wall_s": 1,
            "eval_wall_s": 1,
            "steps": 8,
            "samples_per_s": 1,
            "metrics": {**res.metrics(), "first_seed": float(s)},
        }
        for s in (1, 3)
    ]
    entry = study_report.pooled(rows)
    assert entry["metrics"]["first_seed"] == 2.0 and "outcomes" not in entry["metrics"]
    lines = study_report.metric_lines(
        {("main", "rn18", "press_button", "geoprop", 8): entry}, "main", "rn18", ["geoprop"]
    )
    assert "first_seed" in lines[3] and "| press_button (8) | GeoProp (Full) | 2 | 10 |" in lines[-1]


def res_of(result: EvaluationResult):  # an evaluate function that returns ``result`` at every point
    return lambda *args, **kwargs: result


def test_drift_sweep_inputs_are_checked_before_any_evaluation() -> None:
    """Wrong types and values for the sweep give a GeoPropError naming them, not a bare error later."""
    from geoprop_fk.assets import CALIB_DIR

    camera = Camera.from_file(CALIB_DIR / "panda_front.json")
    points = np.array([[0.45, 0.0, 0.25], [0.5, 0.1, 0.2]])
    for kwargs, message in (
        ({"stride": 0}, "stride must be"),
        ({"stride": -16}, "stride must be"),
        ({"stride": 8, "cells": (-1.0,)}, "cells must be"),
        ({"stride": 8, "cells": ()}, "cells must be"),
        ({"stride": 8, "points_world": np.zeros((0, 3))}, r"points_world .* got shape \(0, 3\)"),
        ({"stride": 8, "points_world": points[:, :2]}, r"got shape \(2, 2\)"),
        ({"stride": 8, "max_rotation_deg": 0.0}, "caps must be > 0"),
    ):
        with pytest.raises(GeoPropError, match=message):
            drift_grid_in_cells(camera, **{"points_world": points, **kwargs})
    with pytest.raises(GeoPropError, match="must be a number"):
        DriftPoint("translation", "x", "2.5")  # type: ignore[arg-type]
    evaluate = FakeEvaluate()
    with pytest.raises(GeoPropError, match=r"points must be DriftPoints.*got tuple"):
        sweep_drifts(object(), "tabletop", "t", [("translation", "x", 2.5)], 4, evaluate=evaluate)
    with pytest.raises(GeoPropError, match="do not pass drift="):
        sweep_drifts(object(), "tabletop", "t", drift_grid(), 4, evaluate=evaluate, drift=DriftSetting())
    assert evaluate.calls == []
