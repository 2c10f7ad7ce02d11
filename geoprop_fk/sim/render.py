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


def _load_triton_before_gl() -> None:
    """Import torch._dynamo (and with it triton) before the first GL context exists.

    triton segfaults at import when Mesa's llvmpipe is already loaded in the process (their LLVM
    copies clash); torchvision imports torch._dynamo lazily, so building a ResNet after a render
    crashed the process. Loading it first avoids that.
    """
    try:
        import torch._dynamo  # noqa: F401
    except ImportError:
        pass


def make_renderer(model: Any, height: int, width: int, quality: bool = False, samples: int | None = None) -> Any:
    """A ``mujoco.Renderer`` with shadows and reflections off.

    Args:
        quality: 8x multisampling and a soft, even headlight (calibration images); otherwise no
            anti-aliasing (fast policy images).
        samples: multisampling without the headlight change (marker detection images, which
            share the scene's lighting with the policy's images); None: ``quality``'s.
    """
    import mujoco

    _load_triton_before_gl()
    model.vis.quality.offsamples = samples if samples is not None else (8 if quality else 0)
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    if quality:
        model.vis.headlight.ambient = [0.6, 0.6, 0.6]
        model.vis.headlight.diffuse = [0.4, 0.4, 0.4]
        model.vis.headlight.specular = [0.0, 0.0, 0.0]
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as err:  # mujoco.FatalError / OpenGL errors when no GL backend works
        raise GeoPropError(_GL_HELP.format(gl=os.environ.get("MUJOCO_GL"), err=err)) from err
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # shadows and reflections off:
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False  # ~10x faster on Mesa's CPU rasteriser
    return renderer


def fast_renderer(model: Any, height: int, width: int) -> Any:
    """A fast ``mujoco.Renderer``: no anti-aliasing, shadows or reflections."""
    return make_renderer(model, height, width, quality=False)
