"""Typed errors raised by geoprop-fk.

Every error names the offending value and what was expected, and is raised while validating
inputs, before any tensor math runs. All derive from :class:`GeoPropError` (a ``ValueError``),
so ``except ValueError`` keeps working for callers that do not care about the subtype.
"""

from __future__ import annotations


class GeoPropError(ValueError):
    """Base class of every error geoprop-fk raises on bad input."""


class RobotDescriptionError(GeoPropError):
    """A URDF/MJCF file or string could not be read or describes something unsupported."""


class RobotSpecError(GeoPropError):
    """A robot spec (``robots/*.yaml``) is missing, malformed or inconsistent with its URDF."""


class JointInputError(GeoPropError):
    """Joint values of the wrong shape, dtype, names or with non-finite entries."""


class CameraError(GeoPropError):
    """A camera model, camera file or projection input is malformed."""


class CalibrationError(GeoPropError):
    """Calibration could not be done with the given images, board or joint states."""
