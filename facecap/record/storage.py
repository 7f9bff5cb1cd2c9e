"""What the recorder keeps of a frame, and what it shows of it.

Storage keeps what processing needs: the gray frame, cropped to an optional region of interest,
with every pixel below the pixel floor set to 0 (sensor noise on dark skin defeats compression;
the markers are far brighter than any sensible floor). Feedback counts the bright markers in a
frame and writes a preview image.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from facecap.errors import ParameterError

__all__ = [
    "MARKER_THRESHOLD",
    "PREVIEW_SUFFIXES",
    "Roi",
    "apply_floor",
    "find_bright_spots",
    "write_preview",
]

#: 8-bit level a marker pixel exceeds (the original design's threshold).
MARKER_THRESHOLD = 125
#: Spots smaller than this are noise or glints, not markers.
MIN_MARKER_AREA_PX = 3
PREVIEW_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


@dataclass(frozen=True)
class Roi:
    """A region of interest: ``width`` × ``height`` pixels from column ``x``, row ``y``.

    Raises
    ------
    ParameterError
        Negative offset or a size < 16 pixels.
    """

    x: int
    y: int
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.x < 0 or self.y < 0 or self.width < 16 or self.height < 16:
            raise ParameterError(
                f"--roi {self}: x and y must be >= 0, width and height >= 16 (X,Y,W,H in pixels)"
            )

    @classmethod
    def parse(cls, text: str) -> Roi:
        """Parse ``"X,Y,W,H"``.

        Raises
        ------
        ParameterError
            Not four integers, or out of range.
        """
        try:
            x, y, w, h = (int(v) for v in text.split(","))
        except ValueError:
            raise ParameterError(
                f"--roi {text!r} is not X,Y,W,H in pixels, e.g. 160,80,320,360"
            ) from None
        return cls(x, y, w, h)

    def __str__(self) -> str:
        return f"{self.x},{self.y},{self.width},{self.height}"

    def check_inside(self, width: int, height: int, source: str) -> None:
        """Raise ParameterError unless the region lies inside a ``width`` × ``height`` frame."""
        if self.x + self.width > width or self.y + self.height > height:
            raise ParameterError(
                f"--roi {self} reaches outside the {width}x{height} frames of {source}; "
                "choose a region inside them"
            )

    def crop(self, image: np.ndarray) -> np.ndarray:
        """A view of the region of ``image`` (h, w); not a copy."""
        return image[self.y : self.y + self.height, self.x : self.x + self.width]


def apply_floor(image: np.ndarray, floor: int) -> np.ndarray:
    """``image`` with every pixel below ``floor`` set to 0 (a new array unless ``floor`` is 0).

    Parameters
    ----------
    image : np.ndarray, shape (h, w), uint8 or uint16
        Not modified (it may be a view of a source's buffer).
    floor : int
        In 8-bit units, 0 to 255; scaled by 257 for uint16 images.

    Returns
    -------
    np.ndarray
        Same shape and dtype, C-contiguous; ``image`` itself (no copy) when ``floor`` is 0
        and it already is.
    """
    if floor <= 0:
        return np.ascontiguousarray(image)
    if image.dtype == np.uint8:
        # THRESH_TOZERO keeps pixels > thresh: floor - 1 keeps those >= floor.
        _, out = cv2.threshold(np.ascontiguousarray(image), floor - 1, 0, cv2.THRESH_TOZERO)
        return np.asarray(out)
    out = image.copy()
    out[out < floor * 257] = 0
    return out


def find_bright_spots(image: np.ndarray) -> np.ndarray:
    """Centres of the bright spots (markers, most likely) in a gray frame.

    A spot is a connected set of at least ``MIN_MARKER_AREA_PX`` pixels above
    ``MARKER_THRESHOLD`` (×257 for uint16). A rough live count, not the tracker's finder.

    Returns
    -------
    np.ndarray, shape (n, 2), float64
        (x, y) pixel centres; ``np.empty((0, 2))`` when there are none.
    """
    threshold = MARKER_THRESHOLD if image.dtype == np.uint8 else MARKER_THRESHOLD * 257
    binary = (image > threshold).astype(np.uint8)
    count, _, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    keep = stats[1:count, cv2.CC_STAT_AREA] >= MIN_MARKER_AREA_PX
    return np.asarray(centroids[1:count][keep], dtype=np.float64).reshape(-1, 2)


def write_preview(path: Path, image: np.ndarray, spots: np.ndarray) -> None:
    """Write ``image`` with ``spots`` circled to ``path``, replacing it atomically.

    A viewer that reloads the file never sees half an image. Raises OSError if it cannot be
    written.
    """
    gray = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
    shown = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    for x, y in spots:
        cv2.circle(shown, (round(x), round(y)), 8, (0, 200, 0), 1, cv2.LINE_AA)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if not cv2.imwrite(str(tmp), shown):
        raise OSError(f"cannot write {tmp}")
    os.replace(tmp, path)
