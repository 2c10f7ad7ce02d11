"""Mutation check: plant a plausible bug in a copy of the tree and see which tests catch it.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python scripts/mutation_check.py [--only NAME ...]

Each mutation replaces one exact line of the package in a temporary copy of the working tree
(tracked and untracked, not ignored, files), runs the tests named beside it there with this
checkout's interpreter (``python -m pytest`` puts the copy first on ``sys.path``; checked), and
prints which tests failed. A mutation no test catches is a hole in the suite: the script exits 1.
The originals are never touched.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]  # pytest arguments (files, node ids, -k ...)


MUTATIONS = (
    Mutation(
        "drift-rotation-sign",
        "geoprop_fk/camera/drift.py",
        "return rotation_about_axis(ez, r) @ rotation_about_axis(ex, p) @ rotation_about_axis(ey, y)",
        "return rotation_about_axis(ez, r) @ rotation_about_axis(ex, -p) @ rotation_about_axis(ey, y)",
        ("tests/test_drift_study.py", "tests/test_drift.py"),
    ),
    Mutation(
        "drop-the-success-count",
        "geoprop_fk/evaluation/rollout.py",
        'success = bool(terminated[i]) or bool(np.asarray(info.get("success", [False] * self.n_envs))[i])',
        "success = False",
        ("tests/test_evaluation.py",),
    ),
    Mutation(
        "reset-every-env-when-one-finishes",
        "geoprop_fk/evaluation/rollout.py",
        "start(done)",
        "start(np.ones_like(done))",
        ("tests/test_evaluation.py",),
    ),
    Mutation(
        "shift-the-joint-rows-by-one",
        "geoprop_fk/calibration/extrinsics.py",
        "return hand_eye_from_detections(camera, robot, q[keep], corners, ids, board, **kwargs)",
        "return hand_eye_from_detections(camera, robot, q[[min(i + 1, len(q) - 1) for i in keep]], corners, ids, board, **kwargs)",
        ("tests/test_calibration_handeye.py", "tests/test_calibration.py"),
    ),
    Mutation(
        "break-the-resume-epoch-offset",
        "geoprop_fk/training/loop.py",
        "batches = epoch_batches(len(train_ds), cfg.batch_size, world, rank, cfg.seed, epoch)[offset:]",
        "batches = epoch_batches(len(train_ds), cfg.batch_size, world, rank, cfg.seed, epoch)",
        ("tests/test_training.py", "-k", "resume or crash"),
    ),
    Mutation(
        "swap-the-plugin-clamp",
        "geoprop_fk/policy/actions.py",
        "return clamp_to_limits(actions, self.limit_low, self.limit_high)",
        "return clamp_to_limits(actions, self.limit_high, self.limit_low)",
        ("tests/test_lerobot_plugin.py",),
    ),
    Mutation(
        "swap-the-policy-clamp",
        "geoprop_fk/policy/diffusion.py",
        "return clamp_to_limits(actions + self.action_reference(batch), *self.action_limits.unbind(-1))",
        "return clamp_to_limits(actions + self.action_reference(batch), *self.action_limits.flip(-1).unbind(-1))",
        ("tests/test_policy.py", "tests/test_training.py", "-k", "relative or clamp or limit"),
    ),
)


def copy_tree(dest: Path) -> None:
    """The working tree's tracked and untracked (not ignored) files into ``dest``."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    for raw in filter(None, listed):
        src = ROOT / raw.decode()
        if src.is_file():
            (dest / raw.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / raw.decode())


def apply(tree: Path, m: Mutation) -> None:
    path = tree / m.path
    text = path.read_text()
    if text.count(m.old) != 1:
        raise SystemExit(f"mutation {m.name}: expected the line once in {m.path}, found it {text.count(m.old)} times")
    path.write_text(text.replace(m.old, m.new))


def run_tests(tree: Path, m: Mutation) -> tuple[int, list[str], str]:
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    env["PYTHONPATH"] = os.pathsep.join([str(tree), str(tree / "lerobot_policy_geoprop" / "src")])
    cmd = [sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", "-n", "0", *m.tests]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    failed = sorted(set(re.findall(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, flags=re.M)))
    tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr[-300:]
    return proc.returncode, failed, tail


def check_imports_from(tree: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), str(tree / "lerobot_policy_geoprop" / "src")])}
    code = (
        "import geoprop_fk, lerobot_policy_geoprop; print(geoprop_fk.__file__); print(lerobot_policy_geoprop.__file__)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True, check=True)
    for line in out.stdout.split():
        if not Path(line).resolve().is_relative_to(tree.resolve()):
            raise SystemExit(f"the copy's tests would import {line}, not the mutated copy in {tree}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", choices=[m.name for m in MUTATIONS])
    args = parser.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    holes = []
    for m in chosen:
        with tempfile.TemporaryDirectory(prefix=f"mutant-{m.name}-") as tmp:
            tree = Path(tmp)
            copy_tree(tree)
            check_imports_from(tree)
            apply(tree, m)
            t0 = time.perf_counter()
            rc, failed, tail = run_tests(tree, m)
            minutes = (time.perf_counter() - t0) / 60
        caught = rc != 0 and bool(failed)
        holes += [] if caught else [m.name]
        print(f"{m.name} ({m.path}): {'CAUGHT' if caught else 'NOT CAUGHT'} in {minutes:.1f} min; {tail}")
        for test in failed:
            print(f"    {test}")
        sys.stdout.flush()
    if holes:
        print(f"not caught: {', '.join(holes)}")
    return 1 if holes else 0


if __name__ == "__main__":
    raise SystemExit(main())
