"""Encoders over several cameras (a CameraRig: front + wrist): each camera's tokens come from its
own images and calibration alone, a wrist camera's extrinsics follow FK (pixels, gradients), the
backbone is shared or per camera, and bad rig inputs are refused with what was wrong."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from geoprop_fk.camera import Camera, CameraRig, look_at
from geoprop_fk.exceptions import CameraError, GeoPropError, JointInputError
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.nn import ENCODERS, EncoderSettings, GeoPropAdapter, build_encoder
from geoprop_fk.sim.scene import tabletop_layout
from tests.test_adapter import SIZE, home_history, images, randomise_film

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"
SETTINGS = EncoderSettings(backbone_width=16, backbone_norm="group", d_model=32, sampling_stride=8)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_spec("panda")


def front() -> Camera:
    return Camera.from_file(CALIB).for_policy_input(SIZE).renamed("front")


def side() -> Camera:
    K = front().K.numpy()
    return Camera(K, look_at((0.5, -0.9, 0.7), (0.45, 0.0, 0.2)), SIZE, SIZE, name="side")


def wrist() -> Camera:
    spec = tabletop_layout("panda").wrist_camera
    return Camera.from_fovy(spec.fovy_deg, SIZE, SIZE, name="wrist").mounted(spec.link, spec.T_link_cam)


def rig_images(names: list[str], seed: int = 0, B: int = 2) -> dict[str, torch.Tensor]:
    return {name: images(B=B, seed=seed + i) for i, name in enumerate(names)}


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_every_encoder_gives_each_cameras_tokens_from_its_own_images_and_calibration(
    name: str, robot: RobotModel
) -> None:
    """Per camera, the rig encoder's output equals a one-camera encoder's with the same weights on
    that camera's images and calibration; the merged tokens are those plus a camera embedding."""
    torch.manual_seed(0)
    rig = CameraRig([front(), side()])
    enc = build_encoder(name, robot, rig, SETTINGS).eval()
    if isinstance(enc, GeoPropAdapter) and enc.films is not None:
        randomise_film(enc)
    q = home_history(robot)
    imgs = rig_images(["front", "side"])
    with torch.no_grad():
        out = enc(imgs, q)
    To, tpf = 2, enc.camera_tokens_per_frame()
    assert enc.tokens_per_frame() == 2 * tpf and out.tokens.shape == (2, To * 2 * tpf, SETTINGS.d_model)
    assert out.flat.shape == (2, enc.flat_dim(To)) and set(out.per_camera) == {"front", "side"}
    state = enc.state_dict()
    for k, cam in enumerate(rig.values()):
        single = build_encoder(name, robot, cam, SETTINGS).eval()
        missing, unexpected = single.load_state_dict(state, strict=False)
        assert not missing and unexpected == ["camera_embedding"], (missing, unexpected)
        with torch.no_grad():
            alone = single(imgs[cam.name], q)
        mine = out.per_camera[cam.name]
        torch.testing.assert_close(mine.tokens, alone.tokens, rtol=0, atol=1e-6)
        if alone.uv_px is not None:
            torch.testing.assert_close(mine.uv_px, alone.uv_px, rtol=0, atol=1e-5)
        merged = out.tokens.view(2, To, 2, tpf, -1)[:, :, k]
        torch.testing.assert_close(
            merged, alone.tokens.view(2, To, tpf, -1) + enc.camera_embedding[k], rtol=0, atol=1e-6
        )
        torch.testing.assert_close(out.flat.view(2, To, 2, -1)[:, :, k], alone.flat.view(2, To, -1), rtol=0, atol=1e-6)


def test_changing_one_cameras_calibration_changes_only_its_tokens(robot: RobotModel, tmp_path: Path) -> None:
    torch.manual_seed(0)
    enc = GeoPropAdapter(robot, {"front": front(), "side": side()}, settings=SETTINGS).eval()
    randomise_film(enc)
    q, imgs = home_history(robot), rig_images(["front", "side"])
    moved = side().perturbed(translation_m=(0.02, 0.0, 0.0), rotation_deg=(0.0, 2.0, 0.0))
    with torch.no_grad():
        before = enc(imgs, q)
        per_call = enc(imgs, q, camera=moved)  # a Camera replaces the rig's camera of its name
        enc.set_camera({"side": moved.save(tmp_path / "side.json")})  # a new calibration file for one camera
        after = enc(imgs, q)
    for out in (per_call, after):
        torch.testing.assert_close(out.per_camera["front"].tokens, before.per_camera["front"].tokens, rtol=0, atol=0)
        assert (out.per_camera["side"].uv_px - before.per_camera["side"].uv_px).abs().max() > 1.0
        assert not torch.allclose(out.per_camera["side"].tokens, before.per_camera["side"].tokens)
    assert enc.camera_names == ["front", "side"] and enc.cameras["side"].allclose(moved, atol=1e-9)


def test_a_wrist_cameras_pixels_follow_fk_at_every_frame(robot: RobotModel) -> None:
    """The encoder's wrist pixels equal at_link_pose(FK) projections frame by frame (the renderer
    agrees with at_link_pose: test_camera_mount), for the EE and the look-ahead point alike."""
    enc = GeoPropAdapter(robot, CameraRig([front(), wrist()]), settings=SETTINGS).eval()
    q = home_history(robot, B=3, T=6, seed=1) + torch.linspace(0, 0.3, 6)[None, :, None]  # the hand moves
    with torch.no_grad():
        out = enc(rig_images(["front", "wrist"], B=3), q)
    cam = wrist()
    hand = robot.link_model([cam.mount.link])
    mine = out.per_camera["wrist"]
    for b in range(3):
        for t in range(2):
            q_bt = q[b, -2 + t]
            at = cam.at_link_pose(hand(q_bt).matrix[0].double())
            uv, _, _ = at.project(robot(q_bt).position.double())
            torch.testing.assert_close(mine.uv_px[b, t].double(), uv, rtol=0, atol=1e-3)
    assert mine.visible.all(), "the fingertip point lies in the wrist camera's view"
    # the look-ahead point moves in the wrist view while the EE itself stays nearly still there
    assert (mine.uv_pred_px - mine.uv_px).norm(dim=-1).mean() > (mine.uv_px[:, 1] - mine.uv_px[:, 0]).norm(
        dim=-1
    ).mean()


def test_a_camera_mounted_on_another_link_per_call_follows_that_links_fk(robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, CameraRig([front(), wrist()]), settings=SETTINGS).eval()
    q, imgs = home_history(robot), rig_images(["front", "wrist"])
    spec = tabletop_layout("panda").wrist_camera
    on_link7 = wrist().intrinsics_only().mounted("panda_link7", spec.T_link_cam)
    with torch.no_grad():
        out = enc(imgs, q, camera=on_link7)
    link7 = robot.link_model(["panda_link7"])
    at = on_link7.at_link_pose(link7(q[0, -1]).matrix[0].double())
    uv, _, _ = at.project(robot(q[0, -1]).position.double())
    torch.testing.assert_close(out.per_camera["wrist"].uv_px[0, -1].double(), uv, rtol=0, atol=1e-3)
    assert enc.cameras["wrist"].mount.link == "panda_hand"  # the encoder's own camera is unchanged


def test_gradients_flow_through_the_mount_to_the_joint_values(robot: RobotModel) -> None:
    """d(wrist pixel of the look-ahead point)/dq through FK of the hand and of the EE, against
    central finite differences (float64)."""
    robot64 = RobotModel.from_spec("panda", dtype=torch.float64)
    enc = GeoPropAdapter(robot64, CameraRig([front(), wrist()]), variant="mot", settings=SETTINGS).double().eval()
    imgs = {n: x.double() for n, x in rig_images(["front", "wrist"], B=1).items()}
    q = (home_history(robot, B=1, T=5, seed=2) + torch.linspace(0, 0.2, 5)[None, :, None]).double()
    q.requires_grad_(True)

    def pixels(q_: torch.Tensor) -> torch.Tensor:
        return enc(imgs, q_).per_camera["wrist"].uv_pred_px.sum()

    (grad,) = torch.autograd.grad(pixels(q), q)
    assert grad[0, :, :7].abs().sum() > 0
    eps = 1e-6
    for t, j in [(4, 0), (4, 3), (3, 5), (2, 1)]:
        dq = torch.zeros_like(q)
        dq[0, t, j] = eps
        with torch.no_grad():
            fd = (pixels(q + dq) - pixels(q - dq)) / (2 * eps)
        assert abs(float(fd) - float(grad[0, t, j])) < 1e-4 * max(1.0, abs(float(fd))), (
            t,
            j,
            float(fd),
            float(grad[0, t, j]),
        )


def test_backbones_are_shared_or_one_per_camera(robot: RobotModel) -> None:
    rig = CameraRig([front(), front().renamed("front2")])  # one calibration twice: only backbones can differ
    shared = GeoPropAdapter(robot, rig, settings=SETTINGS).eval()
    separate = GeoPropAdapter(robot, rig, settings=EncoderSettings(**{**SETTINGS.__dict__, "separate_backbones": True}))
    per_backbone = sum(p.numel() for p in shared.backbone.parameters())
    assert shared.camera_backbones is None
    assert separate.num_parameters() == shared.num_parameters() + per_backbone
    # the first camera keeps ``backbone`` (a one-camera encoder's keys), the others get their own
    assert any(k.startswith("camera_backbones.0.") for k in separate.state_dict())
    q, x = home_history(robot), images(seed=3)
    with torch.no_grad():
        same, own = shared({"front": x, "front2": x}, q), separate.eval()({"front": x, "front2": x}, q)
    torch.testing.assert_close(same.per_camera["front"].tokens, same.per_camera["front2"].tokens, rtol=0, atol=0)
    assert not torch.allclose(own.per_camera["front"].tokens, own.per_camera["front2"].tokens, atol=1e-4)


def test_bad_rig_inputs_are_refused_with_what_was_wrong(robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, CameraRig([front(), side()]), settings=SETTINGS)
    q = home_history(robot)
    with pytest.raises(GeoPropError, match=r"2 cameras \['front', 'side'\]: pass images as a mapping"):
        enc(images(), q)
    with pytest.raises(GeoPropError, match=r"images of cameras \['side'\] are missing"):
        enc({"front": images()}, q)
    with pytest.raises(GeoPropError, match=r"images for cameras \['top'\] that the encoder does not have"):
        enc({**rig_images(["front", "side"]), "top": images()}, q)
    with pytest.raises(GeoPropError, match=r"every camera needs the same \(B, To\)"):
        enc({"front": images(), "side": images(B=3)}, q)
    with pytest.raises(CameraError, match=r"no camera \['top'\] in the encoder's rig"):
        enc(rig_images(["front", "side"]), q, camera=side().renamed("top"))
    with pytest.raises(GeoPropError, match="side.*is 64x64 but the encoder takes 96x96"):
        GeoPropAdapter(robot, CameraRig([front(), side().resized(64, 64)]), settings=SETTINGS)
    with pytest.raises(GeoPropError, match="mounted on link 'panda_hand'.*needs the robot"):
        GeoPropAdapter(None, CameraRig([front(), wrist()]), settings=EncoderSettings(num_arms=1))
    mounted = GeoPropAdapter(robot, CameraRig([front(), wrist()]), settings=SETTINGS)
    T = front().T_cam_world.expand(2, 4, 4)
    with pytest.raises(CameraError, match="'wrist' is mounted on 'panda_hand': its extrinsics follow FK"):
        mounted(rig_images(["front", "wrist"]), q, extrinsics={"wrist": T})
    with pytest.raises(GeoPropError, match="mounted on link 'panda_hand'.*needs the robot"):
        GeoPropAdapter(None, front(), variant="base", settings=EncoderSettings(num_arms=1))(
            images(), ee_positions=torch.zeros(2, 2, 1, 3), camera=wrist().renamed("front")
        )
    with pytest.raises(JointInputError, match="pass exactly one of q"):
        mounted(rig_images(["front", "wrist"]))
