"""Command-line entry point: ``geoprop-fk <command>`` (also ``python -m geoprop_fk.cli``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import torch

from .assets import CALIB_DIR

DEFAULT_CAMERA = CALIB_DIR / "panda_front.json"


def _demo(args: argparse.Namespace) -> int:
    """The main job on the built-in default: FK of the robot for a few configurations and the EE
    pixel in the example camera."""
    from .camera import Camera
    from .kinematics import RobotModel

    robot = RobotModel.from_spec(args.robot, dtype=torch.float64)
    camera = Camera.from_file(args.camera)
    gen = torch.Generator().manual_seed(args.seed)
    # The home pose, then random joint offsets of +-0.3 rad around it (kept within the limits).
    offsets = (torch.rand(args.n - 1, robot.num_joints, generator=gen, dtype=torch.float64) - 0.5) * 0.6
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
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="geoprop-fk", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on the built-in default")
    demo.add_argument("--robot", default="panda", help="robot spec name or path (default: panda)")
    demo.add_argument("--camera", default=str(DEFAULT_CAMERA), help="camera file (default: calib/panda_front.json)")
    demo.add_argument("--n", type=int, default=4, help="number of configurations")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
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
