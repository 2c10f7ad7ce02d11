"""``geoprop-fk calibrate ...``: intrinsics, hand-eye extrinsics, board-pose extrinsics, the
camera trajectory of a recorded dataset from the marker on the gripper (``track``), the
markerless keypoint detector (``train-keypoints``), and the rendered capture generator used to
validate them.

Options are checked before any work starts (one clear line for a bad board, a missing folder or
file); torch, OpenCV and MuJoCo are imported inside the commands, so building the parser (and
``--help``) stays cheap. Nothing is written unless the calibration succeeded; camera files are
written atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import warnings
from pathlib import Path
from typing import Any

from ..exceptions import CalibrationError  # no dependencies: the parser stays light


class DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every option's default; required options have none, unset ones say so."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or action.required or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        return text + (" (default: none)" if action.default is None else " (default: %(default)s)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    cal = sub.add_parser(
        "calibrate", help="calibrate a camera from checkerboard / ChArUco images", formatter_class=DefaultsFormatter
    )
    csub = cal.add_subparsers(dest="calib_command", required=True)

    def board_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--board", required=True, help="COLSxROWS inner corners (e.g. 9x6) or a board YAML (calib/boards/)"
        )
        p.add_argument("--square", type=float, default=None, help="square size in metres (with COLSxROWS)")

    def overwrite_arg(p: argparse.ArgumentParser, what: str = "an existing --out camera file") -> None:
        p.add_argument("--overwrite", action="store_true", help=f"replace {what} (refused otherwise)")

    def command(name: str, text: str) -> argparse.ArgumentParser:
        return csub.add_parser(name, help=text, formatter_class=DefaultsFormatter)

    intr = command("intrinsics", "intrinsics from a folder of board images")
    intr.add_argument("--images", required=True, help="folder of board images")
    board_args(intr)
    intr.add_argument("--out", required=True, help="camera file to write (e.g. calib/my_camera.json)")
    intr.add_argument("--min-views", type=int, default=5, help="fewest views with the board")
    intr.add_argument(
        "--reject-px",
        type=float,
        default=1.0,
        help="drop views whose RMS error exceeds max(this, 3 x the median view's) px, then calibrate again",
    )
    intr.add_argument("--rational", action="store_true", help="rational distortion model (8 coefficients)")
    intr.add_argument("--tangential", action="store_true", help="also estimate tangential distortion p1, p2")
    intr.add_argument("--png", default=None, help="write detected/reprojected corners of the worst view")
    overwrite_arg(intr)
    intr.add_argument("--quiet", action="store_true", help="no progress bar")
    intr.set_defaults(func=_intrinsics)

    he = command(
        "handeye",
        "hand-eye extrinsics: eye-to-hand (board on the gripper, camera fixed) or --eye-in-hand (camera on the "
        "gripper, board fixed)",
    )
    he.add_argument(
        "--images",
        required=True,
        help="folder of board images, paired with the rows of --joints in name order (numbers in names compare "
        "as numbers: img_2 before img_10)",
    )
    he.add_argument(
        "--joints",
        required=True,
        help="JSON {joint_names, q: [[...], ...]}, one row per image; only the joints that move the board's link "
        "are required (others take their home value)",
    )
    he.add_argument("--robot", default="panda", help="robot spec")
    source = he.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--intrinsics",
        help="camera file with the intrinsics (JSON, OpenCV YAML or ROS camera_info; extrinsics not needed)",
    )
    source.add_argument(
        "--intrinsics-images",
        help="folder of intrinsics board images of the same camera: calibrate the intrinsics from them and refine "
        "intrinsics and extrinsics over both sessions together (most accurate)",
    )
    board_args(he)
    he.add_argument("--out", required=True, help="camera file to write")
    he.add_argument("--no-refine", action="store_true", help="OpenCV's calibrateHandEye only")
    he.add_argument(
        "--refine-intrinsics", action="store_true", help="also refine fx, fy, cx, cy from the hand-eye views alone"
    )
    he.add_argument(
        "--eye-in-hand",
        action="store_true",
        help="the camera is on the gripper and the board fixed in the robot's base frame: the camera file written "
        "is mounted on the robot's EE link (its extrinsics follow FK)",
    )
    he.add_argument("--png", default=None, help="write detected vs FK-reprojected corners of one view")
    overwrite_arg(he, "an existing --out camera file other than --intrinsics")
    he.add_argument("--quiet", action="store_true", help="no progress output")
    he.set_defaults(func=_handeye)

    bp = command("board-pose", "extrinsics from one image of a board at a known pose in the base frame")
    bp.add_argument("--image", required=True, help="image of the board")
    bp.add_argument(
        "--intrinsics", required=True, help="camera file with the intrinsics (JSON, OpenCV YAML or ROS camera_info)"
    )
    bp.add_argument("--board-pose", required=True, help="JSON with T_world_board (4x4)")
    board_args(bp)
    bp.add_argument("--out", required=True, help="camera file to write")
    overwrite_arg(bp, "an existing --out camera file other than --intrinsics")
    bp.set_defaults(func=_board_pose)

    pm = command("print-marker", "the PNG to print of a robot spec's ArUco marker (tabletop.marker), to scale")
    pm.add_argument("--robot", default="panda", help="robot spec whose tabletop.marker to print")
    pm.add_argument("--out", required=True, help="PNG to write")
    pm.add_argument("--dpi", type=int, default=300, help="printer resolution: the PNG prints at size_m at this DPI")
    pm.set_defaults(func=_print_marker)

    tk = command(
        "train-keypoints",
        "train the markerless keypoint detector of a robot spec on randomised tabletop renders (about 25 min on 2 cores)",
    )
    tk.add_argument("--robot", default="panda", help="robot spec (tabletop; MetaWorld's robot is the Sawyer)")
    tk.add_argument(
        "--scene", choices=("tabletop", "metaworld"), default="tabletop", help="where the robot is rendered"
    )
    tk.add_argument("--out", required=True, help="folder to write (keypoints.json, model.safetensors)")
    tk.add_argument(
        "--links", nargs="+", default=None, help="keypoint links (default: the EE link and 4 links along its chain)"
    )
    tk.add_argument(
        "--camera",
        default=None,
        help="camera whose pose the renders randomise around (default: front; MetaWorld: corner)",
    )
    tk.add_argument("--image-size", type=int, default=64, help="square image side (px, a multiple of 16): the policy's")
    tk.add_argument(
        "--task",
        default=None,
        help="task whose scene and expert motion to render (default: press_button; MetaWorld: sweep-into)",
    )
    tk.add_argument("--images", type=int, default=24_000, help="training renders")
    tk.add_argument("--val-images", type=int, default=1_000, help="held-out validation renders (other seeds)")
    tk.add_argument("--epochs", type=int, default=12, help="passes over the training renders")
    tk.add_argument("--seed", type=int, default=0, help="seed of the renders, initial weights and data order")
    tk.add_argument("--quiet", action="store_true", help="no progress bars")
    tk.set_defaults(func=_train_keypoints)

    tr = command("track", "the estimated camera trajectory of a recorded dataset, from the marker on the gripper")
    tr.add_argument("dataset", help="zarr store or LeRobotDataset folder whose images show the marker")
    tr.add_argument("--camera", default=None, help="camera name (default: the dataset's first)")
    tr.add_argument(
        "--robot", default=None, help="robot spec placing the marker (default: the dataset's marker / robot)"
    )
    tr.add_argument("--out", required=True, help="JSON to write (per-frame calibration, seen, updated, alarm)")
    tr.add_argument("--plot", default=None, help="PNG of the calibration's distance from the recorded one")
    tr.add_argument("--camera-out", default=None, help="camera file of the last frame's calibration")
    tr.add_argument(
        "--keypoints",
        default=None,
        help="markerless: a keypoint detector folder (train-keypoints) instead of the marker",
    )
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    overwrite_arg(tr, "an existing --camera-out camera file")
    tr.set_defaults(func=_track)

    ren = command("render", "render a capture session in the simulator (with ground truth)")
    ren.add_argument(
        "--kind",
        choices=["intrinsics", "handeye", "eye-in-hand"],
        default="intrinsics",
        help="kind of session (eye-in-hand: the Panda's wrist camera, the board on the table)",
    )
    ren.add_argument(
        "--fovy",
        type=float,
        default=None,
        help="vertical field of view (deg) of the fixed camera of an intrinsics or handeye session (default 50; "
        "70 matches the Panda's wrist camera, for its intrinsics)",
    )
    ren.add_argument("--out", required=True, help="folder for images, joints.json and truth.json")
    ren.add_argument("--views", type=int, default=20, help="number of views")
    ren.add_argument("--seed", type=int, default=0, help="random seed of the board poses")
    ren.add_argument("--quiet", action="store_true", help="no progress bar")
    overwrite_arg(ren, "the rendered session already in --out (its views, joints.json and truth.json)")
    ren.set_defaults(func=_render)


# ---------------------------------------------------------------- validation (before any work)
def _folder(path: str, option: str) -> Path:
    folder = Path(path).expanduser()
    if folder.is_file():
        raise CalibrationError(f"{option} {path} is a file; give the folder that holds the images")
    if not folder.is_dir():
        raise CalibrationError(f"{option} {path}: folder not found")
    return folder


def _file(path: str, option: str) -> Path:
    file = Path(path).expanduser()
    if not file.is_file():
        raise CalibrationError(f"{option} {path}: file not found")
    return file


def _positive(value: float, option: str) -> None:
    if not value > 0:
        raise CalibrationError(f"{option} must be positive, got {value}")


#: A square edge above this (m) is taken for millimetres or centimetres typed as metres.
LARGEST_SQUARE_M = 0.5


def _board(args: argparse.Namespace) -> Any:
    from ..boards import parse_board

    if args.square is not None:
        if Path(args.board).suffix in (".yaml", ".yml"):
            raise CalibrationError(
                f"--square {args.square} goes with a COLSxROWS board; the board file {args.board} sets its own square_m"
            )
        if args.square > LARGEST_SQUARE_M:
            raise CalibrationError(
                f"--square {args.square} m is over {LARGEST_SQUARE_M} m: the square size is in metres "
                f"(a 25 mm square is --square 0.025)"
            )
    return parse_board(args.board, args.square)


def _writable(path: Path, option: str) -> None:
    """Refuse, before any work, an output path whose folder cannot be made or written."""
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise CalibrationError(f"{option} {path}: {ancestor} is a file, so the folder {path.parent} cannot be made")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise CalibrationError(f"{option} {path}: the folder {ancestor} is not writable")


def _out(path: str, option: str = "--out", overwrite: bool = False, may_replace: Path | None = None) -> Path:
    """A camera file to write: a .json/.yaml path whose folder can be written; an existing file is
    refused unless ``overwrite`` or it is ``may_replace`` (the file the command reads, updated)."""
    out = Path(path).expanduser()
    if out.is_dir():
        raise CalibrationError(f"{option} {path} is a folder; give a camera file path (e.g. calib/my_camera.json)")
    if out.suffix not in (".json", ".yaml", ".yml"):
        raise CalibrationError(f"{option} {path}: camera files end in .json, .yaml or .yml")
    _writable(out, option)
    replacing = may_replace is not None and out.exists() and out.resolve() == may_replace.resolve()
    if out.exists() and not overwrite and not replacing:
        raise CalibrationError(
            f"{option} {path} exists (a camera file holds a calibration); give --overwrite to replace it, or another path"
        )
    return out


def _png(path: str | None, option: str = "--png") -> Path | None:
    if path is None:
        return None
    png = Path(path).expanduser()
    if png.suffix.lower() != ".png" or png.is_dir():
        raise CalibrationError(f"{option} {path}: give a .png file path")
    _writable(png, option)
    return png


def _same_size(images: list[Path], camera: Any, option: str) -> None:
    """Refuse a camera file made for another image size than the images' (first image read)."""
    from .detect import read_image

    if not images:
        return
    height, width = read_image(images[0]).shape[:2]
    if (camera.width, camera.height) != (width, height):
        raise CalibrationError(
            f"{option} is a camera for {camera.width}x{camera.height} images but {images[0].name} is {width}x{height}; "
            "calibrate the intrinsics at the images' resolution (or rescale K with camera.resized)"
        )


# ---------------------------------------------------------------- commands
def _intrinsics(args: argparse.Namespace) -> int:
    folder = _folder(args.images, "--images")
    board = _board(args)
    out = _out(args.out, overwrite=args.overwrite)
    png = _png(args.png)
    _positive(args.min_views, "--min-views")
    _positive(args.reject_px, "--reject-px")

    from .detect import read_image
    from .intrinsics import calibrate_intrinsics
    from .report_png import save_corner_png

    result = calibrate_intrinsics(
        folder,
        board,
        args.min_views,
        args.reject_px,
        args.rational,
        name=out.stem,
        tangential=args.tangential,
        progress=not args.quiet,
    )
    print(result.report())
    path = result.camera.save(out)
    print(f"wrote {path} (intrinsics only: extrinsics come from `calibrate handeye` or `calibrate board-pose`)")
    if args.png:
        worst = max(result.per_view_px, key=result.per_view_px.get)
        corners, ids = result.detections[worst]  # the worst view is one of the used ones
        reproj, _, _ = result.camera.with_extrinsics(result.extrinsics[worst]).project(board.object_points()[ids])
        label = f"{worst}: {result.per_view_px[worst]:.3f} px RMS (green: detected, red: reprojected)"
        save_corner_png(png, read_image(folder / worst), corners, reproj, label)
        print(f"wrote {png}")
    return 0


def load_joint_states(path: str | Path, robot: Any, arm: int = 0) -> Any:
    """Joint states (V, J) in ``robot.joint_names`` order from a JSON {joint_names, q}.

    ``joint_names`` may list only the joints that move the board's link, in any order; without
    ``joint_names`` the rows must follow the robot's joint order (all joints, or exactly the
    joints that move the link).
    """
    import numpy as np

    from .extrinsics import joint_states_by_name, joints_moving_link

    try:
        data = json.loads(Path(path).read_text())
        q = np.asarray(data["q"], dtype=np.float64)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: expected JSON {{joint_names, q: [[...], ...]}}: {err}") from err
    names = data.get("joint_names")
    if names is None:
        moving = joints_moving_link(robot, arm)
        width = q.shape[1] if q.ndim == 2 else -1
        if width not in (robot.num_joints, len(moving)):
            raise CalibrationError(
                f"{path}: rows of {width} values without joint_names; give joint_names, or rows of all "
                f"{robot.num_joints} joints {robot.joint_names} or of the {len(moving)} joints {moving}"
            )
        names = robot.joint_names if width == robot.num_joints else moving
    return joint_states_by_name(robot, names, q, arm, source=str(path))


def _handeye(args: argparse.Namespace) -> int:
    folder = _folder(args.images, "--images")
    joints = _file(args.joints, "--joints")
    intrinsics_file = _file(args.intrinsics, "--intrinsics") if args.intrinsics else None
    intrinsics_folder = _folder(args.intrinsics_images, "--intrinsics-images") if args.intrinsics_images else None
    board = _board(args)
    out = _out(args.out, overwrite=args.overwrite, may_replace=intrinsics_file)
    png = _png(args.png)
    if args.eye_in_hand and out.suffix != ".json":
        raise CalibrationError(
            f"--out {args.out}: an --eye-in-hand camera is mounted on the EE link, and only JSON camera files carry a "
            "mount; give a .json path"
        )
    if args.no_refine and (args.refine_intrinsics or intrinsics_folder):
        raise CalibrationError("--no-refine cannot be combined with --refine-intrinsics or --intrinsics-images")

    import numpy as np
    import torch

    from ..camera import Camera
    from ..kinematics import RobotModel
    from .detect import detect_corners, list_images, read_image
    from .extrinsics import calibrate_hand_eye
    from .intrinsics import calibrate_intrinsics
    from .report_png import save_corner_png

    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    robot = RobotModel.from_spec(args.robot, dtype=torch.float64)
    q = load_joint_states(joints, robot)
    images = list_images(folder)
    session = None
    if intrinsics_file is not None:
        camera = Camera.from_file(intrinsics_file).intrinsics_only()
        _same_size(images, camera, f"--intrinsics {args.intrinsics}")
    else:
        say(f"intrinsics from {intrinsics_folder} ...")
        session = calibrate_intrinsics(intrinsics_folder, board, name=out.stem)
        say(session.report())
        camera = session.camera
    say(f"hand-eye from {len(images)} images in {folder} ...")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="the hand-eye reprojection RMS")  # the report prints it
        result = calibrate_hand_eye(
            camera,
            robot,
            images,
            q,
            board,
            progress=not args.quiet,
            refine=not args.no_refine,
            refine_intrinsics=args.refine_intrinsics,
            intrinsics_session=session,
            verbose=not args.quiet,
            eye_in_hand=args.eye_in_hand,
        )
    print(result.report())
    path = result.camera.save(out)
    print(f"wrote {path}")
    if png is not None:
        with warnings.catch_warnings():  # its dropped corners were warned about during the calibration
            warnings.simplefilter("ignore")
            found = detect_corners(read_image(images[0]), board)
        if found is not None:
            T_ee = robot(torch.as_tensor(q[0])).matrix[0].numpy()
            # eye-in-hand: the board fixed in the base frame, the camera where FK puts the EE
            T_world = result.T_ee_board if args.eye_in_hand else T_ee @ result.T_ee_board
            seen_by = result.camera.at_link_pose(T_ee) if args.eye_in_hand else result.camera
            pts = (T_world @ np.c_[board.object_points(), np.ones(board.n_corners)].T).T[:, :3]
            reproj, _, _ = seen_by.project(pts[found[1]])
            save_corner_png(
                png,
                read_image(images[0]),
                found[0],
                reproj,
                f"{images[0].name}: FK-predicted (red) vs detected (green)",
            )
            print(f"wrote {png}")
    return 0


def _board_pose(args: argparse.Namespace) -> int:
    image = _file(args.image, "--image")
    intrinsics = _file(args.intrinsics, "--intrinsics")
    pose_file = _file(args.board_pose, "--board-pose")
    board = _board(args)
    out = _out(args.out, overwrite=args.overwrite, may_replace=intrinsics)

    import numpy as np

    from ..camera import Camera
    from .extrinsics import extrinsics_from_board_pose

    try:
        T = np.asarray(json.loads(pose_file.read_text())["T_world_board"], dtype=np.float64)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{args.board_pose}: expected JSON with T_world_board (4x4): {err}") from err
    if T.shape != (4, 4):
        raise CalibrationError(f"{args.board_pose}: T_world_board must be 4x4, got shape {T.shape}")
    camera = Camera.from_file(intrinsics).intrinsics_only()
    _same_size([image], camera, f"--intrinsics {args.intrinsics}")
    calibrated, rms = extrinsics_from_board_pose(camera, image, board, T)
    print(
        f"PnP RMS reprojection error {rms:.3f} px; camera position {np.round(calibrated.position_world.numpy(), 4).tolist()} m"
    )
    print(f"wrote {calibrated.save(out)}")
    return 0


def _print_marker(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise CalibrationError(f"--out {args.out}: give a .png path")
    _positive(args.dpi, "--dpi")
    from ..sim.scene import tabletop_layout

    marker = tabletop_layout(args.robot).marker
    if marker is None:
        raise CalibrationError(f"robot spec {args.robot!r} has no tabletop.marker to print")
    import cv2

    cells = marker.cells().shape[0]
    pixels_per_cell = max(1, round(marker.size_m / 0.0254 * args.dpi / cells))
    image = marker.printable(pixels_per_cell=pixels_per_cell)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), image):
        raise CalibrationError(f"could not write {out}")
    edge_mm = 1000 * 0.0254 * pixels_per_cell * cells / args.dpi
    print(
        f"wrote {out}: {marker.dictionary} id {marker.marker_id}; print at {args.dpi} dpi without scaling: the black "
        f"square is {edge_mm:.1f} mm (the spec says {1000 * marker.size_m:.1f} mm; measure it and fix size_m if not)"
    )
    return 0


def _train_keypoints(args: argparse.Namespace) -> int:
    for value, option in ((args.images, "--images"), (args.val_images, "--val-images"), (args.epochs, "--epochs")):
        _positive(value, option)
    if args.image_size % 16 or args.image_size < 32:
        raise CalibrationError(f"--image-size must be a multiple of 16 and at least 32, got {args.image_size}")
    out = Path(args.out).expanduser()
    if out.exists() and not out.is_dir():
        raise CalibrationError(f"--out {args.out} is a file; give a folder")
    metaworld = args.scene == "metaworld"
    task = args.task or ("sweep-into" if metaworld else "press_button")
    from ..sim.task_names import check_task

    task = check_task(args.scene, task)  # an unknown task fails here, before any rendering
    if not metaworld:
        from ..kinematics import load_spec

        load_spec(args.robot)  # so does an unknown robot
    from .keypoints import KeypointTraining, train_keypoints

    settings = KeypointTraining(
        train_images=args.images, val_images=args.val_images, epochs=args.epochs, seed=args.seed
    )
    detector = train_keypoints(
        "sawyer" if metaworld else args.robot,
        out,
        links=args.links,
        camera=args.camera or ("corner" if metaworld else "front"),
        image_size=(args.image_size, args.image_size),
        task=task,
        settings=settings,
        progress=not args.quiet,
        scene=args.scene,
    )
    err = detector.info.val_error_px
    t = detector.info.training
    print(
        f"keypoints {list(detector.names)}: held-out error median {err['median']:.2f} px, 90th percentile "
        f"{err['p90']:.2f} px, {100 * err['within_1px']:.0f}% within 1 px, {100 * err['missed']:.1f}% missed "
        f"(rendering {t['render_s']:.0f} s, training {t['train_s']:.0f} s)"
    )
    print(f"wrote {out}")
    return 0


def _track(args: argparse.Namespace) -> int:
    dataset = Path(args.dataset)
    if not dataset.exists():
        raise CalibrationError(f"dataset not found: {dataset}")
    out = Path(args.out)
    if out.suffix != ".json" or out.is_dir():
        raise CalibrationError(f"--out {args.out}: give a .json path for the track")
    plot = Path(args.plot) if args.plot else None
    if plot is not None and plot.suffix.lower() != ".png":
        raise CalibrationError(f"--plot {args.plot}: give a .png path")
    camera_out = _out(args.camera_out, "--camera-out", overwrite=args.overwrite) if args.camera_out else None
    from .track_dataset import track_dataset

    track = track_dataset(dataset, args.camera, args.robot, progress=not args.quiet, keypoints=args.keypoints)
    print(track.summary())
    print(f"wrote {track.save(out)}")
    if plot is not None:
        print(f"wrote {track.plot(plot)}")
    if camera_out is not None:
        print(f"wrote {track.final_camera.save(camera_out)}")
    return 0


#: What ``calibrate render`` writes into its folder (an --overwrite removes these only).
RENDERED_FILES = ("view_*.png", "joints.json", "truth.json")


def _clear_rendered_session(folder: Path, overwrite: bool) -> None:
    """Refuse a folder that already holds images or a rendered session: calibrating it would mix
    the old views with the new ones. ``overwrite`` removes a rendered session's files first (and
    nothing else)."""
    from .detect import list_images

    if not folder.is_dir():
        return
    rendered = sorted({p for pattern in RENDERED_FILES for p in folder.glob(pattern)})
    if rendered and not overwrite:
        raise CalibrationError(
            f"--out {folder} already holds a rendered session ({len(rendered)} files, e.g. {rendered[0].name}); the "
            "old views would be calibrated with the new ones: give --overwrite to replace it, or another folder"
        )
    for path in rendered:
        path.unlink()
    others = list_images(folder)
    if others:
        raise CalibrationError(
            f"--out {folder} holds {len(others)} other image(s) (e.g. {others[0].name}) that would be calibrated with "
            "the rendered views; give an empty folder"
        )


def _render(args: argparse.Namespace) -> int:
    if args.views < 1:
        raise CalibrationError(f"--views must be at least 1, got {args.views}")
    out = Path(args.out).expanduser()
    if out.exists() and not out.is_dir():
        raise CalibrationError(f"--out {args.out} is a file; give a folder for the rendered session")
    _writable(out / "truth.json", "--out")
    _clear_rendered_session(out, args.overwrite)

    from ..sim.calib_views import CALIB_CAMERA, render_capture
    from ..sim.scene import CameraSpec

    spec = CALIB_CAMERA
    if args.fovy is not None:
        if args.kind == "eye-in-hand":
            raise CalibrationError(
                "--fovy sets the fixed camera of intrinsics and handeye sessions; eye-in-hand uses "
                "the robot spec's wrist camera"
            )
        if not 5.0 <= args.fovy <= 150.0:
            raise CalibrationError(f"--fovy must be a field of view in degrees between 5 and 150, got {args.fovy}")
        spec = CameraSpec(CALIB_CAMERA.eye, CALIB_CAMERA.target, args.fovy)
    cap = render_capture(out, args.kind, args.views, seed=args.seed, camera_spec=spec, progress=not args.quiet)
    print(
        f"rendered {len(cap.images)} views of a {cap.board.cols}x{cap.board.rows} board into {cap.folder} (truth.json holds the true camera)"
    )
    return 0
