"""A synthetic checkerboard take: a printed board waved in front of a known camera.

``synthesize_board`` writes a session that ``facecap calibrate`` reads, seen through a
`~facecap.synth.render.Camera` and its lens distortion, so that calibration can be checked
against the camera that made the take. The board is held still for a moment at each of a series
of poses drawn from the seed and moved smoothly between them: 350-700 mm away, tilted up to 40°
about the image axes, pushed in turn toward each corner and edge of the frame (where distortion
is strongest) and its centre, with its inner corners and the inner halves of its outer squares
in view.

Board coordinates (mm): origin at the first inner corner, x along a row of ``cols`` inner
corners, y along a column, z away from the camera; a pose maps them to camera coordinates,
``X_cam = R · X_board + t``. The squares are ``cols + 1`` by ``rows + 1``, the top-left one
black, on a white card with a margin of one square.

Each pixel is the mean of 4 × 4 point samples of the board: the samples' pixel positions are
undistorted to rays once per take, and each frame intersects the rays with its board plane (a
homography), so edges are anti-aliased by their area and the distortion is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from facecap.errors import ParameterError
from facecap.synth.render import Camera

__all__ = ["BOARD_SOURCE", "BoardPoses", "board_poses", "synthesize_board"]

#: The session's ``video_source``.
BOARD_SOURCE = "synthetic:board"
#: Printed levels and what the card is seen against (8-bit units).
WHITE, BLACK, BACKGROUND = 200.0, 20.0, 70.0
#: Sensor noise: read noise sigma and shot-noise variance per unit of signal.
READ_NOISE, SHOT_GAIN = 1.5, 0.05
#: Point samples per pixel along each axis.
SUPERSAMPLE = 4
DISTANCE_MM = (350.0, 700.0)
TILT_DEG = 40.0  # about the image x and y axes
ROLL_DEG = 15.0  # in the board's plane
#: A pose toward a corner of the frame is the best of this many draws (the one whose inner
#: corner comes nearest the frame's): a turned or tilted board keeps its corner from it.
CORNER_DRAWS = 8
#: One pose every this many seconds, held for the first `HOLD_SHARE` of it.
POSE_PERIOD_S, HOLD_SHARE = 0.8, 0.35
#: At a pose the board is in the frame this many squares beyond its inner corners (the detector
#: and the corner refinement see the outer squares' inner halves), and `PAD_PX` more; pushed
#: toward a border, it stops up to `SLACK_SHARE` of the frame's size short of it.
IN_VIEW_SQUARES, PAD_PX, SLACK_SHARE = 0.5, 2.0, 0.03
#: Where the poses are pushed, in turn: each corner, edge and the centre of the frame, as
#: (x, y) signs.
AIMS = tuple((ax, ay) for ax in (-1, 0, 1) for ay in (-1, 0, 1))


@dataclass(frozen=True)
class BoardPoses:
    """The board's pose at each frame: ``X_cam = rotation[k] · X_board + translation_mm[k]``.

    rotation : (n, 3, 3) float64; translation_mm : (n, 3) float64.
    """

    rotation: np.ndarray
    translation_mm: np.ndarray


def _rotation(tilt_x_deg: float, tilt_y_deg: float, roll_deg: float) -> np.ndarray:
    ax, ay, az = np.radians([tilt_x_deg, tilt_y_deg, roll_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return ry @ rx @ rz


def _outline_mm(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """(m, 3) points around the inner corners, `IN_VIEW_SQUARES` beyond them (sides sampled:
    distortion bends them)."""
    cols, rows = board
    lo_x = lo_y = -IN_VIEW_SQUARES * square_mm
    hi_x, hi_y = (cols - 1 + IN_VIEW_SQUARES) * square_mm, (rows - 1 + IN_VIEW_SQUARES) * square_mm
    s = np.linspace(0.0, 1.0, 9)
    xs, ys = lo_x + s * (hi_x - lo_x), lo_y + s * (hi_y - lo_y)
    sides = [
        np.stack([xs, np.full_like(s, lo_y)], 1),
        np.stack([xs, np.full_like(s, hi_y)], 1),
        np.stack([np.full_like(s, lo_x), ys], 1),
        np.stack([np.full_like(s, hi_x), ys], 1),
    ]
    xy = np.concatenate(sides)
    return np.column_stack([xy, np.zeros(len(xy))])


def _place(
    camera: Camera,
    rotation: np.ndarray,
    distance_mm: float,
    aim: tuple[int, int],
    outline: np.ndarray,
    centre_mm: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray | None:
    """The translation that puts the board (turned by `rotation`, its centre `distance_mm` away)
    as far toward `aim` as its `_outline_mm` stays in the frame, or None if it cannot."""
    size = np.array([camera.width, camera.height], dtype=np.float64)
    slack = rng.uniform(0.0, SLACK_SHARE, 2) * size
    free = rng.uniform(0.0, 1.0, 2)  # where along its range a centred axis goes
    centre = np.array([0.0, 0.0, distance_mm])
    for _ in range(8):  # shifting the board changes its perspective: a few rounds settle it
        t = centre - rotation @ centre_mm
        uv = camera.project(outline @ rotation.T + t)
        lo = PAD_PX - uv.min(axis=0)
        hi = size - 1.0 - PAD_PX - uv.max(axis=0)
        if np.any(lo > hi):
            return None
        shift = np.where(
            np.array(aim) > 0,
            np.maximum(hi - slack, lo),
            np.where(np.array(aim) < 0, np.minimum(lo + slack, hi), lo + free * (hi - lo)),
        )
        if np.all(np.abs(shift) < 1e-3):
            return t
        centre[:2] += shift * distance_mm / camera.focal_px
    t = centre - rotation @ centre_mm
    uv = camera.project(outline @ rotation.T + t)
    inside = np.all(uv >= PAD_PX - 0.5) and np.all(uv <= size - 1.0 - PAD_PX + 0.5)
    return t if inside else None


def _key_pose(
    camera: Camera,
    aim: tuple[int, int],
    outline: np.ndarray,
    centre_mm: np.ndarray,
    rng: np.random.Generator,
    board: tuple[int, int],
    square_mm: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One pose drawn toward `aim`: (3,) tilts and roll, degrees, and its translation, mm."""
    for _ in range(1000):
        z = float(rng.uniform(*DISTANCE_MM))
        a = rng.uniform(-1.0, 1.0, 3) * [TILT_DEG, TILT_DEG, ROLL_DEG]
        placed = _place(camera, _rotation(*a), z, aim, outline, centre_mm, rng)
        if placed is not None:
            return a, placed
    raise ParameterError(
        f"a {board[0]}x{board[1]} board of {square_mm} mm squares does not fit in a "
        f"{camera.width}x{camera.height} frame at {DISTANCE_MM[1]:.0f} mm with focal length "
        f"{camera.focal_px} px; use smaller squares"
    )


def _corner_gap(
    camera: Camera, aim: tuple[int, int], inner_mm: np.ndarray, a: np.ndarray, t_mm: np.ndarray
) -> float:
    """How far the board's nearest inner corner is from the frame corner `aim` points to, px
    (0 for an aim at an edge or the centre)."""
    if not all(aim):
        return 0.0
    corner = (np.array(aim) + 1) / 2 * [camera.width - 1, camera.height - 1]
    uv = camera.project(inner_mm @ _rotation(*a).T + t_mm)
    return float(np.linalg.norm(uv - corner, axis=1).min())


def board_poses(
    camera: Camera,
    times_s: np.ndarray,
    *,
    seed: int = 0,
    board: tuple[int, int] = (9, 6),
    square_mm: float = 25.0,
) -> BoardPoses:
    """Where the board is at take times `times_s` (s) of a board take drawn from `seed`.

    One pose every `POSE_PERIOD_S`, held and then moved to the next (Euler angles and
    position eased between them); each pose is pushed toward the next of `AIMS` (their order
    shuffled in every round of nine).

    Parameters
    ----------
    camera : Camera
        The camera the take is seen through (its lens decides what stays in the frame).
    times_s : (n,) float
        Take times, s, from 0.
    seed, board, square_mm
        As for `synthesize_board`.

    Returns
    -------
    BoardPoses
        For each time.
    """
    t = np.asarray(times_s, dtype=np.float64)
    rng = np.random.default_rng([seed, 11])
    n_keys = int(t.max(initial=0.0) // POSE_PERIOD_S) + 2
    aims = [AIMS[i] for _ in range(n_keys // len(AIMS) + 1) for i in rng.permutation(len(AIMS))]
    outline = _outline_mm(board, square_mm)
    cols, rows = board
    inner_mm = np.zeros((cols * rows, 3))
    inner_mm[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    centre_mm = np.array([(cols - 1) / 2, (rows - 1) / 2, 0.0]) * square_mm
    angles, centres = [], []
    for aim in aims[:n_keys]:
        draws = [
            _key_pose(camera, aim, outline, centre_mm, rng, board, square_mm)
            for _ in range(CORNER_DRAWS if all(aim) else 1)
        ]
        gaps = [_corner_gap(camera, aim, inner_mm, *draw) for draw in draws]
        a, t_mm = draws[int(np.argmin(gaps))]
        angles.append(a)
        # Ease the board's centre (not its origin) between poses: it moves as the hand does.
        centres.append(t_mm + _rotation(*a) @ centre_mm)
    key = np.minimum(t // POSE_PERIOD_S, n_keys - 2).astype(int)
    phase = np.clip((t / POSE_PERIOD_S - key - HOLD_SHARE) / (1.0 - HOLD_SHARE), 0.0, 1.0)
    w = (phase * phase * (3.0 - 2.0 * phase))[:, None]  # smoothstep: still at both ends
    a_all, c_all = np.array(angles), np.array(centres)
    a_t = (1.0 - w) * a_all[key] + w * a_all[key + 1]
    c_t = (1.0 - w) * c_all[key] + w * c_all[key + 1]
    rotation = np.array([_rotation(*row) for row in a_t]).reshape(-1, 3, 3)
    return BoardPoses(rotation, c_t - rotation @ centre_mm)


def _sample_rays(camera: Camera) -> np.ndarray:
    """(h·s, w·s, 2) float32 normalized rays (x/z, y/z) of each pixel's s × s point samples;
    row ``s·v + j``, column ``s·u + i`` is sample (i, j) of pixel (u, v)."""
    s = SUPERSAMPLE
    offsets = (np.arange(s) + 0.5) / s - 0.5
    u = (np.arange(camera.width)[:, None] + offsets).ravel()
    v = (np.arange(camera.height)[:, None] + offsets).ravel()
    k = camera.matrix
    dist = np.array((tuple(camera.dist) + (0.0,) * 5)[:5])
    # OpenCV's default 5 iterations leave strong barrel distortion's frame corners off; with EPS
    # it stops once the rays reproject onto their pixels.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-6)
    rays = np.empty((len(v), len(u), 2), np.float32)
    for start in range(0, len(v), 256):  # in bands: the float64 points of a large frame are big
        uu, vv = np.meshgrid(u, v[start : start + 256])
        pixels = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
        band = cv2.undistortPoints(pixels, k, dist, None, None, None, criteria)
        rays[start : start + 256] = band.reshape((*uu.shape, 2))
    return rays


def _card(board: tuple[int, int]) -> np.ndarray:
    """(rows + 3, cols + 3) float32 printed levels, one per square of the card: entry
    ``[j + 2, i + 2]`` is the square over board x in ``[i, i + 1)`` squares, y in ``[j, j + 1)``
    (the margin is i, j = -2 and cols, rows)."""
    cols, rows = board
    i, j = np.meshgrid(np.arange(-2, cols + 1), np.arange(-2, rows + 1))
    squares = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
    return np.where(squares & ((i + j) % 2 == 0), BLACK, WHITE).astype(np.float32)


def _frame(
    rays: np.ndarray,
    card: np.ndarray,
    square_mm: float,
    rotation: np.ndarray,
    translation_mm: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """(h, w) uint8: the board at one pose, from the take's sample rays and its `_card`."""
    # The board plane to normalized image coordinates is a homography; its inverse takes each
    # ray to the board point it meets (the tilts keep the plane in front of every ray). Scaled
    # to squares and offset so that nearest-entry lookup in the card is the floor of the square.
    to_image = np.column_stack([rotation[:, 0], rotation[:, 1], translation_mm])
    to_card = np.array([[1.0 / square_mm, 0.0, 1.5], [0.0, 1.0 / square_mm, 1.5], [0.0, 0.0, 1.0]])
    at = cv2.perspectiveTransform(rays, to_card @ np.linalg.inv(to_image))
    level = cv2.remap(
        card, at, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND
    )
    h, w = rays.shape[0] // SUPERSAMPLE, rays.shape[1] // SUPERSAMPLE
    mean = cv2.resize(level, (w, h), interpolation=cv2.INTER_AREA)  # exact s × s block means
    sigma = np.sqrt(READ_NOISE**2 + SHOT_GAIN * mean)
    noisy = mean + sigma * rng.standard_normal(mean.shape, dtype=np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def synthesize_board(
    out: str | Path,
    camera: Camera,
    *,
    seconds: float = 8.0,
    fps: float = 30.0,
    seed: int = 0,
    board: tuple[int, int] = (9, 6),
    square_mm: float = 25.0,
    overwrite: bool = False,
) -> Path:
    """Write a checkerboard take seen through `camera` (its lens distortion too) to `out`.

    Parameters
    ----------
    out : str or Path
        Session file to write (.mcap).
    camera : Camera
        Frame size, focal length and lens (``dist``) the board is seen through; its distance and
        aim are not used.
    seconds, fps : float
        Length of the take, s, and frame rate, frames/s.
    seed : int
        Draws the poses and the sensor noise.
    board : (cols, rows)
        Inner corners of the board, as ``facecap calibrate --board COLSxROWS`` takes them.
    square_mm : float
        Side of a square, mm.
    overwrite : bool
        Replace an existing `out`.

    Returns
    -------
    Path
        `out`: mono8 frames, no audio, ``video_source`` ``"synthetic:board"``, and ``synth.*``
        metadata keys with the board, seed and lens.

    Raises
    ------
    ParameterError
        An option is out of range, or the board cannot fit in the frame.
    SessionError
        `out` exists (without `overwrite`) or cannot be written.
    """
    from facecap.session import SessionMeta, SessionWriter
    from facecap.synth import EPOCH_NS

    cols, rows = board
    checks = [
        ("seconds", seconds, 0.0 < seconds <= 3600.0, "between 0 and 3600"),
        ("fps", fps, 1.0 <= fps <= 240.0, "between 1 and 240"),
        ("board", board, cols >= 2 and rows >= 2, "inner corners (cols, rows), both ≥ 2"),
        ("square_mm", square_mm, 0.0 < square_mm < math.inf, "> 0 (a square's side, mm)"),
        ("camera.dist", camera.dist, len(camera.dist) <= 5, "OpenCV's (k1, k2, p1, p2, k3)"),
    ]
    for name, value, ok, want in checks:
        if not ok:
            raise ParameterError(f"board take {name} = {value!r} must be {want}")
    out = Path(out)
    n_frames = max(1, round(seconds * fps))
    times_s = np.arange(n_frames) / fps
    poses = board_poses(camera, times_s, seed=seed, board=board, square_mm=square_mm)
    rays, card = _sample_rays(camera), _card(board)
    meta = SessionMeta(
        width=camera.width,
        height=camera.height,
        fps=fps,
        video_source=BOARD_SOURCE,
        audio_source="none",
        notes=f"synthetic {cols}x{rows} checkerboard, {square_mm:g} mm squares, to calibrate with",
        clock_origin_ns=EPOCH_NS,
        extra={
            "synth.board": f"{cols}x{rows}",
            "synth.square_mm": str(float(square_mm)),
            "synth.seed": str(seed),
            "synth.focal_px": str(float(camera.focal_px)),
            "synth.dist": ",".join(str(float(d)) for d in camera.dist),
        },
    )
    with SessionWriter(out, meta, overwrite=overwrite) as writer:
        for k in range(n_frames):
            rng = np.random.default_rng([seed, k, 12])
            image = _frame(rays, card, square_mm, poses.rotation[k], poses.translation_mm[k], rng)
            writer.write_frame(image, EPOCH_NS + round(times_s[k] * 1e9), k)
    return out
