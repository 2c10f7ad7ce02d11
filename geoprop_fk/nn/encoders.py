"""Choose an encoder by name; every one takes the same inputs and returns :class:`EncoderOutput`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from ..exceptions import GeoPropError
from ..kinematics import RobotModel
from .adapter import GeoPropAdapter
from .baselines import HeatmapEncoder, NoProprioEncoder, RawStateEncoder, RCPEEncoder, VanillaEncoder
from .encoder_base import CameraInput, EncoderSettings, StateVisionEncoder

ENCODERS: dict[str, tuple[type[StateVisionEncoder], dict[str, Any]]] = {
    "geoprop": (GeoPropAdapter, {"variant": "full"}),
    "geoprop_base": (GeoPropAdapter, {"variant": "base"}),
    "geoprop_mot": (GeoPropAdapter, {"variant": "mot"}),
    "geoprop_film": (GeoPropAdapter, {"variant": "film"}),
    "no_proprio": (NoProprioEncoder, {}),
    "vanilla": (VanillaEncoder, {}),
    "vanilla_raw": (RawStateEncoder, {}),
    "heatmap": (HeatmapEncoder, {}),
    "rc_pe": (RCPEEncoder, {}),
}


def build_encoder(
    name: str,
    urdf: RobotModel | str | Path | None = None,
    camera: CameraInput | None = None,
    settings: EncoderSettings | None = None,
    **options: Any,
) -> StateVisionEncoder:
    """Build encoder ``name`` (see :data:`ENCODERS`) for a robot and camera.

    Every encoder takes ``(urdf, camera, settings=EncoderSettings(...), **its own options)``
    (GeoProp: ``history``, ``lookahead_steps``, ...; Vanilla: ``state_hidden``); the ones that do
    not use the camera (no_proprio, vanilla, vanilla_raw) take its image size only, and
    no_proprio ignores the robot (keeping its number of arms), so a policy switches encoders with
    this one argument.
    """
    if name not in ENCODERS:
        raise GeoPropError(f"unknown encoder {name!r}; choose one of {sorted(ENCODERS)}")
    cls, defaults = ENCODERS[name]
    settings = settings if settings is not None else EncoderSettings()
    if not cls.uses_state:
        if urdf is not None and settings.num_arms is None:
            settings = replace(settings, num_arms=getattr(urdf, "num_arms", None))
        urdf = None
    return cls(urdf, camera, settings=settings, **{**defaults, **options})
