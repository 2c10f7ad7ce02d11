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
    monkeypatch.setenv("GEOPROP_DRIFT_MODE", "quick")  # the drift notebook trains its own tiny policies
    scratch = tmp_path / "tmp"  # the kernel's temporary folder: what a notebook leaves there is seen below
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    assert not list(scratch.glob("geoprop_*")), "the notebook left its scratch folder behind"
    if name == "calibrate_camera.ipynb":
        assert (tmp_path / "sim_calib_camera.json").is_file()
    if name == "quickstart.ipynb":
        check_quickstart_outputs(tmp_path / "out")
    if name == "drift_robustness.ipynb":
        check_drift_outputs(tmp_path / "out")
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


def check_drift_outputs(out: Path) -> None:
    """The drift notebook wrote its figures, a full sweep with Wilson intervals, baselines that
    did not move under drift, a crossing that follows from the table, and a recovery whose
    re-estimated camera is far closer to the true one than the drifted calibration."""
    import json
    import math

    import numpy as np
    import pandas as pd

    from geoprop_fk.evaluation import wilson_interval
    from geoprop_fk.evaluation.drift_study import ROTATION_AXES, TRANSLATION_AXES, first_drift_below

    summary = json.loads((out / "drift_summary.json").read_text())
    assert summary["mode"] == "quick" and summary["tasks"] == ["press_button"]
    for png in ("drift_press_button.png", "drift_qualitative.png", "drift_augmentation.png", "drift_recovery.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    sweep = pd.read_csv(out / "drift_sweep.csv")
    ours = sweep[sweep["policy"] == "GeoProp"]
    # every axis from zero to the drifts that move the grounded EE by the targeted cells (>= 2 cells), each
    # point's median shift in pixels and cells measured, and per-episode outcomes kept for the pairing
    targets = summary["drift_cells"]
    assert max(targets) >= 2
    for kind, axes in (("translation", TRANSLATION_AXES), ("rotation", ROTATION_AXES)):
        for axis in axes:
            rows = ours[(ours["kind"] == kind) & (ours["axis"] == axis)].sort_values("magnitude")
            assert rows["magnitude"].iloc[0] == 0.0 and abs(rows["cells"].iloc[0]) < 1e-9, (kind, axis)
            capped = rows["magnitude"].iloc[-1] in (50.0, 30.0)  # drift_grid_in_cells' caps (cm, deg)
            assert capped or len(rows) == 1 + len(targets), (kind, axis, rows["magnitude"].tolist())
            for target, cells in zip(targets, rows["cells"].iloc[1:], strict=False):
                assert capped or cells == pytest.approx(target, rel=0.06), (kind, axis, target, cells)
            np.testing.assert_allclose(rows["px"] / summary["grid_stride"]["press_button"], rows["cells"])
    assert all(len(o) == n and set(o) <= {"S", "F"} for o, n in zip(sweep["outcomes"], sweep["episodes"], strict=True))
    differences = pd.read_csv(out / "drift_differences.csv")
    assert len(differences) == len(ours) and (differences["diff_lo"] <= differences["diff_hi"]).all()
    paired = summary["paired_crossings"]["press_button"]
    assert [(c["kind"], c["axis"]) for c in paired] == [
        (c["kind"], c["axis"]) for c in summary["crossings"]["press_button"]
    ]
    assert (sweep["episodes"] == summary["episodes_per_point"]).all()
    for row in sweep.itertuples():
        assert (row.lo, row.hi) == pytest.approx(wilson_interval(row.successes, row.episodes))
    for label in ("Vanilla", "No-Proprio"):
        rows = sweep[sweep["policy"] == label]
        assert len(rows) == 2 and rows["magnitude"].nunique() == 2 and rows["successes"].nunique() == 1, label
    reference = max(rate for rate, _, _ in summary["baselines"]["press_button"].values())
    recomputed = first_drift_below(ours, reference).to_dict(orient="records")
    reported = summary["crossings"]["press_button"]
    assert len(reported) == len(recomputed) == 6
    for a, b in zip(reported, recomputed, strict=True):
        assert (a["kind"], a["axis"]) == (b["kind"], b["axis"])
        assert (a["magnitude"] is None or math.isnan(a["magnitude"])) == math.isnan(b["magnitude"])
        assert a["magnitude"] is None or math.isnan(b["magnitude"]) or a["magnitude"] == b["magnitude"]
    assert all(min(v) > 0 for v in summary["pixel_shift_224"].values())
    recovery = summary["recovery"]
    drift_mm = 1000 * math.dist(recovery["drift"]["translation_m"], (0, 0, 0))
    drifted_mm, drifted_deg = recovery["drifted"]["pose_error_mm_deg"]
    recovered_mm, recovered_deg = recovery["recovered"]["pose_error_mm_deg"]
    assert drifted_mm > 0.5 * drift_mm and drifted_deg > 1.0  # the camera's centre moves with the rotation too
    assert recovered_mm < 2.0 and recovered_deg < 0.1
