"""The study's scales, tables and cells (what ``benchmarks/study.py`` runs, in which order).

A *cell* is one number of one table: (table, task, variant[, backbone][, seed][, multiple]).
A *run* is one training run (its folder, checkpoint and saved policy); the main and ablation
tables share a run where their (task, variant, backbone, seed) agree, and the learning curve's
1x / 2x / 4x cells are snapshots of one run trained to 4x.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

from geoprop_fk.exceptions import GeoPropError

TABLES = ("main", "curve", "ablation")
MAIN_VARIANTS = ("geoprop", "vanilla", "no_proprio")
ABLATION_VARIANTS = (
    "geoprop_base",
    "geoprop_mot",
    "geoprop_film",
    "geoprop",
    "heatmap",
    "rc_pe",
    "vanilla_raw",
    "vanilla_matched",
)
#: Variant label -> encoder name (``vanilla_matched``: Vanilla with a state MLP widened to GeoProp's
#: parameter count).
ENCODER_OF = {v: ("vanilla" if v == "vanilla_matched" else v) for v in (*MAIN_VARIANTS, *ABLATION_VARIANTS)}
#: The joint-space tabletop tasks (every other task name is a MetaWorld task).
TABLETOP_TASKS = ("press_button", "push_puck", "pick_place")
#: Evaluation env seeds start here: ``collect_demos(seed=0)`` uses seeds 0 .. 2n-1 at most
#: (``max_attempts = 2n``), so 10,000+ is disjoint from every demonstration (checked per cell).
EVAL_SEED_START = 10_000


class StudyError(GeoPropError):
    """A study cell that cannot run or be reported as asked (e.g. its saved settings differ)."""


def env_of(task: str) -> str:
    return "tabletop" if task in TABLETOP_TASKS else "metaworld"


@dataclass(frozen=True)
class Scale:
    """Everything one scale of the study fixes (sizes, steps, tasks, episodes).

    ``steps`` > 0 trains every main/ablation run for that many optimiser steps; 0 means
    ``epochs`` passes (the paper's protocol). The learning curve trains one run per variant to
    ``curve_multiples[-1] * curve_base`` steps (or epochs) and evaluates snapshots.
    """

    name: str
    image_size: int
    crop: int
    backbones: tuple[str, ...]
    backbone_width: int
    d_model: int
    down_dims: tuple[int, ...]
    action_horizon: int
    n_action_steps: int
    ddim_steps: int
    precision: str
    batch_size: int
    lr: float
    demos: int
    episodes: int  # evaluation episodes per training seed
    seeds: tuple[int, ...]
    steps: int
    epochs: int
    curve_base: int  # steps (or epochs when steps == 0) of the curve's 1x
    main_tasks: tuple[str, ...]  # priority order
    main_extra_tasks: tuple[str, ...]  # as far as the budget allows (after the curve and ablation)
    curve_tasks: tuple[str, ...]
    ablation_tasks: tuple[str, ...]
    curve_multiples: tuple[int, ...] = (1, 2, 4)
    max_episode_steps: int | None = None  # MetaWorld episode cap in evaluation (None: the task's 500)
    tabletop_max_steps: int | None = None  # tabletop episode cap (None: the task's own limit)
    n_envs: int = 2
    paper_preset: bool = False
    tabletop_camera: str = "front"
    metaworld_camera: str = "corner"
    default_tables: tuple[str, ...] = TABLES
    notes: str = ""

    @property
    def unit(self) -> str:
        return "steps" if self.steps > 0 else "epochs"


QUICK = Scale(
    name="quick",
    image_size=48,
    crop=40,
    backbones=("resnet18",),
    backbone_width=8,
    d_model=16,
    down_dims=(16, 32),
    action_horizon=8,
    n_action_steps=4,
    ddim_steps=2,
    precision="fp32",
    batch_size=8,
    lr=1e-3,
    demos=3,
    episodes=2,
    seeds=(0,),
    steps=6,
    epochs=1,
    curve_base=2,
    main_tasks=("sweep-into", "press_button"),
    main_extra_tasks=(),
    curve_tasks=("sweep-into",),
    ablation_tasks=("sweep-into",),
    max_episode_steps=12,
    tabletop_max_steps=12,
    n_envs=1,
    default_tables=("main",),
    notes="machinery check only: a few steps, numbers mean nothing",
)

#: The CPU miniature (sized in benchmarks/study.py's docstring from measured samples/s).
MINI = Scale(
    name="mini",
    image_size=96,
    crop=84,
    backbones=("resnet18",),
    backbone_width=16,
    d_model=64,
    down_dims=(64, 128, 256),
    action_horizon=16,
    n_action_steps=8,
    ddim_steps=10,
    precision="fp32",
    batch_size=64,
    lr=1e-3,  # the main job's short-schedule rate: 1e-4 left the noise loss at 0.13 after 800 steps, 1e-3 0.025
    demos=25,
    episodes=50,
    seeds=(0,),
    steps=1000,
    epochs=1,
    curve_base=400,
    notes="the CPU miniature for the 2-core machine (sized from measured samples/s, see below)",
    main_tasks=("sweep-into", "push-wall", "pick-place-wall", "sweep", "press_button"),
    main_extra_tasks=("push", "basketball", "hand-insert", "pick-place", "button-press"),
    curve_tasks=("sweep-into",),
    ablation_tasks=("sweep-into",),
    # the MetaWorld experts finish in 46-117 steps (sweep-into 46-64, pick-place-wall 74-117):
    # 200 is 1.7x the longest, and a failing episode costs 200 steps instead of 500
    max_episode_steps=200,
)

PAPER = Scale(
    name="paper",
    image_size=256,
    crop=224,
    backbones=("resnet18", "vit_base_patch16_224"),
    backbone_width=64,
    d_model=128,
    down_dims=(256, 512, 1024),
    action_horizon=32,
    n_action_steps=16,
    ddim_steps=100,
    precision="bf16",
    batch_size=64,
    lr=1e-4,
    demos=25,
    episodes=25,
    seeds=(0, 1),
    steps=0,
    epochs=100,
    curve_base=25,
    main_tasks=("sweep-into", "push-wall", "pick-place-wall", "sweep", "push", "press_button"),
    main_extra_tasks=("basketball", "hand-insert", "pick-place", "button-press"),
    curve_tasks=("sweep-into",),
    ablation_tasks=("sweep-into", "pick-place-wall"),
    paper_preset=True,
    notes="the paper's protocol: 224 px crops, ResNet-18 and ViT-B/16, 100 epochs, 2 seeds x 25 rollouts (GPU)",
)

SCALES = {s.name: s for s in (QUICK, MINI, PAPER)}


@dataclass(frozen=True)
class Cell:
    """One table entry and the run it reads."""

    table: str
    task: str
    variant: str
    backbone: str
    seed: int
    run: str  # run folder relative to the scale's output folder
    result_name: str = "result.json"
    multiple: int | None = None  # learning curve: snapshot after multiple * curve_base

    @property
    def env(self) -> str:
        return env_of(self.task)

    @property
    def encoder(self) -> str:
        return ENCODER_OF[self.variant]

    @property
    def key(self) -> str:
        """``table/task/variant[@backbone][#seed][xN]``: unique within a plan."""
        parts = f"{self.table}/{self.task}/{self.variant}"
        return parts + self.suffix

    @property
    def suffix(self) -> str:
        out = ""
        if self.backbone != "resnet18":
            out += f"@{self.backbone}"
        if self.seed:
            out += f"#s{self.seed}"
        if self.multiple is not None:
            out += f"/{self.multiple}x"
        return out

    @property
    def result_path(self) -> str:
        return f"{self.run}/{self.result_name}"


def _run_name(task: str, variant: str, backbone: str, seed: int, scale: Scale, curve: bool) -> str:
    name = variant
    if len(scale.backbones) > 1:
        name += f"-{backbone}"
    if len(scale.seeds) > 1:
        name += f"-s{seed}"
    if curve:
        name += "-curve"
    return f"{task}/{name}"


def plan(scale: Scale, tables: tuple[str, ...] | None = None, tasks: tuple[str, ...] | None = None) -> list[Cell]:
    """Every cell of the selected tables in run order: the main table's core tasks, the learning
    curve, the ablation, then the main table's extra tasks; within a task GeoProp, Vanilla,
    No-Proprio first. ``tasks`` replaces every selected table's task list."""
    tables = tuple(tables or scale.default_tables)
    bad = sorted(set(tables) - set(TABLES))
    if bad:
        raise StudyError(f"unknown tables {bad}; choose from {TABLES}")
    main_core = tasks if tasks is not None else scale.main_tasks
    main_extra = () if tasks is not None else scale.main_extra_tasks
    curve_tasks = tasks if tasks is not None else scale.curve_tasks
    ablation_tasks = tasks if tasks is not None else scale.ablation_tasks

    def block(table: str, task_list: tuple[str, ...], variants: tuple[str, ...]) -> list[Cell]:
        cells = []
        for task in task_list:
            for backbone in scale.backbones:
                for variant in variants:
                    for seed in scale.seeds:
                        if table == "curve":
                            run = _run_name(task, variant, backbone, seed, scale, curve=True)
                            cells += [
                                Cell(table, task, variant, backbone, seed, run, f"result_{m}x.json", m)
                                for m in scale.curve_multiples
                            ]
                        else:
                            run = _run_name(task, variant, backbone, seed, scale, curve=False)
                            cells.append(Cell(table, task, variant, backbone, seed, run))
        return cells

    order: list[Cell] = []
    if "main" in tables:
        order += block("main", main_core, MAIN_VARIANTS)
    if "curve" in tables:
        order += block("curve", curve_tasks, MAIN_VARIANTS)
    if "ablation" in tables:
        order += block("ablation", ablation_tasks, ABLATION_VARIANTS)
    if "main" in tables:
        order += block("main", main_extra, MAIN_VARIANTS)
    for task in {c.task for c in order}:
        if task not in TABLETOP_TASKS and "_" in task:
            raise StudyError(f"unknown task {task!r}: MetaWorld names use '-', tabletop tasks are {TABLETOP_TASKS}")
    return order


def unique_results(cells: list[Cell]) -> list[Cell]:
    """The cells whose result files are distinct, first occurrence first (shared runs run once)."""
    seen: set[str] = set()
    out = []
    for cell in cells:
        if cell.result_path not in seen:
            seen.add(cell.result_path)
            out.append(cell)
    return out


# ---------------------------------------------------------------------------- configs
def policy_config(scale: Scale, cell: Cell, state_hidden: int | None = None) -> Any:
    """The cell's :class:`PolicyConfig` (state_hidden only for ``vanilla_matched``)."""
    from geoprop_fk.policy import PolicyConfig

    env = cell.env
    common: dict[str, Any] = {
        "encoder": cell.encoder,
        "state_mode": "joint" if env == "tabletop" else "cartesian",
        "camera": scale.tabletop_camera if env == "tabletop" else scale.metaworld_camera,
        "backbone": cell.backbone,
        "state_hidden": state_hidden,
    }
    if scale.paper_preset:
        return PolicyConfig.paper(**common)
    return PolicyConfig.cpu(
        **common,
        crop_size=(scale.crop, scale.crop),
        backbone_width=scale.backbone_width,
        d_model=scale.d_model,
        down_dims=scale.down_dims,
        diffusion_step_embed_dim=scale.d_model,
        action_horizon=scale.action_horizon,
        n_action_steps=scale.n_action_steps,
        num_inference_steps=scale.ddim_steps,
    )


def run_total(scale: Scale, cell: Cell) -> int:
    """Steps (or epochs) of the cell's run schedule."""
    base = scale.steps if scale.steps > 0 else scale.epochs
    if cell.table == "curve":
        return scale.curve_multiples[-1] * scale.curve_base
    return base


def snapshot_at(scale: Scale, cell: Cell) -> int:
    """Steps (or epochs) after which the cell's result is taken."""
    return cell.multiple * scale.curve_base if cell.multiple is not None else run_total(scale, cell)


def _probe(scale: Scale, cell: Cell) -> tuple[Any, int]:
    """(camera, action size) of the cell's env, without rendering."""
    pcfg = policy_config(scale, cell)
    return _env_probe(cell.env, cell.task, scale.image_size, pcfg.camera)


@cache
def _env_probe(env_kind: str, task: str, image_size: int, camera: str) -> tuple[Any, int]:
    from geoprop_fk.sim.collect import make_env

    env = make_env(env_kind, task, (image_size, image_size), render_images=False)
    try:
        return env.cameras[camera], int(env.action_space.shape[0])
    finally:
        env.close()


def parameter_count(scale: Scale, cell: Cell, state_hidden: int | None = None) -> int:
    """Parameters of the cell's policy (built on its env's camera, untrained)."""
    import torch

    from geoprop_fk.policy import DiffusionPolicy

    camera, action_dim = _probe(scale, cell)
    pcfg = replace(policy_config(scale, cell, state_hidden), action_dim=action_dim)
    if pcfg.state_mode == "joint":
        pcfg = replace(pcfg, robot="panda")
    with torch.device("meta"):
        policy = DiffusionPolicy(pcfg, camera)
    return sum(p.numel() for p in policy.parameters())


@cache
def matched_state_hidden(scale: Scale, task: str, backbone: str) -> dict[str, int]:
    """Hidden width of the Vanilla state MLP that gives the policy GeoProp's parameter count.

    The count is linear in the width h (one hidden layer: (in + 1) h + (h + 1) d), so two
    counts give the slope and the width is solved, then checked by building it.
    Returns {state_hidden, params, geoprop_params, vanilla_params}.
    """
    cell = Cell("ablation", task, "geoprop", backbone, 0, "")
    van = replace(cell, variant="vanilla_matched")
    geoprop = parameter_count(scale, cell)
    d = scale.d_model if not scale.paper_preset else policy_config(scale, van).d_model
    p1, p2 = parameter_count(scale, van, d), parameter_count(scale, van, 2 * d)
    slope = (p2 - p1) / d
    hidden = max(1, round(d + (geoprop - p1) / slope))
    params = parameter_count(scale, van, hidden)
    if abs(params - geoprop) > slope:
        raise StudyError(f"parameter matching failed: width {hidden} gives {params}, GeoProp has {geoprop}")
    return {"state_hidden": hidden, "params": params, "geoprop_params": geoprop, "vanilla_params": p1}


def episode_cap(scale: Scale, cell: Cell) -> int | None:
    """The evaluation episode limit of the cell's env (None: the task's own)."""
    return scale.tabletop_max_steps if cell.env == "tabletop" else scale.max_episode_steps


def run_settings(scale: Scale, cell: Cell) -> dict[str, Any]:
    """Every setting the cell's run depends on, JSON-ready (paths excluded)."""
    state_hidden = None
    if cell.variant == "vanilla_matched":
        state_hidden = matched_state_hidden(scale, cell.task, cell.backbone)["state_hidden"]
    pcfg = policy_config(scale, cell, state_hidden)
    return {
        "env": cell.env,
        "task": cell.task,
        "variant": cell.variant,
        "demos": {"n": scale.demos, "image_size": [scale.image_size, scale.image_size], "seed": 0},
        "policy": pcfg.to_dict(),
        "train": {
            scale.unit: run_total(scale, cell),
            "batch_size": scale.batch_size,
            "lr": scale.lr,
            "precision": scale.precision,
            "seed": cell.seed,
            **({"curve_base": scale.curve_base} if cell.table == "curve" else {}),
        },
        "eval": {
            "episodes": scale.episodes,
            "seed_start": EVAL_SEED_START,
            "max_steps": episode_cap(scale, cell),
        },
    }


def resolve_out(scale: Scale, out: str | Path | None) -> Path:
    """Where the demonstrations, checkpoints and policies go (large, not tracked by git)."""
    return Path(out) if out is not None else Path("outputs") / "study" / scale.name


#: the repository's report, which always lists the whole study (``benchmarks/study.py --report``)
REPOSITORY_REPORT = Path(__file__).resolve().parents[1] / "RESULTS.md"


def is_repository_report(path: str | Path) -> bool:
    """Whether ``path`` is the repository's RESULTS.md (and not a quick, paper or other report)."""
    return Path(path).resolve() == REPOSITORY_REPORT


def resolve_results(scale: Scale, results: str | Path | None, out: Path) -> Path:
    """Where the result files go: tracked in the repository for the CPU miniature
    (``benchmarks/results/study/mini``, so the finished cells survive a fresh checkout and a
    later session continues the study), next to the outputs for the other scales."""
    if results is not None:
        return Path(results)
    if scale.name == "mini" and out == resolve_out(scale, None):
        return Path(__file__).resolve().parent / "results" / "study" / scale.name
    return out
