"""Choose an encoder by name; every one takes the same inputs and returns :class:`EncoderOutput`."""

from __future__ import annotations

from typing import Any

from .adapter import GeoPropAdapter
from .baselines import HeatmapEncoder, NoProprioEncoder, RawStateEncoder, RCPEEncoder, VanillaEncoder
from .encoder_base import StateVisionEncoder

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


def build_encoder(name: str, robot: Any = None, camera: Any = None, **kwargs: Any) -> StateVisionEncoder:
    """Build encoder ``name`` (see :data:`ENCODERS`) for a robot and camera.

    Encoders that do not use the camera (no_proprio, vanilla, vanilla_raw) ignore it, and
    no_proprio ignores the robot; so a policy switches encoders with this one argument.
    """
    if name not in ENCODERS:
        raise ValueError(f"unknown encoder {name!r}; choose one of {sorted(ENCODERS)}")
    cls, defaults = ENCODERS[name]
    args = {**defaults, **kwargs}
    if cls is GeoPropAdapter:
        return GeoPropAdapter(robot, camera, **args)
    if not cls.uses_state:
        args.setdefault("num_arms", getattr(robot, "num_arms", None))
        robot = None
    if not cls.uses_camera:
        if camera is not None and "image_size" not in args:
            from ..camera import Camera

            cam = camera if isinstance(camera, Camera) else Camera.from_file(camera)
            args["image_size"] = cam.size
        camera = None
    return cls(robot=robot, camera=camera, **args)
