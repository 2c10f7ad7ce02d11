"""Headless MuJoCo rendering: fast renderers and a clear error when no GL backend works.

Debian packages: libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 (EGL) or libosmesa6 (OSMesa);
``scripts/setup.sh`` installs them. ``MUJOCO_GL`` is set by ``import geoprop_fk``
(:mod:`geoprop_fk._gl`) before mujoco is imported.
"""

from __future__ import annotations

import os
from typing import Any

from ..exceptions import GeoPropError

_GL_HELP = (
    "MuJoCo could not create a headless OpenGL context (MUJOCO_GL={gl!r}): {err}. Install "
    "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 (EGL) or libosmesa6 (OSMesa), and set "
    "MUJOCO_GL=egl or osmesa before importing mujoco (import geoprop_fk first does it)."
)


def fast_renderer(model: Any, height: int, width: int) -> Any:
    """A ``mujoco.Renderer`` with anti-aliasing off; use :func:`fast_scene_flags` on its scene.

    The offscreen buffer is grown when the image is larger than the model's default.
    """
    import mujoco

    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as err:  # mujoco.FatalError / OpenGL errors when no GL backend works
        raise GeoPropError(_GL_HELP.format(gl=os.environ.get("MUJOCO_GL"), err=err)) from err
    fast_scene_flags(renderer.scene)
    return renderer


def fast_scene_flags(scene: Any) -> None:
    """Shadows and reflections off (about 10x faster on Mesa's CPU rasteriser)."""
    import mujoco

    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
