"""Policy evaluation: Wilson intervals, JSON results, rollouts over fixed seeds in parallel envs,
test-time camera drift (GeoProp sees it, camera-free encoders do not), CLI errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.evaluation import DriftSetting, EpisodeResult, EvaluationResult, evaluate_policy, wilson_interval
from geoprop_fk.evaluation.drift import parse_triple
from geoprop_fk.exceptions import GeoPropError

TASK = "press_button"


# ---------------------------------------------------------------- statistics
@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [  # scipy.stats.binomtest(k, n).proportion_ci(method="wilson") (= statsmodels' proportion_confint)
        (12, 50, 0.142973913970, 0.374126837579),
        (5, 10, 0.236593090513, 0.763406909487),
        (3, 7, 0.158219855251, 0.749541635472),
        (0, 10, 0.0, 0.277532799863),
        (10, 10, 0.722467200137, 1.0),
        (1, 1, 0.206549314377, 1.0),
    ],
)
def test_wilson_interval_matches_reference(k: int, n: int, low: float, high: float) -> None:
    assert wilson_interval(k, n) == pytest.approx((low, high), abs=1e-9)


@pytest.mark.parametrize("n", [1, 7, 50, 400])
def test_wilson_interval_properties(n: int) -> None:
    for k in range(n + 1):
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
        mirror = wilson_interval(n - k, n)
        assert (lo, hi) == pytest.approx((1 - mirror[1], 1 - mirror[0]), abs=1e-12)
        lo90, hi90 = wilson_interval(k, n, confidence=0.9)
        assert lo <= lo90 + 1e-15 and hi90 <= hi + 1e-15  # a lower confidence gives a narrower interval
    assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


@pytest.mark.parametrize(("k", "n"), [(0, 0), (3, 2), (-1, 5)])
def test_wilson_interval_rejects_bad_counts(k: int, n: int) -> None:
    with pytest.raises(GeoPropError, match=str(n)):
        wilson_interval(k, n)


def test_result_json_round_trip_and_summary(tmp_path: Path) -> None:
    episodes = [EpisodeResult(10_000 + i, i % 4 == 0, 20 + i, i % 2, [[0.1 * i, 0.2, 0.3]]) for i in range(50)]
    drift = DriftSetting((0.0, 0.0, 0.02), (0.0, 0.0, 0.0))
    result = EvaluationResult(
        "tabletop", "pick_place", "geoprop", episodes, 2, 83.2, 120, drift.to_dict(), drift.label()
    )
    path = result.to_json(tmp_path / "out" / "results.json")
    data = json.loads(path.read_text())
    assert [e["seed"] for e in data["episodes"]] == list(range(10_000, 10_050))
    assert data["successes"] == 13 and data["wilson_95"] == pytest.approx(list(wilson_interval(13, 50)))
    back = EvaluationResult.from_json(path)
    assert back == result
    assert DriftSetting.from_dict(back.drift) == drift
    assert result.summary() == (
        "pick_place: 13/50 = 26.0% [15.9, 39.6] (95% Wilson), 50 episodes in 83 s, drift t=(0,0,0.02) m r=(0,0,0) deg"
    )


@pytest.mark.parametrize("text", ["0,0", "a,b,c", "0,0,0,1", "0;0;0", "nan,0,0", ""])
def test_drift_strings_that_do_not_parse(text: str) -> None:
    with pytest.raises(GeoPropError, match="--drift-translation"):
        parse_triple(text, "--drift-translation")
    assert parse_triple(" 0, -0.01,2e-2", "x") == (0.0, -0.01, 0.02)


def test_random_drifts_have_the_magnitude_and_are_seeded() -> None:
    from geoprop_fk.camera import Camera

    cam = Camera.from_file(Path(__file__).parents[1] / "calib" / "panda_front.json")
    setting = DriftSetting.random(0.02, 1.0, samples=3, seed=5)
    cams = setting.cameras(cam)
    centre = torch.linalg.inv(cam.T_cam_world.double())[:3, 3]
    for c in cams:
        moved = torch.linalg.inv(c.T_cam_world.double())[:3, 3]
        assert float((moved - centre).norm()) == pytest.approx(0.02, abs=1e-9)
    again = DriftSetting.random(0.02, 1.0, samples=3, seed=5).cameras(cam)
    assert all(torch.equal(a.T_cam_world, b.T_cam_world) for a, b in zip(cams, again, strict=True))
    assert "x3" in setting.label()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"translation_m": 0.02}, "three finite numbers in m"),
        ({"translation_m": (0.0, 0.02)}, "three finite numbers in m"),
        ({"rotation_deg": (0.0, float("nan"), 0.0)}, "three finite numbers in deg"),
        ({"translation_m": "0,0,0.02"}, "three finite numbers in m"),
        ({"translation_m": (0.0, 0.0, 0.02), "samples": 3}, "must be one number in m"),
        ({"translation_m": -0.01, "rotation_deg": 1.0, "samples": 3}, ">= 0 m"),
        ({"samples": -1}, "samples must be an int >= 0"),
        ({"samples": 1.5}, "samples must be an int >= 0"),
    ],
)
def test_a_drift_setting_checks_its_values_when_built(kwargs: dict, message: str) -> None:
    with pytest.raises(GeoPropError, match=message):
        DriftSetting(**kwargs)


def test_a_drift_setting_stores_floats_and_round_trips() -> None:
    fixed = DriftSetting([0, 0, 1], rotation_deg=np.array([0, 2, 0]))  # lists and arrays are read as triples
    assert fixed.translation_m == (0.0, 0.0, 1.0) and fixed.rotation_deg == (0.0, 2.0, 0.0)
    assert DriftSetting.from_dict(fixed.to_dict()) == fixed
    assert DriftSetting.random(0.02, 1, samples=2) == DriftSetting(0.02, 1.0, 2, 0)
    with pytest.raises(GeoPropError, match="samples >= 1"):
        DriftSetting.random(0.02, 1.0, samples=0)
    with pytest.raises(GeoPropError, match="one number in m"):
        DriftSetting.random("0.01", 1.0, samples=2)  # type: ignore[arg-type]


# ---------------------------------------------------------------- rollouts with tiny untrained policies
def save_tiny_policy(directory: Path, encoder: str) -> Path:
    """An untrained tabletop policy (seeded weights); action statistics from the env's limits."""
    from geoprop_fk.policy import DiffusionPolicy, PolicyConfig
    from geoprop_fk.sim.tabletop import TabletopEnv

    env = TabletopEnv("panda", TASK, image_size=(96, 96), render_images=False)
    camera, low, high = env.camera("front"), env.action_space.low, env.action_space.high
    env.close()
    config = PolicyConfig(
        encoder=encoder,
        robot="panda",
        camera="front",
        action_dim=len(low),
        backbone_width=16,
        d_model=32,
        down_dims=(32, 64),
        action_horizon=8,
        n_action_steps=4,
        num_inference_steps=2,
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config, camera, action_stats={"min": low, "max": high})
    return policy.save_pretrained(directory / encoder)


@pytest.fixture(scope="module")
def policies(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("policies")
    return {enc: save_tiny_policy(root, enc) for enc in ("geoprop", "vanilla", "no_proprio")}


def outcomes(result: EvaluationResult) -> list[tuple[int, bool, int]]:
    return [(e.seed, e.success, e.steps) for e in result.episodes]


def final_positions(result: EvaluationResult) -> np.ndarray:
    return np.array([e.final_ee_pos for e in result.episodes])


@pytest.mark.slow  # spawns two env workers (~10-20 s of start-up on 2 cores)
def test_parallel_envs_give_the_same_episodes_as_one(policies: dict[str, Path], tmp_path: Path) -> None:
    kwargs = {"n_episodes": 3, "seed": 123, "max_steps": 10, "progress": False}
    threads = torch.get_num_threads()
    one = evaluate_policy(policies["geoprop"], "tabletop", TASK, n_envs=1, **kwargs)
    two = evaluate_policy(policies["geoprop"], "tabletop", TASK, n_envs=2, video_path=tmp_path / "strip.png", **kwargs)
    assert torch.get_num_threads() == threads  # workers run 1 thread each; the main process keeps its own
    assert outcomes(one) == outcomes(two) == [(123, False, 10), (124, False, 10), (125, False, 10)]
    assert one.n_envs == 1 and two.n_envs == 2
    # Batched inference differs from batch-1 in the last float bits; an untrained policy that drives
    # the arm into the table amplifies that through contacts to ~1e-5..1e-4 m over 10 steps.
    np.testing.assert_allclose(final_positions(one), final_positions(two), atol=1e-3)
    # the episodes differ from each other by far more (seeded scenes and noise): equality is not trivial
    assert np.abs(final_positions(one)[0] - final_positions(one)[1]).max() > 1e-2
    import cv2

    strip = cv2.imread(str(tmp_path / "strip.png"))
    assert strip is not None and strip.shape[0] == 84 * 4 and strip.shape[1] == 84 * 4 * 8


def test_drift_moves_geoprop_but_not_camera_free_encoders(policies: dict[str, Path]) -> None:
    from geoprop_fk.policy import DiffusionPolicy

    drift = DriftSetting((0.0, 0.0, 0.05), (0.0, 3.0, 0.0))
    kwargs = {"n_episodes": 2, "seed": 7, "max_steps": 6, "n_envs": 1, "progress": False}
    moved = {}
    for encoder, path in policies.items():
        policy = DiffusionPolicy.from_pretrained(path)
        plain = evaluate_policy(policy, "tabletop", TASK, **kwargs)
        drifted = evaluate_policy(policy, "tabletop", TASK, drift=drift, **kwargs)
        assert outcomes(plain) == [(7, False, 6), (8, False, 6)]
        assert drifted.drift == drift.to_dict() and "t=(0,0,0.05)" in drifted.summary()
        moved[encoder] = float(np.abs(final_positions(plain) - final_positions(drifted)).max())
    assert moved["geoprop"] > 1e-4, moved
    assert moved["vanilla"] == 0.0 and moved["no_proprio"] == 0.0, moved


def test_drift_changes_the_pixels_geoprop_projects(policies: dict[str, Path]) -> None:
    from geoprop_fk.policy import DiffusionPolicy, stack_windows
    from geoprop_fk.sim.tabletop import TabletopEnv

    policy = DiffusionPolicy.from_pretrained(policies["geoprop"])
    env = TabletopEnv("panda", TASK, image_size=(96, 96))
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    history = policy.new_history()
    history.push(obs)
    batch = stack_windows([history.window()])
    drifted = policy.camera.perturbed(translation_m=(0.02, 0.0, 0.0))
    uv = {}
    for name, cam in (("nominal", None), ("drifted", drifted)):
        images, kwargs = policy.encoder_inputs(batch, train=False, camera=cam)
        uv[name] = policy.encoder(images, **kwargs).uv_px[0, -1, 0]
    assert float((uv["nominal"] - uv["drifted"]).norm()) > 0.5  # 2 cm sideways at ~1 m: pixels move


def test_cli_evaluate_prints_summary_and_writes_json(policies: dict[str, Path], tmp_path: Path, capsys) -> None:
    from geoprop_fk.cli import main

    out = tmp_path / "r.json"
    argv = ["evaluate", "--policy", str(policies["vanilla"]), "--task", TASK, "--episodes", "2", "--envs", "1"]
    argv += ["--max-steps", "5", "--quiet", "--out", str(out), "--drift-rotation", "0,0,1.5"]
    assert main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith(f"{TASK}: 0/2 = 0.0% [0.0, ") and printed[0].endswith("r=(0,0,1.5) deg")
    data = json.loads(out.read_text())
    assert [(e["seed"], e["steps"]) for e in data["episodes"]] == [(10_000, 5), (10_001, 5)]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--policy", "does/not/exist"], "policy directory not found: does/not/exist"),
        (["--task", "fly"], "unknown tabletop task 'fly'"),
        (["--drift-translation", "0,0"], "--drift-translation must be three finite numbers"),
        (["--drift-rotation", "x,0,0"], "--drift-rotation must be three finite numbers"),
        (["--drift-translation", "0,0,0.01", "--drift-samples", "3"], "exclude --drift-random"),
        (["--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["--video", "out.avi"], "--video must end in one of"),
        (["--drift-mode", "camera"], "--drift-mode camera needs a drift"),
        (["--move-step", "5"], "--move-step is for --drift-mode camera"),
        (["--move-step", "-1"], "--move-step must be >= 0, got -1"),
        (["--env", "metaworld", "--task", "pick-place", "--online-calibration", "marker"], "run on the tabletop env"),
        (["--online-calibration", "keypoints"], "--online-calibration keypoints and --keypoints DIR go together"),
        (["--keypoints", "somewhere"], "--online-calibration keypoints and --keypoints DIR go together"),
        (["--online-calibration", "keypoints", "--keypoints", "nowhere"], "is not a keypoint detector folder"),
    ],
)
def test_cli_bad_input_gives_one_line(
    policies: dict[str, Path], extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from geoprop_fk.cli import main

    args = {"--policy": str(policies["vanilla"]), "--task": TASK}
    for flag, value in zip(extra[::2], extra[1::2], strict=True):
        args[flag] = value
    argv = ["evaluate", *[x for kv in args.items() for x in kv], "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_cli_refuses_a_folder_that_is_not_a_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from geoprop_fk.cli import main

    assert main(["evaluate", "--policy", str(tmp_path), "--task", TASK]) == 2
    assert "config.json" in capsys.readouterr().err


def test_evaluate_refuses_a_policy_of_the_other_state_mode(policies: dict[str, Path]) -> None:
    with pytest.raises(GeoPropError, match="state_mode='cartesian'"):
        evaluate_policy(policies["vanilla"], "metaworld", "pick-place", 1, progress=False)


def test_evaluate_refuses_a_drift_that_is_not_a_drift_setting(policies: dict[str, Path]) -> None:
    from geoprop_fk.evaluation.drift_study import DriftPoint

    with pytest.raises(GeoPropError, match=r"drift= must be a DriftSetting.*got tuple"):
        evaluate_policy(policies["geoprop"], "tabletop", TASK, 1, drift=(0.0, 0.0, 0.02), progress=False)
    with pytest.raises(GeoPropError, match=r"point.setting\(\)"):
        evaluate_policy(policies["geoprop"], "tabletop", TASK, 1, drift=DriftPoint("translation", "x", 1.0))
    with pytest.raises(GeoPropError, match="camera_move= must be a DriftSetting"):
        evaluate_policy(policies["geoprop"], "tabletop", TASK, 1, camera_move={"translation_m": 0.01})
    with pytest.raises(GeoPropError, match=r"robot='so101' \(so101\) is not the robot the policy reads"):
        evaluate_policy(policies["geoprop"], "tabletop", TASK, 1, robot="so101")


# ---------------------------------------------------------------- success counting and staggered resets
def _scripted_policy() -> object:
    from geoprop_fk.camera import Camera
    from geoprop_fk.policy import DiffusionPolicy, PolicyConfig

    from .stub_env import CALIB, JOINTS

    config = PolicyConfig(
        encoder="geoprop",
        robot="panda",
        camera="front",
        action_dim=JOINTS,
        crop_size=None,
        backbone_width=16,
        d_model=16,
        down_dims=(16, 32),
        action_horizon=8,
        n_action_steps=2,
        num_inference_steps=2,
    )
    torch.manual_seed(0)
    camera = Camera.from_file(CALIB).resized(32, 32)
    return DiffusionPolicy(config, camera, action_stats={"min": -0.3 * np.ones(JOINTS), "max": 0.3 * np.ones(JOINTS)})


@pytest.mark.slow  # spawns 2 and 3 env workers
def test_success_counting_and_staggered_resets_do_not_depend_on_the_number_of_envs() -> None:
    """Episodes of known outcome (tests/stub_env.py): with 1, 2 and 3 envs the same seeds succeed
    at the same steps; a finished env is reset alone (resetting the others would restart their
    episodes and change their steps); the policy's last action (the stub's ee_pos) agrees too."""
    from .stub_env import ScriptedSuccessEnv, success_step

    policy = _scripted_policy()
    seeds = list(range(10_000, 10_009))
    expected = [(s, success_step(s) is not None, success_step(s) or 6) for s in seeds]
    assert 3 <= sum(ok for _, ok, _ in expected) < len(seeds)  # some succeed, some run to the limit
    kwargs = {"seed": seeds[0], "max_steps": 6, "progress": False, "env_class": ScriptedSuccessEnv}
    runs = {n: evaluate_policy(policy, "tabletop", TASK, len(seeds), n_envs=n, **kwargs) for n in (1, 2, 3)}
    for n, result in runs.items():
        assert outcomes(result) == expected, n
        assert result.successes == sum(ok for _, ok, _ in expected) and result.n_envs == n
        assert [e.initial_config for e in result.episodes] == [{"object": [float(s), 0.0, 0.0]} for s in seeds]
    for n in (2, 3):
        np.testing.assert_allclose(final_positions(runs[1]), final_positions(runs[n]), atol=1e-5)
    # the actions differ from episode to episode (seeded images and noise): the agreement is not trivial
    assert np.abs(np.diff(final_positions(runs[1])[:, 0], axis=0)).max() > 1e-3

    # a list of cameras: episode i uses cameras[i % 2], whatever the number of envs
    drifted = policy.camera.perturbed(translation_m=(0.0, 0.0, 0.1), rotation_deg=(0.0, 5.0, 0.0))
    two = {
        n: evaluate_policy(policy, "tabletop", TASK, len(seeds), n_envs=n, camera=[policy.camera, drifted], **kwargs)
        for n in (1, 3)
    }
    for result in two.values():
        assert outcomes(result) == expected and [e.drift_index for e in result.episodes] == [i % 2 for i in range(9)]
    np.testing.assert_allclose(final_positions(two[1]), final_positions(two[3]), atol=1e-5)
    moved = np.abs(final_positions(runs[1]) - final_positions(two[1])).reshape(len(seeds), -1).max(1)
    assert (moved[0::2] < 1e-6).all() and (moved[1::2] > 1e-5).all(), moved  # the odd episodes saw the drift
