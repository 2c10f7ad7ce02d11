"""The user-facing notebooks run top to bottom."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")))
def test_notebook_executes(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import nbformat
    from nbclient import NotebookClient

    monkeypatch.setenv("GEOPROP_CALIB_DIR", str(tmp_path))  # do not write into the repo's calib/
    monkeypatch.setenv("GEOPROP_NOTEBOOK_OUT", str(tmp_path / "out"))  # figures and files, not into outputs/
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    if name == "calibrate_camera.ipynb":
        assert (tmp_path / "sim_calib_camera.json").is_file()
    if name == "quickstart.ipynb":
        check_quickstart_outputs(tmp_path / "out")
    assert os.environ["GEOPROP_CALIB_DIR"] == str(tmp_path)


def check_quickstart_outputs(out: Path) -> None:
    """The quick start wrote its figures, a camera file the adapter reads, and a loop's actions."""
    import json

    import numpy as np

    from geoprop_fk import Camera, RobotModel

    for png in ("ee_projection.png", "overlay.png", "token_sampling.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    camera = Camera.from_file(out / "front_224.json")
    assert camera.size == (224, 224)
    summary = json.loads((out / "quickstart.json").read_text())
    u, v = summary["ee_pixel"]
    assert 0 <= u < 224 and 0 <= v < 224
    assert summary["fk_vs_mujoco_mm"] < 1.0 and summary["lookahead_error_px"] < 1.0
    assert summary["token_shape"] == [1, 6, 128]
    actions = np.array(summary["actions"])
    limits = RobotModel.from_spec("panda").joint_limits.numpy()
    assert actions.shape == (10, len(limits)) and np.isfinite(actions).all()
    assert ((actions >= limits[:, 0] - 1e-6) & (actions <= limits[:, 1] + 1e-6)).all()
