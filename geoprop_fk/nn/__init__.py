"""Neural-network parts: backbones, aggregation, local FiLM, sampling, GeoProp and baselines."""

from .adapter import VARIANTS, GeoPropAdapter
from .backbones import Backbone, ResNetBackbone, ViTBackbone, build_backbone
from .baselines import HeatmapEncoder, NoProprioEncoder, RawStateEncoder, RCPEEncoder, VanillaEncoder
from .encoder_base import EncoderOutput, EncoderSettings, StateVisionEncoder
from .encoders import ENCODERS, build_encoder
from .film import LocalFiLM
from .fusion import LevelFusion, resample_level
from .motion import QuadraticExtrapolator, extrapolation_weights
from .sampling import sample_at_pixels

__all__ = [
    "ENCODERS",
    "VARIANTS",
    "Backbone",
    "EncoderOutput",
    "EncoderSettings",
    "GeoPropAdapter",
    "HeatmapEncoder",
    "LevelFusion",
    "LocalFiLM",
    "NoProprioEncoder",
    "QuadraticExtrapolator",
    "RCPEEncoder",
    "RawStateEncoder",
    "ResNetBackbone",
    "StateVisionEncoder",
    "VanillaEncoder",
    "ViTBackbone",
    "build_backbone",
    "build_encoder",
    "extrapolation_weights",
    "resample_level",
    "sample_at_pixels",
]
