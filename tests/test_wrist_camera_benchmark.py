"""benchmarks/wrist_camera.py at its quick size: four runs per seed (GeoProp and Vanilla, front and
front + wrist) on the same demonstrations, result files, a rerun that skips finished runs, and the
paired report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCH))

import wrist_camera  # noqa: E402


@pytest.mark.slow  # 4 tiny trainings and evaluations (~50 s on 2 cores)
def test_quick_run_pairs_the_camera_sets_on_the_same_episodes_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out, results = tmp_path / "out", tmp_path / "results"
    assert wrist_camera.main(["--quick", "--out", str(out), "--results", str(results), "--envs", "1"]) == 0
    runs = {p.parent.name: json.loads(p.read_text()) for p in results.glob("*/result.json")}
    assert sorted(runs) == sorted(f"{v}-{c}-s0" for v in ("geoprop", "vanilla") for c in ("front", "front+wrist"))
    assert len({tuple(r["eval_seeds"]) for r in runs.values()}) == 1  # every policy on the same episodes
    assert runs["geoprop-front+wrist-s0"]["cameras"] == ["front", "wrist"]
    assert runs["geoprop-front-s0"]["cameras"] == ["front"]
    policy = json.loads((out / "geoprop-front+wrist-s0" / "train" / "policy" / "config.json").read_text())
    assert policy["cameras"] == ["front", "wrist"]
    assert list(out.glob("demos_s*.zarr")) == [out / "demos_s0.zarr"]  # one dataset for the four runs
    printed = capsys.readouterr().out
    assert "Runs found: 4 of 4" in printed and "GeoProp (Full): front + wrist - front | 1 x 2" in printed
    # a rerun trains and evaluates nothing: every run's result file is there
    before = {name: r["finished_utc"] for name, r in runs.items()}
    assert wrist_camera.main(["--quick", "--out", str(out), "--results", str(results)]) == 0
    after = {p.parent.name: json.loads(p.read_text())["finished_utc"] for p in results.glob("*/result.json")}
    assert after == before
