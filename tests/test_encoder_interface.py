"""One encoder interface: explicit signatures, per-call cameras and intrinsics, per-arm FiLM,
state normalisation, input checks and the configurable look-ahead."""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import pytest
import torch

from geoprop_fk.camera import Camera, look_at
from geoprop_fk.exceptions import GeoPropError, JointInputError
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.nn import ENCODERS, EncoderSettings, GeoPropAdapter, RawStateEncoder, VanillaEncoder, build_encoder
from geoprop_fk.nn.motion import QuadraticExtrapolator
from geoprop_fk.policy import PolicyConfig
from tests.test_adapter import SIZE, home_history, images, randomise_film, reference_feature_mod

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_spec("panda")


@pytest.fixture(scope="module")
def camera() -> Camera:
    return Camera.from_file(CALIB).for_policy_input(SIZE)


# ---------------------------------------------------------------- signatures
@pytest.mark.parametrize("cls", sorted({cls for cls, _ in ENCODERS.values()}, key=lambda c: c.__name__))
def test_every_encoder_has_an_explicit_signature(cls: type) -> None:
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    assert [p.name for p in params[:2]] == ["urdf", "camera"]
    kinds = {p.kind for p in params}
    assert inspect.Parameter.VAR_POSITIONAL not in kinds and inspect.Parameter.VAR_KEYWORD not in kinds
    # the shared settings are one keyword-only object; no encoder restates its fields
    by_name = {p.name: p for p in params}
    assert by_name["settings"].kind is inspect.Parameter.KEYWORD_ONLY and by_name["settings"].default is None
    assert not {f.name for f in dataclasses.fields(EncoderSettings)} & set(by_name)


def test_the_settings_object_reaches_every_encoder(camera: Camera, robot: RobotModel) -> None:
    settings = EncoderSettings(backbone_width=16, backbone_norm="group", d_model=48, sampling_stride=8)
    for name in ENCODERS:
        enc = build_encoder(name, robot, camera, settings)
        same = dataclasses.replace(enc.settings, num_arms=None) == settings  # no_proprio keeps the robot's arms
        assert same and enc.d_model == 48 and enc.target_grid.stride == 8, name
        assert enc.backbone.channels[0] == 16 and not any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    with pytest.raises(GeoPropError, match="settings must be an EncoderSettings, got dict"):
        GeoPropAdapter(robot, camera, settings={"d_model": 48})


def test_camera_free_encoders_take_the_robot_and_camera_positionally(camera: Camera, robot: RobotModel) -> None:
    for cls in (VanillaEncoder, RawStateEncoder):
        enc = cls("panda", camera).eval()  # raised TypeError before (camera set twice)
        assert enc.image_size == (SIZE, SIZE) and enc.robot.name == "panda"
        assert enc(images(), home_history(robot)).tokens.shape == (2, 4, 128)


# ---------------------------------------------------------------- camera for one call
def test_a_camera_given_to_forward_holds_for_that_call_only(camera: Camera, robot: RobotModel) -> None:
    q, imgs = home_history(robot), images()
    drifted = camera.perturbed(translation_m=(0.03, 0.0, 0.0))
    for name in ("geoprop", "heatmap", "rc_pe"):
        enc = build_encoder(name, robot, camera).eval()
        if name == "heatmap":
            with torch.no_grad():
                enc.backbone.stem[0].weight[:, 3:].normal_()
        nominal = enc(imgs, q).flat
        assert not torch.allclose(enc(imgs, q, camera=drifted).flat, nominal), name
        assert enc.camera is camera and torch.equal(enc(imgs, q).flat, nominal), name  # back to nominal


def test_camera_free_encoders_ignore_the_drifted_camera(camera: Camera, robot: RobotModel) -> None:
    q, imgs = home_history(robot), images()
    drifted = camera.perturbed(translation_m=(0.03, 0.0, 0.0), rotation_deg=(1.0, 1.0, 1.0))
    for name in ("no_proprio", "vanilla", "vanilla_raw"):
        enc = build_encoder(name, robot, camera).eval()
        assert torch.equal(enc(imgs, q, camera=drifted).flat, enc(imgs, q).flat), name


# ---------------------------------------------------------------- per-sample intrinsics
def test_per_sample_intrinsics_shift_the_projection_like_a_crop(camera: Camera, robot: RobotModel) -> None:
    """A crop at (x0, y0) of a larger image is the camera with cx - x0, cy - y0: per-sample K
    through forward equals projecting with each cropped camera."""
    big = Camera.from_file(CALIB).for_policy_input(SIZE + 16)
    offsets = [(0, 0), (16, 5), (7, 16)]
    crops = [big.cropped(x0, y0, SIZE, SIZE) for x0, y0 in offsets]
    nominal = big.cropped(8, 8, SIZE, SIZE)
    enc = GeoPropAdapter(robot, nominal, variant="base").eval()
    q = home_history(robot, B=3)
    K = torch.stack([c.K for c in crops]).float()
    out = enc(images(B=3), q, intrinsics=K)
    pos = robot(q[:, -2:]).position
    for b, crop in enumerate(crops):
        uv, _, visible = crop.project(pos[b])
        assert torch.allclose(out.uv_px[b], uv.to(out.uv_px), atol=1e-4)
        assert torch.equal(out.visible[b], visible)
    with pytest.raises(GeoPropError, match=r"intrinsics must be finite per-sample K of shape \(B=3, 3, 3\)"):
        enc(images(B=3), q, intrinsics=K[:2])


# ---------------------------------------------------------------- bimanual
def _two_arm_adapter() -> tuple[GeoPropAdapter, Camera]:
    K = torch.tensor([[80.0, 0, 47.5], [0, 80.0, 47.5], [0, 0, 1]], dtype=torch.float64)
    cam = Camera(K, look_at([2.0, 0.0, 0.5], [0.0, 0.0, 0.5]), SIZE, SIZE)
    torch.manual_seed(0)
    adapter = GeoPropAdapter(None, cam, variant="film", settings=EncoderSettings(num_arms=2)).eval()
    randomise_film(adapter)
    return adapter, cam


@pytest.mark.parametrize("gap_m", [0.0, 0.02, 0.4])
def test_each_arm_sees_only_its_own_modulation(gap_m: float) -> None:
    """Arm 0's grounded token does not change when only arm 1's proprio changes - also when the
    two EEs share a cell or are neighbours (the shared map leaked 0.28 at 3 px apart)."""
    adapter, _ = _two_arm_adapter()
    pos = torch.tensor([[0.0, 0.0, 0.5], [0.0, gap_m, 0.5]]).expand(2, 1, 2, 3)
    proprio = torch.cat((pos, torch.tensor([1.0, 0, 0, 0, 0.5]).expand(2, 1, 2, 5)), -1)
    other = proprio.clone()
    other[:, :, 1, 3:] = torch.tensor([0.0, 1.0, 0.0, 0.0, -0.7])  # arm 1 turns and closes only
    imgs = images(T=1)
    a, b = adapter(imgs, ee_positions=pos, proprio=proprio), adapter(imgs, ee_positions=pos, proprio=other)
    assert a.visible.all()
    assert torch.equal(a.tokens[:, 0], b.tokens[:, 0]), "arm 0's token changed with arm 1's state"
    assert not torch.allclose(a.tokens[:, 1], b.tokens[:, 1]), "arm 1's token must follow its own state"


def test_per_arm_feature_maps_match_the_dense_reference() -> None:
    adapter, _ = _two_arm_adapter()
    levels, _ = adapter.backbone(torch.randn(2, 3, SIZE, SIZE))
    uv = torch.tensor([[[40.0, 40.0], [43.0, 41.0]], [[10.0, 80.0], [60.0, 20.0]]])
    proprio, vis = torch.randn(2, 2, 8), torch.tensor([[True, True], [True, False]])
    reference = reference_feature_mod(adapter, levels, uv, proprio, vis)  # (B, A, D, h, w)
    pre = adapter.fusion.pre_activation(levels, adapter.grids, adapter.target_grid)
    fast = adapter.fusion.head((pre[:, None] + adapter.film_change(levels, uv, proprio, vis)).flatten(0, 1))
    assert torch.allclose(fast.view_as(reference), reference, atol=1e-4, rtol=1e-4)


# ---------------------------------------------------------------- state normalisation
def test_state_normalisation_feeds_the_state_mlps(camera: Camera, robot: RobotModel) -> None:
    q, imgs = home_history(robot), images()
    p = robot.proprio(q)
    low, high = p.flatten(0, 2).amin(0), p.flatten(0, 2).amax(0)
    for name in ("vanilla", "geoprop_film"):
        enc = build_encoder(name, robot, camera).eval()
        if name == "geoprop_film":
            randomise_film(enc)
        before = enc(imgs, q).flat
        enc.set_state_normalisation(low, high)
        normalised = enc.normalise_proprio(p)
        moving = (high - low) > 0.02
        assert normalised[..., moving].abs().max() <= 1.0 + 1e-5 and normalised[..., moving].abs().max() > 0.9
        assert not torch.allclose(enc(imgs, q).flat, before), name
        assert "proprio_centre" in enc.state_dict()  # saved with the weights
    enc = build_encoder("geoprop_base", robot, camera).eval()
    before = enc(imgs, q).flat
    enc.set_state_normalisation(low, high)  # positions for projection are never normalised
    assert torch.equal(enc(imgs, q).flat, before)
    with pytest.raises(GeoPropError, match="state statistics must have 8 or 1x8 values, got 7"):
        enc.set_state_normalisation(low[:7], high[:7])


# ---------------------------------------------------------------- input checks
def test_images_that_would_give_garbage_are_refused(camera: Camera, robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, camera).eval()
    q, imgs = home_history(robot), images()
    nan = imgs.clone()
    nan[0, 0, 0, 3, 3] = float("nan")
    with pytest.raises(GeoPropError, match="images contain 1 nan/inf values"):
        enc(nan, q)
    with pytest.raises(GeoPropError, match="look like 0..255 pixel values; divide by 255"):
        enc(imgs.abs() * 100, q)
    with pytest.warns(UserWarning, match="images are torch.float64 but the encoder's weights are torch.float32"):
        out64 = enc(imgs.double(), q)
    assert torch.allclose(out64.tokens, enc(imgs, q).tokens)
    with pytest.warns(UserWarning, match="torch.float16"):
        assert torch.isfinite(enc(imgs.half(), q).tokens).all()


def test_a_batch_with_every_ee_out_of_view_warns_once(camera: Camera, robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, camera).eval()
    far = torch.tensor([0.4, 3.0, 0.3]).expand(2, 4, 1, 3)
    proprio = torch.cat((far, torch.tensor([1.0, 0, 0, 0, 1.0]).expand(2, 4, 1, 5)), -1)
    with pytest.warns(UserWarning, match="every end effector of this batch is out of view"):
        enc(images(), ee_positions=far, proprio=proprio)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        enc(images(), ee_positions=far, proprio=proprio)  # once only


def test_joint_states_of_another_type_or_dtype_are_converted(camera: Camera, robot: RobotModel) -> None:
    """NumPy and list joint states are read as tensors; float64 ones are converted to the FK's
    float32 once with a warning, and give the float32 tokens."""
    enc = GeoPropAdapter(robot, camera).eval()
    q, imgs = home_history(robot), images()
    reference = enc(imgs, q).tokens
    assert torch.allclose(enc(imgs, q.numpy()).tokens, reference)
    assert torch.allclose(enc(imgs, q.tolist()).tokens, reference)
    with pytest.warns(UserWarning, match=r"q is torch.float64 .* converting q"):
        assert torch.allclose(enc(imgs, q.double()).tokens, reference, atol=1e-6)
    with pytest.raises(JointInputError, match=r"q must be \(B=2, Th, J=8\) or \(B=2, J\), got \(5, 8\)"):
        enc(imgs, q[0])  # the shape given, not the reshaped one


def test_an_adapter_keeps_its_own_robot_model(camera: Camera, robot: RobotModel) -> None:
    """.to(float64) on one adapter leaves the caller's RobotModel and other adapters as they were."""
    first, second = GeoPropAdapter(robot, camera), GeoPropAdapter(robot, camera).to(torch.float64)
    assert first.robot is not robot and second.robot.dtype == torch.float64
    assert robot.dtype == torch.float32 and first.robot.dtype == torch.float32
    robot.proprio(home_history(robot))  # still float32


def test_state_inputs_that_would_give_garbage_are_refused_or_flagged(camera: Camera, robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, camera).eval()
    q, imgs = home_history(robot), images()
    gripper = torch.full((2, 5, 1), 0.5)
    with pytest.raises(JointInputError, match="gripper contains nan/inf"):
        enc(imgs, q, gripper=torch.full((2, 5, 1), float("nan")))
    with pytest.warns(UserWarning, match=r"gripper openings span \[80, 80\]; expected the normalised opening"):
        enc(imgs, q, gripper=gripper * 160)
    pos = robot.proprio(q)
    with pytest.raises(JointInputError, match="proprio contains nan/inf"):
        enc(imgs, ee_positions=pos[..., :3], proprio=torch.full_like(pos, float("nan")))
    one_arm = enc(imgs, ee_positions=pos[:, :, 0, :3], proprio=pos[:, :, 0])  # (B, Th, 8) of one arm
    assert torch.allclose(one_arm.tokens, enc(imgs, ee_positions=pos[..., :3], proprio=pos).tokens)
    with pytest.raises(JointInputError, match=r"valid must be a bool tensor .* got torch.float32"):
        enc(imgs, q, valid=torch.ones(2, 5))
    with pytest.raises(
        JointInputError, match=r"valid row 1 is \[1, 1, 1, 0, 0\]: a row's valid frames must be its last"
    ):
        enc(imgs, q, valid=torch.tensor([[True] * 5, [True, True, True, False, False]]))
    with pytest.raises(GeoPropError, match="look channels-last"):
        enc(imgs.permute(0, 1, 3, 4, 2), q)
    with pytest.raises(GeoPropError, match="images hold no frame"):
        enc(imgs[:0], q[:0])
    K = torch.as_tensor(camera.K).expand(2, 3, 3).clone()
    K[1] = 0.0
    with pytest.raises(GeoPropError, match=r"intrinsics\[1\] = .* is not a camera matrix"):
        enc(imgs, q, intrinsics=K)
    degrees = q * 57.3  # the first joint states an encoder is given are checked against the limits
    with pytest.warns(UserWarning, match="outside the joint limits of panda .* degrees instead of radians"):
        GeoPropAdapter(robot, camera).eval()(imgs, degrees)


def test_an_adapter_is_built_from_any_robot_reference(camera: Camera, robot: RobotModel, tmp_path: Path) -> None:
    """A URDF needs its EE link, and the error says how to give it; a URDF file with another
    suffix is read as URDF; a spec takes other EE links; a RobotModel must keep its own."""
    from geoprop_fk.exceptions import RobotSpecError

    urdf = Path(robot.spec.description_path)
    with pytest.raises(RobotSpecError, match=r"settings=EncoderSettings\(ee_links=\('tool0',\)\)"):
        GeoPropAdapter(urdf, camera)
    copy = tmp_path / "panda.URDF"
    copy.write_text(urdf.read_text())
    links = EncoderSettings(ee_links="panda_link7")  # one link: a tuple of one
    assert links.ee_links == ("panda_link7",)
    assert GeoPropAdapter(copy, camera, settings=links).robot.ee_links == ["panda_link7"]
    assert GeoPropAdapter("panda", camera, settings=links).robot.ee_links == ["panda_link7"]
    with pytest.raises(RobotSpecError, match=r"ee_links=\['panda_link7'\] but the RobotModel given ends at"):
        GeoPropAdapter(robot, camera, settings=links)
    with pytest.raises(RobotSpecError, match="xacro"):
        GeoPropAdapter(tmp_path / "panda.urdf.xacro", camera, settings=links)
    with pytest.raises(GeoPropError, match="d_model .* must be a positive int, got 0"):
        EncoderSettings(d_model=0)
    with pytest.raises(GeoPropError, match="film_hidden"):
        GeoPropAdapter(robot, camera, film_hidden=0)
    with pytest.raises(GeoPropError, match="unknown GeoProp variant 'ful'"):
        GeoPropAdapter.state_frames_for(2, variant="ful")


# ---------------------------------------------------------------- look-ahead settings
@pytest.mark.parametrize(("ahead", "stride"), [(1, 1), (3, 1), (4, 2), (1, 3)])
def test_lookahead_is_exact_on_quadratics_for_any_horizon_and_stride(ahead: int, stride: int) -> None:
    ex = QuadraticExtrapolator(4, steps_ahead=ahead, stride=stride)
    T = ex.span + 2
    t = torch.arange(T, dtype=torch.float64)
    coeffs = torch.tensor([[0.3, -0.2, 0.05], [1.0, 0.1, -0.02], [-0.5, 0.0, 0.01]], dtype=torch.float64)

    def at(x: torch.Tensor) -> torch.Tensor:
        return coeffs[:, 0] + coeffs[:, 1] * x[:, None] + coeffs[:, 2] * x[:, None] ** 2

    pred = ex(at(t)[None, :, None], frames=2)
    assert torch.allclose(pred[0, :, 0], at(t[-2:] + ahead), atol=1e-10)


def test_lookahead_settings_set_the_state_window(camera: Camera, robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, camera, lookahead_steps=4, history_stride=2)
    assert enc.state_frames_needed(2) == 2 + 3 * 2
    assert build_encoder("vanilla", robot, camera).state_frames_needed(2) == 2
    # the config knows the window without building the encoder, for every encoder
    for name in ENCODERS:
        config = PolicyConfig(encoder=name, obs_horizon=3, history=5, lookahead_steps=2, history_stride=2)
        built = build_encoder(name, robot, camera, config.encoder_settings(), **config.encoder_options())
        assert config.state_frames == built.state_frames_needed(3), name
    with pytest.raises(ValueError, match="stride must be an integer >= 1, got 0"):
        GeoPropAdapter(robot, camera, history_stride=0)


# ---------------------------------------------------------------- backbones
def test_reduced_width_groupnorm_resnet(camera: Camera, robot: RobotModel) -> None:
    enc = GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone_width=16, backbone_norm="group")).eval()
    assert enc.backbone.channels == (16, 32, 64, 128)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    assert any(isinstance(m, torch.nn.GroupNorm) for m in enc.backbone.modules())
    assert enc(images(), home_history(robot)).tokens.shape == (2, 6, 128)
    assert enc.num_parameters() < 1_000_000
    with pytest.raises(GeoPropError, match="unknown backbone norm 'layer'"):
        GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone_norm="layer"))
    with pytest.raises(JointInputError):
        enc(images())


def test_channels_last_max_pool_gives_the_same_values_and_gradients() -> None:
    """The stem's max-pool pooled in channels-last order (optimize_for_inference) is exact, ties
    after the ReLU included, and hands on NCHW-contiguous maps."""
    from geoprop_fk.nn import ResNetBackbone
    from geoprop_fk.nn.backbones import ChannelsLastMaxPool2d

    net = ResNetBackbone("resnet18", width=16, norm="group").eval()
    pool = net.stem[3]
    assert isinstance(pool, ChannelsLastMaxPool2d) and not pool.channels_last
    assert (pool.kernel_size, pool.stride, pool.padding) == (3, 2, 1)
    torch.manual_seed(0)
    x = torch.relu(torch.randn(3, 16, 21, 20)).requires_grad_(True)  # many zeros: ties
    reference = pool(x)
    (ref_grad,) = torch.autograd.grad(reference.square().sum(), x)
    pool.channels_last = True
    out = pool(x)
    assert torch.equal(out, reference) and out.is_contiguous()
    (grad,) = torch.autograd.grad(out.square().sum(), x)
    assert torch.equal(grad, ref_grad)
    images_in = torch.randn(2, 3, 40, 40)
    with torch.no_grad():
        fast_levels, fast_pooled = net(images_in)
        pool.channels_last = False
        levels, pooled = net(images_in)
    assert all(torch.equal(a, b) for a, b in zip(fast_levels, levels, strict=True)) and torch.equal(fast_pooled, pooled)


@pytest.mark.parametrize("width", [16, 64])
def test_backbone_stage_cells_are_centred_on_stride_times_j(width: int) -> None:
    """The project's ResNet (timm-built, any width) keeps torchvision's geometry: the gradient
    support of stage cell j (stride s) is centred on pixel s * j. (BatchNorm in eval mode:
    GroupNorm mixes every position, which spreads the support but not the geometry.)"""
    from geoprop_fk.camera import FeatureGrid
    from geoprop_fk.nn import ResNetBackbone

    torch.manual_seed(0)
    net = ResNetBackbone("resnet18", width=width).eval()
    size = 1024
    img = torch.randn(1, 3, size, size, requires_grad=True)
    levels, _ = net(img)
    for level, stride in enumerate((4, 8, 16, 32)):
        grid = FeatureGrid.resnet(stride, size, size)
        assert (grid.width, grid.height) == tuple(levels[level].shape[-1:-3:-1])
        j, i = grid.width // 2 + 1, grid.height // 2 - 1
        (grad,) = torch.autograd.grad(levels[level][0, :, i, j].sum(), img, retain_graph=True)
        ys, xs = torch.nonzero(grad.abs().sum(dim=(0, 1)) > 0, as_tuple=True)
        centre = ((xs.min() + xs.max()).item() / 2, (ys.min() + ys.max()).item() / 2)
        assert abs(centre[0] - stride * j) <= 1.0 and abs(centre[1] - stride * i) <= 1.0, (width, stride)


def test_geometry_stays_in_full_precision_under_bf16_autocast(camera: Camera, robot: RobotModel) -> None:
    """bf16 autocast (the training loop's option) must not run FK and projection in bf16: that
    moved the EE by up to 7 mm and its pixel by up to 0.9 px at 96 px."""
    enc = GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone_width=16)).eval()
    q = home_history(robot, B=8, T=5, seed=3)
    exact = enc(images(B=8), q).uv_px
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = enc(images(B=8), q)
    assert out.uv_px.dtype == torch.float32
    assert torch.allclose(out.uv_px, exact, atol=1e-4)
