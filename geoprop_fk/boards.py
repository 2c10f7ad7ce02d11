"""Calibration boards: a checkerboard (inner-corner count and square size) or a ChArUco board.

Below both the calibration tools and the simulator (which renders boards with known poses).

Board frame: origin at the first inner corner, x along the board's columns, y along its rows,
z into the board (right-handed, so z points away from a camera that sees the printed side).
Corner order is OpenCV's: row by row, ``cols`` corners per row.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .exceptions import CalibrationError


@dataclass(frozen=True)
class CheckerBoard:
    """``cols`` x ``rows`` INNER corners, squares of ``square_m`` metres."""

    cols: int
    rows: int
    square_m: float

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2 or self.square_m <= 0:
            raise CalibrationError(f"a checkerboard needs >= 2x2 inner corners and a positive square size, got {self}")
        if (self.cols + self.rows) % 2 == 0:
            raise CalibrationError(
                f"a {self.cols}x{self.rows} inner-corner board looks the same rotated by 180 degrees, so its corner order "
                "is ambiguous; use one even and one odd count (e.g. 9x6)"
            )

    @property
    def pattern_size(self) -> tuple[int, int]:
        return self.cols, self.rows

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    def describe(self) -> str:
        """``"9x6 inner-corner checkerboard"``, for messages."""
        return f"{self.cols}x{self.rows} inner-corner checkerboard"

    def object_points(self) -> np.ndarray:
        """(N, 3) float64 corner positions in the board frame."""
        xs, ys = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.stack([xs.ravel(), ys.ravel(), np.zeros(self.n_corners)], -1).astype(np.float64) * self.square_m

    @property
    def size_m(self) -> tuple[float, float]:
        """Printed size (width, height) including the outer squares."""
        return (self.cols + 1) * self.square_m, (self.rows + 1) * self.square_m


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares, ArUco markers inside the white ones."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str = "DICT_4X4_50"

    def opencv_board(self) -> object:
        import cv2

        if not hasattr(cv2.aruco, self.dictionary):
            raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r}")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def describe(self) -> str:
        """``"7x5-square ChArUco board (DICT_4X4_50)"``, for messages."""
        return f"{self.squares_x}x{self.squares_y}-square ChArUco board ({self.dictionary})"

    def object_points(self) -> np.ndarray:
        return np.asarray(self.opencv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)


Board = CheckerBoard | CharucoSpec


def parse_board(text: str, square_m: float | None = None) -> Board:
    """``"9x6"`` (with ``square_m``), or a board YAML file (see ``calib/boards/``)."""
    path = Path(text)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise CalibrationError(f"board file not found: {path}")
        data = yaml.safe_load(path.read_text()) or {}
        kind = data.get("type", "checkerboard")
        try:
            if kind == "checkerboard":
                return CheckerBoard(int(data["cols"]), int(data["rows"]), float(data["square_m"]))
            if kind == "charuco":
                return CharucoSpec(
                    int(data["squares_x"]),
                    int(data["squares_y"]),
                    float(data["square_m"]),
                    float(data["marker_m"]),
                    str(data.get("dictionary", "DICT_4X4_50")),
                )
        except KeyError as err:
            raise CalibrationError(f"{path}: missing key {err.args[0]!r} for a {kind} board") from err
        raise CalibrationError(f"{path}: unknown board type {kind!r} (checkerboard or charuco)")
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise CalibrationError(
            f"board must be 'COLSxROWS' inner corners (e.g. 9x6) or a board YAML, got {text!r}"
        ) from err
    if square_m is None:
        raise CalibrationError(
            f"a checkerboard given as {text} needs the square size in metres, the edge of one square (--square 0.025 "
            "on the command line, square_m=0.025 in Python)"
        )
    return CheckerBoard(cols, rows, square_m)
