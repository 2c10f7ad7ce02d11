"""The paper's study in miniature: GeoProp against its baselines, a learning curve, the ablation.

    .venv/bin/python benchmarks/study.py                    # the CPU study -> RESULTS.md
    .venv/bin/python benchmarks/study.py --max-minutes 170  # as much as fits, then stop cleanly
    .venv/bin/python benchmarks/study.py --report           # assemble RESULTS.md from the files
    .venv/bin/python benchmarks/study.py --quick            # CI: tiny, a few minutes
    .venv/bin/python benchmarks/study.py --paper            # the paper's protocol (GPU)
    ... --tables main ablation --tasks sweep-into push-wall

Every cell (table, task, variant, seed, steps) is a resumable unit under ``outputs/study/<scale>/
<task>/<run>/``: each training seed's demonstrations are collected once per task
(``<task>/demos_s<seed>.zarr``, from env seed 1000 x seed), training resumes from its checkpoint,
and ``result.json`` (with the per-episode ``eval.json``) is written atomically only when the cell
is complete. The CPU study's result files go to ``benchmarks/results/study/mini/<task>/<run>/``,
which git tracks: commit them and a fresh checkout continues the study, while
the checkpoints under ``outputs/`` are only a cache (a half-trained cell lost with them starts
again). A rerun skips complete cells and continues incomplete ones; a cell whose saved settings
differ from the current ones is refused (never mixed into a table). Every learning-curve point
is a run with its own full schedule; the point at the main table's step count is the main
table's run. Cell order: the main table's core tasks, the curve, the ablation, then the main
table's extra tasks (``benchmarks/study_plan.py``).

Held out: every variant and seed is evaluated on env seeds 10,000 .. 10,000 + n - 1 (the same
episodes, paired); after each evaluation the episodes' initial object/goal positions are compared
with every demonstration's of the run's dataset, and a cell that shares one is refused.

A result file holds the per-episode outcomes (for the paired comparisons of the report), the
run's train and validation loss curves, wall times, the settings, the commit and the machine.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from study_plan import (  # noqa: E402
    EVAL_SEED_START,
    REPOSITORY_REPORT,
    SCALES,
    TABLES,
    Cell,
    Scale,
    StudyError,
    demo_name,
    demo_seed,
    episode_cap,
    is_repository_report,
    plan,
    resolve_out,
    resolve_results,
    run_settings,
    unique_results,
)

from geoprop_fk.exceptions import GeoPropError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------- small helpers
def atomic_write_json(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically, keys sorted (the study's result files diff cleanly in git)."""
    from geoprop_fk.atomic_files import write_json_atomically

    write_json_atomically(path, data, sort_keys=True)


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


@functools.cache
def git_commit() -> dict[str, Any]:
    """The checkout this process started from (cached: ``main`` reads it first, so a result records
    the code that ran, not a commit made while it ran)."""

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    return {"commit": git("rev-parse", "HEAD") or None, "dirty": bool(git("status", "--porcelain", "-uno"))}


def cpu_model() -> str:
    """The CPU's model name (floating-point kernels, so trained weights, can differ between CPU
    types: a policy rebuilt on another machine type need not be bit-identical)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def _absent_means() -> dict[str, Any]:
    """Dotted setting keys that files written before the key existed lack, with the value that
    reproduces what those runs did (the policy config's fields added since, e.g.
    ``policy.separate_backbones``: False)."""
    from geoprop_fk.policy.config import ADDED_WITH_OLD_BEHAVIOUR

    return {f"policy.{key}": value for key, value in ADDED_WITH_OLD_BEHAVIOUR.items()}


def settings_diff(saved: Any, current: Any, prefix: str = "", absent: dict[str, Any] | None = None) -> list[str]:
    """Dotted keys whose values differ, with both values. A key the saved settings lack counts
    as its :func:`_absent_means` value (a field added since, whose default is what the run did)."""
    absent = _absent_means() if absent is None else absent
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for key in sorted(set(saved) | set(current)):
            dotted = f"{prefix}{key}"
            old = saved[key] if key in saved else absent.get(dotted)
            out += settings_diff(old, current.get(key), f"{dotted}.", absent)
        return out
    return [] if saved == current else [f"{prefix[:-1]}: saved {saved!r}, now {current!r}"]


# ---------------------------------------------------------------------------- demos
def ensure_demos(scale: Scale, out: Path, task: str, env: str, seed: int = 0) -> Path:
    """``<out>/<task>/demos[_s<seed>].zarr``, training seed ``seed``'s demonstrations: reused when
    complete and matching, collected otherwise (a dataset of other settings is refused)."""
    from geoprop_fk.experiment import ensure_demos as ensure

    path = out / task / demo_name(scale, seed)
    return ensure(path, env, task, scale.demos, scale.env(env).image_size, demo_seed(scale, seed), refuse_other=True)


# ---------------------------------------------------------------------------- training
def train_config(scale: Scale, cell: Cell, out: Path, dataset: Path, settings: dict[str, Any]) -> Any:
    """The run's :class:`TrainConfig` (its full schedule)."""
    from geoprop_fk.policy import PolicyConfig
    from geoprop_fk.training import TrainConfig

    steps = cell.steps if scale.steps > 0 else 0
    return TrainConfig(
        dataset=str(dataset),
        out=str(out / cell.run / "train"),
        policy=PolicyConfig.from_dict(settings["policy"]),
        steps=steps,
        epochs=cell.steps if steps == 0 else 1,
        batch_size=scale.batch_size,
        lr=scale.lr,
        precision=scale.precision,
        num_workers=scale.num_workers,
        seed=cell.seed,
        val_every=max(1, (steps or 10**9) // 8),
        checkpoint_every=max(1, min(250, (steps or 10**9) // 4)),
        log_every=max(1, min(10, steps or 10)),
        progress=False,
    )


def checkpoint_step(cfg: Any) -> int | None:
    if not cfg.checkpoint_path.is_file():
        return None
    import torch

    return int(torch.load(cfg.checkpoint_path, map_location="cpu", weights_only=False)["step"])


def train_run(cfg: Any, run_dir: Path) -> None:
    """Train (resuming a cut-off run) to the end of its schedule; one line per session in
    sessions.jsonl."""
    from geoprop_fk.experiment import train_to_end

    start = checkpoint_step(cfg) or 0
    result = train_to_end(cfg, refuse_other=True)
    if result is None:  # finished before
        return
    with (run_dir / "sessions.jsonl").open("a") as f:
        f.write(
            json.dumps(
                {
                    "from_step": start,
                    "to_step": result.steps,
                    "seconds": result.seconds,
                    "samples": (result.steps - start) * cfg.batch_size,
                    "samples_per_s": result.samples_per_s,
                    "load_avg": load_average(),
                    "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                }
            )
            + "\n"
        )


def train_time(run_dir: Path) -> tuple[float, float, int]:
    """(seconds, samples/s, steps) of the run's training sessions."""
    path = run_dir / "sessions.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    rows = [r for r in rows if r["to_step"] > r["from_step"]]
    seconds = sum(r["seconds"] for r in rows)
    samples = sum(r["samples"] for r in rows)
    return seconds, samples / seconds if seconds > 0 else float("nan"), max((r["to_step"] for r in rows), default=0)


def loss_curve(metrics_path: Path) -> dict[str, list[float]]:
    """Train and validation loss of a run from its metrics.jsonl (each logged step once: a step
    logged again after a resume keeps its last line)."""
    rows: dict[int, dict[str, Any]] = {}
    if metrics_path.is_file():
        for line in metrics_path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                rows.setdefault(int(row["step"]), {}).update(row)
    train_steps = sorted(s for s, r in rows.items() if "loss" in r)
    val_steps = sorted(s for s, r in rows.items() if "val_loss" in r)
    return {
        "step": train_steps,
        "loss": [float(rows[s]["loss"]) for s in train_steps],
        "val_step": val_steps,
        "val_loss": [float(rows[s]["val_loss"]) for s in val_steps],
    }


# ---------------------------------------------------------------------------- one cell
def check_settings(run_dir: Path, settings: dict[str, Any], cell: Cell) -> None:
    """Refuse a run whose saved settings differ; save them on its first start."""
    saved = read_json(run_dir / "settings.json")
    if saved is None:
        atomic_write_json(run_dir / "settings.json", settings)
        return
    diff = settings_diff(saved, settings)
    if diff:
        raise StudyError(
            f"{cell.key}: {run_dir} was started with other settings ({'; '.join(diff)}); refusing to mix it in. "
            "Use the settings it was made with, another --out, or remove the folder to start it again"
        )


def prepare_run(scale: Scale, cell: Cell, out: Path) -> tuple[Path, dict[str, Any], Path, Any]:
    """(run folder, settings, dataset, training config) of a cell: refuses a run folder started
    with other settings, collects the seed's demonstrations if they are missing."""
    run_dir = out / cell.run
    run_dir.mkdir(parents=True, exist_ok=True)
    settings = run_settings(scale, cell)
    check_settings(run_dir, settings, cell)
    dataset = ensure_demos(scale, out, cell.task, cell.env, cell.seed)
    return run_dir, settings, dataset, train_config(scale, cell, out, dataset, settings)


def run_cell(scale: Scale, cell: Cell, out: Path, results: Path, n_envs: int, command: str) -> dict[str, Any]:
    """Train (resuming) under ``out``, evaluate, and write the cell's result file and per-episode
    evaluation under ``results``; returns the result."""
    import torch

    from geoprop_fk.evaluation import evaluate_policy, load_policy
    from geoprop_fk.evaluation.drift_study import policy_fingerprint
    from geoprop_fk.experiment import check_held_out

    run_dir, settings, dataset, cfg = prepare_run(scale, cell, out)
    train_run(cfg, run_dir)
    train_s, samples_per_s, steps = train_time(run_dir)
    res = evaluate_policy(
        cfg.policy_dir,
        cell.env,
        cell.task,
        scale.episodes,
        seed=EVAL_SEED_START,
        n_envs=n_envs,
        max_steps=episode_cap(scale, cell),
        progress=False,
        device="cuda" if torch.cuda.is_available() else None,
    )
    check_held_out(dataset, res, cell.key)
    result_dir = results / cell.run
    result_dir.mkdir(parents=True, exist_ok=True)
    res.to_json(results / cell.eval_path)
    fingerprint = policy_fingerprint(load_policy(cfg.policy_dir))
    lo, hi = res.interval()
    result = {
        "cell": cell.key,
        "scale": scale.name,
        "table": cell.table,
        "task": cell.task,
        "variant": cell.variant,
        "encoder": cell.encoder,
        "backbone": cell.backbone,
        "seed": cell.seed,
        "success": res.successes,
        "n": res.n_episodes,
        "success_rate": res.success_rate,
        "interval": [lo, hi],
        "episode_success": [bool(e.success) for e in res.episodes],
        "metrics": res.metrics(),
        "train_wall_s": train_s,
        "eval_wall_s": res.wall_s,
        "steps": cell.steps,
        "samples_per_s": samples_per_s,
        "loss_curve": loss_curve(cfg.out_dir / "metrics.jsonl"),
        "policy_fingerprint": fingerprint,
        "eval_seeds": [EVAL_SEED_START, EVAL_SEED_START + scale.episodes - 1],
        "demo_seeds": [int(s) for s in _store_seeds(dataset)],
        "held_out": "no evaluation episode starts from a demonstration's object/goal positions (checked)",
        "settings": settings,
        "git": git_commit(),
        "load_avg": load_average(),
        "torch_threads": torch.get_num_threads(),
        "cpu": cpu_model(),
        "command": command,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_json(results / cell.result_path, result)
    return result


def _store_seeds(dataset: Path) -> list[int]:
    from geoprop_fk.data import EpisodeStore

    return EpisodeStore(dataset).episode_seeds.tolist()


def regenerate_policies(scale: Scale, cells: list[Cell], out: Path, results: Path) -> dict[str, str]:
    """Train (resuming) the saved policy of every planned cell, and evaluate nothing: the policies
    under ``out`` are a cache, so a fresh checkout rebuilds them from the same data, seed and
    settings (for the drift notebook's full mode). Returns {cell: "identical" | "differs" | "no
    fingerprint"}: the rebuilt policy's fingerprint against the one its result file was evaluated
    with (CPU training repeats bit for bit when the thread count, the library versions and the CPU
    type are the same)."""
    import torch

    from geoprop_fk.evaluation import load_policy
    from geoprop_fk.evaluation.drift_study import fingerprint_matches, policy_fingerprint

    outcome: dict[str, str] = {}
    for cell in unique_results(cells):
        run_dir, _, _, cfg = prepare_run(scale, cell, out)
        train_run(cfg, run_dir)
        policy = load_policy(cfg.policy_dir)
        fingerprint = policy_fingerprint(policy)
        saved = (read_json(results / cell.result_path) or {}).get("policy_fingerprint")
        same = fingerprint_matches(policy, saved)
        outcome[cell.key] = "no fingerprint" if saved is None else "identical" if same else "differs"
        print(f"study: policy {cfg.policy_dir}: {fingerprint} ({outcome[cell.key]} to {cell.result_path})", flush=True)
        if outcome[cell.key] == "differs":
            made = read_json(results / cell.result_path) or {}
            print(
                f"  trained on {made.get('cpu', 'an unrecorded CPU')} with {made.get('torch_threads')} threads at "
                f"{((made.get('git') or {}).get('commit') or '?')[:7]}; now {cpu_model()} with {torch.get_num_threads()} threads. "
                "Its evaluations are the rebuilt policy's, not the study cell's.",
                flush=True,
            )
    return outcome


def result_status(scale: Scale, cell: Cell, results: Path) -> tuple[str, dict[str, Any] | None, str]:
    """("done" | "missing" | "refused", result, why) of a planned cell from its result file."""
    result = read_json(results / cell.result_path)
    if result is None:
        return "missing", None, ""
    diff = settings_diff(result.get("settings"), run_settings(scale, cell))
    if diff:
        return "refused", result, "; ".join(diff)
    return "done", result, ""


# ---------------------------------------------------------------------------- the study
def run_study(
    scale: Scale,
    cells: list[Cell],
    out: Path,
    results: Path,
    max_minutes: float | None,
    n_envs: int,
    command: str,
) -> dict[str, list[str]]:
    """Run every incomplete cell in order (skipping those with a result file under ``results``);
    returns {done, refused, left}."""
    t0 = time.perf_counter()
    todo = unique_results(cells)
    outcome: dict[str, list[str]] = {"done": [], "refused": [], "left": [], "skipped": []}
    durations: list[float] = []  # minutes of the cells this process ran
    for i, cell in enumerate(todo, 1):
        tag = f"[{i}/{len(todo)}] {cell.key}"
        elapsed = (time.perf_counter() - t0) / 60
        expected = sum(durations) / len(durations) if durations else 0.0
        if max_minutes is not None and (elapsed >= max_minutes or elapsed + expected > max_minutes):
            outcome["left"] += [c.key for c in todo[i - 1 :] if result_status(scale, c, results)[0] != "done"]
            print(
                f"study: {elapsed:.1f} of {max_minutes:g} minutes used (a cell takes ~{expected:.0f}); "
                f"stopping before {cell.key}; {len(outcome['left'])} cells left",
                flush=True,
            )
            break
        status, result, why = result_status(scale, cell, results)
        if status == "done":
            outcome["skipped"].append(cell.key)
            print(f"{tag}: complete ({cell.result_path}), skipped", flush=True)
            continue
        if status == "refused":
            outcome["refused"].append(cell.key)
            print(f"{tag}: REFUSED: {cell.result_path} was made with other settings ({why})", flush=True)
            continue
        started = time.perf_counter()
        try:
            result = run_cell(scale, cell, out, results, n_envs, command)
        except GeoPropError as err:  # its data, checkpoint or evaluation is of other settings (StudyError too)
            outcome["refused"].append(cell.key)
            print(f"{tag}: REFUSED: {err}", flush=True)
            continue
        durations.append((time.perf_counter() - started) / 60)
        lo, hi = result["interval"]
        outcome["done"].append(cell.key)
        print(
            f"{tag}: {result['success']}/{result['n']} = {100 * result['success_rate']:.0f}% "
            f"[{100 * lo:.0f}, {100 * hi:.0f}]; {result['steps']} steps, train {result['train_wall_s'] / 60:.1f} min "
            f"({result['samples_per_s']:.1f} samples/s), eval {result['eval_wall_s'] / 60:.1f} min; "
            f"elapsed {(time.perf_counter() - t0) / 60:.1f} min, load {result['load_avg']}",
            flush=True,
        )
    return outcome


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="tiny CI scale (a few minutes)")
    size.add_argument("--paper", action="store_true", help="the paper's protocol (GPU)")
    parser.add_argument("--tables", nargs="+", choices=TABLES, help="tables to run (default: all)")
    parser.add_argument("--tasks", nargs="+", help="task list of every selected table (default: the scale's)")
    parser.add_argument(
        "--seeds", nargs="+", type=int, help="only these training seeds' cells (default: every seed of the tables)"
    )
    parser.add_argument(
        "--variants", nargs="+", help="only these variants' cells, e.g. a reduced ablation (default: every variant)"
    )
    parser.add_argument(
        "--amounts", nargs="+", type=int, help="only the cells of these step counts, e.g. some curve points"
    )
    parser.add_argument("--out", help="demos, checkpoints and policies (default outputs/study/<scale>)")
    parser.add_argument(
        "--results",
        help="result files (default: benchmarks/results/study/mini for the miniature, tracked by git; --out otherwise)",
    )
    parser.add_argument("--report-path", help="report file (default: RESULTS.md; quick/paper: in --out)")
    parser.add_argument("--report", action="store_true", help="only assemble the report from the result files")
    parser.add_argument(
        "--max-minutes",
        type=float,
        help="time budget: no cell starts once it is used, or when the mean cell of this run would overrun it",
    )
    parser.add_argument("--n-envs", type=int, help="parallel evaluation envs (default: the scale's)")
    parser.add_argument("--steps", type=int, help="override the scale's training steps (a different setting)")
    parser.add_argument("--episodes", type=int, help="override the evaluation episodes (a different setting)")
    parser.add_argument("--list", action="store_true", help="print the planned cells and exit")
    parser.add_argument(
        "--policies",
        action="store_true",
        help="only (re)train the planned cells' policies under --out, evaluating nothing (a fresh checkout's cache)",
    )
    return parser.parse_args(argv)


def scale_from_args(args: argparse.Namespace) -> Scale:
    scale = SCALES["quick" if args.quick else "paper" if args.paper else "mini"]
    if args.steps is not None:
        scale = replace(scale, steps=args.steps)
    if args.episodes is not None:
        scale = replace(scale, episodes=args.episodes)
    return scale


def report_path(scale: Scale, out: Path, results: Path, given: str | None) -> Path:
    """The repository's RESULTS.md for the miniature's tracked results; next to the outputs
    otherwise (a miniature run with its own --out or --results never overwrites RESULTS.md)."""
    if given:
        return Path(given)
    if scale.name == "mini" and results == resolve_results(scale, None, resolve_out(scale, None)):
        return REPOSITORY_REPORT
    return out / f"RESULTS_{scale.name}.md"


def report_cells(scale: Scale, cells: list[Cell], path: Path) -> list[Cell]:
    """The cells a report lists: the whole study for the repository's RESULTS.md, so a run limited
    with ``--tables`` or ``--tasks`` never drops the other tables from it; ``cells`` otherwise."""
    if is_repository_report(path):
        return plan(scale)
    return cells


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    git_commit()  # read now: the commit that runs
    scale = scale_from_args(args)
    out = resolve_out(scale, args.out)
    results = resolve_results(scale, args.results, out)
    tables = tuple(args.tables) if args.tables else None
    try:
        cells = plan(
            scale,
            tables,
            tuple(args.tasks) if args.tasks else None,
            tuple(args.seeds) if args.seeds else None,
            tuple(args.variants) if args.variants else None,
            tuple(args.amounts) if args.amounts else None,
        )
    except StudyError as err:  # a bad table, task, seed or variant name: one line, not a traceback
        print(f"study: {err}", file=sys.stderr)
        return 2
    command = "benchmarks/study.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.list:
        for cell in cells:
            print(cell.key, "->", cell.result_path)
        return 0
    outcome: dict[str, list[str]] = {"refused": []}
    if args.policies:
        same = regenerate_policies(scale, cells, out, results)
        return 0 if all(v != "differs" for v in same.values()) else 3
    if not args.report:
        print(
            f"study: {scale.name} scale, {len(unique_results(cells))} runs -> {out} (results: {results})",
            flush=True,
        )
        outcome = run_study(scale, cells, out, results, args.max_minutes, args.n_envs or scale.n_envs, command)
    from study_report import write_report

    report_file = report_path(scale, out, results, args.report_path)
    path = write_report(
        scale,
        report_cells(scale, cells, report_file),
        results,
        report_file,
        command,
        result_status,
        out=out,
    )
    print(f"study: report {path}", flush=True)
    return 2 if outcome.get("refused") else 0


if __name__ == "__main__":
    raise SystemExit(main())
