"""examples/so101_lerobot.sh: SO-101 demos as a LeRobotDataset -> lerobot-train geoprop_diffusion ->
geoprop-fk evaluate (trained and fresh-weight reference), run end to end at a tiny size."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "examples" / "so101_lerobot.sh"
VENV = Path(sys.executable).parent.parent
TINY = ["--demos", "2", "--size", "48", "--steps", "3", "--batch", "4", "--episodes", "2", "--max-steps", "6"]
STEPS = ["collect", "train", "untrained", "eval_trained", "eval_untrained"]


def run_script(args: list[str], tmp_path: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "VENV": str(VENV), "HF_LEROBOT_HOME": str(tmp_path / "hf" / "lerobot")}
    env["HF_HOME"] = str(tmp_path / "hf" / "home")
    return subprocess.run(
        ["bash", str(SCRIPT), *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_script_refuses_unknown_arguments_and_an_existing_output(tmp_path: Path) -> None:
    bad = run_script(["--demo", "2"], tmp_path)
    assert bad.returncode == 2 and "unknown argument '--demo'" in bad.stderr
    (tmp_path / "taken").mkdir()
    taken = run_script(["--out", str(tmp_path / "taken")], tmp_path)
    assert taken.returncode == 1 and f"{tmp_path / 'taken'} exists" in taken.stderr


@pytest.mark.slow  # 3 subprocesses importing LeRobot + 2 short rollouts (~110 s on 2 shared cores)
@pytest.mark.parametrize("wrist", [False, True], ids=["front", "front+wrist"])
def test_so101_lerobot_script_runs_end_to_end(wrist: bool, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from safetensors.torch import load_file

    from geoprop_fk.sim.tabletop import TabletopEnv

    out = tmp_path / "run"
    proc = run_script(["--out", str(out), "--envs", "1", *TINY, *(["--wrist"] if wrist else [])], tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["steps"]) == STEPS
    assert all(step["wall_s"] > 0 and step["load_before"].count(",") == 2 for step in summary["steps"].values())
    assert summary["steps"]["train"]["command"].split()[1] == "--policy.type=geoprop_diffusion"
    from geoprop_fk.evaluation import wilson_interval

    for name in ("trained", "untrained"):
        result = summary[name]
        episodes = json.loads((out / f"eval_{name}.json").read_text())["episodes"]
        # the summary's counts are the per-episode outcomes of geoprop-fk evaluate's own file
        assert result["n_episodes"] == len(episodes) == 2
        assert result["successes"] == sum(e["success"] for e in episodes)
        assert result["wilson_95"] == pytest.approx(list(wilson_interval(result["successes"], 2)))
        assert all(e["steps"] <= 6 for e in episodes)  # --max-steps 6 reached the evaluation
    assert summary["trained"]["seeds"] == summary["untrained"]["seeds"]  # the same episodes
    # The dataset is LeRobot's, in its SO-101 units, with the SO-101 scene's cameras.
    meta = LeRobotDatasetMetadata("local/so101_press_button", root=out / "demos")
    assert meta.total_episodes == 2 and meta.features["observation.state"]["names"][0] == "shoulder_pan.pos"
    attrs = json.loads((out / "demos" / "meta" / "geoprop.json").read_text())["attrs"]
    assert attrs["robot"] == "so101" and sorted(attrs["cameras"]) == ["front", "side", *(["wrist"] if wrist else [])]
    scene = TabletopEnv("so101", "press_button", image_size=(48, 48), render_images=False).camera("front")
    assert np.allclose(attrs["cameras"]["front"]["T_cam_world"], scene.T_cam_world.double().numpy())
    # The reference has the trained policy's config and processors but other weights.
    trained = out / "train" / "checkpoints" / "last" / "pretrained_model"
    untrained = out / "untrained"
    config = json.loads((trained / "config.json").read_text())
    assert config["type"] == "geoprop_diffusion" and config["robot"] == "so101"
    assert config["cameras"] == (["front", "wrist"] if wrist else None)
    if wrist:  # the wrist camera is declared by its mount on the SO-101's gripper link, saved with the policy
        saved = json.loads((trained / "camera_wrist.json").read_text())
        assert saved["mount"]["link"] == "gripper_link" and saved["T_cam_world"] is None
    assert json.loads((untrained / "config.json").read_text())["state_names"] == config["state_names"]
    a, b = load_file(trained / "model.safetensors"), load_file(untrained / "model.safetensors")
    assert a.keys() == b.keys() and any(not (a[k] == b[k]).all() for k in a)
