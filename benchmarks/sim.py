"""Simulator throughput, demo collection speed, expert success rates and camera agreement.

    .venv/bin/python benchmarks/sim.py [--seeds 20]

- env steps/s with and without rendering at 96x96 and 224x224 (one camera; the tabletop's
  default observation renders two), Panda tabletop (20 Hz control, 25 physics steps per env
  step) and MetaWorld pick-place (80 Hz);
- demos per minute with the scripted experts (tabletop: IK through our FK each step), and the
  wall time of 25 MetaWorld pick-place demos at 96x96 (target <= 60 s);
- expert success over ``--seeds`` seeds per tabletop task (target >= 90%) and per MetaWorld task;
- projected EE vs rendered EE-site centroid (px), tabletop and MetaWorld.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table  # noqa: E402

from geoprop_fk.sim.collect import collect_demos, record_episode  # noqa: E402
from geoprop_fk.sim.marker_check import metaworld_ee_pixel_error, tabletop_ee_pixel_error  # noqa: E402
from geoprop_fk.sim.metaworld_env import PAPER_TASKS, MetaWorldEnv  # noqa: E402
from geoprop_fk.sim.scene import DEFAULT_CAMERAS  # noqa: E402
from geoprop_fk.sim.tabletop import TabletopEnv  # noqa: E402


def steps_per_second(env: object, action_fn: object, n: int = 300) -> float:
    env.reset(seed=0)
    for _ in range(10):
        env.step(action_fn())
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(action_fn())
        if term or trunc:
            env.reset(seed=1)
    return n / (time.perf_counter() - t0)


def expert_row(kind: str, env: object, task: str, seeds: int) -> list[str]:
    """Roll the scripted expert out on ``seeds`` seeds: success, mean steps, demos/minute."""
    t0, wins, steps = time.perf_counter(), 0, 0
    for seed in range(seeds):
        ok, ep, _ = record_episode(kind, env, 1000 + seed)
        wins += ok
        steps += len(ep["action"])
    dt = time.perf_counter() - t0
    env.close()
    return [
        f"{kind} {task}",
        f"{wins}/{seeds} ({100 * wins / seeds:.0f}%)",
        f"{steps / seeds:.0f}",
        f"{60 * seeds / dt:.1f}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    rows = []
    one_cam = {"front": DEFAULT_CAMERAS["front"]}
    for size, render in [(96, False), (96, True), (224, True)]:
        env = TabletopEnv("panda", "push_puck", image_size=(size, size), cameras=one_cam, render_images=render)
        home = env.robot.home().numpy()
        tt = steps_per_second(env, lambda home=home: home + rng.normal(0, 0.02, home.shape))
        env.close()
        mw = MetaWorldEnv("pick-place", image_size=(size, size), render_images=render)
        m = steps_per_second(mw, lambda: rng.uniform(-1, 1, 4))
        mw.close()
        rows.append([f"{size}x{size}" if render else "no render", f"{tt:.0f}", f"{m:.0f}"])
    print("Env steps/s (one camera rendered per step)")
    print_table(["images", "tabletop (Panda, 20 Hz)", "MetaWorld pick-place"], rows)

    rows = [
        expert_row("tabletop", TabletopEnv("panda", t, render_images=False), t, args.seeds)
        for t in ("press_button", "push_puck", "pick_place")
    ]
    mw_seeds = max(5, args.seeds // 2)
    rows += [expert_row("metaworld", MetaWorldEnv(t, render_images=False), t, mw_seeds) for t in PAPER_TASKS]
    print("\nScripted experts (no rendering): success, mean steps, demos/minute")
    print_table(["task", "success", "steps", "demos/min"], rows)

    tmp = Path(tempfile.mkdtemp())
    try:
        rows = []
        for kind, task in (("metaworld", "pick-place"), ("tabletop", "pick_place")):
            n = 25 if kind == "metaworld" else 10
            report = collect_demos(kind, task, n, tmp / f"{task}.zarr", (96, 96), progress=False)
            rows.append(
                [
                    f"{kind} {task}",
                    str(report.succeeded),
                    str(report.failed),
                    str(report.steps),
                    f"{report.seconds:.1f}",
                    f"{60 * report.succeeded / report.seconds:.1f}",
                ]
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("\nCollection to zarr at 96x96 (rendering every step)")
    print_table(["task", "demos", "failed", "steps", "seconds", "demos/min"], rows)

    rows = [
        ["tabletop front 224", f"{tabletop_ee_pixel_error(224, 0):.3f}"],
        ["tabletop front 96", f"{tabletop_ee_pixel_error(96, 4):.3f}"],
        ["metaworld corner 224 (pick-place)", f"{metaworld_ee_pixel_error('pick-place', 224):.3f}"],
        ["metaworld corner 96 (basketball)", f"{metaworld_ee_pixel_error('basketball', 96, 3):.3f}"],
    ]
    print("\nProjected EE vs rendered EE-site centroid")
    print_table(["camera", "error px"], rows)


if __name__ == "__main__":
    main()
