"""``X.trc``: the head-frame points in OpenSim's TRC format (tab-separated text, mm).

The header is ``PathFileType 4``'s (the layout OpenSim's ``TRCFileAdapter`` reads and writes):
the rates, frame and marker counts, units, then ``Frame#``, ``Time`` and each marker's name over
its X, Y, Z columns (``X1 Y1 Z1`` ...), a blank line and one row per frame. Like the C3D, frame
k (``Frame#`` k + 1) is at k / fps from the first video frame, every frame of that grid has a
row, and a point not known in a frame (lost, hidden, dropped frame) has empty cells. Every cell
ends with a tab, as OpenSim writes them, so that a row with its last marker empty still has
every column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facecap.outputs import TakeResults, Writer, register
from facecap.outputs.c3d import frame_slots
from facecap.paths import printable

__all__ = ["HEADER_KEYS", "write"]

HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)
_CHUNK = 4096  # rows formatted at a time (an hour's take is never all strings at once)


def _header(name: str, markers: list[str], fps: float, frames: int) -> str:
    rate = f"{fps:.10g}"
    values = [rate, rate, str(frames), str(len(markers)), "mm", rate, "1", str(frames)]
    xyz = "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, len(markers) + 1))
    return (
        f"PathFileType\t4\t(X/Y/Z)\t{name}\n"
        + "\t".join(HEADER_KEYS)
        + "\n"
        + "\t".join(values)
        + "\n"
        + "Frame#\tTime\t"
        + "".join(f"{m}\t\t\t" for m in markers)
        + "\n\t\t"
        + xyz
        + "\n\n"
    )


def write(result: TakeResults, path: Path) -> None:
    """Write the head-frame points of `result` as the TRC file `path` (see the module)."""
    slot, rows, count = frame_slots(result)
    names = result.names
    grid = np.full((count, len(names) * 3), np.nan)
    xyz = result.head_mm[rows]
    known = np.isfinite(xyz).all(axis=2, keepdims=True)  # a point whole or not at all
    grid[slot[rows]] = np.where(known, xyz, np.nan).reshape(len(rows), -1)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(_header(printable(f"{result.stem}.trc"), names, result.fps, count))
        for start in range(0, count, _CHUNK):
            block = grid[start : start + _CHUNK]
            cells = np.char.mod("%.4f", block)
            cells[np.isnan(block)] = ""
            k = np.arange(start, start + len(block))
            for number, time_s, row in zip(k + 1, k / result.fps, cells.tolist(), strict=True):
                f.write(f"{number}\t{time_s:.6f}\t" + "\t".join(row) + "\t\n")


register(Writer("trc", ".trc", write, default=False, pose3d_only=True))
