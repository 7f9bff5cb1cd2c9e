"""Writing processing outputs in the formats of DESIGN.md ("Processing outputs").

``X.tracks.csv``: header ``frame,time,point,x,y,rx,ry,status``; one row per marker per video frame
from the first processed (neutral) frame on. ``frame`` is the 0-based index among the session's
video frames, ``time`` seconds since the session's first video frame, ``x,y`` image pixels (pixel
centres at integer coordinates), empty when the marker is not found; ``rx,ry`` the same point with
head motion removed, in pixels of the neutral view (empty when the head pose is unknown or when not
found); ``status`` is ``tracked`` or ``lost`` (lost: not found in this frame — hidden, facing
away, or out of the window; its x, y are empty). Then, in mm: ``hx,hy,hz`` the point in the
head's axes (x toward the subject's left, y up, z toward the camera, head-on in the neutral
frame; z is the marker's neutral depth), ``cx,cy,cz`` in the camera's (x right, y down, z away)
— empty without a 3-D head pose — and last ``sigma_px,sigma_mm``, the point's uncertainty
(`quality`). Files written before these columns existed end at ``status``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import numpy as np

if TYPE_CHECKING:
    from facecap.fixedfmt import RowTemplate

TRACKS_HEADER = "frame,time,point,x,y,rx,ry,status,hx,hy,hz,cx,cy,cz,sigma_px,sigma_mm"
#: The columns after ``status``: head mm, camera mm, uncertainty.
EXTRA_COLUMNS = 8


#: A ``tracks.csv`` row: frame, time, the marker's name, x … ry, status, hx … cz with 3 decimals
#: (1/1000 px, µm), the uncertainties with 4 (they are hundredths); NaN fields empty.
_ROW = "%d,%.6f,%s," + "%.3f," * 4 + "%s," + "%.3f," * 6 + "%.4f,%.4f\n"
#: A number field that is NaN (formatted ``nan``), written empty.
NAN_FIELD = re.compile(r"(?<![^,\n])nan(?=[,\n]|$)")
#: Frames formatted at a time (bounded memory).
_BLOCK_FRAMES = 2048


def _tracks_template(names: Sequence[str]) -> RowTemplate:
    """The row template; its words are the names, then ``tracked`` and ``lost``."""
    from facecap.fixedfmt import RowTemplate  # numba: imported by the writers only

    return RowTemplate(_ROW, "", [*names, "tracked", "lost"])


def _tracks_rows(
    template: RowTemplate,
    frame: np.ndarray,
    time_s: np.ndarray,
    xy: np.ndarray,
    rxy: np.ndarray,
    found: np.ndarray,
    extra: np.ndarray,
) -> bytes:
    """The rows of frames (f,) with xy, rxy (f, n, 2), found (f, n), extra (f, n, 8)."""
    f, n = found.shape
    values = np.empty((f, n, 16))
    values[..., 0] = np.asarray(frame, dtype=np.float64)[:, None]
    values[..., 1] = np.asarray(time_s, dtype=np.float64)[:, None]
    values[..., 2] = np.arange(n)
    values[..., 3:5], values[..., 5:7] = xy, rxy
    values[..., 7] = np.where(found, n, n + 1)  # the words after the names
    values[..., 8:] = extra
    return template.text(values.reshape(f * n, 16))


class TracksWriter:
    """Streams ``tracks.csv`` rows, a block of frames at a time.

    Parameters
    ----------
    path : output file (written as given; callers write to a temporary name and rename).
    names : marker names in layout order.
    """

    def __init__(self, path: str | Path, names: Sequence[str], block_frames: int = 512):
        self._fh: BinaryIO = open(path, "wb")
        self._fh.write((TRACKS_HEADER + "\n").encode())
        self._names = list(names)
        self._template = _tracks_template(self._names)
        self._block = block_frames
        self._rows: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._none = np.full((len(self._names), EXTRA_COLUMNS), np.nan)
        self.frames = 0

    def add(
        self,
        frame: int,
        time_s: float,
        xy: np.ndarray,
        rxy: np.ndarray,
        found: np.ndarray,
        extra: np.ndarray | None = None,
    ) -> None:
        """One frame: xy, rxy (n, 2) float (NaN where unknown), found (n,) bool, extra (n, 8)
        hx, hy, hz, cx, cy, cz, sigma_px, sigma_mm (None: all empty)."""
        self._rows.append((frame, time_s, xy, rxy, found, self._none if extra is None else extra))
        self.frames += 1
        if len(self._rows) >= self._block:
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        cols = list(zip(*self._rows, strict=True))
        self._fh.write(_tracks_rows(self._template, *(np.asarray(c) for c in cols)))
        self._rows.clear()

    def close(self) -> None:
        self._flush()
        self._fh.close()


def write_tracks(
    path: str | Path,
    names: Sequence[str],
    frame: np.ndarray,
    time_s: np.ndarray,
    xy: np.ndarray,
    rxy: np.ndarray | None,
    found: np.ndarray,
    extra: np.ndarray | None = None,
) -> None:
    """A whole take's ``tracks.csv``: frame (F,), time_s (F,), xy (F, n, 2), rxy (F, n, 2) or
    None (head motion not removed: empty ``rx,ry``), found (F, n), extra (F, n, 8) or None
    (``hx`` … ``sigma_mm``; empty)."""
    template = _tracks_template(names)
    f_n, n = len(frame), len(names)
    with open(path, "wb") as fh:
        fh.write((TRACKS_HEADER + "\n").encode())
        for a in range(0, f_n, _BLOCK_FRAMES):
            b = min(a + _BLOCK_FRAMES, f_n)
            fh.write(
                _tracks_rows(
                    template,
                    frame[a:b],
                    time_s[a:b],
                    xy[a:b],
                    np.full((b - a, n, 2), np.nan) if rxy is None else rxy[a:b],
                    found[a:b],
                    np.full((b - a, n, EXTRA_COLUMNS), np.nan) if extra is None else extra[a:b],
                )
            )


HEAD_HEADER = "frame,time,yaw,pitch,roll,tx,ty,tz"
#: Columns after `HEAD_HEADER` when the pose's quality is known.
HEAD_QUALITY_COLUMNS = "reproj_px,pose_se_deg,pose_se_mm,quality"


def write_head_pose(
    path: str | Path,
    frame: np.ndarray,
    time_s: np.ndarray,
    ypr_deg: np.ndarray,
    shift_mm: np.ndarray,
    quality: tuple[np.ndarray, np.ndarray, np.ndarray, Sequence[str]] | None = None,
) -> None:
    """``X.head.csv``: the head pose per frame relative to the neutral frame.

    Header ``frame,time,yaw,pitch,roll,tx,ty,tz``: degrees with MPEG-4's signs (yaw + toward the
    subject's left, pitch + nodding down, roll + tilting toward the subject's right) and the
    translation in mm, camera axes (x right, y down, z away from the camera); empty where the
    reference markers gave no pose.

    With `quality` — (F,) RMS reprojection error of the rigid markers (px), (F,) standard errors
    of the rotation (degrees) and translation (mm), and (F,) words — the columns
    ``reproj_px,pose_se_deg,pose_se_mm,quality`` follow: ``ok``, ``ambiguous`` (another,
    about equally good explanation of the take puts the head elsewhere), ``uncertain`` (the
    standard error is over the threshold) or ``none`` (no pose).
    """
    f_n = len(frame)
    template = "%d,%.6f" + ",%.3f" * 6
    cols = [np.asarray(frame, dtype=np.float64), np.asarray(time_s, dtype=np.float64)]
    cols += [np.asarray(ypr_deg)[:, i] for i in range(3)]
    cols += [np.asarray(shift_mm)[:, i] for i in range(3)]
    header, words = HEAD_HEADER, []
    if quality is not None:
        reproj, se_deg, se_mm, names = quality
        cols += [np.asarray(v) for v in (reproj, se_deg, se_mm)]
        where = {w: i for i, w in enumerate(dict.fromkeys(names))}
        words = list(where)
        cols.append(np.fromiter((where[w] for w in names), np.float64, f_n))
        template += ",%.4f" * 3 + ",%s"
        header += "," + HEAD_QUALITY_COLUMNS
    values = np.stack(cols, axis=1) if f_n else np.empty((0, len(cols)))
    # Infinities as the largest finite numbers, as np.nan_to_num gives them.
    values[:, 2:] = np.where(np.isinf(values[:, 2:]), np.nan_to_num(values[:, 2:]), values[:, 2:])
    from facecap.fixedfmt import RowTemplate

    text = RowTemplate(template + "\n", "", words).text(values)
    with open(path, "wb") as fh:
        fh.write((header + "\n").encode() + (text if f_n else b"\n"))


def read_tracks(path: str | Path) -> dict[str, np.ndarray]:
    """Read a tracks.csv back: arrays frame, time, point (str), x, y, rx, ry (NaN when empty),
    status (str), and hx … sigma_mm (NaN when empty or, in older files, absent), one entry per
    row."""
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))

    def num(key: str) -> np.ndarray:
        return np.array([float(r[key]) if r.get(key) else np.nan for r in rows])

    return {
        "frame": np.array([int(r["frame"]) for r in rows], dtype=np.int64),
        "time": num("time"),
        "point": np.array([r["point"] for r in rows]),
        "x": num("x"),
        "y": num("y"),
        "rx": num("rx"),
        "ry": num("ry"),
        "status": np.array([r["status"] for r in rows]),
        **{key: num(key) for key in TRACKS_HEADER.split(",")[8:]},
    }
