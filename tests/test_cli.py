"""The command line: the main job renders the tabletop and writes the overlay; errors are one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoprop_fk.cli import main
from geoprop_fk.main_job import QUICK


def test_demo_writes_the_overlay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    out = tmp_path / "overlay.png"
    assert main(["demo", "--no-policy", "--n", "3", "--size", "96", "--steps", "5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robot panda" in text and text.count("pixel = (") == 3 and f"wrote {out}" in text
    img = cv2.imread(str(out))[..., ::-1]  # RGB
    assert img.shape == (192, 192, 3)  # 96 px drawn at scale 2
    red = (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)
    orange = (img[..., 0] > 230) & (np.abs(img[..., 1].astype(int) - 140) < 20) & (img[..., 2] < 30)
    assert red.sum() > 3 and orange.sum() > 10


def test_collect_and_overlay_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "collect",
                "--task",
                "press_button",
                "--n",
                "1",
                "--size",
                "16",
                "--out",
                str(tmp_path / "d.zarr"),
                "--quiet",
            ]
        )
        == 0
    )
    assert "1 demos" in capsys.readouterr().out
    assert main(["overlay", "--task", "push_puck", "--size", "64", "--out", str(tmp_path / "o.png")]) == 0
    assert (tmp_path / "o.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--camera", "missing.json"], "camera file not found: missing.json"),
        (["collect", "--task", "stack", "--out", "x.zarr"], "unknown tabletop task 'stack'; known tasks"),
    ],
)
def test_bad_input_is_one_clear_line(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


# ---------------------------------------------------------------- help, laziness, validation
def _subparsers() -> dict[str, object]:
    import argparse

    from geoprop_fk.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("command", ["demo", "collect", "overlay", "inspect"])
def test_help_names_every_option_and_its_default(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "400")  # no wrapping inside a default
    sub = _subparsers()[command]
    text = " ".join(sub.format_help().split())
    for action in sub._actions:
        if action.dest == "help":
            continue
        name = action.option_strings[0] if action.option_strings else action.dest
        assert name in text, f"{command} --help lacks {name}"
        assert action.help, f"{command} {name} has no help text"
        help_text = " ".join((action.help % {"default": action.default}).split())
        assert help_text in text
        if not action.option_strings or action.required:
            continue
        if action.default is None:  # a default that depends on another option (e.g. --full): named in words
            assert "(default: " in help_text, f"{command} {name}: {help_text!r} does not state its default"
            continue
        shown = "off" if isinstance(action.default, bool) and not action.default else str(action.default)
        assert f"(default: {shown})" in help_text, f"{command} {name}: {help_text!r} does not state its default"


def test_help_does_not_import_torch_mujoco_or_opencv() -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from geoprop_fk.cli import main\n"
        "for argv in (['--help'], ['demo', '--help'], ['collect', '--help'], ['inspect', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print('HEAVY', sorted(m for m in ('torch', 'mujoco', 'cv2') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "HEAVY []" in out.stdout, out.stdout[-500:] + out.stderr[-1500:]


def test_bad_demo_task_prints_only_the_error_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--task", "pickplace", "--size", "32"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # the FK table is not printed before the refusal
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "unknown tabletop task 'pickplace'" in lines[0] and "pick_place" in lines[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--size", "0"], "--size must be >= 1, got 0"),
        (["demo", "--n", "0"], "--n must be >= 1, got 0"),
        (["demo", "--steps", "-1"], "--steps must be >= 0, got -1"),
        (["demo", "--robot", "pandaa"], "unknown robot spec 'pandaa'"),
        (["demo", "--prediction-type", "v"], "--prediction-type must be one of ('epsilon', 'sample'), got 'v'"),
        (["collect", "--task", "press_button", "--n", "0", "--out", "x.zarr"], "--n must be >= 1, got 0"),
        (["collect", "--task", "press_button", "--size", "-4", "--out", "x.zarr"], "--size must be >= 1, got -4"),
        (["collect", "--task", "press_button", "--robot", "r2d2", "--out", "x.zarr"], "unknown robot spec 'r2d2'"),
        (
            ["collect", "--task", "press_button", "--out", "x.zarr", "--overwrite", "--append"],
            "--overwrite and --append exclude each other",
        ),
        (["collect", "--task", "press_button", "--out", "nowhere.zarr", "--append"], "does not exist"),
        (["overlay", "--size", "0"], "--size must be >= 1, got 0"),
        (["overlay", "--task", "sweep"], "unknown tabletop task 'sweep'"),
        (["inspect", "missing.zarr"], "dataset not found: missing.zarr"),
    ],
)
def test_options_are_validated_before_any_work(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # nothing may be written; any output would land here
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and message in captured.err and len(captured.err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_unknown_env_kind_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["collect", "--env", "gazebo", "--task", "x", "--out", "x.zarr"])
    assert exc.value.code == 2 and "invalid choice: 'gazebo'" in capsys.readouterr().err


def test_collect_refuses_an_existing_dataset_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "existing.zarr"
    out.mkdir()
    (out / "marker").write_text("keep me")
    assert main(["collect", "--task", "press_button", "--n", "1", "--size", "16", "--out", str(out), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "existing.zarr already exists; pass --overwrite" in captured.err
    assert (out / "marker").read_text() == "keep me"


@pytest.mark.slow
def test_main_job_runs_end_to_end_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The main job on a tiny setting: collect, train, evaluate trained vs untrained; a second
    run reuses the demos and the finished policy instead of redoing them."""
    import json

    argv = ["demo", "--n", "2", "--size", "48", "--steps", "2", "--out", str(tmp_path / "overlay.png")]
    argv += ["--out-dir", str(tmp_path), "--demos", "2", "--train-steps", "3", "--episodes", "2"]
    argv += ["--policy-size", "40", "--policy-crop", "32", "--batch-size", "8", "--envs", "1", "--quiet"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "main job: untrained GeoProp policy on press_button: " in text and "(95% Wilson)" in text
    assert "main job: trained   GeoProp policy on press_button: " in text
    report = json.loads((tmp_path / "main_job.json").read_text())
    assert len(report["trained"]["episodes"]) == 2 and len(report["untrained"]["episodes"]) == 2
    assert set(report["heldout_action_error"]) == {"trained", "untrained"} and "executed-action error" in text
    assert (tmp_path / "train" / "loss.png").stat().st_size > 0 and (tmp_path / "overlay.png").is_file()
    saved = json.loads((tmp_path / "train" / "policy" / "config.json").read_text())
    assert saved["prediction_type"] == QUICK.prediction_type == report["settings"]["prediction_type"]
    assert main(argv) == 0
    again = capsys.readouterr().out
    assert "reusing" in again and "main job: reusing the trained policy" in again
    assert main([*argv, "--global-pool-level", "0"]) == 0  # other settings: not the same policy
    changed = capsys.readouterr().out
    assert "is from other settings (policy.global_pool_level: -1 -> 0)" in changed and "training afresh" in changed
    assert "reusing the trained policy" not in changed
    saved = json.loads((tmp_path / "train" / "policy" / "config.json").read_text())
    assert saved["global_pool_level"] == 0


def test_a_comma_list_may_start_with_a_negative_number() -> None:
    """``--drift-translation -0.02,0,0`` reads as the value (argparse alone takes it for an option);
    a single negative number and other options stay as they are."""
    from geoprop_fk.cli import attach_negative_lists, build_parser

    argv = ["evaluate", "--policy", "p", "--task", "press_button", "--drift-translation", "-0.02,0,0"]
    argv += ["--drift-rotation", "-1.5,0,.5", "--seed", "-3", "--quiet"]
    args = build_parser().parse_args(attach_negative_lists(argv))
    assert (args.drift_translation, args.drift_rotation, args.seed, args.quiet) == ("-0.02,0,0", "-1.5,0,.5", -3, True)
    assert attach_negative_lists(["--a=-1,2", "--b", "-x,y", "-1,2"]) == ["--a=-1,2", "--b", "-x,y", "-1,2"]
