"""Camera calibration: the camera's intrinsics from views of a printed checkerboard.

``facecap calibrate`` measures the camera that ``pose3d`` rectification projects through, in
place of the field-of-view default (:class:`facecap.process.rectify.RectifyParams`). Film the
board held at different angles (up to about 40°) and distances, covering the whole frame, with
the lens focus and zoom of the takes; then::

    facecap calibrate board.mcap -o camera.json --board 9x6 --square-mm 25

The source is a session (.mcap), a folder of images (png, jpg, bmp) or a video file. Frames are
searched for the board (at most ``8 × max_frames`` of them, evenly spaced), near-duplicate views
are skipped, up to ``max_frames`` views spread over the take are kept, and
``cv2.calibrateCamera`` fits the pinhole camera with distortion coefficients (k1, k2, p1, p2; k3
is kept at 0) to them.

Pixel convention: pixel centres at integer coordinates (OpenCV's, which ``calibrateCamera`` uses,
and facecap's), so ``cx = (width - 1) / 2`` is the centre of the frame.

Camera file (JSON, written by :meth:`CameraModel.save`)::

    {
      "format": "facecap.camera", "version": 1,
      "width": 640, "height": 480,          # frame size, px
      "fx": 800.2, "fy": 799.9,             # focal lengths, px
      "cx": 319.6, "cy": 239.4,             # principal point, px (centres at integers)
      "dist": [k1, k2, p1, p2, k3],         # OpenCV distortion coefficients
      "rms_px": 0.07, "frames_used": 15     # how well the fit went, on how many views
    }

Only ``width`` … ``dist`` are required when reading; a hand-written file may omit the rest.
"""

from __future__ import annotations

import json
import math
import operator
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.writer import MCAP0_MAGIC

from facecap.errors import FacecapError, ParameterError
from facecap.jsonout import strict_json
from facecap.process.rectify import RectifyParams

__all__ = ["CalibrationError", "CameraModel", "calibrate", "find_board", "parse_board"]

#: Image files read from a folder source.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
#: Fewest board views calibrate accepts.
MIN_VIEWS = 5
#: Views whose corners lie within this share of the frame diagonal (mean) of a kept view are
#: near-duplicates (a board held still for a second): they add no information.
DUPLICATE_SHARE = 0.02
#: At most this many frames per kept view are searched for the board.
SEARCH_PER_VIEW = 8
FILE_FORMAT = "facecap.camera"
FILE_VERSION = 1


class CalibrationError(FacecapError):
    """A calibration source is unreadable or shows too few boards, or a camera file is bad."""


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` → ``(9, 6)``: a board's inner corners, columns × rows.

    Raises
    ------
    ParameterError
        Not two integers ≥ 2 separated by ``x``.
    """
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        cols = rows = 0
    if cols < 2 or rows < 2:
        raise ParameterError(
            f"board {text!r}: give the inner corners as COLUMNSxROWS, e.g. 9x6 for a board of "
            "10 × 7 squares"
        )
    return cols, rows


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A calibrated camera: pinhole intrinsics and lens distortion, for one frame size.

    Parameters
    ----------
    width, height : int
        Frame size the camera was calibrated at, px.
    camera_matrix : (3, 3) float64
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, px; pixel centres at integer coordinates.
    dist_coeffs : (5,) float64
        OpenCV distortion coefficients k1, k2, p1, p2, k3.
    rms_px : float
        RMS reprojection error of the fit, px (NaN when unknown).
    frames_used : int
        Board views the fit used (0 when unknown).

    Raises
    ------
    ParameterError
        A shape is wrong, the matrix has skew or a non-positive or non-finite focal length.
    """

    width: int
    height: int
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rms_px: float = math.nan
    frames_used: int = 0

    def __post_init__(self) -> None:
        k = np.array(self.camera_matrix, dtype=np.float64)  # a private, read-only copy
        dist = np.array(self.dist_coeffs, dtype=np.float64).ravel()
        if self.width < 1 or self.height < 1:
            raise ParameterError(f"camera width, height = {self.width}, {self.height}: must be > 0")
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise ParameterError(f"camera_matrix must be a finite 3×3 matrix, got shape {k.shape}")
        if k[0, 1] != 0 or k[1, 0] != 0 or list(k[2]) != [0, 0, 1]:
            raise ParameterError("camera_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ParameterError(f"camera fx, fy = {k[0, 0]}, {k[1, 1]}: must be > 0")
        if dist.shape != (5,) or not np.isfinite(dist).all():
            raise ParameterError(f"dist_coeffs must be 5 finite numbers, got {dist.size}")
        k.setflags(write=False)
        dist.setflags(write=False)
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", dist)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "rms_px", float(self.rms_px))
        object.__setattr__(self, "frames_used", int(self.frames_used))

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraModel):
            return NotImplemented
        return self.to_dict() == other.to_dict()  # the file's fields are the whole model

    __hash__ = None  # type: ignore[assignment]

    def summary(self) -> str:
        """One line: frames used, fx, fy, cx, cy and the RMS reprojection error."""
        return (
            f"{self.width}x{self.height} from {self.frames_used} frames: fx {self.fx:.1f} px, "
            f"fy {self.fy:.1f} px, cx {self.cx:.1f} px, cy {self.cy:.1f} px, "
            f"RMS reprojection error {self.rms_px:.3f} px"
        )

    def rectify_params(self, **kw: Any) -> RectifyParams:
        """Rectification parameters that project through this camera.

        Parameters
        ----------
        **kw
            Other :class:`~facecap.process.rectify.RectifyParams` fields (``method``, ...).

        Notes
        -----
        The matrix and the distortion are passed: pose3d undistorts the points it uses. The takes
        must have this model's frame size (a take recorded with ``--roi`` shifts cx, cy by the
        crop).
        """
        return RectifyParams(
            camera_matrix=tuple(self.camera_matrix.ravel().tolist()),
            dist_coeffs=tuple(self.dist_coeffs.ravel().tolist()),
            **kw,
        )

    def to_dict(self) -> dict[str, Any]:
        """The camera file's fields (module docstring), as JSON types."""
        return {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": self.dist_coeffs.tolist(),
            "rms_px": None if math.isnan(self.rms_px) else self.rms_px,
            "frames_used": self.frames_used,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the camera file (JSON, module docstring), replacing an existing one.

        Raises
        ------
        CalibrationError
            The file cannot be written.
        """
        path = Path(path)
        try:
            path.write_text(strict_json(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        except OSError as error:
            raise CalibrationError(
                f"cannot write {path} ({error.strerror}); choose a writable folder and file name"
            ) from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CameraModel:
        """Read a camera file written by :meth:`save` (or by hand, same fields).

        Raises
        ------
        CalibrationError
            The file is missing, not JSON, not a camera file, or lacks a field or has a bad one.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as error:
            raise CalibrationError(f"cannot read camera file {path} ({error.strerror})") from None
        except (ValueError, UnicodeDecodeError) as error:
            raise CalibrationError(
                f"camera file {path} is not JSON ({error}); write it with facecap calibrate"
            ) from None
        if not isinstance(data, dict) or data.get("format", FILE_FORMAT) != FILE_FORMAT:
            raise CalibrationError(f"{path} is not a facecap camera file; see facecap calibrate")
        if data.get("version", FILE_VERSION) != FILE_VERSION:
            raise CalibrationError(
                f"camera file {path} has version {data['version']}; this facecap reads "
                f"{FILE_VERSION}: upgrade facecap or calibrate again"
            )
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy", "dist") if k not in data]
        if missing:
            raise CalibrationError(f"camera file {path} lacks {', '.join(missing)}")
        try:
            k = [[data["fx"], 0.0, data["cx"]], [0.0, data["fy"], data["cy"]], [0.0, 0.0, 1.0]]
            rms = data.get("rms_px")
            return cls(
                width=operator.index(data["width"]),
                height=operator.index(data["height"]),
                camera_matrix=np.array(k, dtype=np.float64),
                dist_coeffs=np.array(data["dist"], dtype=np.float64),
                rms_px=math.nan if rms is None else float(rms),
                frames_used=operator.index(data.get("frames_used", 0)),
            )
        except (TypeError, ValueError) as error:
            raise CalibrationError(f"camera file {path}: {error}") from None


def _board_points(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """(cols·rows, 3) float32 corner grid on the board plane (z = 0), mm, in the detector's order
    (row by row)."""
    cols, rows = board
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    return grid


def _to_8bit(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    top = float(image.max())
    return cv2.convertScaleAbs(image, alpha=255.0 / top if top > 0 else 1.0)


def find_board(image: np.ndarray, board: tuple[int, int]) -> np.ndarray:
    """The inner corners of a checkerboard in a gray image, refined to sub-pixel.

    ``cv2.findChessboardCornersSB`` finds the board; ``cv2.cornerSubPix``, with a window scaled to
    the squares' size in the image, refines each corner.

    Parameters
    ----------
    image : (height, width) uint8 or uint16
        Gray frame; not modified.
    board : (cols, rows)
        Inner corners per row and per column.

    Returns
    -------
    (cols·rows, 2) float64
        Corner positions (x, y), px, pixel centres at integer coordinates, row by row;
        ``np.empty((0, 2))`` if the whole board is not found.
    """
    gray = _to_8bit(np.asarray(image))
    found, corners = cv2.findChessboardCornersSB(gray, board, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return np.empty((0, 2))
    cols, rows = board
    grid = corners.reshape(rows, cols, 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
        np.linalg.norm(np.diff(grid, axis=1), axis=2).min(),
    )
    # A half-window of 0.3 squares sees one corner's four edges and no neighbour.
    half = int(np.clip(0.3 * spacing, 2, 10))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    refined = cv2.cornerSubPix(gray, corners.copy(), (half, half), (-1, -1), criteria)
    return refined.reshape(-1, 2).astype(np.float64)


def _is_duplicate(corners: np.ndarray, kept: list[np.ndarray], diagonal_px: float) -> bool:
    """Whether a view's corners lie close to those of a kept view (in either corner order: a
    symmetric board may be found turned by 180°)."""
    limit = DUPLICATE_SHARE * diagonal_px
    for other in kept:
        near = min(
            np.linalg.norm(corners - other, axis=1).mean(),
            np.linalg.norm(corners[::-1] - other, axis=1).mean(),
        )
        if near < limit:
            return True
    return False


@dataclass(frozen=True)
class _Source:
    """A calibration source opened for reading: its size in frames and its frames."""

    total: int  # frames in the source, 0 when the container does not say
    frames: Iterator[tuple[int, np.ndarray]]  # (index, gray image) of every `step`-th frame


def _open_source(path: Path, max_search: int) -> _Source:
    if path.is_dir():
        return _folder(path, max_search)
    if not path.exists():
        raise CalibrationError(f"{path} does not exist; pass a session, image folder or video")
    with open(path, "rb") as f:
        is_mcap = f.read(len(MCAP0_MAGIC)) == MCAP0_MAGIC
    return _session(path, max_search) if is_mcap else _video(path, max_search)


def _step(total: int, max_search: int) -> int:
    return max(1, math.ceil(total / max_search)) if total else 1


def _folder(path: Path, max_search: int) -> _Source:
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(
            f"{path} holds no {', '.join(IMAGE_SUFFIXES)} images; pass a folder of board pictures"
        )
    step = _step(len(files), max_search)

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        for index in range(0, len(files), step):
            image = cv2.imread(str(files[index]), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise CalibrationError(f"{files[index]} cannot be read as an image; remove it")
            yield index, image

    return _Source(len(files), frames())


def _session(path: Path, max_search: int) -> _Source:
    from facecap.session import open_session  # files are session.py's business

    session = open_session(path)
    total = session.summary().frames
    step = _step(total, max_search)

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        with session:
            for frame in session.frames():
                if frame.index % step == 0:
                    yield frame.index, frame.image

    return _Source(total, frames())


def _video(path: Path, max_search: int) -> _Source:
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise CalibrationError(
            f"{path} is neither a session nor a video OpenCV can read; pass a .mcap session, a "
            "folder of images, or convert the video (ffmpeg -i IN -c:v mjpeg OUT.avi)"
        )
    count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
    total = int(count) if math.isfinite(count) and count > 0 else 0
    step = _step(total, max_search)

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        try:
            index = 0
            while capture.grab():  # grab without decoding the frames not searched
                if index % step == 0:
                    ok, image = capture.retrieve()
                    if ok and image.ndim == 3:
                        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
                    if ok:
                        yield index, image
                index += 1
        finally:
            capture.release()

    return _Source(total, frames())


def calibrate(
    source: str | os.PathLike[str],
    *,
    board: tuple[int, int] = (9, 6),
    square_mm: float = 25.0,
    max_frames: int = 40,
) -> CameraModel:
    """Measure a camera's intrinsics from frames that show a checkerboard.

    Parameters
    ----------
    source : str or os.PathLike
        A session (.mcap), a folder of images (png, jpg, bmp; read in name order) or a video.
    board : (cols, rows)
        The board's inner corners per row and per column (a board of 10 × 7 squares is 9 × 6).
    square_mm : float
        Side of one square, mm. Sets only the scale of the board poses, not the intrinsics.
    max_frames : int
        Most board views to fit (≥ 5); more are thinned evenly over the take.

    Returns
    -------
    CameraModel
        For the frame size of the source, with the fit's RMS reprojection error.

    Raises
    ------
    CalibrationError
        The source cannot be read, its frames change size, or the board is found in fewer than
        5 distinct views.
    SessionError
        A session file is damaged (see :func:`facecap.session.open_session`).
    ParameterError
        ``board``, ``square_mm`` or ``max_frames`` is out of range.
    """
    cols, rows = board
    if cols < 2 or rows < 2:
        raise ParameterError(f"board = {board}: give the inner corners, e.g. (9, 6)")
    if not (math.isfinite(square_mm) and square_mm > 0):
        raise ParameterError(f"square_mm = {square_mm}: must be > 0 (the square's side in mm)")
    if max_frames < MIN_VIEWS:
        raise ParameterError(f"max_frames = {max_frames}: must be ≥ {MIN_VIEWS}")
    path = Path(source)
    opened = _open_source(path, SEARCH_PER_VIEW * max_frames)
    views: list[np.ndarray] = []
    size: tuple[int, int] | None = None  # (height, width)
    searched = 0
    for index, image in opened.frames:
        if size is None:
            size = image.shape[:2]
        elif image.shape[:2] != size:
            raise CalibrationError(
                f"frame {index} of {path} is {image.shape[1]}x{image.shape[0]}, not "
                f"{size[1]}x{size[0]}; calibrate from frames of one size"
            )
        searched += 1
        corners = find_board(image, (cols, rows))
        if len(corners) and not _is_duplicate(corners, views, math.hypot(*size)):
            views.append(corners)
    if size is None or len(views) < MIN_VIEWS:
        of = f" of {opened.total}" if opened.total else ""
        raise CalibrationError(
            f"{path}: the {cols}x{rows} board is in {len(views)} distinct views of {searched} "
            f"frames searched{of}, and calibration needs {MIN_VIEWS}; check --board (inner "
            "corners, columns x rows), light the board evenly without glare, and film it whole "
            "at several angles"
        )
    if len(views) > max_frames:  # spread over the take
        views = [views[i] for i in np.linspace(0, len(views) - 1, max_frames).round().astype(int)]
    grid = _board_points((cols, rows), square_mm)
    height, width = size
    # k3 stays 0: two radial terms fit facecap's lenses (no wide-angle), and a free k3 bends
    # the model badly outside the board's reach when the views are few.
    rms, k, dist, _, _ = cv2.calibrateCamera(
        [grid] * len(views),
        [v.astype(np.float32) for v in views],
        (width, height),
        None,
        None,
        flags=cv2.CALIB_FIX_K3,
    )
    return CameraModel(width, height, k, dist.ravel()[:5], rms_px=rms, frames_used=len(views))
