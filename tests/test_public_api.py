"""The public API as the README shows it: every ``__all__`` name resolves from the top level."""

from __future__ import annotations

import subprocess
import sys

import pytest

import geoprop_fk


@pytest.mark.parametrize("name", geoprop_fk.__all__)
def test_every_public_name_resolves(name: str) -> None:
    assert getattr(geoprop_fk, name) is not None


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
