"""Checkerboard corner detection: misdetected corners are found by their grid neighbours and
dropped, without condemning good corners (also under strong lens distortion)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from geoprop_fk.calibration import CheckerBoard, detect_corners, detect_in_files
from geoprop_fk.calibration.detect import MISPLACED_FRACTION, misplaced_corners, subpix_half_window
from geoprop_fk.camera import Camera
from geoprop_fk.camera.transforms import look_at

BOARD = CheckerBoard(9, 6, 0.025)


def grid_pixels(k1: float, seed: int = 0) -> np.ndarray:
    """(54, 2) corners of a tilted board near the image corner of a 640x480 camera with radial
    distortion ``k1``, plus 0.1 px noise."""
    K = np.array([[420.0, 0, 319.5], [0, 420.0, 239.5], [0, 0, 1]])
    T_cam_world = look_at(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), up=np.array([0.0, -1.0, 0.0]))
    camera = Camera(K, T_cam_world, 640, 480, np.array([k1, 0.05, 0.0, 0.0, 0.0]))
    c, s = np.cos(0.5), np.sin(0.5)
    R = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    world = BOARD.object_points() @ R.T + np.array([0.12, 0.08, 0.45])
    uv, _, visible = camera.project(world)
    assert bool(visible.all())
    return np.asarray(uv) + np.random.default_rng(seed).normal(0, 0.1, (BOARD.n_corners, 2))


@pytest.mark.parametrize("k1", [0.0, -0.3])
def test_good_corners_are_kept_even_under_strong_distortion(k1: float) -> None:
    assert misplaced_corners(grid_pixels(k1), BOARD.pattern_size).tolist() == []


@pytest.mark.parametrize("k1", [0.0, -0.3])
def test_a_misdetected_corner_is_found_and_its_neighbours_kept(k1: float) -> None:
    uv = grid_pixels(k1)
    spacing = float(np.linalg.norm(uv[1] - uv[0]))
    moved = uv.copy()
    moved[4] += (0.6 * spacing, 0.3 * spacing)  # an interior corner of the first row
    moved[31] -= (0.0, 0.45 * spacing)  # and one inside the board
    moved[53] += (0.35 * spacing, 0.0)  # the last corner (its neighbours only on one side)
    assert misplaced_corners(moved, BOARD.pattern_size).tolist() == [4, 31, 53]
    nudged = uv.copy()
    nudged[31] += (0.5 * MISPLACED_FRACTION * spacing, 0.0)  # half the limit: a good corner
    assert misplaced_corners(nudged, BOARD.pattern_size).tolist() == []


def board_image(square: int, margin: int, light: int = 255, dark: int = 0) -> np.ndarray:
    """The board drawn straight on: ``square`` px squares, a ``margin`` px border."""
    h, w = (BOARD.rows + 1) * square + 2 * margin, (BOARD.cols + 1) * square + 2 * margin
    img = np.full((h, w), light, np.uint8)
    for i in range(BOARD.cols + 1):
        for j in range(BOARD.rows + 1):
            if (i + j) % 2 == 0:
                img[
                    margin + j * square : margin + (j + 1) * square, margin + i * square : margin + (i + 1) * square
                ] = dark
    return img


def rendered_board_image() -> np.ndarray:
    """A synthetic image of the board, straight on (white margin, 20 px squares)."""
    return board_image(20, 30)


def test_detect_corners_drops_a_misdetection_and_names_the_view(monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2

    image = rendered_board_image()
    corners, ids = detect_corners(image, BOARD)
    assert ids.tolist() == list(range(BOARD.n_corners))
    sub_pix = cv2.cornerSubPix

    def misplacing(gray: np.ndarray, found: np.ndarray, *args: object) -> np.ndarray:
        out = sub_pix(gray, found, *args)
        out[20, 0] += (9.0, 6.0)  # a corner 0.54 squares from its place
        return out

    monkeypatch.setattr(cv2, "cornerSubPix", misplacing)
    with pytest.warns(UserWarning, match=r"view_007\.png: dropped 1 checkerboard corner\(s\) \[20\]"):
        found = detect_corners(image, BOARD, source="view_007.png")
    assert found is not None
    assert found[1].tolist() == [k for k in range(BOARD.n_corners) if k != 20]
    np.testing.assert_allclose(found[0], np.delete(corners, 20, axis=0))


def test_a_board_with_many_misplaced_corners_is_not_used(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import cv2

    sub_pix = cv2.cornerSubPix

    def scrambling(gray: np.ndarray, found: np.ndarray, *args: object) -> np.ndarray:
        out = sub_pix(gray, found, *args)
        out[::3, 0] += np.random.default_rng(0).uniform(8, 12, (len(out[::3]), 2))
        return out

    monkeypatch.setattr(cv2, "cornerSubPix", scrambling)
    with pytest.warns(UserWarning, match=r"view_002\.png: more than 13 of 54 checkerboard corners disagree"):
        assert detect_corners(rendered_board_image(), BOARD, source="view_002.png") is None
    # the same view among files: one warning, which says why (not also "no board found")
    folder = tmp_path / "views"
    folder.mkdir()
    cv2.imwrite(str(folder / "view_002.png"), rendered_board_image())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert detect_in_files([folder / "view_002.png"], BOARD, progress=False) == {}
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "disagree with their neighbours" in messages[0], messages
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monkeypatch.setattr(cv2, "cornerSubPix", sub_pix)
        assert detect_corners(rendered_board_image(), BOARD) is not None


def supersampled_board(
    square_px: float, offset_px: tuple[float, float], factor: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """A straight-on board image with ``square_px`` squares drawn at ``factor`` times the size,
    area-averaged down (exact sub-pixel edges) and blurred by 0.7 px, and its true corners
    (54, 2) in OpenCV pixels."""
    import cv2

    size = (int(round((BOARD.cols + 3) * square_px)), int(round((BOARD.rows + 3) * square_px)))
    big = np.full((size[1] * factor, size[0] * factor), 255, np.uint8)
    x0, y0 = (1.5 * square_px + offset_px[0]) * factor, (1.5 * square_px + offset_px[1]) * factor
    for i in range(BOARD.cols + 1):
        for j in range(BOARD.rows + 1):
            if (i + j) % 2 == 0:
                xa, ya = int(round(x0 + i * square_px * factor)), int(round(y0 + j * square_px * factor))
                xb, yb = int(round(x0 + (i + 1) * square_px * factor)), int(round(y0 + (j + 1) * square_px * factor))
                big[ya:yb, xa:xb] = 0
    small = cv2.GaussianBlur(cv2.resize(big, size, interpolation=cv2.INTER_AREA), (0, 0), 0.7)  # a lens's blur
    # a corner is where the drawn edges meet; big pixel edge e lies at e / factor - 0.5 in the
    # small image (OpenCV: pixel centres at integers)
    cols, rows = np.meshgrid(np.arange(1, BOARD.cols + 1), np.arange(1, BOARD.rows + 1))
    u, v = np.round(x0 + cols * square_px * factor), np.round(y0 + rows * square_px * factor)
    return small, np.stack([u / factor - 0.5, v / factor - 0.5], -1).reshape(-1, 2)


@pytest.mark.parametrize(("spacing", "half"), [(3.0, 2), (6.5, 3), (9.0, 4), (10.0, 5), (14.0, 7), (40.0, 7)])
def test_the_sub_pixel_window_follows_the_corner_spacing(spacing: float, half: int) -> None:
    cols, rows = np.meshgrid(np.arange(BOARD.cols), np.arange(BOARD.rows))
    corners = np.stack([100 + spacing * cols, 50 + spacing * rows], -1).reshape(-1, 2)
    assert subpix_half_window(corners, BOARD.pattern_size) == half


def test_a_misplaced_corner_does_not_shrink_the_window() -> None:
    """The window comes from the spacing of the corners that agree with their neighbours: one
    corner pulled 0.7 spacings towards its neighbour would otherwise halve it."""
    cols, rows = np.meshgrid(np.arange(BOARD.cols), np.arange(BOARD.rows))
    corners = np.stack([100 + 14.0 * cols, 50 + 14.0 * rows], -1).reshape(-1, 2)
    corners[20] += (0.7 * 14.0, 0.0)
    assert subpix_half_window(corners, BOARD.pattern_size) == 2
    bad = misplaced_corners(corners, BOARD.pattern_size)
    assert bad.tolist() == [20] and subpix_half_window(corners, BOARD.pattern_size, bad) == 7


@pytest.mark.parametrize("square_px", [6.5, 8.0, 13.0])
def test_small_squares_are_located_to_a_tenth_of_a_pixel(square_px: float) -> None:
    """Squares of 6.5-13 px, straight on, at a sub-pixel offset: the corners within 0.1 px. A
    fixed 5 px half window (the earlier default) lands on other corners with the smallest."""
    import cv2

    image, truth = supersampled_board(square_px, (0.3, 0.6))
    corners, ids = detect_corners(image, BOARD)
    assert ids.tolist() == list(range(BOARD.n_corners))
    error = np.linalg.norm(corners - truth, axis=1)
    assert error.max() < 0.1, error.max()
    if square_px == 6.5:
        found, initial = cv2.findChessboardCorners(image, BOARD.pattern_size)
        assert found
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        fixed = cv2.cornerSubPix(image, initial, (5, 5), (-1, -1), criteria).reshape(-1, 2)
        assert np.linalg.norm(fixed - truth, axis=1).max() > 1.0


def distorted_noisy_view(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A board image as a camera might give it: a random pose (tilt up to 55 deg, squares of
    about 6-30 px), barrel distortion (x_u = x_d (1 + 0.25 r_d^2) in normalised coordinates,
    focal length 500 px), 0.5-1.5 px of blur and Gaussian noise of 6 grey levels; and its true
    corners (54, 2)."""
    import cv2

    square, margin = 40, 60
    board = board_image(square, margin, light=230, dark=25)
    h, w = board.shape
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    axis = rng.normal(size=3)
    R = cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(rng.uniform(0, 55)))[0]
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(0.4, 1.6)])
    metres = 0.025 / square  # board image pixel -> metres, board centred
    H = K @ np.c_[R[:, :2], t] @ np.array([[metres, 0, -w * metres / 2], [0, metres, -h * metres / 2], [0, 0, 1]])
    undistorted = cv2.warpPerspective(board, H, (640, 480), flags=cv2.INTER_AREA, borderValue=120)
    ys, xs = np.mgrid[0:480, 0:640].astype(np.float32)
    xn, yn = (xs - 320) / 500, (ys - 240) / 500
    grow = 1 + 0.25 * (xn**2 + yn**2)
    image = cv2.remap(undistorted, xn * grow * 500 + 320, yn * grow * 500 + 240, cv2.INTER_LINEAR, borderValue=120)
    image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.5, 1.5))
    image = np.clip(image + rng.normal(0, 6, image.shape), 0, 255).astype(np.uint8)
    cols, rows = np.meshgrid(np.arange(1, BOARD.cols + 1), np.arange(1, BOARD.rows + 1))
    board_px = np.stack([margin + cols * square - 0.5, margin + rows * square - 0.5, np.ones(cols.shape)], -1)
    projected = board_px.reshape(-1, 3) @ H.T
    target = (projected[:, :2] / projected[:, 2:] - (320, 240)) / 500  # undistorted, normalised
    x = target.copy()
    for _ in range(50):  # the distorted point whose undistortion is the target
        x = target / (1 + 0.25 * (x**2).sum(1, keepdims=True))
    return image, x * 500 + (320, 240)


def test_on_noisy_distorted_views_only_misdetections_are_dropped() -> None:
    """60 views unlike the renders (blur, noise, strong barrel distortion): every corner kept is
    within a pixel of the truth, and no good corner is dropped (each dropped one had been found
    more than 2 px off). In these 60 none is dropped; a tighter neighbour test would drop good
    ones here."""
    import cv2

    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(60):
        image, truth = distorted_noisy_view(rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            found = detect_corners(image, BOARD)
        if found is None:
            continue
        seen += 1
        ok, raw = cv2.findChessboardCorners(
            image, BOARD.pattern_size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        raw = raw.reshape(-1, 2)
        if np.linalg.norm(raw - truth[::-1], axis=1).mean() < np.linalg.norm(raw - truth, axis=1).mean():
            truth = truth[::-1]  # the detector read the grid from the other end
        corners, ids = found
        assert np.linalg.norm(corners - truth[ids], axis=1).max() < 1.0
        dropped = np.setdiff1d(np.arange(BOARD.n_corners), ids)
        assert (np.linalg.norm(raw[dropped] - truth[dropped], axis=1) > 2.0).all()
    assert seen >= 50
