"""Check a camera model against MuJoCo's renderer: project small spheres, compare with the
centroids of their segmentation masks.

Used by the tests and by ``benchmarks/projection.py`` (renderer-agreement figure).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera, look_at
from ..exceptions import GeoPropError
from ..kinematics import RobotModel
from .render import fast_renderer
from .scene import CameraSpec, mujoco_camera_quat
from .urdf_import import urdf_to_mujoco_xml


@dataclass
class MarkerCheck:
    """Pixel errors (px) between projected marker centres and rendered mask centroids."""

    errors_px: np.ndarray  # (M,) markers seen (visible and not occluded)
    ee_error_px: float  # the EE marker's error (nan if it was not seen)
    width: int
    height: int

    @property
    def median_px(self) -> float:
        return float(np.median(self.errors_px))

    @property
    def max_px(self) -> float:
        return float(self.errors_px.max())


def panda_marker_check(
    width: int = 224,
    height: int = 224,
    n_markers: int = 20,
    radius_m: float = 0.008,
    seed: int = 3,
    fovy_deg: float = 55.0,
) -> MarkerCheck:
    """Render the Panda (URDF in MuJoCo) with ``n_markers`` small spheres and one on its TCP from
    a fixed camera; project them with ``Camera.from_mujoco`` and measure pixel errors."""
    import mujoco

    robot = RobotModel.from_spec("panda", dtype=torch.float64)
    spec = mujoco.MjSpec.from_string(urdf_to_mujoco_xml(robot.spec.description_path))
    sphere = mujoco.mjtGeom.mjGEOM_SPHERE
    spec.body(robot.ee_links[0]).add_geom(name="ee_marker", type=sphere, size=[radius_m, 0, 0])
    rng = np.random.default_rng(seed)
    markers = rng.uniform([0.2, -0.5, 0.0], [0.9, 0.5, 0.7], (n_markers, 3))
    for i, p in enumerate(markers):
        spec.worldbody.add_geom(name=f"marker{i}", type=sphere, size=[radius_m, 0, 0], pos=p.tolist())
    T_cam_world = look_at([1.5, 0.4, 1.0], [0.4, 0.0, 0.3])
    cam_pos = -T_cam_world[:3, :3].T @ T_cam_world[:3, 3]
    spec.worldbody.add_camera(
        name="front", pos=cam_pos.tolist(), quat=mujoco_camera_quat(T_cam_world).tolist(), fovy=fovy_deg
    )
    spec.worldbody.add_light(pos=[0, 0, 3])
    model = spec.compile()
    data = mujoco.MjData(model)
    # Panda home pose (the TCP is in view); markers are random.
    q = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04], dtype=torch.float64)
    for name, value in zip(robot.joint_names, q.tolist(), strict=True):
        data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_forward(model, data)

    camera = Camera.from_mujoco(model, data, "front", width, height)
    renderer = fast_renderer(model, height, width)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera="front")
        seg = renderer.render()[..., 0]
    finally:
        renderer.close()
    ee_world = robot(q).position[0].numpy()
    errors, ee_error = [], float("nan")
    for name, p in [("ee_marker", ee_world)] + [(f"marker{i}", m) for i, m in enumerate(markers)]:
        uv, _, vis = camera.project(p)
        ys, xs = np.nonzero(seg == model.geom(name).id)
        if not vis or len(xs) < 4:
            continue  # outside the view, or hidden behind the robot
        err = float(np.hypot(xs.mean() - uv[0], ys.mean() - uv[1]))
        errors.append(err)
        if name == "ee_marker":
            ee_error = err
    return MarkerCheck(np.array(errors), ee_error, width, height)


def site_centroid(model: object, data: object, camera: str, size: tuple[int, int], site: int) -> tuple[np.ndarray, int]:
    """Centroid (u, v) of one site's pixels in a segmentation render with every geom hidden
    (nothing occludes it), and the pixel count; raw renderer orientation."""
    import mujoco

    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.sitegroup[:] = 0
    opt.sitegroup[model.site_group[site]] = 1
    renderer = fast_renderer(model, size[1], size[0])
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera, scene_option=opt)
        seg = renderer.render()
    finally:
        renderer.close()
    ys, xs = np.nonzero((seg[..., 0] == site) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_SITE)))
    return np.array([xs.mean(), ys.mean()]) if len(xs) else np.full(2, np.nan), len(xs)


def tabletop_ee_pixel_error(size: int = 224, seed: int = 0, radius_m: float = 0.012) -> float:
    """|projected EE - rendered EE-site centroid| in px for the Panda tabletop's front camera."""
    from .tabletop import TabletopEnv

    env = TabletopEnv("panda", "pick_place", image_size=(size, size), render_images=False)
    try:
        env.reset(seed=seed)
        site = env.model.site("ee_marker").id
        env.model.site_size[site] = [radius_m, 0, 0]
        centroid, _ = site_centroid(env.model, env.data, "front", (size, size), site)
        uv, _, _ = env.camera("front").project(env.robot(torch.as_tensor(env.qpos)).position.numpy())
        return float(np.linalg.norm(uv[0] - centroid))
    finally:
        env.close()


def metaworld_ee_pixel_error(
    task: str = "pick-place", size: int = 224, seed: int = 0, radius_m: float = 0.015
) -> float:
    """The same for MetaWorld's upright 'corner' camera (site ``endEffector`` drawn as a sphere)."""
    import mujoco

    from .metaworld_env import MetaWorldEnv

    env = MetaWorldEnv(task, image_size=(size, size), render_images=False)
    try:
        env.reset(seed=seed)
        model, data = env.model, env.data
        site = model.site("endEffector").id
        model.site_type[site] = mujoco.mjtGeom.mjGEOM_SPHERE
        model.site_size[site] = [radius_m, 0, 0]
        model.site_rgba[site] = [1, 0, 0, 1]
        model.site_group[site] = 0
        mujoco.mj_forward(model, data)
        centroid, _ = site_centroid(model, data, env.camera_name, (size, size), site)
        centroid = np.array([size - 1.0, size - 1.0]) - centroid  # the raw render is upside down
        uv, _, _ = env.camera().project(data.site_xpos[site])
        return float(np.linalg.norm(uv - centroid))
    finally:
        env.close()


def mounted_camera_check(
    configurations: np.ndarray,
    camera: CameraSpec | None = None,
    size: tuple[int, int] = (224, 224),
    n_markers: int = 16,
    radius_m: float = 0.008,
    seed: int = 4,
    ee_marker_m: float | None = None,
) -> list[np.ndarray]:
    """A camera fixed to a Panda link (``camera``, a spec with ``link``; default: the Panda's
    tabletop wrist camera, robots/panda.yaml), rendered by MuJoCo in that body, against our model
    of it: MuJoCo's intrinsics, ``Camera.mounted(link, T_link_cam)`` and our FK of the link at each
    joint state of ``configurations`` (C, J). Small spheres (sites) on and above the table are
    rendered alone (nothing occludes them) and their segmentation centroids compared with their
    projections. Returns per configuration the pixel errors (M_c,) of the spheres wholly in view.

    ``ee_marker_m``: also a sphere of that radius on the EE frame (the point GeoProp projects; it
    moves with the camera, so keep it small: a near sphere's centroid is off its centre's
    projection by about ``f (r / d)^2 tan(angle)``); its error, from our FK of the EE, is then the
    first entry of each configuration's array (NaN when not wholly in view)."""
    import mujoco

    from .scene import add_camera, tabletop_layout

    camera = camera or tabletop_layout("panda").wrist_camera
    if camera is None or camera.link is None:
        raise GeoPropError(f"mounted_camera_check needs a camera spec with a link, got {camera!r}")
    link, T_link_cam = camera.link, camera.T_link_cam
    robot = RobotModel.from_spec("panda", dtype=torch.float64)
    spec = mujoco.MjSpec.from_string(urdf_to_mujoco_xml(robot.spec.description_path))
    add_camera(spec, "wrist", camera)
    rng = np.random.default_rng(seed)
    markers = rng.uniform([0.3, -0.25, 0.0], [0.75, 0.25, 0.2], (n_markers, 3))
    sphere = mujoco.mjtGeom.mjGEOM_SPHERE
    for i, p in enumerate(markers):
        spec.worldbody.add_site(name=f"marker{i}", type=sphere, size=[radius_m, 0, 0], pos=p.tolist(), group=4)
    if ee_marker_m is not None:
        spec.body(robot.ee_links[0]).add_site(name="ee_marker", type=sphere, size=[ee_marker_m, 0, 0], group=4)
    spec.worldbody.add_light(pos=[0, 0, 3])
    model = spec.compile()
    data = mujoco.MjData(model)
    site_ids = [model.site(f"marker{i}").id for i in range(n_markers)]
    if ee_marker_m is not None:
        site_ids.insert(0, model.site("ee_marker").id)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.sitegroup[:] = 0
    opt.sitegroup[5] = 1
    links = robot.link_model([link])
    W, H = size
    renderer = fast_renderer(model, H, W)
    renderer.enable_segmentation_rendering()
    errors = []
    try:
        for q in np.asarray(configurations, dtype=np.float64):
            for name, value in zip(robot.joint_names, q.tolist(), strict=True):
                data.qpos[model.joint(name).qposadr[0]] = value
            mujoco.mj_forward(model, data)
            intrinsics = Camera.from_mujoco(model, data, "wrist", W, H)
            model_of_it = intrinsics.mounted(link, T_link_cam).at_link_pose(links(torch.as_tensor(q)).matrix[0])
            points = markers
            if ee_marker_m is not None:
                points = np.concatenate((robot(torch.as_tensor(q)).position[:1].numpy(), markers))
            uv, _, visible = model_of_it.project(points)
            seen = []
            for k, site in enumerate(site_ids):
                model.site_group[site] = 5  # this sphere alone: the others would hide parts of it
                renderer.update_scene(data, camera="wrist", scene_option=opt)
                seg = renderer.render()
                model.site_group[site] = 4
                ys, xs = np.nonzero((seg[..., 0] == site) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_SITE)))
                touches_edge = len(xs) and (min(xs.min(), ys.min()) == 0 or xs.max() == W - 1 or ys.max() == H - 1)
                if visible[k] and len(xs) >= 4 and not touches_edge:  # a clipped disc's centroid is biased
                    seen.append(float(np.hypot(xs.mean() - uv[k, 0], ys.mean() - uv[k, 1])))
                elif k == 0 and ee_marker_m is not None:
                    seen.append(float("nan"))
            errors.append(np.array(seen))
    finally:
        renderer.close()
    return errors
