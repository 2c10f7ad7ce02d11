"""Command-line entry point: ``geoprop-fk <command>`` (also ``python -m geoprop_fk.cli``).

- ``demo``: the main job on the built-in default - the MuJoCo tabletop with the Panda: render a
  frame, project the EE with the scene camera's calibration, write the grounding overlay PNG,
  and print FK poses and EE pixels for a few configurations with the example camera file.
- ``collect``: scripted demonstrations into a zarr dataset or a LeRobotDataset (tabletop or MetaWorld).
- ``overlay``: a PNG of a camera frame with the projected EE and the grounded feature cell.
- ``inspect``: keys, episodes, steps, cameras of a dataset and joint values outside the limits.
- ``calibrate``: intrinsics / hand-eye / board-pose calibration, and rendered test captures.
- ``train``: train a Diffusion Policy (options: the fields of ``TrainConfig``, parsed by draccus).

Heavy modules (torch, mujoco, OpenCV) are imported inside the commands, so ``--help`` is fast.
Every option is validated before any work starts; errors are one line on stderr (exit code 2).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from .assets import CALIB_DIR
from .cli_options import REQUIRED, add_options
from .exceptions import GeoPropError
from .sim.task_names import ENV_KINDS, check_task

DEFAULT_CAMERA = CALIB_DIR / "panda_front.json"

#: Modules whose ``add_parser(subparsers)`` adds a subcommand (more plug in the same way).
SUBCOMMAND_MODULES: list[str] = ["geoprop_fk.calibration.cli", "geoprop_fk.training.cli", "geoprop_fk.evaluation.cli"]
#: Subcommands whose arguments another parser reads (draccus dataclass configs): ``run(argv)``.
PASSTHROUGH_COMMANDS: dict[str, str] = {"train": "geoprop_fk.training.cli"}
#: What a subcommand reports in one line (exit 2): the library's refusals of bad input and a
#: path that does not exist. A plain ValueError or anything else is a bug and keeps its traceback.
USER_ERRORS = (GeoPropError, FileNotFoundError)


# ---------------------------------------------------------------- validation (before any work)
def _at_least(args: argparse.Namespace, low: int, *names: str) -> None:
    """Refuse a flag below ``low`` (a flag left out, None, passes)."""
    for name in names:
        value = getattr(args, name)
        if value is not None and value < low:
            raise GeoPropError(f"--{name.replace('_', '-')} must be >= {low}, got {value}")


def _check_robot(robot: str) -> None:
    from .kinematics.spec import load_spec

    load_spec(robot)  # RobotSpecError names the unknown spec and the shipped ones


def _validate_demo(args: argparse.Namespace) -> None:
    _at_least(args, 1, "n", "size", "envs", "demos", "train_steps", "episodes", "image_size", "crop", "batch_size")
    _at_least(args, 0, "steps")
    _check_robot(args.robot)
    check_task("tabletop", args.task)
    from .policy.config import PREDICTION_TYPES

    if args.prediction_type is not None and args.prediction_type not in PREDICTION_TYPES:
        raise GeoPropError(f"--prediction-type must be one of {PREDICTION_TYPES}, got {args.prediction_type!r}")
    from .camera import Camera

    Camera.from_file(args.camera)  # CameraError: "camera file not found: ..." / malformed


def _validate_collect(args: argparse.Namespace) -> None:
    _at_least(args, 1, "n", "size")
    if args.overwrite and args.append:
        raise GeoPropError("--overwrite and --append exclude each other: replace the dataset or add to it")
    if args.env == "tabletop":
        _check_robot(args.robot)
        if args.marker:
            from .sim.scene import tabletop_layout

            if tabletop_layout(args.robot).marker is None:
                raise GeoPropError(
                    f"--marker: robot {args.robot!r} has no tabletop.marker in its spec (robots/panda.yaml has one)"
                )
        if args.wrist_camera:
            from .sim.scene import tabletop_layout

            if tabletop_layout(args.robot).wrist_camera is None:
                raise GeoPropError(
                    f"--wrist-camera: robot {args.robot!r} has no tabletop.wrist_camera in its spec "
                    "(robots/panda.yaml and robots/so101.yaml have one)"
                )
    elif args.marker or args.wrist_camera:
        option = "--marker" if args.marker else "--wrist-camera"
        raise GeoPropError(f"{option} is a tabletop option; the {args.env} env has none")
    check_task(args.env, args.task)
    out = Path(args.out)
    if out.exists() and not (args.overwrite or args.append):
        raise GeoPropError(f"{out} already exists; pass --overwrite to replace it or --append to add episodes to it")
    if args.append and not out.exists():
        raise GeoPropError(f"--append: {out} does not exist (leave out --append to create it)")
    if args.append and args.format != "zarr":
        raise GeoPropError(f"--append works on zarr stores only, not --format {args.format}")


def _validate_overlay(args: argparse.Namespace) -> None:
    _at_least(args, 1, "size")
    _at_least(args, 0, "steps")
    if args.env == "tabletop":
        _check_robot(args.robot)
    check_task(args.env, args.task)


def _validate_inspect(args: argparse.Namespace) -> None:
    if not Path(args.dataset).exists():
        raise GeoPropError(f"dataset not found: {args.dataset}")
    if args.margin < 0:
        raise GeoPropError(f"--margin must be >= 0, got {args.margin}")


# ---------------------------------------------------------------- commands
def _print_fk(robot_name: str, camera_path: str, n: int, seed: int) -> None:
    import torch

    from .camera import Camera
    from .kinematics import RobotModel

    robot = RobotModel.from_spec(robot_name, dtype=torch.float64)
    camera = Camera.from_file(camera_path)
    gen = torch.Generator().manual_seed(seed)
    # The home pose, then random joint offsets of +-0.3 rad around it (kept within the limits).
    offsets = (torch.rand(n - 1, robot.num_joints, generator=gen, dtype=torch.float64) - 0.5) * 0.6
    limits = robot.joint_limits
    q = torch.cat([robot.home()[None], robot.home() + offsets]).clamp(limits[:, 0], limits[:, 1])
    poses = robot(q)
    print(f"robot {robot.name}: {robot.num_joints} joints {robot.joint_names}")
    print(f"EE links: {robot.ee_links}; camera: {camera}")
    uv, depth, visible = camera.project(poses.position)
    for i in range(len(q)):
        for a, arm in enumerate(robot.arm_names):
            pos = poses.position[i, a].tolist()
            quat = poses.quat_wxyz[i, a].tolist()
            print(
                f"  config {i} {arm}: position [m] = ({pos[0]:+.4f}, {pos[1]:+.4f}, {pos[2]:+.4f})  "
                f"quat_wxyz = ({quat[0]:+.4f}, {quat[1]:+.4f}, {quat[2]:+.4f}, {quat[3]:+.4f})  "
                f"pixel = ({uv[i, a, 0]:.1f}, {uv[i, a, 1]:.1f}) depth {depth[i, a]:.3f} m"
                f"{'' if visible[i, a] else ' (outside the image)'}"
            )


def _demo(args: argparse.Namespace) -> int:
    _print_fk(args.robot, args.camera, args.n, args.seed)
    from .sim.overlay import write_overlay

    path = write_overlay("tabletop", args.task, Path(args.out), args.size, args.seed, args.robot, steps=args.steps)
    print(f"wrote {path}")
    if args.no_policy:
        return 0
    from dataclasses import replace

    from .main_job import FULL, QUICK, SETTING_FLAGS, run_main_job

    settings = replace(FULL if args.full else QUICK, task=args.task, robot=args.robot, seed=args.seed)
    overrides = {name: getattr(args, name) for name in SETTING_FLAGS if getattr(args, name) is not None}
    settings = replace(settings, **overrides)
    run_main_job(settings, args.out_dir, n_envs=args.envs, progress=not args.quiet)
    return 0


def _collect(args: argparse.Namespace) -> int:
    from .sim.collect import collect_demos

    report = collect_demos(
        args.env,
        args.task,
        args.n,
        args.out,
        (args.size, args.size),
        args.seed,
        args.robot,
        progress=not args.quiet,
        overwrite=args.overwrite,
        append=args.append,
        out_format=args.format,
        marker=args.marker,
        wrist_camera=args.wrist_camera,
    )
    added = f"added {report.succeeded} demos to" if args.append else f"wrote {report.succeeded} demos to"
    print(
        f"{added} {report.path} ({report.steps} steps; {report.total_episodes} episodes in the dataset), "
        f"{report.failed} failed and dropped, {report.seconds:.1f} s"
    )
    if report.interrupted:
        more = f"--append --n {args.n - report.succeeded}" if args.format == "zarr" else "another --out"
        print(f"collect: interrupted; the demos recorded before it are kept: add the others with {more}")
        return 130
    return 0


def _overlay(args: argparse.Namespace) -> int:
    from .sim.overlay import write_overlay

    path = write_overlay(args.env, args.task, Path(args.out), args.size, args.seed, args.robot, steps=args.steps)
    print(f"wrote {path}")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from .data import EpisodeStore
    from .data.lerobot_format import is_lerobot_dataset

    if is_lerobot_dataset(args.dataset):
        return _inspect_lerobot(args)
    store = EpisodeStore(args.dataset, check_limits=False)  # integrity is verified; limits are counted below
    attrs = store.attrs
    print(
        f"{store.path}: env {attrs.get('env')}, task {attrs.get('task')}, robot {attrs.get('robot')}, "
        f"{store.n_episodes} episodes, {store.n_steps} steps, image size {attrs.get('image_size')}"
    )
    for key in store.keys:
        arr = store.root["data"][key]
        print(f"  data/{key}: shape {tuple(arr.shape)} {arr.dtype}")
    print(f"  cameras: {sorted(attrs.get('cameras', {}))}")
    robot = None
    if attrs.get("env") == "metaworld":  # the Sawyer MJCF model comes from the simulator
        from .sim.metaworld_env import MetaWorldEnv

        env = MetaWorldEnv(str(attrs.get("task")), render_images=False)
        robot = env.robot
        env.close()
    outside, total, what = store.count_outside_limits(robot=robot, margin=0.0)
    far, _, _ = store.count_outside_limits(robot=robot, margin=args.margin)
    print(f"  joint values outside the limits: {outside} of {total}, more than {args.margin:g} outside: {far} ({what})")
    return 0


def _inspect_lerobot(args: argparse.Namespace) -> int:
    """``inspect`` of a LeRobotDataset folder: its keys in geoprop-fk's names and robot units."""
    from .data.lerobot_format import LeRobotEpisodeSource

    source = LeRobotEpisodeSource(args.dataset)
    attrs = source.attrs
    print(
        f"{source.path} (LeRobotDataset): env {attrs.get('env')}, task {attrs.get('task')}, robot "
        f"{attrs.get('robot')}, {source.n_episodes} episodes, {source.n_steps} steps, image size {attrs.get('image_size')}"
    )
    for key in source.keys:
        if key.startswith("img"):
            print(f"  {key}: video")
        else:
            arr = source.array(key)
            print(f"  {key}: shape {tuple(arr.shape)} {arr.dtype}")
    print(f"  cameras: {sorted(attrs.get('cameras', {}))}")
    robot = source.robot_model()
    if robot is None or "qpos" not in source.keys:
        print(f"  joint values outside the limits: not checked (robot {attrs.get('robot')!r} is not a spec in robots/)")
        return 0
    q = source.array("qpos")
    outside = int(robot.outside_limits(q).sum())
    far = int(robot.outside_limits(q, margin=args.margin).sum())
    print(
        f"  joint values outside the limits: {outside} of {q.size}, more than {args.margin:g} outside: {far} "
        f"(qpos in radians against {robot.name}'s limits)"
    )
    return 0


# ---------------------------------------------------------------- parser
def _add_demo(sub: argparse._SubParsersAction) -> None:
    from .main_job import FULL, QUICK, SETTING_FLAGS  # plain settings, no heavy imports

    demo = sub.add_parser("demo", help="run the main job on the built-in default (MuJoCo tabletop, Panda)")
    full = f"{FULL.demos} demos, {FULL.image_size} px, {FULL.train_steps} steps, {FULL.episodes} episodes"
    add_options(
        demo,
        ("--robot", "panda", "robot spec name or path"),
        ("--task", "press_button", "tabletop task: press_button, push_puck, pick_place"),
        ("--camera", str(DEFAULT_CAMERA), "camera file for the FK printout"),
        ("--n", 4, "number of configurations to print"),
        ("--size", 224, "rendered image size in pixels, square"),
        ("--steps", 40, "expert steps before the overlay frame"),
        ("--out", "outputs/overlay.png", "overlay PNG path"),
        ("--seed", 0, "seed of the configurations and the scene"),
        ("--no-policy", False, "only the FK printout and the overlay, no collect/train/evaluate"),
        ("--full", False, f"the full setting ({full}) instead of the quick one"),
        ("--out-dir", "outputs", "folder of the demos, the run and the results"),
    )
    for name, (older, text) in SETTING_FLAGS.items():
        quick, full_value = getattr(QUICK, name), getattr(FULL, name)
        demo.add_argument(
            f"--{name.replace('_', '-')}",
            *older,
            dest=name,
            type=type(quick),
            default=None,
            help=f"{text} (default: {quick}" + (f"; --full: {full_value})" if full_value != quick else ")"),
        )
    add_options(demo, ("--envs", 2, "parallel evaluation envs"), ("--quiet", False, "no progress bars"))
    demo.set_defaults(func=_demo, validate=_validate_demo)


def _add_collect(sub: argparse._SubParsersAction) -> None:
    col = sub.add_parser("collect", help="collect scripted demonstrations into a zarr dataset or a LeRobotDataset")
    lerobot = "LeRobotDataset (videos; cameras and robot spec in meta/geoprop.json; needs pip install -e '.[lerobot]')"
    add_options(
        col,
        ("--env", "tabletop", "environment kind", {"choices": ENV_KINDS}),
        ("--task", REQUIRED, "tabletop: press_button, push_puck, pick_place; metaworld: e.g. pick-place"),
        ("--n", 25, "successful demos to collect"),
        ("--out", REQUIRED, "dataset path: <name>.zarr, or the LeRobotDataset folder with --format lerobot"),
        ("--format", "zarr", f"zarr store, or {lerobot}", {"choices": ("zarr", "lerobot")}),
        ("--size", 96, "image size in pixels, square"),
        ("--robot", "panda", "tabletop robot spec"),
        ("--seed", 0, "first episode seed; with --append, seeds already in the dataset are skipped"),
        ("--marker", False, "tabletop: the robot's ArUco marker on its gripper (its spec's tabletop.marker)"),
        (
            "--wrist-camera",
            False,
            "tabletop: also record the eye-in-hand camera 'wrist' (its spec's tabletop.wrist_camera)",
        ),
        ("--quiet", False, "no progress bar"),
        ("--overwrite", False, "replace an existing dataset at --out, atomically"),
        ("--append", False, "add episodes to the existing compatible dataset at --out, atomically"),
    )
    col.set_defaults(func=_collect, validate=_validate_collect)


def _add_overlay(sub: argparse._SubParsersAction) -> None:
    ov = sub.add_parser("overlay", help="PNG of a frame with the projected EE (red) and grounded cell (orange)")
    add_options(
        ov,
        ("--env", "tabletop", "environment kind", {"choices": ENV_KINDS}),
        ("--task", "pick_place", "task of the environment"),
        ("--out", "outputs/overlay.png", "overlay PNG path"),
        ("--size", 224, "rendered image size in pixels, square"),
        ("--robot", "panda", "tabletop robot spec"),
        ("--steps", 0, "expert steps before the frame"),
        ("--seed", 0, "scene seed"),
    )
    ov.set_defaults(func=_overlay, validate=_validate_overlay)


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    ins = sub.add_parser("inspect", help="verify a dataset; print keys, episodes, steps, cameras, joint-limit count")
    ins.add_argument("dataset", help="dataset path (<name>.zarr, or a LeRobotDataset folder)")
    ins.add_argument(
        "--margin",
        type=float,
        default=0.1,
        help="also count values further than this outside the limits (rad or m; opening a dataset for "
        "training refuses those) (default: %(default)s)",
    )
    ins.set_defaults(func=_inspect, validate=_validate_inspect)


BUILTIN_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_demo,
    _add_collect,
    _add_overlay,
    _add_inspect,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``geoprop-fk`` parser: built-in subcommands, then one per :data:`SUBCOMMAND_MODULES`."""
    parser = argparse.ArgumentParser(
        prog="geoprop-fk", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in BUILTIN_SUBCOMMANDS:
        add(sub)
    for module in SUBCOMMAND_MODULES:
        importlib.import_module(module).add_parser(sub)
    return parser


_NEGATIVE_LIST = re.compile(r"^-\.?\d[^,]*(,[^,]*)+$")


def attach_negative_lists(argv: list[str]) -> list[str]:
    """``--opt -0.02,0,0`` -> ``--opt=-0.02,0,0``: argparse reads a value that starts with ``-``
    as an option unless it is one plain number, so a comma list starting with a negative number
    would be refused ("expected one argument"). No option name holds a comma, so no option is
    joined by mistake."""
    out: list[str] = []
    for token in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.match(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def _one_line_warning(message: Warning | str, category: type[Warning], *_: object, **__: object) -> str:
    """A warning as the command line prints it: ``warning: <message>``, without the source line."""
    return f"warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; warnings print as ``warning: <message>`` lines while it runs."""
    import warnings

    formatwarning = warnings.formatwarning
    warnings.formatwarning = _one_line_warning  # type: ignore[assignment]
    try:
        return _run(list(sys.argv[1:] if argv is None else argv))
    finally:
        warnings.formatwarning = formatwarning


def _run(argv: list[str]) -> int:
    if argv and argv[0] in PASSTHROUGH_COMMANDS:
        try:
            return int(importlib.import_module(PASSTHROUGH_COMMANDS[argv[0]]).run(argv[1:]))
        except USER_ERRORS as err:
            print(f"geoprop-fk {argv[0]}: error: {err}", file=sys.stderr)
            return 2
    args = build_parser().parse_args(attach_negative_lists(argv))
    try:
        validate = getattr(args, "validate", None)
        if validate is not None:
            validate(args)
        return int(args.func(args))
    except USER_ERRORS as err:  # bad input: one clear line; any other exception is a bug and keeps its traceback
        print(f"geoprop-fk {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
