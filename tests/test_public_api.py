"""The public API as the README shows it: every ``__all__`` name resolves from the top level."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

import pytest

import geoprop_fk


@pytest.mark.parametrize("name", geoprop_fk.__all__)
def test_every_public_name_resolves_to_what_the_package_defines(name: str) -> None:
    obj = getattr(geoprop_fk, name)
    if name == "__version__":
        assert obj == importlib.metadata.version("geoprop-fk")
        return
    # a class or function of geoprop_fk itself, not a stand-in or a third-party object re-exported
    assert callable(obj) and obj.__module__.startswith("geoprop_fk."), (name, obj)
    assert obj.__name__ == name


def test_public_names_import_in_a_fresh_interpreter() -> None:
    names = ", ".join(n for n in geoprop_fk.__all__ if n != "__version__")
    code = f"from geoprop_fk import {names}; print(RobotModel.__name__, Camera.__name__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["RobotModel", "Camera"]


def test_top_level_import_is_light() -> None:
    """``import geoprop_fk`` (and so ``geoprop-fk --help``) does not import torch, cv2 or mujoco."""
    code = "import sys, geoprop_fk; print(sorted(m for m in ('torch', 'cv2', 'mujoco') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_missing_test_dependency_stops_the_suite_and_is_named(tmp_path: Path) -> None:
    """No core test is skipped for a missing package: the session refuses to start, naming it."""
    env = {**os.environ, "GEOPROP_TEST_ALSO_REQUIRE": "geoprop_no_such_package"}
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(Path(__file__).parent / "test_stats.py")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=tmp_path,
    )
    assert out.returncode != 0
    assert "geoprop_no_such_package (extra test)" in out.stdout + out.stderr and "passed" not in out.stdout
