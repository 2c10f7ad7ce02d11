"""Rendered calibration captures with known ground truth (the validation of the calibration tools).

Two kinds of capture session, saved like a user's (images + joint states), plus the truth:

- ``intrinsics``: a checkerboard held at varied poses in front of a fixed camera (a mocap body).
- ``handeye``: the checkerboard mounted on the Panda's hand (eye-to-hand: camera fixed, board
  on the gripper); the arm is moved by IK through our FK to poses where the board faces the camera.
- ``eye-in-hand``: the checkerboard lying on the table, the camera the Panda's wrist camera
  (robots/panda.yaml's ``tabletop.wrist_camera``); the arm is moved by IK to camera poses 30-50
  cm from the board, looking at it from up to 35 deg off vertical.

The board is built from geometry (dark and white square tiles flush with each other on a white
plate), so its corners are exactly where the board model says; images are rendered with 8x
multisampling.
Files: ``view_000.png`` ..., ``joints.json`` {"joint_names", "q"} (handeye, eye-in-hand),
``truth.json`` {"camera", "board", "T_ee_board" | "T_world_board" | "T_link_cam" and "link" with
"T_world_board" (eye-in-hand: the camera's pose in the EE link's frame)}.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import torch

from ..boards import CheckerBoard
from ..camera import Camera
from ..camera.transforms import invert_T, look_at, make_T, rotation_about_axis
from ..exceptions import GeoPropError
from .ik import solve_ik
from .render import make_renderer
from .scene import CameraSpec, build_scene, mat_to_quat

CALIB_CAMERA = CameraSpec((1.25, 0.15, 0.75), (0.45, 0.0, 0.3), 50.0)


def add_board(
    body: mujoco.MjsBody, board: CheckerBoard, margin: float = 0.02, thickness: float = 0.004, tile: float = 0.0004
) -> None:
    """Attach a checkerboard to ``body``: board frame = body frame (see ``geoprop_fk.boards``);
    the printed side faces -z and lies in the plane z = 0.

    Every square, dark and white, and the white margin around them are boxes of the same
    thickness ``tile`` with their faces in z = 0, backed by a white plate: the printed side is
    flat. (Dark tiles standing ``tile`` proud of a white plate showed their side faces in oblique
    views and moved every corner of a view the same way: a bias of 0.06-0.17 px per view against
    0.01-0.03 px with the flat board, measured against the corners' true projections.)
    """
    if not 0 < tile < thickness:
        raise GeoPropError(f"the board's tiles must be thinner than the board: tile {tile} m, thickness {thickness} m")
    s = board.square_m
    box = mujoco.mjtGeom.mjGEOM_BOX
    white, dark = [0.95, 0.95, 0.95, 1], [0.05, 0.05, 0.05, 1]
    grid_w, grid_h = (board.cols + 1) * s, (board.rows + 1) * s  # the squares span [-s, cols s] x [-s, rows s]
    centre_x, centre_y = (board.cols - 1) * s / 2, (board.rows - 1) * s / 2
    width, height = grid_w + 2 * margin, grid_h + 2 * margin

    def add(pos: list[float], half: list[float], rgba: list[float]) -> None:
        body.add_geom(type=box, size=half, pos=pos, rgba=rgba, contype=0, conaffinity=0)

    plate = thickness - tile
    add([centre_x, centre_y, tile + plate / 2], [width / 2, height / 2, plate / 2], white)
    for i in range(board.cols + 1):
        for j in range(board.rows + 1):
            add([(i - 0.5) * s, (j - 0.5) * s, tile / 2], [s / 2, s / 2, tile / 2], dark if (i + j) % 2 == 0 else white)
    left, right = -s - margin / 2, board.cols * s + margin / 2
    bottom, top = -s - margin / 2, board.rows * s + margin / 2
    for x in (left, right):
        add([x, centre_y, tile / 2], [margin / 2, height / 2, tile / 2], white)
    for y in (bottom, top):
        add([centre_x, y, tile / 2], [grid_w / 2, margin / 2, tile / 2], white)


@dataclass
class Capture:
    folder: Path
    camera: Camera
    board: CheckerBoard
    images: list[Path]
    q: np.ndarray | None  # (V, J) joint states (handeye)
    T_ee_board: np.ndarray | None
    T_world_board: np.ndarray | None  # (V, 4, 4) (intrinsics sessions)


def _facing_rotation(normal_to_camera: np.ndarray, rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    """A board rotation whose printed side (-z) faces ``normal_to_camera``, tilted randomly."""
    z = -normal_to_camera / np.linalg.norm(normal_to_camera)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1)
    axis = rng.normal(size=3)
    axis[2] = 0.0
    tilt = rotation_about_axis(R @ (axis / np.linalg.norm(axis)), np.radians(rng.uniform(0, tilt_deg)))
    spin = rotation_about_axis(z, np.radians(rng.uniform(-25, 25)))
    return tilt @ spin @ R


def _all_visible(camera: Camera, corners_world: np.ndarray, margin_px: float = 10.0) -> bool:
    uv, _, vis = camera.project(corners_world)
    upper = np.array([camera.width - margin_px, camera.height - margin_px])
    return bool(vis.all() and (uv > margin_px).all() and (np.asarray(uv) < upper).all())


def render_capture(
    folder: str | Path,
    kind: str = "intrinsics",
    n_views: int = 20,
    size: tuple[int, int] = (640, 480),
    board: CheckerBoard | None = None,
    seed: int = 0,
    camera_spec: CameraSpec = CALIB_CAMERA,
    progress: bool = False,
) -> Capture:
    """Render a capture session into ``folder`` (see module docstring); ``progress`` shows a
    progress bar over the views (on stderr)."""
    import cv2
    from tqdm import tqdm

    if kind not in ("intrinsics", "handeye", "eye-in-hand"):
        raise GeoPropError(f"kind must be 'intrinsics', 'handeye' or 'eye-in-hand', got {kind!r}")
    board = board or CheckerBoard(9, 6, 0.025)
    if kind == "eye-in-hand":
        return _render_eye_in_hand(Path(folder), n_views, size, board, seed, progress)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    spec, robot = build_scene("panda", {"calib": camera_spec})
    T_ee_board = None
    if kind == "intrinsics":
        add_board(spec.worldbody.add_body(name="board", mocap=True), board)
    else:
        # Mounted 6 cm in front of the fingers, printed side facing along the TCP's x axis (so it
        # faces the camera while the gripper points down): board x = TCP y, y = -TCP z, z = -TCP x.
        R_ee_board = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        centre_b = board.object_points().mean(0)
        T_ee_board = make_T(R_ee_board, np.array([0.06, 0.0, -0.02]) - R_ee_board @ centre_b)
        pose = {"pos": T_ee_board[:3, 3].tolist(), "quat": mat_to_quat(T_ee_board[:3, :3]).tolist()}
        add_board(spec.body(robot.ee_links[0]).add_body(name="board", **pose), board)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    camera = Camera.from_mujoco(model, data, "calib", *size)
    cam_pos = camera.position_world.numpy()
    renderer = make_renderer(model, size[1], size[0], quality=True)
    images, qs, poses = [], [], []
    obj = board.object_points()
    # IK starts from the home pose (gripper down), then from the last solution.
    q = robot.home().numpy()
    attempts = 0
    bar = tqdm(total=n_views, desc=f"render {kind} views", unit="view", disable=not progress, leave=False)
    try:
        while len(images) < n_views and attempts < 50 * n_views:
            attempts += 1
            if kind == "intrinsics":
                # Board centre somewhere in the camera's view, 0.45-0.9 m away.
                direction = camera.T_world_cam.numpy()[:3, :3] @ np.array(
                    [rng.uniform(-0.45, 0.45), rng.uniform(-0.35, 0.35), 1.0]
                )
                centre = cam_pos + rng.uniform(0.4, 0.9) * direction / np.linalg.norm(direction)
                R = _facing_rotation(cam_pos - centre, rng, 50.0)
                T_world_board = make_T(R, centre - R @ obj.mean(0))
                if not _all_visible(camera, (T_world_board @ np.c_[obj, np.ones(len(obj))].T).T[:, :3]):
                    continue
                data.mocap_pos[0] = T_world_board[:3, 3]
                data.mocap_quat[0] = mat_to_quat(T_world_board[:3, :3])
            else:
                # Gripper pointing down, its x axis (the board's normal) towards the camera, then
                # random yaw, pitch and roll so that the motions rotate about several axes.
                tcp = np.array([rng.uniform(0.3, 0.55), rng.uniform(-0.2, 0.2), rng.uniform(0.25, 0.5)])
                to_cam = cam_pos[:2] - tcp[:2]
                yaw = np.arctan2(to_cam[1], to_cam[0]) + np.radians(rng.uniform(-30, 30))
                R_ee = (
                    rotation_about_axis([0, 0, 1], yaw)
                    @ rotation_about_axis([0, 1, 0], np.radians(rng.uniform(-20, 20)))
                    @ rotation_about_axis([1, 0, 0], np.radians(rng.uniform(-20, 20)))
                    @ np.diag([1.0, -1.0, -1.0])
                )
                T_world_ee = make_T(R_ee, tcp)
                q_try = solve_ik(
                    robot, q, T_world_ee[:3, 3], T_world_ee[:3, :3], iters=60, rot_weight=1.0, damping=0.02
                )
                T_reached = robot(torch.as_tensor(q_try)).matrix[0].numpy()
                cos = (np.trace(T_reached[:3, :3].T @ T_world_ee[:3, :3]) - 1) / 2
                if np.linalg.norm(T_reached[:3, 3] - T_world_ee[:3, 3]) > 2e-3 or cos < np.cos(np.radians(1.0)):
                    continue
                T_world_board = T_reached @ T_ee_board
                if not _all_visible(camera, (T_world_board @ np.c_[obj, np.ones(len(obj))].T).T[:, :3]):
                    continue
                for name, value in zip(robot.joint_names, q_try, strict=True):
                    data.qpos[model.joint(name).qposadr[0]] = value
                q = q_try
                qs.append(q_try.copy())
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="calib")
            img = renderer.render()
            path = folder / f"view_{len(images):03d}.png"
            cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            images.append(path)
            poses.append(T_world_board)
            bar.update()
    finally:
        bar.close()
        renderer.close()
    truth = {
        "camera": camera.to_dict(),
        "board": {"cols": board.cols, "rows": board.rows, "square_m": board.square_m},
        "kind": kind,
    }
    if kind == "handeye":
        truth["T_ee_board"] = T_ee_board.tolist()
        (folder / "joints.json").write_text(
            json.dumps({"joint_names": robot.joint_names, "robot": "panda", "q": np.array(qs).tolist()}, indent=1)
        )
    else:
        truth["T_world_board"] = np.array(poses).tolist()
    (folder / "truth.json").write_text(json.dumps(truth, indent=1))
    return Capture(
        folder,
        camera,
        board,
        images,
        np.array(qs) if qs else None,
        T_ee_board,
        np.array(poses) if kind == "intrinsics" else None,
    )


def _unoccluded(
    segmenter: object,
    data: object,
    camera: Camera,
    points_world: np.ndarray,
    board_geoms: set[int],
    radius_px: int = 2,
) -> bool:
    """Whether every pixel within ``radius_px`` of each projected point shows the board (a
    segmentation render of the "wrist" camera): nothing (the fingers) in front of it."""
    segmenter.update_scene(data, camera="wrist")  # type: ignore[attr-defined]
    seg = segmenter.render()  # type: ignore[attr-defined]
    on_board = np.isin(seg[..., 0], list(board_geoms)) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    uv, _, _ = camera.project(points_world)
    H, W = on_board.shape
    for u, v in np.rint(uv).astype(int):
        if not (0 <= u < W and 0 <= v < H):
            return False
        if not on_board[max(v - radius_px, 0) : v + radius_px + 1, max(u - radius_px, 0) : u + radius_px + 1].all():
            return False
    return True


def _render_eye_in_hand(
    folder: Path, n_views: int, size: tuple[int, int], board: CheckerBoard, seed: int, progress: bool
) -> Capture:
    """The ``eye-in-hand`` session of :func:`render_capture`."""
    import cv2
    from tqdm import tqdm

    from .scene import tabletop_layout

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    wrist = tabletop_layout("panda").wrist_camera
    spec, robot = build_scene("panda", {"wrist": wrist})
    obj = board.object_points()
    R_world_board = np.diag([1.0, -1.0, -1.0])  # printed side (-z) up, on the table
    T_world_board = make_T(R_world_board, np.array([0.5, 0.0, 0.0045]) - R_world_board @ obj.mean(0))
    board_body = spec.worldbody.add_body(
        name="board", pos=T_world_board[:3, 3].tolist(), quat=mat_to_quat(T_world_board[:3, :3]).tolist()
    )
    add_board(board_body, board)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ee_link = robot.ee_links[0]
    frames = robot.link_model([wrist.link, ee_link])
    T_both = frames(robot.home()).matrix.numpy()  # (2, 4, 4): the mount's link and the EE at home
    T_ee_cam = invert_T(T_both[1]) @ T_both[0] @ wrist.T_link_cam  # the camera in the EE link's frame
    intrinsics = Camera.from_mujoco(model, data, "wrist", *size).intrinsics_only().mounted(ee_link, T_ee_cam)
    corners_world = obj @ T_world_board[:3, :3].T + T_world_board[:3, 3]
    centre = corners_world.mean(0)
    # points over the squares and the white border OpenCV's detector needs around them
    sq = board.square_m
    gx, gy = np.meshgrid(np.linspace(-1.4, board.cols + 0.4, 16) * sq, np.linspace(-1.4, board.rows + 0.4, 12) * sq)
    plate = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    plate_world = plate @ T_world_board[:3, :3].T + T_world_board[:3, 3]
    renderer = make_renderer(model, size[1], size[0], quality=True)
    segmenter = make_renderer(model, size[1], size[0])
    segmenter.enable_segmentation_rendering()
    board_geoms = {g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body("board").id}
    images, qs = [], []
    q = robot.home().numpy()
    attempts = 0
    bar = tqdm(total=n_views, desc="render eye-in-hand views", unit="view", disable=not progress, leave=False)
    try:
        while len(images) < n_views and attempts < 50 * n_views:
            attempts += 1
            tilt, azimuth = np.radians(rng.uniform(0.0, 35.0)), rng.uniform(-np.pi, np.pi)
            direction = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
            eye = centre + rng.uniform(0.3, 0.5) * direction
            up = rotation_about_axis(direction, rng.uniform(-np.pi, np.pi)) @ np.cross(direction, [0.0, 1.0, 0.0])
            T_world_cam = invert_T(look_at(eye, centre + rng.uniform(-0.03, 0.03, 3) * [1, 1, 0], up))
            T_world_ee = T_world_cam @ invert_T(T_ee_cam)
            q_try = solve_ik(robot, q, T_world_ee[:3, 3], T_world_ee[:3, :3], iters=60, rot_weight=1.0, damping=0.02)
            T_reached = robot(torch.as_tensor(q_try)).matrix[0].numpy()
            cos = (np.trace(T_reached[:3, :3].T @ T_world_ee[:3, :3]) - 1) / 2
            if np.linalg.norm(T_reached[:3, 3] - T_world_ee[:3, 3]) > 2e-3 or cos < np.cos(np.radians(1.0)):
                continue
            camera = intrinsics.at_link_pose(T_reached)
            if robot.outside_limits(torch.as_tensor(q_try)).any() or not _all_visible(camera, corners_world):
                continue
            for name, value in zip(robot.joint_names, q_try, strict=True):
                data.qpos[model.joint(name).qposadr[0]] = value
            mujoco.mj_forward(model, data)
            if not _unoccluded(segmenter, data, camera, plate_world, board_geoms):
                continue  # the fingers hide part of the board or of its border
            q = q_try
            qs.append(q_try.copy())
            renderer.update_scene(data, camera="wrist")
            path = folder / f"view_{len(images):03d}.png"
            cv2.imwrite(str(path), cv2.cvtColor(renderer.render(), cv2.COLOR_RGB2BGR))
            images.append(path)
            bar.update()
    finally:
        bar.close()
        renderer.close()
        segmenter.close()
    truth = {
        "camera": intrinsics.to_dict(),
        "board": {"cols": board.cols, "rows": board.rows, "square_m": board.square_m},
        "kind": "eye-in-hand",
        "link": ee_link,
        "T_link_cam": T_ee_cam.tolist(),
        "T_world_board": T_world_board.tolist(),
    }
    (folder / "joints.json").write_text(
        json.dumps({"joint_names": robot.joint_names, "robot": "panda", "q": np.array(qs).tolist()}, indent=1)
    )
    (folder / "truth.json").write_text(json.dumps(truth, indent=1))
    return Capture(folder, intrinsics, board, images, np.array(qs), None, T_world_board[None])
