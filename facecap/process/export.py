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
from typing import TextIO

import numpy as np

TRACKS_HEADER = "frame,time,point,x,y,rx,ry,status,hx,hy,hz,cx,cy,cz,sigma_px,sigma_mm"
#: The columns after ``status``: head mm, camera mm, uncertainty.
EXTRA_COLUMNS = 8


def _fmt(v: np.ndarray, digits: int = 3) -> np.ndarray:
    """Numbers with 3 decimals (1/1000 px) or `digits`, empty strings for NaN."""
    out = np.char.mod(f"%.{digits}f", np.nan_to_num(v))
    return np.where(np.isnan(v), "", out)


#: A ``tracks.csv`` row after the marker's name: x … ry, status, hx … cz with 3 decimals
#: (1/1000 px, µm), the uncertainties with 4 (they are hundredths).
_TAIL = "%.3f," * 4 + "%s," + "%.3f," * 6 + "%.4f,%.4f"
#: A number field that is NaN (formatted ``nan``), written empty.
NAN_FIELD = re.compile(r"(?<![^,\n])nan(?=[,\n]|$)")


class TracksWriter:
    """Streams ``tracks.csv`` rows, a block of frames at a time.

    Parameters
    ----------
    path : output file (written as given; callers write to a temporary name and rename).
    names : marker names in layout order.
    """

    def __init__(self, path: str | Path, names: Sequence[str], block_frames: int = 512):
        self._fh: TextIO = open(path, "w", newline="", encoding="utf-8")
        self._fh.write(TRACKS_HEADER + "\n")
        self._names = list(names)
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
        # One %-format per row's numbers (the same float formatting as f-strings), NaN fields
        # emptied in one pass: a few times faster than formatting each number on its own.
        if not self._rows:
            return
        k, n = len(self._rows), len(self._names)
        nums = np.empty((k, n, 12))
        found = np.empty((k, n), dtype=bool)
        prefixes = []
        for i, (frame, time_s, xy, rxy, ok, extra) in enumerate(self._rows):
            nums[i, :, 0:2], nums[i, :, 2:4], nums[i, :, 4:] = xy, rxy, extra
            found[i] = ok
            head = f"{frame},{time_s:.6f},"
            prefixes += [f"{head}{name}," for name in self._names]
        words = np.where(found, "tracked", "lost").reshape(-1).tolist()
        tails = "\n".join(
            [
                _TAIL % (v[0], v[1], v[2], v[3], word, *v[4:])
                for v, word in zip(nums.reshape(-1, 12).tolist(), words, strict=True)
            ]
        )
        cleaned = NAN_FIELD.sub("", tails).split("\n")
        self._fh.write("".join([f"{p}{t}\n" for p, t in zip(prefixes, cleaned, strict=True)]))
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
    no_rxy = np.full((len(names), 2), np.nan)
    writer = TracksWriter(path, names)
    try:
        for k in range(len(frame)):
            r = no_rxy if rxy is None else rxy[k]
            more = None if extra is None else extra[k]
            writer.add(int(frame[k]), float(time_s[k]), xy[k], r, found[k], more)
    finally:
        writer.close()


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
    cols = [np.asarray(frame).astype(str), np.char.mod("%.6f", time_s)]
    cols += [_fmt(np.asarray(ypr_deg)[:, i]) for i in range(3)]
    cols += [_fmt(np.asarray(shift_mm)[:, i]) for i in range(3)]
    header = HEAD_HEADER
    if quality is not None:
        reproj, se_deg, se_mm, words = quality
        cols += [_fmt(np.asarray(v), 4) for v in (reproj, se_deg, se_mm)]
        cols.append(np.asarray(words, dtype=str))
        header += "," + HEAD_QUALITY_COLUMNS
    lines = cols[0]
    for c in cols[1:]:
        lines = np.char.add(np.char.add(lines, ","), c)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(header + "\n" + "\n".join(lines.tolist()) + "\n")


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
