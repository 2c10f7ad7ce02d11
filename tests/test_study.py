"""benchmarks/study.py: the cell plan of every scale, resumable cells, refused settings, the report."""

from __future__ import annotations

import json
import re
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import study  # noqa: E402
import study_plan as sp  # noqa: E402
import study_report  # noqa: E402

from geoprop_fk.evaluation.stats import wilson_interval  # noqa: E402


def fake_result(
    scale: sp.Scale, cell: sp.Cell, out: Path, k: int, n: int, first: int = 0, **settings_change: object
) -> dict:
    """A result file as run_cell writes it (without training): episodes ``first .. first + k - 1``
    succeed; settings optionally changed."""
    settings = sp.run_settings(scale, cell)
    for key, value in settings_change.items():
        section, name = key.split("__")
        settings[section][name] = value
    lo, hi = wilson_interval(k, n)
    result = {
        "cell": cell.key,
        "seed": cell.seed,
        "success": k,
        "n": n,
        "success_rate": k / n,
        "interval": [lo, hi],
        "episode_success": [first <= e < first + k for e in range(n)],
        "train_wall_s": 60.0,
        "eval_wall_s": 30.0,
        "steps": cell.steps,
        "samples_per_s": 50.0,
        "loss_curve": {"step": [1, 2], "loss": [1.0, 0.5], "val_step": [2], "val_loss": [0.6]},
        "git": {"commit": "abcdef0123", "dirty": False},
        "settings": settings,
    }
    study.atomic_write_json(out / cell.result_path, result)
    return result


# ---------------------------------------------------------------------------- the plan
def test_cpu_plan_runs_the_main_table_seed_by_seed_and_shares_runs() -> None:
    cells = sp.plan(sp.MINI)
    keys = [c.key for c in cells]
    assert len(set(keys)) == len(keys)
    first_task = sp.MINI.main_tasks[0]
    s1, s2 = sp.MINI.seeds[:2]
    assert keys[:6] == [f"main/{first_task}/{v}#s{s1}" for v in sp.MAIN_VARIANTS] + [
        f"main/{first_task}/{v}#s{s2}" for v in sp.MAIN_VARIANTS
    ]
    assert 0 not in sp.MINI.seeds  # seed 0 is the pilot's: its runs chose the settings
    main = [c for c in cells if c.table == "main"]
    assert len(main) == 3 * len(sp.MINI.seeds) * (len(sp.MINI.main_tasks) + len(sp.MINI.main_extra_tasks))
    assert len(sp.MINI.seeds) >= 3 and {c.seed for c in main} == set(sp.MINI.seeds)
    tables = [c.table for c in cells]
    first = {t: tables.index(t) for t in sp.TABLES}
    assert first["main"] < first["curve"] < first["ablation"]
    # every variant of a (task, seed) trains on the same demonstrations; seeds on their own
    assert len({sp.run_settings(sp.MINI, c)["demos"]["seed"] for c in main if c.task == first_task}) == len(
        sp.MINI.seeds
    )
    by_run = {}
    for c in main:
        by_run.setdefault((c.task, c.seed), set()).add(json.dumps(sp.run_settings(sp.MINI, c)["demos"]))
    assert all(len(v) == 1 for v in by_run.values())
    # the ablation's GeoProp is the main table's run; so is the curve's point at the main step count
    task = sp.MINI.ablation_tasks[0]
    main_geoprop = next(c for c in cells if c.key == f"main/{task}/geoprop#s{s1}")
    abl_geoprop = next(c for c in cells if c.key == f"ablation/{task}/geoprop#s{s1}")
    assert abl_geoprop.result_path == main_geoprop.result_path
    curve = [c for c in cells if c.table == "curve" and c.variant == "geoprop" and c.seed == sp.MINI.curve_seeds[0]]
    assert [c.steps for c in curve] == list(sp.MINI.curve_steps) and sp.MINI.steps in sp.MINI.curve_steps
    shared = [c for c in curve if c.steps == sp.MINI.steps]
    curve_task = sp.MINI.curve_tasks[0]
    curve_main = f"main/{curve_task}/geoprop#s{sp.MINI.curve_seeds[0]}"
    assert shared[0].result_path == next(c for c in cells if c.key == curve_main).result_path
    assert len({c.run for c in curve}) == len(curve)  # every other point is a run of its own
    assert {sp.run_settings(sp.MINI, c)["train"]["steps"] for c in curve} == set(sp.MINI.curve_steps)
    assert {c.variant for c in cells if c.table == "ablation"} == set(sp.ABLATION_VARIANTS)
    # the grounding grid has at least the paper's density (14 cells at 224 px: >= 11 asked)
    assert sp.MINI.tabletop.cells_across_crop >= 11 and sp.MINI.metaworld.cells_across_crop >= 11
    pcfg = sp.policy_config(sp.MINI, main_geoprop)
    assert pcfg.sampling_stride == sp.MINI.env(main_geoprop.env).sampling_stride
    assert pcfg.prediction_type == sp.MINI.prediction_type and pcfg.lookahead_steps == sp.MINI.lookahead_steps


def test_tables_and_tasks_select_cells_and_bad_names_are_refused() -> None:
    cells = sp.plan(sp.MINI, ("main",), ("push-wall",))
    assert [c.key for c in cells[:3]] == [f"main/push-wall/{v}#s{sp.MINI.seeds[0]}" for v in sp.MAIN_VARIANTS]
    assert {c.task for c in cells} == {"push-wall"} and len(cells) == 3 * len(sp.MINI.seeds)
    with pytest.raises(sp.StudyError, match="unknown tables"):
        sp.plan(sp.MINI, ("mian",))
    with pytest.raises(sp.StudyError, match="push_wall"):
        sp.plan(sp.MINI, ("main",), ("push_wall",))
    s1, s3 = sp.MINI.seeds[0], sp.MINI.seeds[-1]
    one_seed = sp.plan(sp.MINI, ("main",), ("push-wall",), (s3,))
    assert [c.key for c in one_seed] == [c.key for c in cells if c.seed == s3] and len(one_seed) == 3
    assert {c.seed for c in sp.plan(sp.MINI, ("main",), ("push-wall",), (s1, s3))} == {s1, s3}
    with pytest.raises(sp.StudyError, match=r"seeds \[99\] are not in the selected tables"):
        sp.plan(sp.MINI, ("main",), ("push-wall",), (99,))
    ladder = ("geoprop_base", "vanilla_matched")
    reduced = sp.plan(sp.MINI, ("ablation",), ("press_button",), None, ladder)
    assert [c.variant for c in reduced] == list(ladder) * len(sp.MINI.ablation_seeds)
    assert [c.seed for c in reduced[:2]] == [sp.MINI.ablation_seeds[0]] * 2  # still seed by seed
    with pytest.raises(sp.StudyError, match=r"variants \['heatmapp'\] are not in the selected tables"):
        sp.plan(sp.MINI, ("ablation",), ("press_button",), None, ("heatmapp",))
    first = sp.MINI.curve_steps[0]
    points = sp.plan(sp.MINI, ("curve",), ("press_button",), None, None, (first,))
    assert [c.steps for c in points] == [first] * 3 and {c.variant for c in points} == set(sp.MAIN_VARIANTS)
    with pytest.raises(sp.StudyError, match=r"step counts \[7\] are not in the selected tables"):
        sp.plan(sp.MINI, ("curve",), ("press_button",), None, None, (7,))


def test_cli_refuses_bad_tasks_and_seeds_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert study.main(["--tables", "main", "--tasks", "push_wall", "--list"]) == 2
    assert capsys.readouterr().err.strip().startswith("study: unknown task 'push_wall'")
    assert study.main(["--tables", "main", "--tasks", "push-wall", "--seeds", "99", "--list"]) == 2
    assert "study: seeds [99] are not in the selected tables" in capsys.readouterr().err
    assert study.main(["--tables", "main", "--tasks", "push-wall", "--seeds", "2", "--list"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"main/push-wall/{v}#s2 -> push-wall/{v}-s2/result.json" for v in sp.MAIN_VARIANTS
    ]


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
    cell = sp.Cell("ablation", "sweep-into", "vanilla_matched", "resnet18", 0, "x", sp.QUICK.steps)
    assert sp.policy_config(sp.QUICK, cell, m["state_hidden"]).state_hidden == m["state_hidden"]
    assert sp.parameter_count(sp.QUICK, cell, m["state_hidden"]) == m["params"]
    assert sp.run_settings(sp.QUICK, cell)["policy"]["state_hidden"] == m["state_hidden"]


# ---------------------------------------------------------------------------- bookkeeping
def test_report_lists_missing_cells_numbers_and_paired_differences(tmp_path: Path) -> None:
    scale = replace(sp.MINI, main_tasks=("sweep-into", "push-wall", "press_button"))
    cells = sp.plan(scale, ("main",), ("sweep-into", "push-wall", "press_button"))
    report = tmp_path / "R.md"
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status)
    text = report.read_text()
    assert f"## Missing cells ({len(cells)})" in text
    for cell in cells:
        assert cell.key in text
    # sweep-into: GeoProp 20/50 on every seed (episodes 0-19), Vanilla 10/50 (episodes 0-9), No-Proprio 5/50
    for cell in cells:
        k = {
            "sweep-into": {"geoprop": 20, "vanilla": 10, "no_proprio": 5},
            "push-wall": {"geoprop": 3, "vanilla": 2, "no_proprio": 1},
        }
        if cell.task in k:
            fake_result(scale, cell, tmp_path, k[cell.task][cell.variant], 50)
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status)
    text = report.read_text()
    lo, hi = wilson_interval(60, 150)
    assert f"| sweep-into | 40 [{100 * lo:.0f}, {100 * hi:.0f}] / 98 |" in text  # pooled seeds beside the paper's 98
    assert "GeoProp 20, 20, 20; Vanilla 10, 10, 10; No-Proprio 5, 5, 5 | 3 x 50" in text
    # the paired difference: +20 pp; every seed has the same 10 extra successes, so the bootstrap varies
    # only the episodes
    rows = [line for line in text.splitlines() if line.startswith("| sweep-into | off the floor (40%)")]
    assert len(rows) == 1 and "+20.0 [" in rows[0] and "+30.0 [" in rows[0]
    # push-wall: every variant below 15%: floor, in no pooled estimate
    assert "| push-wall | floor (6%)" in text and "Floor (every variant below 15%; in no mean): push-wall." in text
    assert "Pooled over the 1 tasks off the floor (sweep-into)" in text
    assert "press_button | incomplete" in text
    assert "Reading (written by hand" not in text  # no reading written yet
    (tmp_path / study_report.READING_FILE).write_text("GeoProp helps on sweep-into.\n")
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status)
    text = report.read_text()
    assert "Reading (written by hand after the runs" in text and "GeoProp helps on sweep-into." in text
    assert f"## Missing cells ({len(cells) - 18})" in text and "main/sweep-into/geoprop (" not in text
    assert (tmp_path / "study_main.png").is_file() and "![study_main](study_main.png)" in text
    assert (
        tmp_path / "study_loss_sweep-into.png"
    ).is_file() and "![loss sweep-into](study_loss_sweep-into.png)" in text
    # a learning curve's rows are its step counts
    curve = sp.plan(scale, ("curve",), ("sweep-into",))
    for cell in curve:
        fake_result(scale, cell, tmp_path, 5, 50)
    study_report.write_report(scale, cells + curve, tmp_path, report, "cmd", study.result_status)
    curve_section = report.read_text().split("## Learning curve")[1].split("\n## ")[0]
    assert all(f"sweep-into ({n} steps)" in curve_section for n in scale.curve_steps)


def test_ablation_report_pairs_each_variant_with_full_and_vanilla(tmp_path: Path) -> None:
    scale = sp.MINI
    main = sp.plan(scale, ("main",), ("press_button",))
    ablation = sp.plan(scale, ("ablation",), ("press_button",), None, ("geoprop_base", "geoprop"))
    k = {"geoprop": 30, "vanilla": 10, "no_proprio": 20, "geoprop_base": 25}
    base_done = [c for c in ablation if c.variant == "geoprop_base" and c.seed != 3]  # Full: the main table's run
    for cell in main + base_done:
        fake_result(scale, cell, tmp_path, k[cell.variant], 50)
    report = tmp_path / "R.md"
    study_report.write_report(scale, main + ablation, tmp_path, report, "cmd", study.result_status)
    section = report.read_text().split("## Ablation")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| press_button | Base")]
    # episodes 0..k-1 succeed on every seed: Base - Full = 25 - 30 of 50, Base - Vanilla = 25 - 10 of 50
    assert len(rows) == 1 and "| 1, 2 |" in rows[0], rows
    assert "-10.0 [" in rows[0] and "+30.0 [" in rows[0]
    assert not [line for line in section.splitlines() if line.startswith("| press_button | GeoProp (Full) |")]
    (tmp_path / study_report.READING_FILES["ablation"]).write_text("Base beats Full on seed 1.\n")
    study_report.write_report(scale, main + ablation, tmp_path, report, "cmd", study.result_status)
    section = report.read_text().split("## Ablation")[1].split("\n## ")[0]
    assert "Reading (written by hand after the runs" in section and "Base beats Full on seed 1." in section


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


def _fake_evaluation(successes: int, n: int) -> object:
    """An evaluation result with ``successes`` of ``n`` episodes (seeds from 10000)."""
    from geoprop_fk.evaluation import EpisodeResult, EvaluationResult

    episodes = [EpisodeResult(seed=10000 + i, success=i < successes, steps=10) for i in range(n)]
    return EvaluationResult("tabletop", "press_button", "geoprop", episodes, 1, 1.0, 10)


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
        return _fake_evaluation(round(20 - 4 * depth_cm), n)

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
        evaluate=lambda *a, **k: _fake_evaluation(20, 50),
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
    assert "Reading (written by hand" not in text
    (drift_dir / "READING.md").write_text("Depth drift hurts first.\n")
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status, drift_dir=drift_dir)
    drift_section = report.read_text().split("## Drift robustness")[1].split("\n## ")[0]
    assert "Reading (written by hand after the runs" in drift_section and "Depth drift hurts first." in drift_section
    # a quick-mode summary is not the study's evidence: no section
    (drift_dir / "drift_summary.json").write_text(json.dumps({**summary, "mode": "quick"}, default=float))
    study_report.write_report(scale, cells, tmp_path, report, "cmd", study.result_status, drift_dir=drift_dir)
    assert "## Drift robustness" not in report.read_text()


def test_drift_section_of_a_sweep_in_cells_gives_each_point_its_cells_and_paired_difference(tmp_path: Path) -> None:
    """A sweep sized in feature cells (drift_grid_in_cells, as the notebook makes it): each entry is
    the drift, its measured cells and successes with the paired difference from nominal; the
    crossing with the baseline comes with its paired interval."""
    import pandas as pd

    from geoprop_fk.assets import CALIB_DIR
    from geoprop_fk.camera import Camera
    from geoprop_fk.evaluation.drift_study import (
        DriftPoint,
        crossings_with_intervals,
        drift_grid_in_cells,
        first_drift_below,
        paired_drift_differences,
        projection_shift,
        sweep_drifts,
    )

    camera = Camera.from_file(CALIB_DIR / "panda_front.json")
    ee = np.array([0.45, 0.0, 0.25]) + np.random.default_rng(0).uniform(-0.1, 0.1, (30, 3))
    grid = drift_grid_in_cells(camera, ee, 8.0, (0.5, 1.0, 2.0, 3.0))

    def evaluate(policy, env, task, n, drift, **kw):  # noqa: ANN001, ANN003, ANN202
        depth_cm = 100 * drift.to_dict()["translation_m"][2]
        return _fake_evaluation(max(0, round(40 - 2 * depth_cm)), n)

    geoprop = sweep_drifts(object(), "tabletop", "press_button", grid, 50, "GeoProp", evaluate=evaluate)
    baseline = sweep_drifts(object(), "tabletop", "press_button", grid[:1], 50, "Vanilla", evaluate=evaluate)
    baseline["successes"], baseline["success"], baseline["outcomes"] = 30, 0.6, "S" * 30 + "F" * 20
    sweep = pd.concat([geoprop, baseline], ignore_index=True)
    sweep["px"] = [
        float(np.median(projection_shift(camera, ee, DriftPoint(r.kind, r.axis, r.magnitude))))
        for r in sweep.itertuples()
    ]
    sweep["cells"] = sweep["px"] / 8.0
    sweep.insert(0, "task", "press_button")
    drift_dir = tmp_path / "drift"
    drift_dir.mkdir()
    sweep.to_csv(drift_dir / "drift_sweep.csv", index=False)
    own = paired_drift_differences(sweep, "GeoProp")
    own.insert(0, "task", "press_button")
    own.to_csv(drift_dir / "drift_differences.csv", index=False)
    paired = crossings_with_intervals(paired_drift_differences(sweep, "GeoProp", reference="Vanilla"))
    summary = {
        "mode": "full",
        "tasks": ["press_button"],
        "episodes_per_point": 50,
        "training_seed": 1,
        "drift_cells": [0.5, 1.0, 2.0, 3.0],
        "baselines_unaffected": {"press_button/Vanilla": True},
        "baselines": {"press_button": {"Vanilla": [0.6, 0.46, 0.72]}},
        "crossings": {"press_button": first_drift_below(sweep, 0.6).to_dict(orient="records")},
        "paired_crossings": {"press_button": paired.to_dict(orient="records")},
        "augmentation_drift_cm_deg": [2.5, 1.5],
        "recovery": {},
        "wall_s": 60.0,
    }
    (drift_dir / "drift_summary.json").write_text(json.dumps(summary, default=float))
    report = tmp_path / "R.md"
    cells = sp.plan(sp.MINI, ("main",), ("sweep-into",))
    study_report.write_report(sp.MINI, cells, tmp_path, report, "cmd", study.result_status, drift_dir=drift_dir)
    text = report.read_text()
    assert "training seed 1" in text and "median of 0.5, 1, 2, 3 cells" in text
    assert "drift_notebook.py --tasks press_button --seed 1`" in text
    depth = sweep[(sweep["policy"] == "GeoProp") & (sweep["axis"] == "z (depth)")].sort_values("magnitude")
    d = own[own["axis"] == "z (depth)"].sort_values("magnitude")
    entries = ["40/50"] + [
        f"{m:g} cm ({c:.1f} cells): {k}/50, {100 * x:+.0f} [{100 * lo:+.0f}, {100 * hi:+.0f}]"
        for m, c, k, x, lo, hi in zip(
            depth["magnitude"][1:],
            depth["cells"][1:],
            depth["successes"][1:],
            d["diff"][1:],
            d["diff_lo"][1:],
            d["diff_hi"][1:],
            strict=True,
        )
    ]
    assert "| z (depth) | " + " | ".join(entries) + " |" in text
    assert "| pitch | 40/50 | " in text  # the fake's success does not move with rotation
    # GeoProp 40/50 at nominal is above Vanilla's 30/50; depth drift takes it below, with its interval
    z = paired[paired["axis"] == "z (depth)"].iloc[0]
    assert f"z (depth) at {z['below']:g} cm ({100 * z['diff']:+.0f} [" in text
    assert "rotation: roll never, pitch never, yaw never" in text


# ---------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_quick_study_end_to_end_resumes_skips_and_refuses(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from geoprop_fk.training import train

    scale = sp.QUICK
    out = tmp_path / "study"
    results = tmp_path / "results"  # as the CPU study's tracked folder: apart from the outputs
    cells = sp.plan(scale, ("main", "curve"))
    runs = sp.unique_results(cells)
    assert len(runs) < len(cells)  # the curve's point at the main step count is the main run
    # an interrupted cell: its run trained half way and checkpointed, no result
    first = cells[0]
    settings = sp.run_settings(scale, first)
    study.check_settings(out / first.run, settings, first)
    dataset = study.ensure_demos(scale, out, first.task, first.env, first.seed)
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
    # every curve point is a run with its own full schedule
    for cell in (c for c in cells if c.table == "curve"):
        ckpt = torch.load(out / cell.run / "train" / "checkpoints" / "last.pt", map_location="cpu", weights_only=False)
        assert ckpt["step"] == ckpt["total_steps"] == cell.steps
    # seeds train on their own demonstrations, disjoint from the evaluation's configurations
    demo_files = sorted(p.name for p in (out / first.task).glob("demos_s*.zarr"))
    assert demo_files == [f"demos_s{s}.zarr" for s in scale.seeds]
    report = (out / "RESULTS_quick.md").read_text()
    for cell in cells:
        result = json.loads((results / cell.result_path).read_text())
        assert result["settings"] == sp.run_settings(scale, cell) and result["git"]["commit"]
        assert result["cpu"] == study.cpu_model() and result["cpu"]  # rebuilt weights can differ by CPU type
        assert result["eval_seeds"] == [sp.EVAL_SEED_START, sp.EVAL_SEED_START + scale.episodes - 1]
        assert len(result["episode_success"]) == scale.episodes and sum(result["episode_success"]) == result["success"]
        curve = result["loss_curve"]
        assert curve["step"][-1] == cell.steps and len(curve["loss"]) == len(curve["step"]) and curve["val_loss"]
        assert min(result["demo_seeds"]) == sp.demo_seed(scale, cell.seed)
        lo, hi = result["interval"]
        assert f"{100 * result['success_rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]" in report
        evaluation = json.loads((results / cell.eval_path).read_text())
        assert all(e["initial_config"] for e in evaluation["episodes"])
    assert "## Missing cells (0)" in report and len(re.findall(r"^\[\d+/\d+\] ", log, re.M)) == len(runs)

    # an evaluation that starts where a demonstration did is refused (checked on the positions)
    from geoprop_fk.data import EpisodeStore
    from geoprop_fk.evaluation import EvaluationResult
    from geoprop_fk.exceptions import GeoPropError
    from geoprop_fk.experiment import check_held_out
    from geoprop_fk.sim.collect import collect_demos

    evaluation = EvaluationResult.from_json(results / first.eval_path)
    replay = collect_demos(
        first.env, first.task, 1, tmp_path / "replay.zarr", image_size=(48, 48), seed=sp.EVAL_SEED_START, progress=False
    )
    # the scripted demo of seed 10000 may fail and be replaced by the next seed: name the one recorded
    (replayed,) = (int(s) for s in EpisodeStore(replay.path).episode_seeds)
    expected = rf"1 evaluation episodes start where a demonstration did \(demo seed {replayed} = eval seed {replayed}\)"
    with pytest.raises(GeoPropError, match=expected):
        check_held_out(replay.path, evaluation, first.key)

    # rerun: every cell complete, nothing trains or evaluates
    assert study.main(args) == 0
    log = capsys.readouterr().out
    assert log.count("skipped") == len(runs)
    assert len((out / first.run / "sessions.jsonl").read_text().splitlines()) == 1

    # a fresh checkout: the outputs (demos, checkpoints) are gone, the result files are enough
    shutil.rmtree(out)
    assert study.main(args) == 0
    assert capsys.readouterr().out.count("skipped") == len(runs) and not (out / first.task).exists()
    # ... and --policies rebuilds the evaluated policies bit for bit (for the drift notebook), evaluating nothing
    main_cells = [c for c in cells if c.table == "main"]
    assert study.main([*args[:3], *args[4:], "--policies"]) == 0
    log = capsys.readouterr().out
    assert log.count("(identical to ") == len(main_cells) > 0, log
    assert all((out / c.run / "train" / "policy" / "config.json").is_file() for c in main_cells)
    assert not any((out / c.run / "eval.json").exists() for c in main_cells)

    # a changed setting is refused, never mixed into the table
    assert study.main([*args, "--episodes", "3"]) == 2
    log = capsys.readouterr().out
    assert log.count("REFUSED") == len(runs)
    report = (out / "RESULTS_quick.md").read_text()
    assert f"## Refused cells ({len(cells)}" in report and "eval.episodes: saved 2, now 3" in report


@pytest.mark.slow
def test_the_paper_path_runs_on_the_cpu_at_a_tiny_size(tmp_path: Path) -> None:
    """``--paper``'s path (the paper preset's ResNet-18 and UNet, bf16 autocast, an epoch schedule,
    DataLoader workers) end to end at 48 px on two demonstrations: what a GPU run takes unchanged."""
    tiny = replace(
        sp.PAPER,
        tabletop=sp.EnvSettings(48, 40, "front", max_steps=4),
        backbones=("resnet18",),
        demos=2,
        episodes=1,
        seeds=(0,),
        epochs=1,
        main_tasks=("press_button",),
        main_extra_tasks=(),
    )
    cell = sp.plan(tiny, ("main",))[0]
    result = study.run_cell(tiny, cell, tmp_path / "out", tmp_path / "results", 1, "test")
    assert result["settings"]["train"] == {"epochs": 1, "batch_size": 64, "lr": 1e-4, "precision": "bf16", "seed": 0}
    policy = result["settings"]["policy"]
    assert (policy["backbone_width"], policy["down_dims"], policy["num_inference_steps"]) == (64, [256, 512, 1024], 100)
    cfg = study.train_config(tiny, cell, tmp_path / "out", tmp_path / "demos.zarr", result["settings"])
    assert cfg.num_workers == sp.PAPER.num_workers > 0
    assert result["n"] == 1 and result["loss_curve"]["loss"]


def test_pilot_records_each_cell_and_writes_its_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """study_pilot.py (run_cell replaced by a fake result): one JSON line per (task, variant) with
    the options given, and PILOT.md with those lines, the geometry rows and the hand-written choice."""
    import study_pilot

    calls = []

    def fake_run_cell(scale: sp.Scale, cell: sp.Cell, out: Path, results: Path, n_envs: int, command: str) -> dict:
        calls.append((cell.task, cell.variant, scale.steps, scale.metaworld.sampling_stride))
        result = {**fake_result(scale, cell, results, 3 if cell.variant == "geoprop" else 1, 10), "load_avg": [1.5]}
        study.atomic_write_json(results / cell.result_path, result)
        return result

    monkeypatch.setattr(study_pilot.study, "run_cell", fake_run_cell)
    log, geometry, decision = tmp_path / "pilot.jsonl", tmp_path / "geometry.json", tmp_path / "decision.md"
    args = ["--name", "t1", "--steps", "1600", "--stride", "8", "--tasks", "press_button", "sweep-into"]
    args += ["--episodes", "10", "--out", str(tmp_path / "out"), "--log", str(log)]
    assert study_pilot.main(args) == 0
    assert calls == [(t, v, 1600, 8) for t in ("press_button", "sweep-into") for v in ("geoprop", "vanilla")]
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert [(r["task"], r["variant"], r["success"], r["n"]) for r in rows] == [
        ("press_button", "geoprop", 3, 10),
        ("press_button", "vanilla", 1, 10),
        ("sweep-into", "geoprop", 3, 10),
        ("sweep-into", "vanilla", 1, 10),
    ]
    assert rows[0]["changes"]["steps"] == 1600 and rows[0]["changes"]["stride"] == 8
    assert study_pilot.main(args) == 0 and len(calls) == 4  # complete cells are reported again, not rerun
    geometry.write_text(
        json.dumps(
            [
                {
                    "task": "press_button",
                    "image": 64,
                    "crop": 56,
                    "key": "ee_pos",
                    "stride": 4,
                    "cells": 14,
                    "lookahead_cells": {"8:2": [0.91, 0.8, 1.0]},
                    "path_cells": 9.0,
                }
            ]
        )
    )
    decision.write_text("### The choice\n\n1600 steps.")
    report = tmp_path / "PILOT.md"
    extra = ["--geometry", str(geometry), "--decision", str(decision), "--report", str(report)]
    assert study_pilot.main(["--log", str(log), *extra]) == 0
    text = report.read_text()
    assert "| t1 | press_button | geoprop | 3/10 (30%) | 1600 |" in text and text.count("| t1 |") == 8
    assert "| press_button | 64/56 | ee_pos | 4 | 14 | 0.91 [0.80, 1.00] | 9 |" in text
    assert text.rstrip().endswith("1600 steps.")


def test_results_md_is_what_the_report_writes_from_the_tracked_result_files(tmp_path: Path) -> None:
    """RESULTS.md comes back unchanged (its header's date and figure folders aside) from the
    tracked result files: a code change that makes the report refuse or drop the cells that ran
    (a policy setting added since, say) fails here instead of emptying the tables at the next
    ``benchmarks/study.py --report``."""
    results = BENCH / "results"
    path = study_report.write_report(
        sp.MINI,
        sp.plan(sp.MINI),
        results / "study" / "mini",
        tmp_path / "RESULTS.md",
        "benchmarks/study.py --report",
        study.result_status,
        drift_dir=results / "drift",
        pilot=results / "pilot" / "PILOT.md",
    )

    def body(text: str) -> list[str]:
        """The lines after the "Written by ... on <date>" header, figure links by file name."""
        lines = [line for line in text.splitlines()[3:] if not line.startswith("Run the study")]
        lines = [line.replace(f"{BENCH.parent}/", "") for line in lines]  # paths outside the report's folder
        return [re.sub(r"\]\((?:[^)]*/)?([^/)]+\.png)\)", r"](\1)", line) for line in lines]

    written = path.read_text()
    assert "## Refused cells (0" in written
    assert body(written) == body((BENCH.parent / "RESULTS.md").read_text())


def test_the_drift_report_has_the_online_calibration_table_when_the_run_kept_it() -> None:
    import drift_report

    row = {"drift mode": "camera", "online calibration": "marker", "success": 0.5, "lo": 0.36, "hi": 0.64}
    rows = [
        {**row, "final calibration error mm": 0.8, "final calibration error deg": 0.05, "uncorrected error mm": 20.0},
        {**row, "online calibration": "off", "final calibration error mm": None},
    ]
    lines = drift_report.online_calibration_lines({"move_cm_deg": 2.0, "rows": rows})
    assert "| camera | marker | 50% [36, 64] | 0.80, 0.050 | 20.0 |" in lines
    assert "| camera | off | 50% [36, 64] | - | - |" in lines
    assert drift_report.online_calibration_lines(None) == []
