"""Command-line entry point: ``geoprop-fk <command>`` (also ``python -m geoprop_fk.cli``).

- ``demo``: the main job on the built-in default - the MuJoCo tabletop with the Panda: render a
  frame, project the EE with the scene camera's calibration, write the grounding overlay PNG,
  and print FK poses and EE pixels for a few configurations with the example camera file.
- ``collect``: scripted demonstrations into a zarr dataset (tabletop or MetaWorld).
- ``overlay``: a PNG of a camera frame with the projected EE and the grounded feature cell.
- ``calibrate``: intrinsics / hand-eye / board-pose calibration, and rendered test captures.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from .assets import CALIB_DIR

DEFAULT_CAMERA = CALIB_DIR / "panda_front.json"


def _print_fk(robot_name: str, camera_path: str, n: int, seed: int) -> None:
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


def write_overlay(
    kind: str, task: str, out: Path, size: int, seed: int, robot: str = "panda", steps: int = 0, scale: int = 2
) -> Path:
    """Render a frame, project the EE and draw the grounded cell (stride-16 grid)."""
    from .camera import FeatureGrid
    from .sim.collect import make_env
    from .viz import overlay_for_camera, save_png

    env = make_env(kind, task, (size, size), robot)
    try:
        obs, info = env.reset(seed=seed)
        if steps:
            from .sim.collect import expert_actor

            act, reset = expert_actor(kind, env)
            reset()
            for _ in range(steps):
                obs, _, _, _, info = env.step(act())
        name, camera = next(iter(info["cameras"].items()))
        image = obs["images"][name]
        grid = FeatureGrid.resnet(16, size, size)
        uv, _, visible = camera.project(obs["ee_pos"])
        print(
            f"{kind}/{task}: camera {name!r}, EE pixel(s) {uv.round(2).tolist()}, visible {visible.tolist()}, cell {grid.aligned_cell(torch.as_tensor(uv)).tolist()}"
        )
        return save_png(out, overlay_for_camera(image, camera, obs["ee_pos"], grid, scale))
    finally:
        env.close()


def _demo(args: argparse.Namespace) -> int:
    _print_fk(args.robot, args.camera, args.n, args.seed)
    path = write_overlay("tabletop", args.task, Path(args.out), args.size, args.seed, args.robot, steps=args.steps)
    print(f"wrote {path}")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from .sim.collect import collect_demos

    report = collect_demos(
        args.env, args.task, args.n, args.out, (args.size, args.size), args.seed, args.robot, progress=not args.quiet
    )
    print(
        f"wrote {report.path}: {report.succeeded} demos ({report.steps} steps), {report.failed} failed and dropped, "
        f"{report.seconds:.1f} s"
    )
    return 0


def _overlay(args: argparse.Namespace) -> int:
    path = write_overlay(args.env, args.task, Path(args.out), args.size, args.seed, args.robot, steps=args.steps)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geoprop-fk", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on the built-in default (MuJoCo tabletop, Panda)")
    demo.add_argument("--robot", default="panda", help="robot spec name or path (default: panda)")
    demo.add_argument("--task", default="pick_place", help="tabletop task (default: pick_place)")
    demo.add_argument(
        "--camera",
        default=str(DEFAULT_CAMERA),
        help="camera file for the FK printout (default: calib/panda_front.json)",
    )
    demo.add_argument("--n", type=int, default=4, help="number of configurations to print")
    demo.add_argument("--size", type=int, default=224, help="rendered image size (square)")
    demo.add_argument("--steps", type=int, default=40, help="expert steps before the overlay frame")
    demo.add_argument("--out", default="outputs/overlay.png", help="overlay PNG path")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)

    col = sub.add_parser("collect", help="collect scripted demonstrations into a zarr dataset")
    col.add_argument("--env", default="tabletop", choices=["tabletop", "metaworld"])
    col.add_argument(
        "--task", required=True, help="tabletop: press_button, push_puck, pick_place; metaworld: e.g. pick-place"
    )
    col.add_argument("--n", type=int, default=25, help="successful demos to collect")
    col.add_argument("--out", required=True, help="dataset path (<name>.zarr)")
    col.add_argument("--size", type=int, default=96, help="image size (square)")
    col.add_argument("--robot", default="panda", help="tabletop robot spec")
    col.add_argument("--seed", type=int, default=0, help="first episode seed")
    col.add_argument("--quiet", action="store_true", help="no progress bar")
    col.set_defaults(func=_collect)

    ov = sub.add_parser("overlay", help="PNG of a frame with the projected EE (red) and grounded cell (orange)")
    ov.add_argument("--env", default="tabletop", choices=["tabletop", "metaworld"])
    ov.add_argument("--task", default="pick_place")
    ov.add_argument("--out", default="outputs/overlay.png")
    ov.add_argument("--size", type=int, default=224)
    ov.add_argument("--robot", default="panda")
    ov.add_argument("--steps", type=int, default=0, help="expert steps before the frame")
    ov.add_argument("--seed", type=int, default=0)
    ov.set_defaults(func=_overlay)

    from .calibration.cli import add_parser as add_calibration_parser

    add_calibration_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as err:  # GeoPropError and friends: one clear line, no traceback
        print(f"geoprop-fk {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
