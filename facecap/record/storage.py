"""What the recorder keeps of a frame, how it compresses it, and what it shows of it.

Storage keeps what processing needs: the gray frame, cropped to an optional region of interest,
with every pixel below the pixel floor set to 0 (sensor noise on dark skin defeats compression;
the markers are far brighter than any sensible floor), in zstd chunks at a level fast enough for
real time. Feedback counts the bright markers in a frame and writes a preview image.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

from facecap.errors import ParameterError
from facecap.record.chunked import ZstdChunkWriter

__all__ = [
    "MARKER_THRESHOLD",
    "MCAP_ZSTD_LEVEL",
    "PREVIEW_SUFFIXES",
    "ZSTD_LEVEL",
    "Roi",
    "apply_floor",
    "find_bright_spots",
    "mcap_writer",
    "write_preview",
]

#: 8-bit level a marker pixel exceeds (the original design's threshold).
MARKER_THRESHOLD = 125
#: Spots smaller than this are noise or glints, not markers.
MIN_MARKER_AREA_PX = 3
PREVIEW_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
#: zstd level of the recorder's chunks, zstd's fastest standard level: on sensor noise (floor 0)
#: it keeps 99 % of level 3's ratio for about half its CPU (benchmarks/bench_record.py).
ZSTD_LEVEL = 1
#: The level mcap's own Writer compresses at (``zstandard.compress``'s default).
MCAP_ZSTD_LEVEL = 3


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


def mcap_writer(zstd_level: int = ZSTD_LEVEL) -> Callable[..., Writer | ZstdChunkWriter]:
    """A maker of MCAP writers whose zstd chunks are compressed at ``zstd_level``.

    For :class:`facecap.session.SessionWriter`'s ``mcap_writer``, called as
    ``maker(stream, chunk_size=..., compression=...)``: zstd chunks are written by
    :class:`~facecap.record.chunked.ZstdChunkWriter` (mcap's Writer has no level option), lz4
    and uncompressed ones by mcap's own Writer. The files are standard MCAP (a zstd frame is
    read alike at any level); only the CPU and the size change.

    Parameters
    ----------
    zstd_level : int
        1 (fastest standard level) to 22.

    Raises
    ------
    ParameterError
        ``zstd_level`` out of range.
    """
    if not 1 <= zstd_level <= 22:
        raise ParameterError(f"zstd_level {zstd_level}: must be 1 to 22 (1 is the fastest)")

    def make(
        output: IO[bytes], *, chunk_size: int, compression: CompressionType
    ) -> Writer | ZstdChunkWriter:
        if compression is CompressionType.ZSTD:
            return ZstdChunkWriter(output, chunk_size=chunk_size, zstd_level=zstd_level)
        return Writer(output, chunk_size=chunk_size, compression=compression)

    return make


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
    # Label only the box around the bright pixels: a face fills a fraction of the frame, and
    # labelling costs by the pixel (5x less at 640x480, same spots).
    x, y, w, h = cv2.boundingRect(binary)
    if w == 0 or h == 0:
        return np.empty((0, 2))
    box = binary[y : y + h, x : x + w]
    count, _, stats, centroids = cv2.connectedComponentsWithStats(box, connectivity=8)
    keep = stats[1:count, cv2.CC_STAT_AREA] >= MIN_MARKER_AREA_PX
    spots = np.asarray(centroids[1:count][keep], dtype=np.float64).reshape(-1, 2)
    return spots + np.array([x, y], dtype=np.float64)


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
