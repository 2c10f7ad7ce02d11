"""Choose MuJoCo's headless GL backend before anything imports mujoco.

``MUJOCO_GL`` is read once, when mujoco is first imported - and pytorch-kinematics imports
mujoco at its own import. So the package sets a default at import time: a value the user set
wins; otherwise EGL if libEGL is installed, else OSMesa if libOSMesa is, else nothing (then
:func:`geoprop_fk.sim.render.fast_renderer` explains which Debian packages to install).
"""

from __future__ import annotations

import ctypes.util
import os
import sys


def default_gl_backend() -> str | None:
    """``egl`` or ``osmesa`` by which library is installed, or None."""
    if ctypes.util.find_library("EGL"):
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return None


def set_default_gl_backend() -> None:
    """Set ``MUJOCO_GL`` (and PyOpenGL's platform) unless set or mujoco is already imported."""
    if os.environ.get("MUJOCO_GL") or "mujoco" in sys.modules:
        return
    backend = default_gl_backend()
    if backend is not None:
        os.environ["MUJOCO_GL"] = backend
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
