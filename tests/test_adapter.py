"""GeoPropAdapter and baselines: every equation of the method as a property."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from geoprop_fk.camera import Camera
from geoprop_fk.exceptions import GeoPropError, JointInputError
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.nn import (
    ENCODERS,
    EncoderSettings,
    GeoPropAdapter,
    LevelFusion,
    LocalFiLM,
    build_encoder,
    sample_at_pixels,
)
from geoprop_fk.nn.motion import QuadraticExtrapolator

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"
SIZE = 96


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_spec("panda")


@pytest.fixture(scope="module")
def camera() -> Camera:
    return Camera.from_file(CALIB).for_policy_input(SIZE)


def home_history(robot: RobotModel, B: int = 2, T: int = 5, seed: int = 0) -> torch.Tensor:
    """Joint histories near the home pose (EE in view of the example camera)."""
    gen = torch.Generator().manual_seed(seed)
    drift = torch.cumsum(torch.randn(B, T, robot.num_joints, generator=gen) * 0.03, 1)
    return robot.home() + drift


def images(B: int = 2, T: int = 2, seed: int = 0, size: int = SIZE) -> torch.Tensor:
    return torch.randn(B, T, 3, size, size, generator=torch.Generator().manual_seed(seed))


def modulated_levels(
    adapter: GeoPropAdapter, levels: list[torch.Tensor], uv: torch.Tensor, proprio: torch.Tensor, visible: torch.Tensor
) -> list[torch.Tensor]:
    """The slow reference: every level with its aligned cells modulated by LocalFiLM (dense maps)."""
    return [
        film(x, grid.aligned_cell(uv), proprio, visible)
        for film, x, grid in zip(adapter.films, levels, adapter.grids, strict=True)
    ]


def reference_feature_mod(
    adapter: GeoPropAdapter, levels: list[torch.Tensor], uv: torch.Tensor, proprio: torch.Tensor, visible: torch.Tensor
) -> torch.Tensor:
    """F_mod of every arm, (B, A, D, h, w): FPN(levels modulated at that arm's cells only)."""
    per_arm = []
    for arm in range(uv.shape[1]):
        only = torch.zeros_like(visible)
        only[:, arm] = visible[:, arm]
        per_arm.append(
            adapter.fusion(modulated_levels(adapter, levels, uv, proprio, only), adapter.grids, adapter.target_grid)
        )
    return torch.stack(per_arm, 1)


def randomise_film(adapter: GeoPropAdapter, seed: int = 1) -> None:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for film in adapter.films:
            film.mlp[-1].weight.copy_(torch.randn(film.mlp[-1].weight.shape, generator=gen) * 0.5)
            film.mlp[-1].bias.copy_(torch.randn(film.mlp[-1].bias.shape, generator=gen) * 0.5)


# ---------------------------------------------------------------- sampling and aggregation
@pytest.mark.parametrize("stride", [4, 8, 16])
def test_sampling_at_a_cell_centre_returns_that_cell(stride: int, camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera, settings=EncoderSettings(sampling_stride=stride))
    grid = adapter.target_grid
    assert grid.stride == stride and grid.width == len(range(0, SIZE, stride))  # cell j centred on pixel s j
    feature = torch.randn(3, 16, grid.height, grid.width)
    cells = torch.tensor([[[0.0, 0.0], [5.0, 2.0]], [[1.0, 4.0], [3.0, 3.0]], [[5.0, 5.0], [2.0, 1.0]]])
    out = sample_at_pixels(feature, grid, grid.to_pixels(cells))
    for b in range(3):
        for n in range(2):
            c, r = cells[b, n].long().tolist()
            assert torch.allclose(out[b, n], feature[b, :, r, c], atol=2e-6)
    with pytest.raises(GeoPropError, match=r"feature must be \(B, C, H=\d+, W=\d+\) for this grid"):
        sample_at_pixels(torch.randn(3, 16, grid.height + 1, grid.width), grid, grid.to_pixels(cells))
    with pytest.raises(GeoPropError, match=r"uv_px must be \(B=3, N, 2\)"):
        sample_at_pixels(feature, grid, grid.to_pixels(cells)[:2])


@pytest.mark.parametrize(
    ("backbone", "stride"), [("resnet18", 16), ("resnet18", 8), ("resnet18", 4), ("vit_tiny_patch16_224", None)]
)
def test_every_level_reaches_the_grounded_token(
    backbone: str, stride: int | None, camera: Camera, robot: RobotModel
) -> None:
    """Perturbing the aligned cell of ANY level changes the token sampled at the EE, whichever
    level is the sampling grid (finer levels are pooled onto it, coarser ones interpolated)."""
    adapter = GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone=backbone, sampling_stride=stride)).eval()
    levels, _ = adapter.backbone(torch.randn(1, 3, SIZE, SIZE))
    gen = torch.Generator().manual_seed(0)
    for _ in range(8):
        uv = torch.rand(1, 1, 2, generator=gen) * (SIZE - 1)
        base = sample_at_pixels(adapter.fusion(levels, adapter.grids, adapter.target_grid), adapter.target_grid, uv)
        for level, grid in enumerate(adapter.grids):
            c, r = grid.aligned_cell(uv)[0, 0].tolist()
            bumped = [x.clone() for x in levels]
            bumped[level][0, :, r, c] += 1.0
            tok = sample_at_pixels(adapter.fusion(bumped, adapter.grids, adapter.target_grid), adapter.target_grid, uv)
            assert (tok - base).abs().max() > 1e-4, (backbone, level, uv.tolist())


def test_fusion_aligns_cell_centres() -> None:
    """A constant-per-column finer level resamples onto the coarse grid's column centres."""
    from geoprop_fk.camera import FeatureGrid
    from geoprop_fk.nn import resample_level

    src, dst = FeatureGrid.resnet(4, 224, 224), FeatureGrid.resnet(16, 224, 224)
    cols = torch.arange(src.width, dtype=torch.float32).expand(1, 1, src.height, src.width)
    out = resample_level(4.0 * cols, src, dst)  # value = pixel x of the fine cell centre
    inner = out[0, 0, 3, 1:-1]
    assert torch.allclose(inner, 16.0 * torch.arange(1, dst.width - 1, dtype=torch.float32))
    coarse = FeatureGrid.resnet(32, 224, 224)
    up = resample_level(
        32.0 * torch.arange(coarse.width, dtype=torch.float32).expand(1, 1, coarse.height, coarse.width), coarse, dst
    )
    assert torch.allclose(up[0, 0, 2, :-1], 16.0 * torch.arange(dst.width - 1, dtype=torch.float32))


# ---------------------------------------------------------------- FiLM
def test_film_is_identity_at_init() -> None:
    film = LocalFiLM(32)
    feature = torch.randn(2, 32, 7, 7)
    out = film(feature, torch.tensor([[[3, 4]], [[0, 6]]]), torch.randn(2, 1, 8), torch.ones(2, 1, dtype=torch.bool))
    assert torch.equal(out, feature)


def test_adapter_with_film_equals_base_at_init(camera: Camera, robot: RobotModel) -> None:
    torch.manual_seed(0)
    full = GeoPropAdapter(robot, camera, variant="film").eval()
    torch.manual_seed(0)
    base = GeoPropAdapter(robot, camera, variant="base").eval()
    base.load_state_dict({k: v for k, v in full.state_dict().items() if not k.startswith("films.")})
    q, imgs = home_history(robot), images()
    assert torch.equal(full(imgs, q).tokens, base(imgs, q).tokens)


def test_film_touches_only_the_aligned_cell(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera).eval()
    randomise_film(adapter)
    levels, _ = adapter.backbone(torch.randn(2, 3, SIZE, SIZE))
    uv = torch.tensor([[[40.3, 51.7]], [[10.0, 80.2]]])
    proprio = torch.randn(2, 1, 8)
    modulated = modulated_levels(adapter, levels, uv, proprio, torch.ones(2, 1, dtype=torch.bool))
    for level, (x, y, grid) in enumerate(zip(levels, modulated, adapter.grids, strict=True)):
        mask = torch.zeros_like(x, dtype=torch.bool)
        for b in range(2):
            c, r = grid.aligned_cell(uv)[b, 0].tolist()
            mask[b, :, r, c] = True
        assert torch.equal(x[~mask], y[~mask]), f"level {level}: cells outside the aligned one changed"
        assert not torch.equal(x[mask], y[mask]), f"level {level}: the aligned cell did not change"
        gamma, beta = adapter.films[level].mlp(proprio).chunk(2, -1)
        c, r = grid.aligned_cell(uv)[0, 0].tolist()
        assert torch.allclose(y[0, :, r, c], (1 + gamma[0, 0]) * x[0, :, r, c] + beta[0, 0], atol=1e-5)


def test_film_skips_arms_out_of_view() -> None:
    film = LocalFiLM(8)
    with torch.no_grad():
        film.mlp[-1].bias.fill_(1.0)
    feature = torch.randn(1, 8, 5, 5)
    out = film(feature, torch.tensor([[[2, 2]]]), torch.randn(1, 1, 8), torch.zeros(1, 1, dtype=torch.bool))
    assert torch.equal(out, feature)


# ---------------------------------------------------------------- look-ahead
def test_quadratic_extrapolation_is_exact_on_quadratics() -> None:
    t = torch.arange(6, dtype=torch.float64)
    coeffs = torch.tensor([[0.3, -0.2, 0.05], [1.0, 0.1, -0.02], [-0.5, 0.0, 0.01]], dtype=torch.float64)
    traj = coeffs[:, 0] + coeffs[:, 1] * t[:, None] + coeffs[:, 2] * t[:, None] ** 2  # (6, 3)
    pos = traj[None, :, None]  # (1, T=6, A=1, 3)
    pred = QuadraticExtrapolator(4)(pos, frames=3)
    expected = coeffs[:, 0] + coeffs[:, 1] * (t[3:, None] + 1) + coeffs[:, 2] * (t[3:, None] + 1) ** 2
    assert torch.allclose(pred[0, :, 0], expected, atol=1e-12)


def test_extrapolation_with_few_valid_frames() -> None:
    ex = QuadraticExtrapolator(4)
    pos = torch.tensor([9.0, 9.0, 1.0, 2.0], dtype=torch.float64)[None, :, None, None].expand(1, 4, 1, 3)
    valid = torch.tensor([[False, False, True, True]])
    assert torch.allclose(ex(pos, valid)[0, 0, 0], torch.full((3,), 3.0, dtype=torch.float64))  # linear
    valid1 = torch.tensor([[False, False, False, True]])
    assert torch.allclose(ex(pos, valid1)[0, 0, 0], torch.full((3,), 2.0, dtype=torch.float64))  # hold
    short = pos[:, -2:]  # only two frames of history at all
    assert torch.allclose(ex(short)[0, 0, 0], torch.full((3,), 3.0, dtype=torch.float64))


def test_lookahead_token_ignores_film_parameters(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera).eval()
    q, imgs = home_history(robot), images()
    before = adapter(imgs, q).tokens.reshape(2, 2, 3, -1)
    randomise_film(adapter, seed=5)
    after = adapter(imgs, q).tokens.reshape(2, 2, 3, -1)
    assert torch.equal(before[:, :, 1], after[:, :, 1])  # tau_pre from F_raw
    assert torch.equal(before[:, :, 2], after[:, :, 2])  # h_global
    assert not torch.allclose(before[:, :, 0], after[:, :, 0])  # tau_t from F_mod


def test_gradients_reach_film_and_backbone(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera)
    q = home_history(robot).requires_grad_(True)
    adapter(images(), q).tokens.square().mean().backward()
    for level, film in enumerate(adapter.films):
        assert film.mlp[-1].weight.grad.abs().sum() > 0, f"no gradient to FiLM level {level}"
    assert adapter.backbone.stem[0].weight.grad.abs().sum() > 0
    assert adapter.fusion.mix.weight.grad.abs().sum() > 0
    assert q.grad is not None and torch.isfinite(q.grad).all()  # through FK and projection


# ---------------------------------------------------------------- tokens
def test_token_layout_and_horizon(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera).eval()
    out = adapter(images(T=2), home_history(robot, T=5))
    assert out.tokens.shape == (2, 6, 128) and adapter.output_shape(2) == (6, 128)
    assert out.flat.shape == (2, adapter.flat_dim(2))
    assert out.visible.all(), "the example camera should see the home pose"
    one = adapter(images(T=2)[:, -1], home_history(robot, T=5))  # (B, C, H, W) = horizon 1
    assert one.tokens.shape == (2, 3, 128)


def test_bimanual_has_tokens_per_arm() -> None:
    baxter = RobotModel.from_spec("baxter")
    from geoprop_fk.camera import look_at

    K = torch.tensor([[80.0, 0, 47.5], [0, 80.0, 47.5], [0, 0, 1]], dtype=torch.float64)
    cam = Camera(K, look_at([2.5, 0.0, 1.2], [0.6, 0.0, 0.3]), SIZE, SIZE)
    adapter = GeoPropAdapter(baxter, cam).eval()
    q = torch.zeros(2, 4, baxter.num_joints)
    out = adapter(images(T=1), q)
    assert adapter.tokens_per_frame() == 2 * 2 + 1
    assert out.tokens.shape == (2, 5, 128) and out.uv_px.shape == (2, 1, 2, 2)


def test_out_of_view_tokens_are_finite_and_flagged(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera).eval()
    randomise_film(adapter)
    behind = camera.position_world.float() - 0.3 * camera.T_world_cam[:3, 2].float()
    off_image = torch.tensor([0.4, 3.0, 0.3])
    pos = torch.stack([behind, off_image])[:, None, None].expand(2, 4, 1, 3).clone().requires_grad_(True)
    proprio = torch.cat((pos, torch.tensor([1.0, 0, 0, 0, 1.0]).expand(2, 4, 1, 5)), -1)
    with pytest.warns(UserWarning, match="every end effector of this batch is out of view"):
        out = adapter(images(T=1), ee_positions=pos, proprio=proprio)
    assert not out.visible.any()
    assert torch.isfinite(out.tokens).all()
    tau = out.tokens[:, 0]
    assert torch.allclose(tau, (adapter.out_of_view_grounded + adapter.type_grounded).expand_as(tau))
    out.tokens.sum().backward()
    assert torch.isfinite(pos.grad).all()


def test_swapping_the_camera_changes_only_sampled_locations(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera, variant="base").eval()
    q, imgs = home_history(robot), images()
    a = adapter(imgs, q)
    drifted = camera.perturbed(translation_m=(0.02, 0.0, 0.0), rotation_deg=(0.0, 1.0, 0.0))
    b = adapter(imgs, q, camera=drifted)
    assert adapter.camera is camera  # the drifted camera held for that call only
    assert torch.equal(adapter(imgs, q).tokens, a.tokens)
    ta, tb = a.tokens.reshape(2, 2, 2, -1), b.tokens.reshape(2, 2, 2, -1)
    assert torch.equal(ta[:, :, 1], tb[:, :, 1])  # global token untouched
    assert not torch.allclose(ta[:, :, 0], tb[:, :, 0])
    pos = robot(q[:, -2:]).position
    assert torch.allclose(b.uv_px, drifted.project(pos)[0])
    levels, _ = adapter.backbone(imgs.flatten(0, 1))
    feature = adapter.fusion(levels, adapter.grids, adapter.target_grid)
    resampled = sample_at_pixels(feature, adapter.target_grid, b.uv_px.reshape(4, 1, 2))
    assert torch.allclose(tb[:, :, 0].reshape(4, -1), resampled[:, 0] + adapter.type_grounded, atol=1e-5)


def test_cartesian_state_matches_joint_state(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera).eval()
    randomise_film(adapter)
    q, imgs = home_history(robot), images()
    p = robot.proprio(q)
    from_q = adapter(imgs, q).tokens
    from_xyz = adapter(imgs, ee_positions=p[..., :3], proprio=p).tokens
    assert torch.allclose(from_q, from_xyz, atol=1e-6)
    cartesian = GeoPropAdapter(None, camera, settings=EncoderSettings(num_arms=1)).eval()  # no robot model at all
    assert cartesian(imgs, ee_positions=p[..., :3], proprio=p).tokens.shape == (2, 6, 128)
    with pytest.raises(JointInputError, match="reads the EE orientation and gripper opening: pass proprio"):
        cartesian(imgs, ee_positions=p[..., :3])  # no silent identity quaternion and g = 0
    positions_only = GeoPropAdapter(
        None, camera, variant="mot", settings=EncoderSettings(num_arms=1)
    ).eval()  # no FiLM: positions suffice
    assert positions_only(imgs, ee_positions=p[..., :3]).tokens.shape == (2, 6, 128)


def test_vit_backbone_levels_and_tokens(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone="vit_tiny_patch16_224")).eval()
    assert adapter.backbone.layers == (2, 5, 8, 11)
    levels, _ = adapter.backbone(torch.randn(1, 3, SIZE, SIZE))
    assert [tuple(x.shape) for x in levels] == [(1, 192, 6, 6)] * 4
    assert adapter(images(), home_history(robot)).tokens.shape == (2, 6, 128)


def test_paper_grid_sizes_at_224(robot: RobotModel) -> None:
    cam = Camera.from_file(CALIB).for_policy_input(224)
    assert (GeoPropAdapter(robot, cam).target_grid.width, GeoPropAdapter(robot, cam).target_grid.height) == (14, 14)
    vit = GeoPropAdapter(robot, cam, variant="base", settings=EncoderSettings(backbone="vit_tiny_patch16_224"))
    assert (vit.target_grid.width, vit.target_grid.height) == (14, 14)


# ---------------------------------------------------------------- one interface
@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_every_encoder_reports_shape_and_parameters(name: str, camera: Camera, robot: RobotModel) -> None:
    enc = build_encoder(name, robot, camera).eval()
    out = enc(images(), home_history(robot))
    assert out.tokens.shape == (2, *enc.output_shape(2))
    assert out.flat.shape == (2, enc.flat_dim(2))
    assert torch.isfinite(out.tokens).all()
    assert enc.num_parameters() == sum(p.numel() for p in enc.parameters()) > 1_000_000


def test_baselines_use_the_state(camera: Camera, robot: RobotModel) -> None:
    imgs = images()
    q1, q2 = home_history(robot, seed=0), home_history(robot, seed=1)
    for name in ["vanilla", "vanilla_raw", "heatmap", "rc_pe", "geoprop"]:
        enc = build_encoder(name, robot, camera).eval()
        if name == "heatmap":
            with torch.no_grad():
                enc.backbone.stem[0].weight[:, 3:].normal_()  # zero-initialised extra channels
        assert not torch.allclose(enc(imgs, q1).flat, enc(imgs, q2).flat), name
    enc = build_encoder("no_proprio", robot, camera).eval()
    assert torch.equal(enc(imgs, q1).flat, enc(imgs).flat)


def test_rcpe_offsets_follow_the_paper(camera: Camera, robot: RobotModel) -> None:
    enc = build_encoder("rc_pe", robot, camera)
    uv = torch.tensor([[[48.0, 24.0]]])
    off = enc.relative_offsets(uv)[0, 0]  # (h, w, 2)
    g = enc.target_grid
    x, y = g.to_pixels(torch.tensor([2.0, 1.0])).tolist()
    assert torch.allclose(off[1, 2], torch.tensor([(x - 48.0) / (SIZE / 2), (y - 24.0) / (SIZE / 2)]))


def test_heatmap_peaks_at_the_projected_ee(camera: Camera, robot: RobotModel) -> None:
    enc = build_encoder("heatmap", robot, camera)
    maps = enc.heatmaps(torch.tensor([[[30.0, 60.0]]]), torch.ones(1, 1, dtype=torch.bool))
    assert maps.shape == (1, 1, SIZE, SIZE)
    assert maps[0, 0].argmax().item() == 60 * SIZE + 30 and maps.max() == 1.0


# ---------------------------------------------------------------- bad input
def test_bad_inputs_are_explained(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera)
    q = home_history(robot)
    with pytest.raises(GeoPropError, match=r"images are 64x64 but the encoder .* expect 96x96"):
        adapter(torch.randn(2, 3, 64, 64), q)
    with pytest.raises(GeoPropError, match="must be float"):
        adapter(torch.zeros(2, 3, SIZE, SIZE, dtype=torch.uint8), q)
    with pytest.raises(JointInputError, match="exactly one of q"):
        adapter(images())
    with pytest.raises(JointInputError, match=r"expected joint values of shape \(\.\.\., 8\)"):
        adapter(images(), q[..., :7])
    with pytest.raises(JointInputError, match="needs at least 2|need at least 2"):
        adapter(images(T=2), q[:, :1])
    with pytest.raises(GeoPropError, match="is 640x480 but the encoder takes 96x96"):
        adapter.set_camera(Camera.from_file(CALIB))
    with pytest.raises(GeoPropError, match="needs a camera"):
        GeoPropAdapter(robot, None)
    with pytest.raises(ValueError, match="unknown GeoProp variant"):
        GeoPropAdapter(robot, camera, variant="huge")
    with pytest.raises(ValueError, match="unknown encoder"):
        build_encoder("transformer", robot, camera)
    with pytest.raises(GeoPropError, match="weights file not found"):
        GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone_weights="/nonexistent/resnet18.pth"))
    with pytest.raises(GeoPropError, match="unknown backbone"):
        GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone="alexnet"))


def test_local_backbone_weights_are_loaded(tmp_path: Path, camera: Camera, robot: RobotModel) -> None:
    import torchvision

    net = torchvision.models.resnet18(weights=None)
    torch.save(net.state_dict(), tmp_path / "r18.pth")
    adapter = GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone_weights=tmp_path / "r18.pth"))
    assert torch.equal(adapter.backbone.stem[0].weight, net.conv1.weight)


def test_weight_files_that_do_not_fit_are_refused_naming_the_file(
    tmp_path: Path, camera: Camera, robot: RobotModel
) -> None:
    import torchvision

    torch.save(torchvision.models.resnet18(weights=None).state_dict(), tmp_path / "r18.pth")
    narrow = EncoderSettings(backbone_weights=tmp_path / "r18.pth", backbone_width=16)
    with pytest.raises(GeoPropError, match=r"r18.pth does not fit this backbone .* needs backbone_width=64"):
        GeoPropAdapter(robot, camera, settings=narrow)
    torch.save(torchvision.models.resnet18(weights=None), tmp_path / "module.pth")  # a pickled module
    with pytest.raises(GeoPropError, match=r"module.pth is not a state dict of tensors"):
        GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone_weights=tmp_path / "module.pth"))


def test_adapter_accepts_spec_name_and_camera_file() -> None:
    adapter = GeoPropAdapter("panda", CALIB, variant="base", settings=EncoderSettings(image_size=None))
    assert adapter.robot.name == "panda" and adapter.image_size == (640, 480)


@pytest.mark.parametrize(("backbone", "stride"), [("resnet18", 16), ("resnet18", 4), ("vit_tiny_patch16_224", None)])
def test_fast_film_path_equals_fusion_of_modulated_levels(
    backbone: str, stride: int | None, camera: Camera, robot: RobotModel
) -> None:
    """The adapter's F_mod (raw pre-activation + cell impulses) equals FPN(modulated levels)."""
    adapter = GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone=backbone, sampling_stride=stride)).eval()
    randomise_film(adapter)
    levels, _ = adapter.backbone(torch.randn(3, 3, SIZE, SIZE))
    uv = torch.tensor([[[40.3, 51.7]], [[0.2, 95.0]], [[70.0, 10.0]]])
    proprio = torch.randn(3, 1, 8)
    vis = torch.tensor([[True], [True], [False]])
    reference = reference_feature_mod(adapter, levels, uv, proprio, vis)[:, 0]
    pre = adapter.fusion.pre_activation(levels, adapter.grids, adapter.target_grid)
    fast = adapter.fusion.head(pre + adapter.film_change(levels, uv, proprio, vis)[:, 0])
    assert torch.allclose(fast, reference, atol=1e-4, rtol=1e-4)
    assert not torch.allclose(fast[0], adapter.fusion(levels, adapter.grids, adapter.target_grid)[0], atol=1e-3)


def test_impulse_response_on_the_fly_matches_the_table(monkeypatch: pytest.MonkeyPatch) -> None:
    from geoprop_fk.camera import FeatureGrid
    from geoprop_fk.nn import fusion as fusion_module

    fusion = LevelFusion((64, 128, 256, 512), 32)
    grids = [FeatureGrid.resnet(s, 96, 96) for s in (4, 8, 16, 32)]
    cells = torch.tensor([[[3, 7]], [[23, 0]]])
    cells_c5 = torch.tensor([[[1, 2]], [[0, 0]]])
    tables = [
        fusion.response(grids[0], grids[2], cells, torch.float32),
        fusion.response(grids[3], grids[2], cells_c5, torch.float32),
    ]
    monkeypatch.setattr(fusion_module, "_MAX_TABLE", 0)
    direct = [
        fusion.response(grids[0], grids[2], cells, torch.float32),
        fusion.response(grids[3], grids[2], cells_c5, torch.float32),
    ]
    for a, b in zip(tables, direct, strict=True):
        assert torch.allclose(a, b, atol=1e-6) and a.sum() > 0


def test_core_runs_without_mujoco() -> None:
    """Kinematics, cameras and the adapter need no mujoco (it is blocked in a subprocess)."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "import torch, geoprop_fk\n"
        "from geoprop_fk.nn import GeoPropAdapter\n"
        "from geoprop_fk.camera import Camera\n"
        f"cam = Camera.from_file({str(CALIB)!r}).for_policy_input(64)\n"
        "a = GeoPropAdapter('panda', cam, variant='full')\n"
        "q = a.robot.home().expand(1, 4, -1)\n"
        "print(tuple(a(torch.randn(1, 3, 64, 64), q).tokens.shape))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("(1, 3, 128)")


def test_public_names_at_the_top_level() -> None:
    import geoprop_fk
    from geoprop_fk import GeoPropAdapter as TopLevel
    from geoprop_fk import build_encoder as top_build

    assert TopLevel is GeoPropAdapter and top_build is build_encoder
    assert {"RobotModel", "Camera", "GeoPropAdapter"} <= set(geoprop_fk.__all__)
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        geoprop_fk.Nope  # noqa: B018


def test_sampling_stride_must_be_a_level_of_the_backbone(camera: Camera, robot: RobotModel) -> None:
    with pytest.raises(
        GeoPropError, match=r"sampling stride must be one of the ResNet's level strides \(4, 8, 16, 32\), got 6"
    ):
        GeoPropAdapter(robot, camera, settings=EncoderSettings(sampling_stride=6))
    with pytest.raises(GeoPropError, match="16-pixel patch grid; got sampling stride 8"):
        GeoPropAdapter(robot, camera, settings=EncoderSettings(backbone="vit_tiny_patch16_224", sampling_stride=8))
    for name in sorted(ENCODERS):  # every encoder takes it (the baselines that sample use it)
        assert build_encoder(name, robot, camera, settings=EncoderSettings(sampling_stride=8)).target_grid.stride == 8


def test_camera_must_match_the_image_size_at_construction(robot: RobotModel) -> None:
    full = Camera.from_file(CALIB)  # 640x480
    with pytest.raises(GeoPropError, match="is 640x480 but the encoder takes 224x224"):
        GeoPropAdapter(robot, full, settings=EncoderSettings(image_size=(224, 224)))


def test_sampling_near_the_image_edge_keeps_the_edge_cells(camera: Camera, robot: RobotModel) -> None:
    grid = GeoPropAdapter(robot, camera).target_grid  # stride 16: last cell centre at pixel 80 of 96
    ones = torch.ones(1, 4, grid.height, grid.width)
    uv = torch.tensor([[[95.4, 95.4], [0.0, 95.0]]])
    assert torch.allclose(sample_at_pixels(ones, grid, uv), torch.ones(1, 2, 4))


def test_short_history_warns_about_the_lookahead_order(camera: Camera, robot: RobotModel) -> None:
    adapter = GeoPropAdapter(robot, camera).eval()
    with pytest.warns(UserWarning, match="look-ahead fit wants 4 frames"):
        adapter(images(T=2), home_history(robot, T=2))
