"""An ArUco marker fixed to the end effector: its four corners are known points in the EE frame,
so every frame that shows it pairs four FK points with their pixels (the input of
:class:`~geoprop_fk.calibration.online.OnlineCalibrator`).

Marker frame (OpenCV's ArUco convention): origin at the marker's centre, x to the right of the
printed image, y up, z out of the printed face towards the viewer. Corners in OpenCV's order:
top-left, top-right, bottom-right, bottom-left of the printed image, i.e. ``(-s/2, s/2, 0)``,
``(s/2, s/2, 0)``, ``(s/2, -s/2, 0)``, ``(-s/2, -s/2, 0)`` for a marker of edge ``s`` (the black
square, border included). Detection uses OpenCV's ``cv2.aruco.ArucoDetector`` with sub-pixel
corner refinement; pixel (0, 0) is the centre of the top-left pixel (OpenCV's and ours).

A robot spec places its marker in ``tabletop.marker`` (robots/panda.yaml): ``size_m``,
``position`` (centre in the EE frame, m), ``quat_wxyz`` (marker frame in the EE frame),
``dictionary`` (an OpenCV ``DICT_*`` name) and ``id``. A real user prints
:meth:`ArucoMarker.printable` at ``size_m``, fixes it to the gripper and measures (or estimates
once with the hand-eye tools) where it sits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import mujoco
import numpy as np
import torch

from .exceptions import CalibrationError, RobotSpecError

CORNER_NAMES = ("top_left", "top_right", "bottom_right", "bottom_left")


@dataclass(frozen=True)
class Detection:
    """Pixels of named robot points in one image.

    Attributes:
        names: the points' names (N,).
        uv_px: (N, 2) pixels, NaN for a point not seen.
        confidence: (N,) in [0, 1] (0 for a point not seen).
    """

    names: tuple[str, ...]
    uv_px: np.ndarray
    confidence: np.ndarray


@dataclass(frozen=True)
class ArucoMarker:
    """A square ArUco marker on arm ``arm``'s end effector.

    Attributes:
        size_m: edge of the black square (its border included), metres.
        position: the marker's centre in the EE frame, metres.
        quat_wxyz: the marker frame's orientation in the EE frame.
        dictionary: an OpenCV predefined dictionary name (``DICT_4X4_50``, ``DICT_APRILTAG_36h11``...).
        marker_id: the marker's id in that dictionary.
        arm: which arm's end effector carries it.
    """

    size_m: float = 0.05
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    dictionary: str = "DICT_4X4_50"
    marker_id: int = 0
    arm: int = 0

    def __post_init__(self) -> None:
        if not self.size_m > 0:
            raise CalibrationError(f"a marker's size_m must be > 0, got {self.size_m}")
        norm = float(np.linalg.norm(self.quat_wxyz))
        if abs(norm - 1.0) > 1e-3:
            raise CalibrationError(
                f"a marker's quat_wxyz must be a unit quaternion, got {self.quat_wxyz} (norm {norm:.4f})"
            )
        n_ids = aruco_dictionary(self.dictionary).bytesList.shape[0]
        if not 0 <= self.marker_id < n_ids:
            raise CalibrationError(f"marker id {self.marker_id} is not in {self.dictionary} (ids 0..{n_ids - 1})")

    @classmethod
    def from_dict(cls, section: Any, where: str = "marker") -> ArucoMarker:
        """From a robot spec's ``tabletop.marker`` mapping (``id`` for ``marker_id``)."""
        keys = {"size_m", "position", "quat_wxyz", "dictionary", "id", "arm"}
        if not isinstance(section, dict) or set(section) - keys or "size_m" not in section:
            raise RobotSpecError(f"{where} must be a mapping with size_m and keys from {sorted(keys)}, got {section!r}")
        values: dict[str, Any] = {"size_m": float(section["size_m"])}
        for key, n in (("position", 3), ("quat_wxyz", 4)):
            if key in section:
                value = section[key]
                if not (isinstance(value, list) and len(value) == n):
                    raise RobotSpecError(f"{where}.{key} must be a list of {n} numbers, got {value!r}")
                values[key] = tuple(float(v) for v in value)
        if "dictionary" in section:
            values["dictionary"] = str(section["dictionary"])
        for key, field in (("id", "marker_id"), ("arm", "arm")):
            if key in section:
                values[field] = int(section[key])
        try:
            return cls(**values)
        except CalibrationError as err:
            raise RobotSpecError(f"{where}: {err}") from None

    def to_dict(self) -> dict[str, Any]:
        """The spec's ``tabletop.marker`` mapping (JSON-ready; :meth:`from_dict` reads it back)."""
        return {
            "size_m": self.size_m,
            "position": list(self.position),
            "quat_wxyz": list(self.quat_wxyz),
            "dictionary": self.dictionary,
            "id": self.marker_id,
            "arm": self.arm,
        }

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"marker{self.marker_id}_{c}" for c in CORNER_NAMES)

    def corners_marker(self) -> np.ndarray:
        """(4, 3) corners in the marker frame, OpenCV's order."""
        h = self.size_m / 2.0
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def T_ee_marker(self) -> np.ndarray:
        """(4, 4) the marker frame in the EE frame."""
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(self.quat_wxyz, dtype=np.float64) / np.linalg.norm(self.quat_wxyz))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.reshape(3, 3), self.position
        return T

    def corners_ee(self) -> np.ndarray:
        """(4, 3) corners in the EE frame."""
        T = self.T_ee_marker()
        return self.corners_marker() @ T[:3, :3].T + T[:3, 3]

    def points_world(self, T_world_ee: np.ndarray | torch.Tensor) -> np.ndarray:
        """(..., 4, 3) corners in the world for EE poses ``T_world_ee`` (..., 4, 4)."""
        T = torch.as_tensor(T_world_ee).detach().double().numpy()
        corners = self.corners_ee()
        return np.einsum("...ij,nj->...ni", T[..., :3, :3], corners) + T[..., None, :3, 3]

    def cells(self) -> np.ndarray:
        """(n + 2, n + 2) bool: True where the printed marker is black (its border included)."""
        d = aruco_dictionary(self.dictionary)
        n = int(d.markerSize) + 2
        return cv2.aruco.generateImageMarker(d, self.marker_id, n) < 128

    def printable(self, pixels_per_cell: int = 50, quiet_cells: int = 1) -> np.ndarray:
        """uint8 (H, W) image to print: the marker with a white quiet zone of ``quiet_cells``."""
        cells = self.cells()
        image = np.where(cells, 0, 255).astype(np.uint8)
        image = np.pad(image, quiet_cells, constant_values=255)
        return np.kron(image, np.ones((pixels_per_cell, pixels_per_cell), dtype=np.uint8))


def aruco_dictionary(name: str) -> Any:
    """OpenCV's predefined ArUco dictionary ``name`` (``DICT_4X4_50``, ...)."""
    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise CalibrationError(f"unknown ArUco dictionary {name!r}; OpenCV has {', '.join(names)}")
    return cv2.aruco.getPredefinedDictionary(code)


def refine_corners_by_edges(grey: np.ndarray, corners: np.ndarray, reach_px: float) -> np.ndarray | None:
    """Corners (4, 2) of a dark square on a light ground, refined by fitting a line to each side.

    Along the middle 60% of every side the grey level is sampled across the edge (bilinear,
    ``reach_px`` either side, 0.5 px steps); the sub-pixel crossing of the mid level between the
    light and the dark side is one edge point, ``cv2.fitLine`` fits the side's line, and adjacent
    lines intersect in the corners. Hand-written because OpenCV's refinements (``cornerSubPix``,
    the contour or AprilTag methods) are corner-local: on the tabletop's 27 px marker they leave
    0.47-0.81 px median error (up to 1.6 px), against 0.09 px median and 0.4 px at most from the
    whole edges (2026-12-20). Returns None when a side has fewer than 3 clear edge points.
    """
    g = grey.astype(np.float32)
    offsets = np.arange(-reach_px, reach_px + 1e-9, 0.5)
    centre = corners.mean(0)
    lines = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        length = float(np.linalg.norm(b - a))
        if length < 4.0:
            return None
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        n = n if np.dot(centre - a, n) > 0 else -n  # pointing into the dark square
        along = np.linspace(0.2, 0.8, max(4, int(length)))[:, None, None] * length * d
        samples = a + along + offsets[None, :, None] * n  # (S, O, 2)
        values = cv2.remap(g, samples[..., 0].astype(np.float32), samples[..., 1].astype(np.float32), cv2.INTER_LINEAR)
        lo, hi = values.min(1, keepdims=True), values.max(1, keepdims=True)
        s = values - (lo + hi) / 2.0
        crossing = (s[:, :-1] > 0) & (s[:, 1:] <= 0)  # light outside -> dark inside
        ok = (crossing.sum(1) == 1) & (hi[:, 0] - lo[:, 0] >= 20.0)  # one clear edge (not occluded, blurred)
        if ok.sum() < 3:
            return None
        rows = np.flatnonzero(ok)
        j = crossing[rows].argmax(1)
        s0, s1 = s[rows, j], s[rows, j + 1]
        points = samples[rows, j] + ((s0 / (s0 - s1)) * 0.5)[:, None] * n
        vx, vy, x0, y0 = cv2.fitLine(np.asarray(points, np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x0, y0], np.float64), np.array([vx, vy], np.float64)))
    refined = []
    for k in range(4):  # corner k lies on side k - 1 (ending there) and side k (starting there)
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        s1 = np.linalg.solve(np.array([d1, -d2]).T, p2 - p1)[0]
        refined.append(p1 + s1 * d1)
    return np.asarray(refined)


class MarkerDetector:
    """Find an :class:`ArucoMarker`'s four corners in an image.

    Args:
        marker: the marker to look for (other ids are ignored).
        refine: ``edges`` (lines fitted to the marker's sides, :func:`refine_corners_by_edges`)
            or one of OpenCV's corner refinements (``subpix``, ``contour``, ``apriltag``, ``none``).
    """

    def __init__(self, marker: ArucoMarker, refine: str = "edges") -> None:
        methods = {
            "edges": cv2.aruco.CORNER_REFINE_NONE,
            "none": cv2.aruco.CORNER_REFINE_NONE,
            "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
            "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
            "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
        }
        if refine not in methods:
            raise CalibrationError(f"refine must be one of {sorted(methods)}, got {refine!r}")
        self.marker, self.refine = marker, refine
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = methods[refine]
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(marker.dictionary), params)
        self._cells = marker.cells().shape[0]  # cells along an edge, the black border included

    @property
    def names(self) -> tuple[str, ...]:
        return self.marker.names

    def detect(self, image: np.ndarray) -> Detection:
        """Corners in ``image`` (uint8 (H, W, 3) RGB or (H, W) grey): (4, 2) pixels, NaN and
        confidence 0 when the marker is not found (or found more than once); confidence 0.5 when
        ``edges`` could not refine OpenCV's corners."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise CalibrationError(
                f"detect needs a uint8 (H, W, 3) RGB or (H, W) image, got {image.dtype} {image.shape}"
            )
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        corners, ids, _ = self._detector.detectMarkers(grey)
        found = [
            c
            for c, i in zip(corners, [] if ids is None else ids.reshape(-1), strict=True)
            if i == self.marker.marker_id
        ]
        if len(found) != 1:
            return Detection(self.names, np.full((4, 2), np.nan), np.zeros(4))
        uv = found[0].reshape(4, 2).astype(np.float64)
        if self.refine != "edges":
            return Detection(self.names, uv, np.ones(4))
        cell_px = float(np.linalg.norm(np.diff(np.vstack([uv, uv[:1]]), axis=0), axis=1).mean()) / self._cells
        refined = refine_corners_by_edges(grey, uv, reach_px=float(np.clip(0.5 * cell_px, 1.0, 3.0)))
        if refined is None:
            return Detection(self.names, uv, np.full(4, 0.5))
        return Detection(self.names, refined, np.ones(4))
