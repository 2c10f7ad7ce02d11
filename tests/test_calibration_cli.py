"""``geoprop-fk calibrate``: help texts with defaults, light imports, options checked before any
work, progress output of ``calibrate render``."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from geoprop_fk.cli import build_parser, main

COMMANDS = ["intrinsics", "handeye", "board-pose", "render"]
BOARD_FILE = Path(__file__).resolve().parent.parent / "calib" / "boards" / "checker_9x6_25mm.yaml"


def _calibrate_parsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    top = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    calibrate = top.choices["calibrate"]
    sub = next(a for a in calibrate._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_shows_its_default(command: str) -> None:
    parser = _calibrate_parsers()[command]
    formatter = parser._get_formatter()
    for action in parser._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS or "-h" in action.option_strings:
            continue
        text = formatter._expand_help(action) if action.help else ""
        assert text, f"{command} {action.option_strings} has no help text"
        if not action.required:
            assert "(default: " in text, f"{command} {action.option_strings}: {text!r} shows no default"
    assert "(default: 5)" in parser.format_help() or command != "intrinsics"


def test_calibrate_parser_imports_no_heavy_module() -> None:
    code = (
        "import argparse, sys; from geoprop_fk.calibration.cli import add_parser; "
        "add_parser(argparse.ArgumentParser().add_subparsers()); "
        "heavy = [m for m in ('torch', 'cv2', 'mujoco', 'numpy') if m in sys.modules]; print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def _run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    rc = main(["calibrate", *argv])
    return rc, capsys.readouterr().err


def test_bad_options_give_one_line_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    images = tmp_path / "imgs"
    images.mkdir()
    joints = tmp_path / "joints.json"
    joints.write_text(json.dumps({"q": []}))
    intr = tmp_path / "intr.json"
    intr.write_text("{}")
    board = ["--board", "9x6", "--square", "0.025"]
    handeye = ["--images", str(images), "--joints", str(joints), "--intrinsics", str(intr)]
    cases = [
        (
            [
                "intrinsics",
                "--images",
                str(images),
                "--board",
                "nine",
                "--square",
                "0.025",
                "--out",
                str(tmp_path / "c.json"),
            ],
            "COLSxROWS",
        ),
        (
            ["intrinsics", "--images", str(tmp_path / "none"), *board, "--out", str(tmp_path / "c.json")],
            "--images .*folder not found",
        ),
        (["intrinsics", "--images", str(images), *board, "--out", str(tmp_path / "c.txt")], r"end in \.json"),
        (
            ["intrinsics", "--images", str(images), *board, "--out", str(tmp_path / "c.json"), "--min-views", "0"],
            "--min-views must",
        ),
        (
            [
                "handeye",
                "--images",
                str(images),
                "--joints",
                str(tmp_path / "j.json"),
                "--intrinsics",
                str(intr),
                *board,
                "--out",
                str(tmp_path / "c.json"),
            ],
            "--joints .*file not found",
        ),
        (
            [
                "handeye",
                "--images",
                str(images),
                "--joints",
                str(joints),
                "--intrinsics",
                str(tmp_path / "i.json"),
                *board,
                "--out",
                str(tmp_path / "c.json"),
            ],
            "--intrinsics .*file not found",
        ),
        (
            ["handeye", *handeye, "--board", "9x6", "--out", str(tmp_path / "c.json")],
            "needs the square size",
        ),
        (
            [
                "board-pose",
                "--image",
                str(tmp_path / "x.png"),
                "--intrinsics",
                str(intr),
                "--board-pose",
                str(joints),
                *board,
                "--out",
                str(tmp_path / "c.json"),
            ],
            "--image .*file not found",
        ),
        (["render", "--out", str(joints)], "is a file"),
        (
            ["intrinsics", "--images", str(joints), *board, "--out", str(tmp_path / "c.json")],
            "is a file; give the folder",
        ),
        (
            [
                "intrinsics",
                "--images",
                str(images),
                "--board",
                "9x6",
                "--square",
                "25",
                "--out",
                str(tmp_path / "c.json"),
            ],
            r"--square 25.0 m is over 0.5 m: the square size is in metres \(a 25 mm square is --square 0.025\)",
        ),
        (
            ["intrinsics", "--images", str(images), "--board", str(BOARD_FILE), "--square", "0.03", "--out", "c.json"],
            "--square 0.03 goes with a COLSxROWS board",
        ),
        (["intrinsics", "--images", str(images), *board, "--out", str(intr)], r"intr.json exists .* --overwrite"),
        (["intrinsics", "--images", str(images), *board, "--out", str(joints / "c.json")], r"joints.json is a file"),
        (
            ["intrinsics", "--images", str(images), *board, "--out", str(tmp_path / "c.json"), "--png", "corners"],
            "--png corners: give a .png file path",
        ),
        (
            ["handeye", "--eye-in-hand", *handeye, *board, "--out", str(tmp_path / "c.yaml")],
            "only JSON camera files carry a mount",
        ),
        (["render", "--out", str(tmp_path / "r"), "--views", "0"], "--views must be at least 1"),
        (["render", "--out", str(tmp_path / "r"), "--fovy", "200"], "--fovy must be a field of view"),
        (
            ["render", "--out", str(tmp_path / "r"), "--kind", "eye-in-hand", "--fovy", "60"],
            "robot spec's wrist camera",
        ),
    ]
    for argv, message in cases:
        rc, err = _run(argv, capsys)
        assert rc == 2, argv
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "error:" in lines[0], err
        assert __import__("re").search(message, lines[0]), (message, lines[0])
    assert not (tmp_path / "r").exists()  # nothing rendered


@pytest.mark.parametrize("kind", ["handeye", "eye-in-hand"])
def test_render_shows_progress(tmp_path: Path, capsys: pytest.CaptureFixture, kind: str) -> None:
    out = tmp_path / "he"
    assert main(["calibrate", "render", "--kind", kind, "--out", str(out), "--views", "3"]) == 0
    captured = capsys.readouterr()
    assert f"render {kind} views" in captured.err and "rendered 3 views" in captured.out
    assert len(json.loads((out / "joints.json").read_text())["q"]) == 3
    truth = json.loads((out / "truth.json").read_text())
    assert truth["kind"] == kind and ("T_link_cam" in truth) == (kind == "eye-in-hand")
    if kind == "handeye":  # --fovy: a wider fixed camera, for the wrist camera's intrinsics
        assert (
            main(
                ["calibrate", "render", "--kind", kind, "--out", str(tmp_path / "wide"), "--views", "1", "--fovy", "70"]
            )
            == 0
        )
        wide = json.loads((tmp_path / "wide" / "truth.json").read_text())["camera"]
        assert wide["K"][1][1] < 0.8 * truth["camera"]["K"][1][1]  # a shorter focal length


def test_a_rendered_session_or_camera_file_is_not_replaced_unasked(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """render refuses a folder holding a session (its views would be calibrated with the new ones)
    and --overwrite replaces exactly its files; intrinsics refuses an existing camera file, and
    --rational writes the 8 coefficients a Camera keeps; a camera file of another image size is
    refused before hand-eye or board-pose work."""
    from geoprop_fk.camera import Camera

    out = tmp_path / "intr"
    render = ["calibrate", "render", "--out", str(out), "--views", "8", "--quiet"]
    assert main(render) == 0
    capsys.readouterr()
    assert main([*render[:-2], "2", "--quiet"]) == 2
    assert "already holds a rendered session (9 files" in capsys.readouterr().err
    (out / "notes.txt").write_text("mine")
    assert main([*render, "--overwrite"]) == 0
    assert len(list(out.glob("view_*.png"))) == 8 and (out / "notes.txt").exists()
    camera = tmp_path / "cam.json"
    args = ["calibrate", "intrinsics", "--images", str(out), "--board", "9x6", "--square", "0.025", "--quiet"]
    assert main([*args, "--out", str(camera), "--rational"]) == 0
    printed = capsys.readouterr().out
    assert Camera.from_file(camera).dist.shape == (8,) and "distortion k1 " in printed and "k6 " in printed
    assert "check: only 8 views" in printed  # fewer than the rule of thumb's 10
    assert main([*args, "--out", str(camera)]) == 2 and "exists" in capsys.readouterr().err
    small = Camera.from_file(camera).resized(320, 240).save(tmp_path / "small.json")
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps({"T_world_board": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}))
    bp = ["calibrate", "board-pose", "--image", str(out / "view_000.png"), "--board-pose", str(pose)]
    assert main([*bp, "--intrinsics", str(small), "--board", "9x6", "--square", "0.025", "--out", "x.json"]) == 2
    assert "is a camera for 320x240 images but view_000.png is 640x480" in capsys.readouterr().err
