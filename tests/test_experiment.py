"""The collect -> train -> evaluate steps that ``geoprop-fk demo`` and ``benchmarks/study.py``
share: demos reused only when they match, runs resumed or reused, the untrained twin."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from geoprop_fk.data import EpisodeStore
from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.experiment import ensure_demos, train_to_end, untrained_twin
from geoprop_fk.training import build_policy
from tests.test_training import SIZE, train_config


def test_demos_are_reused_only_when_they_match(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "demos.zarr"
    ensure_demos(path, "tabletop", "press_button", 1, SIZE, seed=3)
    made = path.stat().st_mtime_ns
    assert EpisodeStore(path).attrs["seed"] == 3
    capsys.readouterr()
    ensure_demos(path, "tabletop", "press_button", 1, SIZE, seed=3)
    assert "reusing 1 demos" in capsys.readouterr().out and path.stat().st_mtime_ns == made
    with pytest.raises(GeoPropError, match=r"holds 1 'press_button' demos at \[48, 48\] px from seed 3; wanted"):
        ensure_demos(path, "tabletop", "press_button", 1, SIZE, seed=4, refuse_other=True)
    ensure_demos(path, "tabletop", "press_button", 1, SIZE, seed=4)  # the demo job's way: collect again
    assert EpisodeStore(path).attrs["seed"] == 4


def test_a_run_is_resumed_reused_or_refused(tmp_path: Path) -> None:
    demos = ensure_demos(tmp_path / "demos.zarr", "tabletop", "press_button", 2, SIZE, seed=0)
    cfg = train_config(demos, tmp_path / "run", steps=4, val_episodes=0)
    first = train_to_end(replace(cfg, stop_after_steps=2))
    assert first is not None and first.steps == 2 and not first.finished
    resumed = train_to_end(cfg)
    assert resumed is not None and resumed.steps == 4 and resumed.finished
    assert train_to_end(cfg) is None  # finished: reused
    other = replace(cfg, lr=cfg.lr * 2)
    with pytest.raises(GeoPropError, match=r"is from other settings: lr: "):
        train_to_end(other, refuse_other=True)
    again = train_to_end(other)  # trained afresh over it
    assert again is not None and again.steps == 4


def test_the_untrained_twin_is_the_runs_start_and_leaves_the_random_state(tmp_path: Path) -> None:
    demos = ensure_demos(tmp_path / "demos.zarr", "tabletop", "press_button", 2, SIZE, seed=0)
    cfg = train_config(demos, tmp_path / "run", seed=7)
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    twin, _ = untrained_twin(cfg)
    assert torch.equal(torch.random.get_rng_state(), state) and not twin.training
    torch.manual_seed(cfg.seed)  # what train() does before building its policy
    start, _, _ = build_policy(cfg)
    for (name, a), b in zip(twin.state_dict().items(), start.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
