"""Run ``notebooks/drift_robustness.ipynb`` in full mode (the study's policies) and keep what it made.

    OMP_NUM_THREADS=2 MUJOCO_GL=egl HF_HUB_OFFLINE=1 \\
        .venv/bin/python benchmarks/drift_notebook.py --tasks press_button

The notebook saves every evaluated drift point under
``benchmarks/results/drift/<task>/s<seed>/<policy>/`` (``--seed``: the study's training seed)
as it goes, so a run cut off by the end of a session continues where it stopped when started again.
When the notebook finishes, its executed copy and its figures, tables and summary are copied to
``benchmarks/results/drift/`` (tracked); scratch training runs stay in ``outputs/drift/``. The
executed copy is written even when a cell fails, so the error can be read there. Section 5c
(the camera moves; online calibration) needs the press_button policy trained with the marker:
run ``benchmarks/online_calibration_policy.py --train-only`` first.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
NOTEBOOK = REPO / "notebooks" / "drift_robustness.ipynb"
KEPT = REPO / "benchmarks" / "results" / "drift"
KEPT_SUFFIXES = (".png", ".csv", ".json")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=["push-wall", "press_button"],
        help="study tasks (must include press_button; default: %(default)s)",
    )
    parser.add_argument("--seed", type=int, default=1, help="the study's training seed whose policies drift")
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "drift", help="scratch: training runs, figures")
    args = parser.parse_args(argv)

    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    os.environ.update(
        GEOPROP_DRIFT_MODE="full",
        GEOPROP_DRIFT_TASKS=",".join(args.tasks),
        GEOPROP_DRIFT_SEED=str(args.seed),
        GEOPROP_NOTEBOOK_OUT=str(args.out.resolve()),
        MPLBACKEND="module://matplotlib_inline.backend_inline",
    )
    args.out.mkdir(parents=True, exist_ok=True)
    KEPT.mkdir(parents=True, exist_ok=True)
    nb = nbformat.read(NOTEBOOK, as_version=4)
    t0 = time.perf_counter()
    failed: CellExecutionError | None = None
    try:
        NotebookClient(
            nb, timeout=None, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK.parent)}}
        ).execute()
    except CellExecutionError as err:
        failed = err
    executed = KEPT / "drift_robustness_full.ipynb"
    nbformat.write(nb, executed)
    minutes = (time.perf_counter() - t0) / 60
    if failed is not None:
        print(f"drift notebook: a cell failed after {minutes:.1f} min; executed copy in {executed}", file=sys.stderr)
        print(str(failed)[-3000:], file=sys.stderr)
        return 1
    kept = sorted(p.name for p in args.out.iterdir() if p.is_file() and p.suffix in KEPT_SUFFIXES)
    for name in kept:
        shutil.copy2(args.out / name, KEPT / name)
    print(
        f"drift notebook: full mode, tasks {args.tasks}, {minutes:.1f} min; kept {kept} and {executed.name} in {KEPT}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
