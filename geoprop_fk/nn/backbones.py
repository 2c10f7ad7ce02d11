"""Vision backbones that return every level the adapter modulates, with their feature grids.

- ``resnet18`` (torchvision's layout, built with timm to expose width and norm): the 4 stage
  outputs c2..c5 (strides 4, 8, 16, 32; 64..512 channels, or w..8w for a reduced width w); the
  sampling level is stride 16 (14x14 for a 224 input, as in the paper). GroupNorm on request.
- ViTs (timm; ``vit_base_patch16_224`` as in the paper, ``vit_tiny_patch16_224`` /
  ``vit_small_patch16_224`` for CPU work): the outputs of blocks [2, 5, 8, 11] reshaped to the
  patch grid (timm's ``forward_intermediates``); every level and the sampling map share that grid.

Random initialisation by default (nothing can be downloaded here); ``weights_path`` loads a local
state dict. Any input size works (the ViT is built for the given size).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..camera.grid import FeatureGrid
from ..exceptions import GeoPropError
from .pooling import GlobalAveragePool, SpatialSoftmax

RESNETS = ("resnet18", "resnet34")
VIT_DEFAULT_LAYERS = (2, 5, 8, 11)


#: Classification heads of checkpoints, which the backbone does not need.
HEAD_PREFIXES = ("fc.", "head.")


def _load_weights(module: nn.Module, weights_path: str | Path | None, name: str) -> None:
    if weights_path is None:
        return
    path = Path(weights_path).expanduser()
    if not path.is_file():
        raise GeoPropError(
            f"backbone {name}: weights file not found: {path} (no downloads are possible; give a local file)"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch's unpickling refusal, a corrupt or non-torch file: one line naming the file
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise GeoPropError(
            f"backbone {name}: {path} is not a state dict of tensors torch.load(weights_only=True) can read "
            f"(save one with torch.save(model.state_dict(), path)): {first}"
        ) from err
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise GeoPropError(f"backbone {name}: {path} holds a {type(state).__name__}, not a state dict")
    own = module.state_dict()
    resized = {k for k, v in state.items() if k in own and isinstance(v, torch.Tensor) and v.shape != own[k].shape}
    mismatched = sorted(k for k in resized if not k.startswith(HEAD_PREFIXES))
    if mismatched:
        key = mismatched[0]
        raise GeoPropError(
            f"backbone {name}: {path} does not fit this backbone ({len(mismatched)} weights of another shape, e.g. "
            f"{key}: {tuple(state[key].shape)} in the file, {tuple(own[key].shape)} here); a standard torchvision "
            "ResNet checkpoint needs backbone_width=64"
        )
    state = {k: v for k, v in state.items() if k not in resized}  # a head of another class count
    missing, unexpected = module.load_state_dict(state, strict=False)
    relevant_missing = [k for k in missing if not k.startswith(HEAD_PREFIXES)]
    if relevant_missing:
        raise GeoPropError(
            f"backbone {name}: {path} lacks {len(relevant_missing)} weights, e.g. {relevant_missing[:3]}"
        )
    del unexpected  # classification heads of checkpoints are ignored


class Backbone(nn.Module):
    """Base class: ``forward(images (B, C, H, W)) -> (levels, pooled)``.

    Attributes:
        channels: channels per level.
        sampling_level: index of the level whose grid the sampling map uses.
        pooled_dim: size of the pooled global feature.
    """

    channels: tuple[int, ...]
    sampling_level: int
    pooled_dim: int
    pool: nn.Module
    #: index of the level the global pool reads (-1: the last)
    pool_level: int = -1

    def set_global_pool(self, spatial_softmax_keypoints: int | None, level: int = -1) -> None:
        """Pool level ``level`` (an index into :attr:`channels`; -1: the last) by its mean (None)
        or into K spatial-softmax keypoints (2K values; Diffusion Policy's choice, see
        :mod:`.pooling`). A finer level gives the keypoints a finer grid: at 56 px a ResNet's
        last level is 2x2 cells, its first 14x14."""
        n = len(self.channels)
        if isinstance(level, bool) or not isinstance(level, int) or not -n <= level < n:
            raise GeoPropError(
                f"global pool level must be an integer index into the backbone's {n} levels "
                f"(-{n}..{n - 1}; -1: the last), got {level!r}"
            )
        self.pool_level = level
        if spatial_softmax_keypoints is None:
            self.pool, self.pooled_dim = GlobalAveragePool(), self.channels[level]
            return
        if isinstance(spatial_softmax_keypoints, bool) or not (
            isinstance(spatial_softmax_keypoints, int) and spatial_softmax_keypoints > 0
        ):
            raise GeoPropError(
                f"spatial_softmax_keypoints must be a positive integer or None (average pool), "
                f"got {spatial_softmax_keypoints!r}"
            )
        self.pool = SpatialSoftmax(self.channels[level], spatial_softmax_keypoints)
        self.pooled_dim = 2 * spatial_softmax_keypoints

    def grids(self, width: int, height: int) -> list[FeatureGrid]:
        """Feature grid of every level for an input image size."""
        raise NotImplementedError

    def set_sampling_stride(self, stride: int | None) -> None:
        """Sample (and aggregate onto) the level of stride ``stride`` (None: the default)."""
        raise NotImplementedError

    def expand_input_channels(self, extra: int) -> None:
        """Accept ``3 + extra`` input channels; the new channels' weights start at zero."""
        raise NotImplementedError


def _expanded_conv(conv: nn.Conv2d, extra: int) -> nn.Conv2d:
    new = nn.Conv2d(
        conv.in_channels + extra,
        conv.out_channels,
        conv.kernel_size,
        conv.stride,
        conv.padding,
        bias=conv.bias is not None,
    )
    with torch.no_grad():
        new.weight.zero_()
        new.weight[:, : conv.in_channels] = conv.weight
        if conv.bias is not None:
            new.bias.copy_(conv.bias)
    return new


RESNET_BLOCKS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}
NORMS = ("batch", "group")


def group_norm(channels: int, **factory: Any) -> nn.GroupNorm:
    """Diffusion Policy's replacement of BatchNorm: GroupNorm with channels // 16 groups (>= 1).
    ``factory``: device/dtype, as timm passes them to its norm layers."""
    return nn.GroupNorm(max(1, channels // 16), channels, **factory)


class ChannelsLastMaxPool2d(nn.MaxPool2d):
    """``nn.MaxPool2d`` that can pool in channels-last memory order (same values, exactly).

    With ``channels_last`` set (``DiffusionPolicy.optimize_for_inference`` sets it) a CPU input
    is pooled as a channels-last copy and handed on NCHW-contiguous again. Why: PyTorch's CPU
    max-pool kernel for NCHW-contiguous input was 4x slower than its channels-last one at 1
    thread on the CPU setting's stem (16 x 42 x 42 maps, batch 2 and 128; ``benchmarks/policy.py
    --sections kernels``), while the rest of the network stays faster in NCHW.
    """

    channels_last: bool = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.channels_last or x.device.type != "cpu" or x.dim() != 4:
            return super().forward(x)
        return super().forward(x.contiguous(memory_format=torch.channels_last)).contiguous()


class ResNetBackbone(Backbone):
    """ResNet stages c2..c5 (BasicBlock ResNet-18/34, torchvision's layout and parameter names).

    Args:
        name: ``resnet18`` or ``resnet34``.
        weights_path: optional local state dict (torchvision or timm checkpoints load as is).
        width: stem width w; the stages have w, 2w, 4w, 8w channels (64 = the standard ResNet,
            16 = the 16-32-64-128 network for CPU work).
        norm: ``"batch"`` (BatchNorm, as torchvision) or ``"group"`` (GroupNorm, channels // 16
            groups, as Diffusion Policy's ``obs_encoder_group_norm``).

    Built with timm's ResNet, which exposes the width and the norm layer and has torchvision's
    geometry (7x7/2 stem, 3x3/2 max-pool, stride-2 3x3 convs with padding 1), so stage cell j of
    stride s stays centred on pixel s * j.
    """

    def __init__(
        self, name: str = "resnet18", weights_path: str | Path | None = None, width: int = 64, norm: str = "batch"
    ) -> None:
        super().__init__()
        from timm.models.resnet import BasicBlock, ResNet

        if name not in RESNETS:
            raise GeoPropError(f"unknown ResNet {name!r}; choose one of {RESNETS}")
        if norm not in NORMS:
            raise GeoPropError(f"unknown backbone norm {norm!r}; choose one of {NORMS}")
        channels = (width, 2 * width, 4 * width, 8 * width) if isinstance(width, int) and width > 0 else ()
        if not channels or (norm == "group" and any(c % max(1, c // 16) for c in channels)):
            raise GeoPropError(
                f"backbone width must be a positive integer (with GroupNorm, one whose stages split into channels // 16 "
                f"groups, e.g. a multiple of 16), got {width!r}"
            )
        net = ResNet(
            BasicBlock,
            list(RESNET_BLOCKS[name]),
            num_classes=0,
            channels=channels,
            stem_width=width,
            norm_layer=group_norm if norm == "group" else nn.BatchNorm2d,
        )
        _load_weights(net, weights_path, name)
        self.name, self.width, self.norm = name, width, norm
        timm_pool = net.maxpool  # 3x3/2, padding 1
        pool = ChannelsLastMaxPool2d(
            timm_pool.kernel_size,
            timm_pool.stride,
            timm_pool.padding,
            timm_pool.dilation,
            ceil_mode=timm_pool.ceil_mode,
        )
        self.stem = nn.Sequential(net.conv1, net.bn1, net.act1, pool)
        self.stages = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4])
        self.channels = channels
        self.strides = (4, 8, 16, 32)
        self.sampling_level = 2
        self.set_global_pool(None)

    def set_sampling_stride(self, stride: int | None) -> None:
        """The paper samples stride 16 (14 x 14 cells at 224 px, the default); a small crop keeps
        that cell density at stride 8 or 4 (14 x 14 cells at 56 px with stride 4)."""
        if stride is None:
            stride = 16
        if isinstance(stride, bool) or stride not in self.strides:
            raise GeoPropError(
                f"sampling stride must be one of the ResNet's level strides {self.strides}, got {stride!r}"
            )
        self.sampling_level = self.strides.index(stride)

    def grids(self, width: int, height: int) -> list[FeatureGrid]:
        return [FeatureGrid.resnet(s, width, height) for s in self.strides]

    def expand_input_channels(self, extra: int) -> None:
        self.stem[0] = _expanded_conv(self.stem[0], extra)

    def forward(self, images: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        x = self.stem(images)
        levels = []
        for stage in self.stages:
            x = stage(x)
            levels.append(x)
        return levels, self.pool(levels[self.pool_level])


class ViTBackbone(Backbone):
    """timm ViT; intermediate block outputs as NCHW grids."""

    def __init__(
        self,
        name: str = "vit_tiny_patch16_224",
        image_size: tuple[int, int] = (224, 224),
        layers: tuple[int, ...] | None = None,
        weights_path: str | Path | None = None,
    ) -> None:
        super().__init__()
        import timm

        width, height = image_size
        try:
            self.vit = timm.create_model(name, pretrained=False, num_classes=0, img_size=(height, width))
        except RuntimeError as err:
            raise GeoPropError(f"unknown ViT {name!r}: {err}") from err
        _load_weights(self.vit, weights_path, name)
        depth = len(self.vit.blocks)
        self.layers = (
            tuple(layers) if layers is not None else (VIT_DEFAULT_LAYERS if depth == 12 else tuple(range(depth))[-4:])
        )
        if any(i < 0 or i >= depth for i in self.layers):
            raise GeoPropError(f"ViT {name} has {depth} blocks; layers {self.layers} are out of range")
        self.name = name
        self.patch = int(self.vit.patch_embed.patch_size[0])
        self.image_size = (width, height)
        dim = int(self.vit.embed_dim)
        self.channels = (dim,) * len(self.layers)
        self.sampling_level = len(self.layers) - 1
        self.set_global_pool(None)

    def set_sampling_stride(self, stride: int | None) -> None:
        if stride is not None and stride != self.patch:
            raise GeoPropError(
                f"every level of ViT {self.name} is on its {self.patch}-pixel patch grid; got sampling stride {stride!r}"
            )

    def grids(self, width: int, height: int) -> list[FeatureGrid]:
        if (width, height) != self.image_size:
            raise GeoPropError(
                f"ViT {self.name} was built for {self.image_size[0]}x{self.image_size[1]} images, got {width}x{height}"
            )
        return [FeatureGrid.vit(self.patch, width, height)] * len(self.layers)

    def expand_input_channels(self, extra: int) -> None:
        self.vit.patch_embed.proj = _expanded_conv(self.vit.patch_embed.proj, extra)

    def forward(self, images: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        levels = self.vit.forward_intermediates(
            images, indices=list(self.layers), output_fmt="NCHW", intermediates_only=True
        )
        return list(levels), self.pool(levels[self.pool_level])


def build_backbone(
    name: str,
    image_size: tuple[int, int],
    weights_path: str | Path | None = None,
    width: int = 64,
    norm: str = "batch",
    spatial_softmax_keypoints: int | None = None,
    global_pool_level: int = -1,
    sampling_stride: int | None = None,
) -> Backbone:
    """``resnet18``/``resnet34`` (``width``, ``norm``) or any timm ViT name (e.g. ``vit_base_patch16_224``);
    level ``global_pool_level`` (-1: the last) is pooled by its mean, or into
    ``spatial_softmax_keypoints`` keypoints; the level of stride ``sampling_stride`` (None: 16)
    is the sampling grid."""
    backbone: Backbone
    if name in RESNETS:
        backbone = ResNetBackbone(name, weights_path, width=width, norm=norm)
    elif name.startswith(("vit_", "deit_")):
        if width != 64 or norm != "batch":
            raise GeoPropError(f"backbone_width/backbone_norm apply to ResNets only, not to {name!r}")
        backbone = ViTBackbone(name, image_size, weights_path=weights_path)
    else:
        raise GeoPropError(
            f"unknown backbone {name!r}; use one of {RESNETS} or a timm ViT such as 'vit_base_patch16_224'"
        )
    backbone.set_global_pool(spatial_softmax_keypoints, global_pool_level)
    backbone.set_sampling_stride(sampling_stride)
    return backbone
