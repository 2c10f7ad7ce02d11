"""``geoprop-fk calibrate ...``: intrinsics, hand-eye extrinsics, board-pose extrinsics, and the
rendered capture generator used to validate them.

Nothing is written unless the calibration succeeded; camera files are written atomically.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from ..camera import Camera
from .boards import CalibrationError, parse_board


def add_parser(sub: argparse._SubParsersAction) -> None:
    cal = sub.add_parser("calibrate", help="calibrate a camera from checkerboard / ChArUco images")
    csub = cal.add_subparsers(dest="calib_command", required=True)

    def board_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--board", required=True, help="COLSxROWS inner corners (e.g. 9x6) or a board YAML (calib/boards/)"
        )
        p.add_argument("--square", type=float, default=None, help="square size in metres (with COLSxROWS)")

    intr = csub.add_parser("intrinsics", help="intrinsics from a folder of board images")
    intr.add_argument("--images", required=True, help="folder of board images")
    board_args(intr)
    intr.add_argument("--out", required=True, help="camera file to write (e.g. calib/my_camera.json)")
    intr.add_argument("--min-views", type=int, default=5)
    intr.add_argument("--reject-px", type=float, default=1.0, help="drop views with a larger RMS error")
    intr.add_argument("--rational", action="store_true", help="rational distortion model (8 coefficients)")
    intr.add_argument("--tangential", action="store_true", help="also estimate tangential distortion p1, p2")
    intr.add_argument("--png", default=None, help="write detected/reprojected corners of the worst view")
    intr.set_defaults(func=_intrinsics)

    he = csub.add_parser("handeye", help="eye-to-hand extrinsics: board on the gripper, camera fixed")
    he.add_argument("--images", required=True, help="folder of board images (sorted by name)")
    he.add_argument("--joints", required=True, help="JSON {joint_names, q: [[...], ...]} one row per image")
    he.add_argument("--robot", default="panda", help="robot spec")
    he.add_argument("--intrinsics", required=True, help="camera file with the intrinsics")
    board_args(he)
    he.add_argument("--out", required=True)
    he.add_argument("--no-refine", action="store_true", help="OpenCV's calibrateHandEye only")
    he.add_argument("--refine-intrinsics", action="store_true", help="also refine fx, fy, cx, cy")
    he.add_argument("--png", default=None, help="write detected vs FK-reprojected corners of one view")
    he.set_defaults(func=_handeye)

    bp = csub.add_parser("board-pose", help="extrinsics from one image of a board at a known pose in the base frame")
    bp.add_argument("--image", required=True)
    bp.add_argument("--intrinsics", required=True)
    bp.add_argument("--board-pose", required=True, help="JSON with T_world_board (4x4)")
    board_args(bp)
    bp.add_argument("--out", required=True)
    bp.set_defaults(func=_board_pose)

    ren = csub.add_parser("render", help="render a capture session in the simulator (with ground truth)")
    ren.add_argument("--kind", choices=["intrinsics", "handeye"], default="intrinsics")
    ren.add_argument("--out", required=True, help="folder for images, joints.json and truth.json")
    ren.add_argument("--views", type=int, default=20)
    ren.add_argument("--seed", type=int, default=0)
    ren.set_defaults(func=_render)


def _intrinsics(args: argparse.Namespace) -> int:
    from .detect import read_image
    from .intrinsics import calibrate_intrinsics
    from .report_png import save_corner_png

    board = parse_board(args.board, args.square)
    result = calibrate_intrinsics(
        args.images,
        board,
        args.min_views,
        args.reject_px,
        args.rational,
        name=Path(args.out).stem,
        tangential=args.tangential,
    )
    print(result.report())
    path = result.camera.save(args.out)
    print(f"wrote {path}")
    if args.png:
        worst = max(result.per_view_px, key=result.per_view_px.get)
        img_path = Path(args.images) / worst
        from .detect import detect_corners

        corners, ids = detect_corners(read_image(img_path), board)
        T = result.extrinsics[worst]
        reproj, _, _ = result.camera.with_extrinsics(T).project(board.object_points()[ids])
        save_corner_png(
            args.png, read_image(img_path), corners, reproj, f"{worst}: {result.per_view_px[worst]:.3f} px RMS"
        )
        print(f"wrote {args.png}")
    return 0


def _load_joints(path: str, joint_names: list[str]) -> np.ndarray:
    try:
        data = json.loads(Path(path).read_text())
        q = np.asarray(data["q"], dtype=np.float64)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: expected JSON {{joint_names, q: [[...], ...]}}: {err}") from err
    names = data.get("joint_names", joint_names)
    if list(names) != list(joint_names):
        order = [list(names).index(n) for n in joint_names if n in names]
        if len(order) != len(joint_names):
            raise CalibrationError(f"{path}: joint_names {names} do not cover the robot's {joint_names}")
        q = q[:, order]
    return q


def _handeye(args: argparse.Namespace) -> int:
    from ..kinematics import RobotModel
    from .detect import detect_corners, list_images, read_image
    from .extrinsics import calibrate_hand_eye
    from .report_png import save_corner_png

    board = parse_board(args.board, args.square)
    robot = RobotModel.from_spec(args.robot, dtype=torch.float64)
    camera = Camera.from_file(args.intrinsics)
    images = list_images(args.images)
    q = _load_joints(args.joints, robot.joint_names)
    result = calibrate_hand_eye(
        camera, robot, images, q, board, refine=not args.no_refine, refine_intrinsics=args.refine_intrinsics
    )
    print(result.report())
    path = result.camera.save(args.out)
    print(f"wrote {path}")
    if args.png:
        found = detect_corners(read_image(images[0]), board)
        if found is not None:
            T_world = robot(torch.as_tensor(q[0])).matrix[0].numpy() @ result.T_ee_board
            pts = (T_world @ np.c_[board.object_points(), np.ones(board.n_corners)].T).T[:, :3]
            reproj, _, _ = result.camera.project(pts[found[1]])
            save_corner_png(
                args.png,
                read_image(images[0]),
                found[0],
                reproj,
                f"{images[0].name}: FK-predicted (red) vs detected (green)",
            )
            print(f"wrote {args.png}")
    return 0


def _board_pose(args: argparse.Namespace) -> int:
    from .extrinsics import extrinsics_from_board_pose

    board = parse_board(args.board, args.square)
    camera = Camera.from_file(args.intrinsics)
    try:
        T = np.asarray(json.loads(Path(args.board_pose).read_text())["T_world_board"], dtype=np.float64)
    except (OSError, json.JSONDecodeError, KeyError, ValueError) as err:
        raise CalibrationError(f"{args.board_pose}: expected JSON with T_world_board (4x4): {err}") from err
    calibrated, rms = extrinsics_from_board_pose(camera, args.image, board, T)
    print(
        f"PnP RMS reprojection error {rms:.3f} px; camera position {np.round(calibrated.position_world.numpy(), 4).tolist()} m"
    )
    print(f"wrote {calibrated.save(args.out)}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from ..sim.calib_views import render_capture

    cap = render_capture(args.out, args.kind, args.views, seed=args.seed)
    print(
        f"rendered {len(cap.images)} views of a {cap.board.cols}x{cap.board.rows} board into {cap.folder} (truth.json holds the true camera)"
    )
    return 0
