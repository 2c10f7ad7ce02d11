"""The study's scales, tables and cells (what ``benchmarks/study.py`` runs, in which order).

A *cell* is one number of one table: (table, task, variant, backbone, seed, steps). A *run* is
one training run (its folder, checkpoint and saved policy); tables share a run where their
(task, variant, backbone, seed, steps) agree: the ablation's GeoProp is the main table's run,
and so is the learning curve's point at the main table's step count. Every other curve point is
a run with its own full schedule.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.sim.task_names import env_kind_of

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
#: Evaluation env seeds start here, far from every demonstration seed (training seed s collects
#: its demonstrations from seed DEMO_SEED_STRIDE * s upwards, at most 2n attempts); held-out is
#: checked per cell on the initial configurations themselves (evaluation.heldout.shared_configs).
EVAL_SEED_START = 10_000
DEMO_SEED_STRIDE = 1_000


class StudyError(GeoPropError):
    """A study cell that cannot run or be reported as asked (e.g. its saved settings differ)."""


@dataclass(frozen=True)
class EnvSettings:
    """What a scale fixes per environment kind (images, camera, grounding grid, episode cap).

    Attributes:
        image_size: recorded images (square, px); crop: the policy's crop (px).
        camera: the env camera the policy sees.
        sampling_stride: the backbone level the EE is sampled from (None: 16, the paper's).
        max_steps: evaluation episode cap (None: the task's own).
        ee_position_key: the grounded point in Cartesian mode (MetaWorld: ``ee_pos`` = the hand
            body, ``tcp_pos`` = between the fingers).
    """

    image_size: int
    crop: int
    camera: str
    sampling_stride: int | None = None
    max_steps: int | None = None
    ee_position_key: str = "ee_pos"

    @property
    def cells_across_crop(self) -> int:
        """Feature cells of the sampling grid across the crop (cell j centred on pixel stride * j)."""
        return len(range(0, self.crop, self.sampling_stride or 16))


@dataclass(frozen=True)
class Scale:
    """Everything one scale of the study fixes (sizes, steps, tasks, seeds, episodes).

    ``steps`` > 0 trains every main/ablation run for that many optimiser steps; 0 means
    ``epochs`` passes (the paper's protocol). Every learning-curve point is a run with its own
    full schedule of ``curve_steps[i]`` steps (epochs when ``steps`` is 0); the point equal to
    the main table's is the main table's run.
    """

    name: str
    tabletop: EnvSettings
    metaworld: EnvSettings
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
    episodes: int  # evaluation episodes per training seed (the same env seeds for every seed and variant)
    seeds: tuple[int, ...]
    steps: int
    epochs: int
    main_tasks: tuple[str, ...]  # priority order
    main_extra_tasks: tuple[str, ...]  # as far as the budget allows (after the curve and ablation)
    curve_tasks: tuple[str, ...]
    ablation_tasks: tuple[str, ...]
    curve_steps: tuple[int, ...] = ()
    ablation_seeds: tuple[int, ...] | None = None  # None: ``seeds``
    curve_seeds: tuple[int, ...] | None = None  # None: ``seeds``
    prediction_type: str = "epsilon"
    lookahead_steps: int = 1
    history_stride: int = 1
    global_pool_level: int = -1
    #: every training seed trains on its own demonstrations (collected from DEMO_SEED_STRIDE * seed):
    #: the seed then replicates data, initial weights and data order together
    demos_per_seed: bool = False
    n_envs: int = 2
    num_workers: int = 0  # DataLoader workers of the training runs (0: load in the training process)
    paper_preset: bool = False
    default_tables: tuple[str, ...] = TABLES
    notes: str = ""

    @property
    def unit(self) -> str:
        return "steps" if self.steps > 0 else "epochs"

    @property
    def main_amount(self) -> int:
        """Steps (or epochs) of a main/ablation run."""
        return self.steps if self.steps > 0 else self.epochs

    def env(self, kind: str) -> EnvSettings:
        return self.tabletop if kind == "tabletop" else self.metaworld


QUICK = Scale(
    name="quick",
    tabletop=EnvSettings(image_size=48, crop=40, camera="front", sampling_stride=8, max_steps=12),
    metaworld=EnvSettings(image_size=48, crop=40, camera="corner", sampling_stride=8, max_steps=12),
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
    seeds=(0, 1),
    steps=6,
    epochs=1,
    curve_steps=(3, 6),
    ablation_seeds=(0,),
    curve_seeds=(0,),
    prediction_type="sample",
    lookahead_steps=2,
    history_stride=2,
    demos_per_seed=True,
    main_tasks=("sweep-into", "press_button"),
    main_extra_tasks=(),
    curve_tasks=("sweep-into",),
    ablation_tasks=("sweep-into",),
    n_envs=1,
    default_tables=("main",),
    notes="machinery check only: a few steps, numbers mean nothing",
)

#: The CPU study (2-core machine), with the settings the pilot chose (RESULTS.md, settings;
#: BENCHMARKS.md, "Study pilot").
MINI = Scale(
    name="mini",
    tabletop=EnvSettings(image_size=64, crop=56, camera="front", sampling_stride=4),
    metaworld=EnvSettings(
        image_size=64, crop=56, camera="corner", sampling_stride=4, max_steps=200, ee_position_key="tcp_pos"
    ),
    backbones=("resnet18",),
    backbone_width=16,
    d_model=64,
    down_dims=(64, 128, 256),
    action_horizon=16,
    n_action_steps=8,
    ddim_steps=10,
    precision="fp32",
    batch_size=32,
    lr=1e-3,  # the short schedule's rate: 1e-4 left the loss 5x higher after 800 steps (main job)
    demos=20,
    episodes=50,
    seeds=(1, 2, 3),  # seed 0 is the pilot's (its runs chose the settings: not evidence)
    steps=1600,  # the pilot: press_button's best variant 30% at 800 steps, 87% at 1600 (PILOT.md)
    epochs=1,
    curve_steps=(400, 800, 1600),
    ablation_seeds=(1, 2, 3),
    curve_seeds=(1,),
    prediction_type="sample",
    lookahead_steps=8,
    history_stride=2,
    demos_per_seed=True,
    notes="the CPU study for the 2-core machine (settings chosen by the pilot, see below)",
    main_tasks=("press_button", "sweep-into", "push-wall"),
    main_extra_tasks=(),
    curve_tasks=("press_button",),
    ablation_tasks=("press_button",),
)

PAPER = Scale(
    name="paper",
    tabletop=EnvSettings(image_size=256, crop=224, camera="front"),
    metaworld=EnvSettings(image_size=256, crop=224, camera="corner"),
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
    curve_steps=(25, 50, 100),
    main_tasks=("sweep-into", "push-wall", "pick-place-wall", "sweep", "push", "press_button"),
    main_extra_tasks=("basketball", "hand-insert", "pick-place", "button-press"),
    curve_tasks=("sweep-into",),
    ablation_tasks=("sweep-into", "pick-place-wall"),
    num_workers=4,
    paper_preset=True,
    notes="the paper's protocol: 224 px crops, ResNet-18 and ViT-B/16, 100 epochs, 2 seeds x 25 rollouts (GPU)",
)

SCALES = {s.name: s for s in (QUICK, MINI, PAPER)}


@dataclass(frozen=True)
class Cell:
    """One table entry and the run it reads (a run trained for ``steps`` steps, or epochs)."""

    table: str
    task: str
    variant: str
    backbone: str
    seed: int
    run: str  # run folder relative to the scale's output folder
    steps: int

    @property
    def env(self) -> str:
        return env_kind_of(self.task)

    @property
    def encoder(self) -> str:
        return ENCODER_OF[self.variant]

    @property
    def key(self) -> str:
        """``table/task/variant[@backbone][#seed][/N]``: unique within a plan (N: a curve point)."""
        return f"{self.table}/{self.task}/{self.variant}" + self.suffix

    @property
    def suffix(self) -> str:
        out = ""
        if self.backbone != "resnet18":
            out += f"@{self.backbone}"
        if self.seed:
            out += f"#s{self.seed}"
        if self.table == "curve":
            out += f"/{self.steps}"
        return out

    @property
    def result_path(self) -> str:
        return f"{self.run}/result.json"

    @property
    def eval_path(self) -> str:
        return f"{self.run}/eval.json"


def _run_name(task: str, variant: str, backbone: str, seed: int, scale: Scale, steps: int) -> str:
    name = variant
    if len(scale.backbones) > 1:
        name += f"-{backbone}"
    if len(scale.seeds) > 1 or seed:
        name += f"-s{seed}"
    if steps != scale.main_amount:
        name += f"-{steps}{scale.unit}"
    return f"{task}/{name}"


def plan(
    scale: Scale,
    tables: tuple[str, ...] | None = None,
    tasks: tuple[str, ...] | None = None,
    seeds: tuple[int, ...] | None = None,
    variants: tuple[str, ...] | None = None,
    amounts: tuple[int, ...] | None = None,
) -> list[Cell]:
    """Every cell of the selected tables in run order: the main table's core tasks (seed by seed:
    all variants of seed 0, then seed 1, ...), the learning curve, the ablation, then the main
    table's extra tasks. ``tasks`` replaces every selected table's task list; ``seeds`` keeps only
    the cells of those training seeds (two processes can then share one task's cells);
    ``variants`` keeps only those variants' cells (a reduced ablation); ``amounts`` only the cells
    of those step (or epoch) counts (some of the learning curve's points)."""
    tables = tuple(tables or scale.default_tables)
    bad = sorted(set(tables) - set(TABLES))
    if bad:
        raise StudyError(f"unknown tables {bad}; choose from {TABLES}")
    main_core = tasks if tasks is not None else scale.main_tasks
    main_extra = () if tasks is not None else scale.main_extra_tasks
    curve_tasks = tasks if tasks is not None else scale.curve_tasks
    ablation_tasks = tasks if tasks is not None else scale.ablation_tasks
    seeds_of = {
        "main": scale.seeds,
        "curve": scale.curve_seeds or scale.seeds,
        "ablation": scale.ablation_seeds or scale.seeds,
    }

    def block(table: str, task_list: tuple[str, ...], variants: tuple[str, ...]) -> list[Cell]:
        amounts = scale.curve_steps if table == "curve" else (scale.main_amount,)
        return [
            Cell(table, task, variant, backbone, seed, _run_name(task, variant, backbone, seed, scale, steps), steps)
            for task in task_list
            for backbone in scale.backbones
            for seed in seeds_of[table]
            for steps in amounts
            for variant in variants
        ]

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
        try:
            env_kind_of(task)
        except GeoPropError as err:
            raise StudyError(str(err)) from err
    order = _only(order, "seed", seeds, "seeds")
    order = _only(order, "variant", variants, "variants")
    return _only(order, "steps", amounts, "step counts")


def _only(cells: list[Cell], field: str, wanted: tuple | None, what: str) -> list[Cell]:
    """The cells whose ``field`` is one of ``wanted`` (all when None); a wanted value no cell has
    is refused by name."""
    if wanted is None:
        return cells
    planned = list(dict.fromkeys(getattr(c, field) for c in cells))
    bad = sorted(set(wanted) - set(planned))
    if bad:
        raise StudyError(f"{what} {bad} are not in the selected tables; theirs are {planned}")
    return [c for c in cells if getattr(c, field) in wanted]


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
    from geoprop_fk.policy.config import STATE_MODE_OF_ENV

    env = scale.env(cell.env)
    common: dict[str, Any] = {
        "encoder": cell.encoder,
        "state_mode": STATE_MODE_OF_ENV[cell.env],
        "camera": env.camera,
        "backbone": cell.backbone,
        "state_hidden": state_hidden,
        "prediction_type": scale.prediction_type,
        "lookahead_steps": scale.lookahead_steps,
        "history_stride": scale.history_stride,
        "global_pool_level": scale.global_pool_level,
        "sampling_stride": env.sampling_stride,
        "image_size": None,  # the demonstrations are recorded at the policy's image size
        "crop_size": (env.crop, env.crop),
    }
    if cell.env == "metaworld":
        common["ee_position_key"] = env.ee_position_key
    if scale.paper_preset:
        return PolicyConfig.paper(**common)
    return PolicyConfig.cpu(
        **common,
        backbone_width=scale.backbone_width,
        d_model=scale.d_model,
        down_dims=scale.down_dims,
        diffusion_step_embed_dim=scale.d_model,
        action_horizon=scale.action_horizon,
        n_action_steps=scale.n_action_steps,
        num_inference_steps=scale.ddim_steps,
    )


def _probe(scale: Scale, cell: Cell) -> tuple[Any, int]:
    """(camera, action size) of the cell's env, without rendering."""
    env = scale.env(cell.env)
    return _env_probe(cell.env, cell.task, env.image_size, env.camera)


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

    from geoprop_fk.policy import DiffusionPolicy

    camera, action_dim = _probe(scale, cell)
    pcfg = replace(policy_config(scale, cell, state_hidden), action_dim=action_dim)
    if pcfg.state_mode == "joint":
        pcfg = replace(pcfg, robot="panda")
    # built on the CPU (a second or two): under torch.device("meta") the robot's joint limits,
    # which joint-mode policies copy for their action clamp, would have no data
    policy = DiffusionPolicy(pcfg, camera)
    return sum(p.numel() for p in policy.parameters())


@cache
def matched_state_hidden(scale: Scale, task: str, backbone: str) -> dict[str, int]:
    """Hidden width of the Vanilla state MLP that gives the policy GeoProp's parameter count.

    The count is linear in the width h (one hidden layer: (in + 1) h + (h + 1) d), so two
    counts give the slope and the width is solved, then checked by building it.
    Returns {state_hidden, params, geoprop_params, vanilla_params}.
    """
    cell = Cell("ablation", task, "geoprop", backbone, 0, "", scale.main_amount)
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
    return scale.env(cell.env).max_steps


def demo_seed(scale: Scale, seed: int) -> int:
    """First env seed of the demonstrations training seed ``seed`` uses."""
    return DEMO_SEED_STRIDE * seed if scale.demos_per_seed else 0


def demo_name(scale: Scale, seed: int) -> str:
    """The demonstration store of a training seed, relative to ``<out>/<task>/``."""
    return f"demos_s{seed}.zarr" if scale.demos_per_seed else "demos.zarr"


def run_settings(scale: Scale, cell: Cell) -> dict[str, Any]:
    """Every setting the cell's run depends on, JSON-ready (paths excluded)."""
    state_hidden = None
    if cell.variant == "vanilla_matched":
        state_hidden = matched_state_hidden(scale, cell.task, cell.backbone)["state_hidden"]
    pcfg = policy_config(scale, cell, state_hidden)
    size = scale.env(cell.env).image_size
    return {
        "env": cell.env,
        "task": cell.task,
        "variant": cell.variant,
        "demos": {"n": scale.demos, "image_size": [size, size], "seed": demo_seed(scale, cell.seed)},
        "policy": pcfg.to_dict(),
        "train": {
            scale.unit: cell.steps,
            "batch_size": scale.batch_size,
            "lr": scale.lr,
            "precision": scale.precision,
            "seed": cell.seed,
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
    (``benchmarks/results/study/mini``, so the finished cells survive a fresh checkout, where a
    rerun continues the study), next to the outputs for the other scales."""
    if results is not None:
        return Path(results)
    if scale.name == "mini" and out == resolve_out(scale, None):
        return Path(__file__).resolve().parent / "results" / "study" / scale.name
    return out
