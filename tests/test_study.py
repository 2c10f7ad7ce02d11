"""benchmarks/study.py: the cell plan of every scale, resumable cells, refused settings, the report."""

from __future__ import annotations

import json
import re
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import study  # noqa: E402
import study_plan as sp  # noqa: E402
import study_report  # noqa: E402

from geoprop_fk.evaluation.stats import wilson_interval  # noqa: E402


def fake_result(scale: sp.Scale, cell: sp.Cell, out: Path, k: int, n: int, **settings_change: object) -> dict:
    """A result file as run_cell writes it (without training), settings optionally changed."""
    settings = sp.run_settings(scale, cell)
    for key, value in settings_change.items():
        section, name = key.split("__")
        settings[section][name] = value
    lo, hi = wilson_interval(k, n)
    result = {
        "cell": cell.key,
        "success": k,
        "n": n,
        "success_rate": k / n,
        "interval": [lo, hi],
        "train_wall_s": 60.0,
        "eval_wall_s": 30.0,
        "steps": sp.snapshot_at(scale, cell),
        "samples_per_s": 50.0,
        "settings": settings,
    }
    study.atomic_write_json(out / cell.result_path, result)
    return result


# ---------------------------------------------------------------------------- the plan
def test_miniature_plan_runs_the_core_main_table_first_and_shares_runs() -> None:
    cells = sp.plan(sp.MINI)
    keys = [c.key for c in cells]
    assert len(set(keys)) == len(keys)
    assert keys[:3] == ["main/sweep-into/geoprop", "main/sweep-into/vanilla", "main/sweep-into/no_proprio"]
    tables = [c.table for c in cells]
    core_end = 3 * len(sp.MINI.main_tasks)
    assert set(tables[:core_end]) == {"main"}
    assert [c.task for c in cells[:core_end:3]] == list(sp.MINI.main_tasks)
    # then the curve, the ablation, and the main table's extra tasks
    first = {t: tables.index(t) for t in sp.TABLES}
    assert first["main"] < first["curve"] < first["ablation"]
    assert {c.task for c in cells[tables.index("ablation") + len(sp.ABLATION_VARIANTS) :]} == set(
        sp.MINI.main_extra_tasks
    )
    assert "press_button" in sp.MINI.main_tasks and sp.env_of("press_button") == "tabletop"
    # the ablation's GeoProp is the main table's run; the curve's snapshots share one run per variant
    main_geoprop = next(c for c in cells if c.key == "main/sweep-into/geoprop")
    abl_geoprop = next(c for c in cells if c.key == "ablation/sweep-into/geoprop")
    assert abl_geoprop.result_path == main_geoprop.result_path
    assert sp.run_settings(sp.MINI, abl_geoprop) == sp.run_settings(sp.MINI, main_geoprop)
    curve = [c for c in cells if c.table == "curve" and c.variant == "geoprop"]
    assert [c.multiple for c in curve] == [1, 2, 4] and len({c.run for c in curve}) == 1
    assert len({c.result_path for c in curve}) == 3 and curve[0].run != main_geoprop.run
    assert [sp.snapshot_at(sp.MINI, c) for c in curve] == [sp.MINI.curve_base * m for m in (1, 2, 4)]
    assert {c.variant for c in cells if c.table == "ablation"} == set(sp.ABLATION_VARIANTS)
    assert len(sp.unique_results(cells)) == len(cells) - 1  # only the shared GeoProp ablation cell


def test_tables_and_tasks_select_cells_and_bad_names_are_refused() -> None:
    cells = sp.plan(sp.MINI, ("main",), ("push-wall",))
    assert [c.key for c in cells] == [f"main/push-wall/{v}" for v in sp.MAIN_VARIANTS]
    with pytest.raises(sp.StudyError, match="unknown tables"):
        sp.plan(sp.MINI, ("mian",))
    with pytest.raises(sp.StudyError, match="push_wall"):
        sp.plan(sp.MINI, ("main",), ("push_wall",))


def test_paper_scale_builds_its_cells_and_configs_without_training(tmp_path: Path) -> None:
    cells = sp.plan(sp.PAPER)
    assert {c.backbone for c in cells} == {"resnet18", "vit_base_patch16_224"}
    assert {c.seed for c in cells} == {0, 1}
    assert {c.task for c in cells if c.table == "ablation"} == set(sp.PAPER.ablation_tasks)
    assert len(sp.PAPER.ablation_tasks) == 2
    n_main = len(sp.PAPER.main_tasks) + len(sp.PAPER.main_extra_tasks)
    assert sum(c.table == "main" for c in cells) == n_main * 3 * 2 * 2
    vit = next(c for c in cells if c.key == "main/sweep-into/geoprop@vit_base_patch16_224#s1")
    pcfg = sp.policy_config(sp.PAPER, vit)
    assert pcfg.crop_size == (224, 224) and pcfg.backbone == "vit_base_patch16_224"
    assert pcfg.state_mode == "cartesian" and pcfg.camera == "corner"
    rn = next(c for c in cells if c.key == "main/press_button/vanilla")
    rcfg = sp.policy_config(sp.PAPER, rn)
    assert rcfg.backbone_width == 64 and rcfg.state_mode == "joint" and rcfg.camera == "front"
    settings = sp.run_settings(sp.PAPER, vit)
    assert settings["train"] == {"epochs": 100, "batch_size": 64, "lr": 1e-4, "precision": "bf16", "seed": 1}
    assert settings["eval"]["episodes"] == 25 and settings["demos"]["n"] == 25
    cfg = study.train_config(sp.PAPER, vit, tmp_path, tmp_path / "demos.zarr", settings)
    assert (cfg.steps, cfg.epochs, cfg.precision, cfg.seed) == (0, 100, "bf16", 1)
    assert cfg.policy.backbone == "vit_base_patch16_224" and Path(cfg.out).is_relative_to(tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing trained or collected


def test_parameter_matched_vanilla_has_geoprops_parameter_count() -> None:
    m = sp.matched_state_hidden(sp.QUICK, "sweep-into", "resnet18")
    assert m["vanilla_params"] < m["geoprop_params"]  # the default Vanilla is smaller
    assert m["state_hidden"] > sp.QUICK.d_model
    slope = 8 + 1 + sp.QUICK.d_model  # one hidden unit: (proprio + bias) in, d_model out
    assert abs(m["params"] - m["geoprop_params"]) <= slope
    cell = sp.Cell("ablation", "sweep-into", "vanilla_matched", "resnet18", 0, "x")
    assert sp.policy_config(sp.QUICK, cell, m["state_hidden"]).state_hidden == m["state_hidden"]
    assert sp.parameter_count(sp.QUICK, cell, m["state_hidden"]) == m["params"]
    assert sp.run_settings(sp.QUICK, cell)["policy"]["state_hidden"] == m["state_hidden"]


# ---------------------------------------------------------------------------- bookkeeping
def test_report_lists_missing_cells_and_numbers_from_the_result_files(tmp_path: Path) -> None:
    scale = sp.MINI
    cells = sp.plan(scale, ("main",), ("sweep-into", "push-wall"))
    report = tmp_path / "R.md"
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status)
    text = report.read_text()
    assert "## Missing cells (6)" in text
    for cell in cells:
        assert cell.key in text
    fake_result(scale, cells[0], tmp_path, 7, 50)  # sweep-into geoprop
    fake_result(scale, cells[3], tmp_path, 30, 50)  # push-wall geoprop
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status)
    text = report.read_text()
    lo, hi = wilson_interval(7, 50)
    assert f"14 [{100 * lo:.0f}, {100 * hi:.0f}] / 98" in text  # ours beside the paper's 98
    assert "## Missing cells (4)" in text and "main/sweep-into/geoprop (" not in text
    assert re.search(r"\*\*mean\*\* \| 37\.0 \(2 tasks\)", text)  # (14 + 60) / 2
    assert (tmp_path / "study_main.png").is_file() and "![study_main](study_main.png)" in text
    # a learning curve's rows are snapshots of one task: no mean over them
    curve = sp.plan(scale, ("curve",), ("sweep-into",))
    for cell in curve:
        fake_result(scale, cell, tmp_path, 5, 50)
    study_report.write_report(scale, cells + curve, tmp_path, report, "cmd", study.result_status)
    curve_section = report.read_text().split("## Learning curve")[1].split("\n## ")[0]
    assert "sweep-into (4x)" in curve_section and "**mean**" not in curve_section


def test_result_with_other_settings_is_refused_not_reported(tmp_path: Path) -> None:
    scale = sp.QUICK
    cells = sp.plan(scale, ("main",), ("sweep-into",))
    fake_result(scale, cells[0], tmp_path, 1, 2, eval__episodes=99)
    state, _, why = study.result_status(scale, cells[0], tmp_path)
    assert state == "refused" and "eval.episodes: saved 99, now 2" in why
    out = study.run_study(scale, cells[:1], tmp_path / "outputs", tmp_path, None, 1, "cmd")
    assert out["refused"] == [cells[0].key] and out["done"] == []
    report = tmp_path / "R.md"
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status)
    text = report.read_text()
    assert "## Refused cells (1" in text and "eval.episodes: saved 99" in text
    # a run folder started with other settings is refused before anything trains
    run_dir = tmp_path / cells[1].run
    study.atomic_write_json(run_dir / "settings.json", {**sp.run_settings(scale, cells[1]), "task": "push"})
    with pytest.raises(sp.StudyError, match="task: saved 'push', now 'sweep-into'"):
        study.check_settings(run_dir, sp.run_settings(scale, cells[1]), cells[1])


def test_results_from_before_a_new_policy_field_still_count(tmp_path: Path) -> None:
    """A field added to PolicyConfig after a cell ran (its default is what the run did) fills in;
    the same field saved with another value is still refused."""
    import json

    scale = sp.QUICK
    cells = sp.plan(scale, ("main",), ("sweep-into",))
    fake_result(scale, cells[0], tmp_path, 1, 2)
    path = tmp_path / cells[0].result_path
    result = json.loads(path.read_text())
    del result["settings"]["policy"]["global_pool_level"]  # written before the field existed
    study.atomic_write_json(path, result)
    assert study.result_status(scale, cells[0], tmp_path)[0] == "done"
    run_dir = tmp_path / cells[0].run
    study.atomic_write_json(run_dir / "settings.json", result["settings"])
    study.check_settings(run_dir, sp.run_settings(scale, cells[0]), cells[0])  # no StudyError
    fake_result(scale, cells[0], tmp_path, 1, 2, policy__global_pool_level=0)
    state, _, why = study.result_status(scale, cells[0], tmp_path)
    assert state == "refused" and "policy.global_pool_level: saved 0, now -1" in why


def test_rerun_skips_complete_cells_and_max_minutes_stops(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scale = sp.QUICK
    cells = sp.plan(scale, ("main",))
    for cell in cells:
        fake_result(scale, cell, tmp_path, 1, 2)

    def no_training(*args: object) -> None:
        raise AssertionError("a complete cell was run again")

    monkeypatch.setattr(study, "run_cell", no_training)
    out = study.run_study(scale, cells, tmp_path / "outputs", tmp_path, None, 1, "cmd")
    assert out["skipped"] == [c.key for c in cells] and not out["done"]
    (tmp_path / cells[2].result_path).unlink()
    out = study.run_study(
        scale, cells, tmp_path / "outputs", tmp_path, 0.0, 1, "cmd"
    )  # no budget: stop before the first cell
    assert out["left"] == [cells[2].key] and not out["done"]


def test_atomic_json_leaves_no_temporary_files(tmp_path: Path) -> None:
    study.atomic_write_json(tmp_path / "a" / "r.json", {"x": 1})
    study.atomic_write_json(tmp_path / "a" / "r.json", {"x": 2})
    assert json.loads((tmp_path / "a" / "r.json").read_text()) == {"x": 2}
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["r.json"]


def test_miniature_results_are_tracked_and_other_scales_keep_them_with_the_outputs(tmp_path: Path) -> None:
    mini_out = sp.resolve_out(sp.SCALES["mini"], None)
    tracked = sp.resolve_results(sp.SCALES["mini"], None, mini_out)
    assert tracked == Path(study.REPO) / "benchmarks" / "results" / "study" / "mini"
    assert not any(part == "outputs" for part in tracked.relative_to(study.REPO).parts)
    # a miniature run elsewhere (--out) keeps its results there, so it never mixes into the tracked files
    assert sp.resolve_results(sp.SCALES["mini"], None, tmp_path) == tmp_path
    assert sp.resolve_results(sp.QUICK, None, tmp_path) == tmp_path
    assert sp.resolve_results(sp.QUICK, tmp_path / "r", tmp_path) == tmp_path / "r"


def test_a_limited_run_reports_the_whole_study_in_the_repos_results_but_only_its_cells_elsewhere(
    tmp_path: Path,
) -> None:
    mini = sp.SCALES["mini"]
    limited = sp.plan(mini, ("curve",), ("sweep-into",))
    whole = sp.plan(mini)
    assert len(limited) < len(whole)
    # RESULTS.md keeps every table (a --tables curve run once rewrote it with the curve alone)
    assert study.report_cells(mini, limited, Path(study.REPO) / "RESULTS.md") == whole
    assert {c.table for c in study.report_cells(mini, limited, Path(study.REPO) / "RESULTS.md")} == set(sp.TABLES)
    # any other report lists just the planned cells (the quick study's own report)
    assert study.report_cells(mini, limited, tmp_path / "RESULTS_mini.md") == limited


class _FakeEvaluation:
    """What sweep_drifts reads of an evaluation result."""

    def __init__(self, successes: int, n: int) -> None:
        self.successes, self.n_episodes, self.success_rate, self.wall_s = successes, n, successes / n, 1.0

    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n_episodes)


def test_drift_section_reports_the_notebooks_kept_full_mode_tables(tmp_path: Path) -> None:
    """RESULTS.md's drift section, from files in the notebook's own formats (made by the library's
    sweep and crossing functions with a stand-in evaluation whose success falls with depth drift)."""
    import pandas as pd

    from geoprop_fk.evaluation.drift_study import (
        ROTATIONS_DEG,
        TRANSLATIONS_CM,
        drift_grid,
        first_drift_below,
        sweep_drifts,
    )

    def evaluate(policy, env, task, n, drift, **kw):  # noqa: ANN001, ANN003, ANN202
        depth_cm = 100 * drift.to_dict()["translation_m"][2]
        return _FakeEvaluation(round(20 - 4 * depth_cm), n)

    drift_dir = tmp_path / "drift"
    drift_dir.mkdir()
    grid = drift_grid(TRANSLATIONS_CM, ROTATIONS_DEG)
    geoprop = sweep_drifts(object(), "tabletop", "press_button", grid, 50, "GeoProp", evaluate=evaluate)
    baseline = sweep_drifts(object(), "tabletop", "press_button", grid[:1], 50, "Vanilla", evaluate=evaluate)
    baseline["successes"], baseline["success"] = 15, 0.3
    sweep = pd.concat([geoprop, baseline])
    sweep.insert(0, "task", "press_button")
    sweep.to_csv(drift_dir / "drift_sweep.csv", index=False)
    compared = [p for p in grid if p.axis in ("z (depth)", "pitch")]
    augmented = sweep_drifts(
        object(),
        "tabletop",
        "press_button",
        compared,
        50,
        "GeoProp + drift aug",
        evaluate=lambda *a, **k: _FakeEvaluation(20, 50),
    )
    augmented.insert(0, "task", "press_button")
    augmented.to_csv(drift_dir / "drift_augmentation.csv", index=False)
    crossing = first_drift_below(sweep, 0.3)
    summary = {
        "mode": "full",
        "tasks": ["press_button"],
        "episodes_per_point": 50,
        "baselines_unaffected": {"press_button/Vanilla": True},
        "study_policy_match": {"press_button/GeoProp": False, "press_button/Vanilla": True},
        "baselines": {"press_button": {"Vanilla": [0.3, 0.2, 0.4]}},
        "crossings": {"press_button": crossing.to_dict(orient="records")},
        "augmentation_drift_cm_deg": [2.5, 1.5],
        "recovery": {},
        "wall_s": 600.0,
        "pixel_shift_224": {"translation x 2.5 cm": [5.7], "rotation pitch 1.5 deg": [6.3]},
    }
    (drift_dir / "drift_summary.json").write_text(json.dumps(summary, default=float))
    scale = sp.MINI
    cells = sp.plan(scale, ("main",), ("sweep-into",))
    report = tmp_path / "R.md"
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status, drift_dir=drift_dir)
    text = report.read_text()
    assert "## Drift robustness" in text and "--tasks press_button" in text
    assert "| z (depth) | 20/50 | 18/50 | 16/50 | 14/50 | 10/50 | 0/50 |" in text
    assert "| pitch | 20/50 | 20/50 | 20/50 | 20/50 | 20/50 |" in text
    # 14/50 = 28% at 1.5 cm is the first point below Vanilla's 30%; the other axes never fall below
    assert "translation: z (depth) at 1.5 cm, x never, y never" in text
    assert "rotation: roll never, pitch never, yaw never" in text
    assert "Vanilla 30% [20, 40]. Their successes were the same at both points." in text
    # a rebuilt policy that is not the one the main table evaluated is named (and only that one)
    assert "Not the policies the study's main table evaluated: GeoProp (rebuilt" in text
    augmented_part = text.split("GeoProp trained with random drifts up to 2.5 cm and 1.5 deg:")[1]
    assert "| z (depth) | 20/50 | 20/50 | 20/50 | 20/50 | 20/50 | 20/50 |" in augmented_part
    # the shared zero drift counts once: 5 depth + 4 pitch drifts + 0; plain 18+16+14+10+0 + 4 x 20 + 20
    assert "Over these 10 distinct drifts: 200/500 successes with the augmentation, 158/500 without." in text
    # the pixel shifts are the tabletop camera's: said once, not under every task
    assert text.count("224 x 224 render of the tabletop's front camera") == 1
    assert "translation x 2.5 cm 5.7 px, rotation pitch 1.5 deg 6.3 px" in text
    # a quick-mode summary is not the study's evidence: no section
    (drift_dir / "drift_summary.json").write_text(json.dumps({**summary, "mode": "quick"}, default=float))
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status, drift_dir=drift_dir)
    assert "## Drift robustness" not in report.read_text()


# ---------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_quick_study_end_to_end_resumes_skips_and_refuses(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from geoprop_fk.training import train

    scale = sp.QUICK
    out = tmp_path / "study"
    results = tmp_path / "results"  # as the miniature's tracked folder: apart from the outputs
    cells = sp.plan(scale, ("main", "curve"))
    # an interrupted cell: its run trained half way and checkpointed, no result
    first = cells[0]
    settings = sp.run_settings(scale, first)
    study.check_settings(out / first.run, settings, first)
    dataset = study.ensure_demos(scale, out, first.task, first.env)
    cfg = study.train_config(scale, first, out, dataset, settings)
    train(replace(cfg, stop_after_steps=scale.steps // 2))
    assert study.checkpoint_step(cfg) == scale.steps // 2
    assert not (results / first.result_path).exists()

    args = ["--quick", "--tables", "main", "curve", "--out", str(out), "--results", str(results)]
    assert study.main(args) == 0
    log = capsys.readouterr().out
    for cell in cells:
        assert (results / cell.result_path).is_file() and not (out / cell.result_path).exists(), cell.key
    sessions = [json.loads(x) for x in (out / first.run / "sessions.jsonl").read_text().splitlines()]
    assert [(s["from_step"], s["to_step"]) for s in sessions] == [(scale.steps // 2, scale.steps)]  # resumed
    curve_sessions = (out / "sweep-into" / "geoprop-curve" / "sessions.jsonl").read_text().splitlines()
    assert [json.loads(s)["to_step"] for s in curve_sessions] == [scale.curve_base * m for m in (1, 2, 4)]
    report = (out / "RESULTS_quick.md").read_text()
    for cell in cells:
        result = json.loads((results / cell.result_path).read_text())
        assert result["settings"] == sp.run_settings(scale, cell) and result["git"]["commit"]
        assert result["cpu"] == study.cpu_model() and result["cpu"]  # rebuilt weights can differ by CPU type
        assert result["eval_seeds"] == [sp.EVAL_SEED_START, sp.EVAL_SEED_START + scale.episodes - 1]
        lo, hi = result["interval"]
        assert f"{100 * result['success_rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]" in report
    assert "## Missing cells (0)" in report and len(re.findall(r"^\[\d+/\d+\] ", log, re.M)) == len(cells)

    # rerun: every cell complete, nothing trains or evaluates
    assert study.main(args) == 0
    log = capsys.readouterr().out
    assert log.count("skipped") == len(cells)
    assert len((out / first.run / "sessions.jsonl").read_text().splitlines()) == 1

    # a fresh checkout: the outputs (demos, checkpoints) are gone, the result files are enough
    shutil.rmtree(out)
    assert study.main(args) == 0
    assert capsys.readouterr().out.count("skipped") == len(cells) and not (out / first.task / "demos.zarr").exists()
    # ... and --policies rebuilds the evaluated policies bit for bit (for the drift notebook), evaluating nothing
    assert study.main([*args, "--policies"]) == 0
    log = capsys.readouterr().out
    rebuilt = [c for c in sp.unique_results(cells) if c.multiple is None]
    assert log.count("(identical to ") == len(rebuilt) > 0, log
    assert all((out / c.run / "train" / "policy" / "config.json").is_file() for c in rebuilt)
    assert not any((out / c.run / "eval.json").exists() for c in rebuilt)

    # a changed setting is refused, never mixed into the table
    assert study.main([*args, "--episodes", "3"]) == 2
    log = capsys.readouterr().out
    assert log.count("REFUSED") == len(cells)
    report = (out / "RESULTS_quick.md").read_text()
    assert f"## Refused cells ({len(cells)}" in report and "eval.episodes: saved 2, now 3" in report
