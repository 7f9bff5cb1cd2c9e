"""Load a processed take into memory: ``facecap.load("out/X")`` returns a `Take`.

The inverse of `facecap.outputs`' writers: it reads ``X.tracks.csv`` (points: image, neutral
view, head and camera mm, uncertainty), ``X.faps.csv`` (unrounded FAPs; or, in takes written
before it existed, the ``X.fap`` file's integers), ``X.head.csv`` (head pose),
``X.report.json``, and ``X.wav`` when asked (`Take.audio`). File names come from the writers'
registry. Every per-frame array has one row per tracked video frame (F), in frame order, and
markers (n) in the file's order; NaN where unknown.

CSV files are tokenized by one compiled loop (numba, as `facecap.process.kernels`), the text
columns matched against their few words with NumPy: a 1-hour take's 2.5 M rows of tracks load
in seconds, where the ``csv`` module takes minutes. A number is the correctly rounded value of
its text (as ``float``); a file facecap did not write is read if it is plain CSV (no quotes).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facecap.csvtable import Csv
from facecap.errors import FacecapWarning, LoadError, ParameterError
from facecap.process.export import HEAD_HEADER, HEAD_QUALITY_COLUMNS, TRACKS_HEADER

if TYPE_CHECKING:
    import pandas as pd

    from facecap.process.fapfile import FapFile

__all__ = ["LoadError", "TableKind", "Take", "TakeAudio", "load"]

#: The formats a take is loaded from (their names in `facecap.outputs`' registry).
TRACKS, FAPS, FAP_FILE, HEAD, WAV = "tracks", "faps", "fap", "head", "wav"
#: ``X.tracks.csv``'s columns (`facecap.process.export`): the first eight are in every version.
TRACKS_COLUMNS = TRACKS_HEADER.split(",")
OLD_TRACKS_COLUMNS = TRACKS_COLUMNS[:8]
STATUS_WORDS = ("lost", "tracked")
HEAD_COLUMNS = HEAD_HEADER.split(",")
HEAD_QUALITY = HEAD_QUALITY_COLUMNS.split(",")
POSE_WORDS = ("ok", "ambiguous", "uncertain", "none")


class TableKind(StrEnum):
    """`Take.to_pandas`'s shapes: ``long``, one row per marker per frame (as ``tracks.csv``);
    ``wide``, one row per frame (FAPs, head pose, then every marker's columns)."""

    LONG = "long"
    WIDE = "wide"


@dataclass(frozen=True, eq=False)
class TakeAudio:
    """A take's ``X.wav``: `samples` (N, channels) float32 in [-1, 1), `sample_rate_hz`.

    Sample 0 is at the first video frame (time 0 of `Take.time_s`)."""

    samples: np.ndarray
    sample_rate_hz: int

    @property
    def time_s(self) -> np.ndarray:
        """(N,) each sample's time, s since the first video frame."""
        return np.arange(len(self.samples)) / self.sample_rate_hz


@dataclass(frozen=True, eq=False)
class Take:
    """A processed take, as `load` reads it from its files.

    Attributes
    ----------
    stem : str
        The outputs' file stem (``X`` of ``X.tracks.csv``).
    folder : Path
        The folder holding them.
    names : tuple of str
        Marker names (n), in the tracks file's order (the layout's).
    frame : (F,) int64
        Each tracked frame's 0-based index among the session's video frames.
    time_s : (F,) float64
        Seconds since the session's first video frame (``time`` in the files).
    image_px : (F, n, 2)
        x, y image pixels (pixel centres at integer coordinates); NaN where not tracked.
    neutral_px : (F, n, 2)
        rx, ry: the point with head motion removed, pixels of the neutral view.
    head_mm : (F, n, 3)
        hx, hy, hz: head axes, mm (x toward the subject's left, y up, z toward the camera;
        head-on in the neutral frame; z is the marker's neutral depth). NaN in files written
        before these columns existed and without a 3-D head pose.
    camera_mm : (F, n, 3)
        cx, cy, cz: camera axes, mm (x right, y down, z away).
    tracked : (F, n) bool
        Status ``tracked`` (else ``lost``: hidden, covered, facing away).
    sigma_px, sigma_mm : (F, n)
        Each point's uncertainty in px and in mm on the face (NaN where lost or not known).
    fap_numbers : tuple of int
        FAP numbers (K), ascending.
    fap_names : tuple of str
        Their MPEG-4 names (``open_jaw``).
    faps : (F, K) float64
        FAP values per frame (FAPU; 48-50 in AU); NaN where not measured.
    faps_rounded : bool
        True when `faps` are the ``.fap`` file's integers (no ``X.faps.csv``: a take
        processed before it existed), taken at the ``.fap`` frame nearest each video frame,
        NaN where the report lists them as held rather than measured.
    ypr_deg : (F, 3)
        Head yaw, pitch, roll relative to the neutral frame, degrees (MPEG-4 signs); NaN
        without ``X.head.csv``.
    shift_mm : (F, 3)
        Head translation relative to the neutral frame, camera axes, mm.
    pose_quality : (F,) str
        ``ok``, ``ambiguous``, ``uncertain`` or ``none`` (no pose); ``""`` where not known.
    pose_reproj_px, pose_se_deg, pose_se_mm : (F,)
        The pose's RMS reprojection error and standard errors (NaN where not known).
    report : dict
        ``X.report.json`` (empty if there is none).
    paths : dict of str to Path
        The files read, by format name (``tracks``, ``faps`` or ``fap``, ``head``,
        ``report``); ``wav`` when there is one.
    """

    stem: str
    folder: Path
    names: tuple[str, ...]
    frame: np.ndarray
    time_s: np.ndarray
    image_px: np.ndarray
    neutral_px: np.ndarray
    head_mm: np.ndarray
    camera_mm: np.ndarray
    tracked: np.ndarray
    sigma_px: np.ndarray
    sigma_mm: np.ndarray
    fap_numbers: tuple[int, ...]
    fap_names: tuple[str, ...]
    faps: np.ndarray
    faps_rounded: bool
    ypr_deg: np.ndarray
    shift_mm: np.ndarray
    pose_quality: np.ndarray
    pose_reproj_px: np.ndarray
    pose_se_deg: np.ndarray
    pose_se_mm: np.ndarray
    report: dict[str, Any] = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        """(F,) the same as `time_s` (the files' column name)."""
        return self.time_s

    def __len__(self) -> int:
        return len(self.frame)

    def index(self, name: str) -> int:
        """The column of marker `name` in the (F, n, …) arrays.

        Raises
        ------
        ParameterError : no such marker (the message lists them).
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise ParameterError(
                f"marker {name!r} is not in take {self.stem}; it has {', '.join(self.names)}"
            ) from None

    def fap(self, key: int | str) -> np.ndarray:
        """(F,) one FAP's values, by number (``3``), name (``"open_jaw"``) or column name
        (``"3_open_jaw"``).

        Raises
        ------
        ParameterError : the take has no such FAP (the message lists those it has).
        """
        numbers, names = self.fap_numbers, self.fap_names
        if isinstance(key, int | np.integer) and int(key) in numbers:
            return self.faps[:, numbers.index(int(key))]
        if isinstance(key, str):
            for j, (n, name) in enumerate(zip(numbers, names, strict=True)):
                if key in (name, f"{n}_{name}", str(n)):
                    return self.faps[:, j]
        have = ", ".join(f"{n} {name}" for n, name in zip(numbers, names, strict=True))
        raise ParameterError(f"FAP {key!r} is not in take {self.stem}; it has {have or 'no FAPs'}")

    @cached_property
    def audio(self) -> TakeAudio | None:
        """``X.wav``, read (once) when first asked for; None if the take has no audio.

        Raises
        ------
        LoadError : the WAV cannot be read.
        """
        import soundfile

        path = self.paths.get(WAV)
        if path is None:
            return None
        try:
            samples, rate = soundfile.read(os.fsencode(path), dtype="float32", always_2d=True)
        except (OSError, soundfile.LibsndfileError) as e:
            raise LoadError(f"cannot read {path} ({e}); process the take again") from None
        return TakeAudio(samples, int(rate))

    @cached_property
    def fap_file(self) -> FapFile | None:
        """``X.fap`` as written (its own frame rate, rounded integers, held values where not
        measured), read (once) when first asked for; None if the take has none.

        Raises
        ------
        LoadError : the file breaks a rule of the FAP format (names the line).
        """
        from facecap.outputs import output_paths

        path = output_paths(self.folder, self.stem, [FAP_FILE])[FAP_FILE]
        return _read_fap_file(path) if path.is_file() else None

    def to_pandas(self, kind: TableKind | str = TableKind.LONG) -> pd.DataFrame:
        """The take as a pandas DataFrame (pandas is not a dependency of facecap).

        ``long``: one row per marker per frame, columns ``frame, time, point`` then those of
        ``tracks.csv`` (``tracked`` a bool for its ``status``). ``wide``: one row per frame,
        columns ``frame, time``, each FAP (``3_open_jaw``), the head pose (``yaw, pitch, roll,
        tx, ty, tz, pose_quality``) then every marker's (``chin_l_x`` … ``chin_l_sigma_mm``).

        Raises
        ------
        ParameterError : an unknown `kind`.
        ImportError : pandas is not installed (the message says how to install it).
        """
        try:
            chosen = TableKind(kind)
        except ValueError:
            raise ParameterError(
                f"to_pandas: kind = {kind!r} must be one of {', '.join(k.value for k in TableKind)}"
            ) from None
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Take.to_pandas needs pandas: pip install pandas") from None
        per_marker = self._marker_columns()
        if chosen is TableKind.LONG:
            f, n = self.tracked.shape
            cols: dict[str, Any] = {
                "frame": np.repeat(self.frame, n),
                "time": np.repeat(self.time_s, n),
                "point": pd.Categorical.from_codes(np.tile(np.arange(n), f), list(self.names)),
            }
            cols |= {key: v.reshape(-1) for key, v in per_marker.items()}
            return pd.DataFrame(cols)
        cols = {"frame": self.frame, "time": self.time_s}
        cols |= {f"{n}_{name}": self.faps[:, j] for j, (n, name) in enumerate(self._fap_pairs())}
        for j, key in enumerate(("yaw", "pitch", "roll")):
            cols[key] = self.ypr_deg[:, j]
        for j, key in enumerate(("tx", "ty", "tz")):
            cols[key] = self.shift_mm[:, j]
        cols["pose_quality"] = self.pose_quality
        for i, name in enumerate(self.names):
            cols |= {f"{name}_{key}": v[:, i] for key, v in per_marker.items()}
        return pd.DataFrame(cols)

    def _fap_pairs(self) -> list[tuple[int, str]]:
        return list(zip(self.fap_numbers, self.fap_names, strict=True))

    def _marker_columns(self) -> dict[str, np.ndarray]:
        """Each (F, n) column of ``tracks.csv`` after ``point`` (``tracked`` for ``status``)."""
        return {
            "x": self.image_px[..., 0],
            "y": self.image_px[..., 1],
            "rx": self.neutral_px[..., 0],
            "ry": self.neutral_px[..., 1],
            "tracked": self.tracked,
            **{k: self.head_mm[..., i] for i, k in enumerate(("hx", "hy", "hz"))},
            **{k: self.camera_mm[..., i] for i, k in enumerate(("cx", "cy", "cz"))},
            "sigma_px": self.sigma_px,
            "sigma_mm": self.sigma_mm,
        }


# --- finding a take's files ---------------------------------------------------------------------


def _take_files(path: str | Path) -> tuple[Path, str]:
    """The folder and stem of the take `path` names: a stem (``out/X``), one of its files
    (``out/X.tracks.csv``) or a folder holding one take."""
    from facecap.outputs import REPORT_SUFFIX, all_suffixes, output_paths

    p = Path(path)
    suffixes = sorted(all_suffixes(), key=len, reverse=True)
    if p.is_dir():
        tracks_suffix = output_paths(p, "", [TRACKS])[TRACKS].name
        stems = sorted(
            {
                f.name[: -len(s)]
                for f in p.iterdir()
                for s in (tracks_suffix, REPORT_SUFFIX)
                if f.name.endswith(s) and len(f.name) > len(s)
            }
        )
        if not stems:
            raise LoadError(
                f"no processed take in {p} (no *{tracks_suffix}); "
                f"run facecap process SESSION -o {p}"
            )
        if len(stems) > 1:
            shown = ", ".join(str(p / s) for s in stems[:5]) + (" …" if len(stems) > 5 else "")
            raise LoadError(f"{p} holds {len(stems)} takes; load one by its stem: {shown}")
        return p, stems[0]
    for s in suffixes:
        if p.name.endswith(s) and len(p.name) > len(s):
            return p.parent, p.name[: -len(s)]
    if p.suffix and p.exists():
        raise LoadError(
            f"{p} is not one of a processed take's files ({', '.join(suffixes)}); pass the "
            f"output folder, a stem (OUT/X) or one of its files"
        )
    return p.parent, p.name


def load(path: str | Path) -> Take:
    """Load a processed take from the files ``facecap process`` wrote.

    Parameters
    ----------
    path : str or Path
        The take's stem (``out/X`` for ``out/X.tracks.csv`` …), the path of any of its files,
        or a folder holding exactly one take.

    Returns
    -------
    Take
        ``X.tracks.csv`` is required; ``X.faps.csv`` (else ``X.fap``), ``X.head.csv`` and
        ``X.wav`` are read when present; without ``X.report.json`` a `FacecapWarning` says
        that the outputs may be incomplete.

    Raises
    ------
    LoadError : no such take, several takes in the folder, or a file is malformed or does
        not agree with the tracks (the message names the file and line).
    """
    from facecap.outputs import REPORT_SUFFIX, output_paths

    folder, stem = _take_files(path)
    files = output_paths(folder, stem, [TRACKS, FAPS, FAP_FILE, HEAD, WAV])
    report_path = folder / f"{stem}{REPORT_SUFFIX}"
    tracks_path = files[TRACKS]
    if not tracks_path.is_file():
        raise LoadError(
            f"{tracks_path} not found: no processed take {folder / stem}; run facecap process "
            f"(with the tracks format) or pass the output folder"
        )
    paths = {TRACKS: tracks_path}
    report: dict[str, Any] = {}
    if report_path.is_file():
        report = _read_report(report_path)
        paths["report"] = report_path
    else:
        warnings.warn(
            f"{report_path} not found: the take's outputs may be incomplete (processing did "
            f"not finish); run facecap process again",
            FacecapWarning,
            stacklevel=2,
        )
    points = _read_tracks(tracks_path)
    f = len(points["frame"])
    if files[FAPS].is_file():
        numbers, fap_names, faps = _read_faps_csv(files[FAPS], points["frame"], tracks_path)
        rounded = False
        paths[FAPS] = files[FAPS]
    elif files[FAP_FILE].is_file():
        numbers, fap_names, faps = _faps_from_fap_file(files[FAP_FILE], points["time_s"], report)
        rounded = True
        paths[FAP_FILE] = files[FAP_FILE]
    else:
        numbers, fap_names, faps, rounded = (), (), np.empty((f, 0)), False
    if files[HEAD].is_file():
        pose = _read_head(files[HEAD], points["frame"], tracks_path)
        paths[HEAD] = files[HEAD]
    else:
        pose = _no_pose(f)
    if files[WAV].is_file():
        paths[WAV] = files[WAV]
    return Take(
        stem=stem,
        folder=folder,
        names=points["names"],
        frame=points["frame"],
        time_s=points["time_s"],
        image_px=points["image_px"],
        neutral_px=points["neutral_px"],
        head_mm=points["head_mm"],
        camera_mm=points["camera_mm"],
        tracked=points["tracked"],
        sigma_px=points["sigma_px"],
        sigma_mm=points["sigma_mm"],
        fap_numbers=numbers,
        fap_names=fap_names,
        faps=faps,
        faps_rounded=rounded,
        report=report,
        paths=paths,
        **pose,
    )


def _read_report(path: Path) -> dict[str, Any]:
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise LoadError(f"cannot read {path} ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LoadError(f"{path} is not valid JSON ({e}); process the take again") from None
    if not isinstance(report, dict):
        raise LoadError(f"{path} is not a facecap report (not a JSON object)")
    return report


# --- the files ----------------------------------------------------------------------------------


def _read_tracks(path: Path) -> dict[str, Any]:
    """``X.tracks.csv`` as (F, n, …) arrays: one row per marker per frame, in any order."""
    table = Csv.read(path, text=("point", "status"))
    cols = table.columns
    if cols not in (TRACKS_COLUMNS, OLD_TRACKS_COLUMNS):
        raise LoadError(
            f"{path}: header {','.join(cols)!r} is not a tracks file's "
            f"({','.join(TRACKS_COLUMNS)}, or its first 8 columns)"
        )
    names = table.first_words("point", key="frame")
    point = table.words("point", names)
    status = table.words("status", STATUS_WORDS)
    frame_rows = table.integers("frame")
    step = np.diff(frame_rows)
    if (step >= 0).all():  # facecap writes frames in order: no sort
        first = np.concatenate([[True], step > 0])
        frames, row = frame_rows[first], np.cumsum(first) - 1
    else:
        frames, row = np.unique(frame_rows, return_inverse=True)
    f, n = len(frames), len(names)
    cell = row * n + point
    counts = np.bincount(cell, minlength=f * n)
    if (counts != 1).any():
        k = int(np.flatnonzero(counts != 1)[0])
        what = "twice" if counts[k] > 1 else "not at all"
        raise LoadError(
            f"{path}: frame {frames[k // n]} has marker {names[k % n]} {what} (a tracks file "
            f"has one row per marker per frame); process the take again"
        )
    # Rows in (frame, marker) order; facecap writes them so.
    order = slice(None) if (np.diff(cell) > 0).all() else np.argsort(cell)

    def grid(*keys: str) -> np.ndarray:
        out = np.empty((f * n, len(keys)))
        for j, key in enumerate(keys):
            out[:, j] = table.numbers[key][order] if key in table.numbers else np.nan
        return out.reshape(f, n, len(keys))

    time_rows = table.numbers["time"]
    if np.isnan(time_rows).any():
        r = int(np.flatnonzero(np.isnan(time_rows))[0])
        raise LoadError(f"{path}, line {r + 2}: time is empty; process the take again")
    time_s = np.empty(f)
    time_s[row] = time_rows
    bad = np.flatnonzero(time_s[row] != time_rows)
    if len(bad):
        raise LoadError(
            f"{path}, line {int(bad[0]) + 2}: frame {frame_rows[bad[0]]} has two times "
            f"({time_s[row[bad[0]]]:.6f} and {time_rows[bad[0]]:.6f}); process the take again"
        )
    return {
        "names": names,
        "frame": frames,
        "time_s": time_s,
        "image_px": grid("x", "y"),
        "neutral_px": grid("rx", "ry"),
        "head_mm": grid("hx", "hy", "hz"),
        "camera_mm": grid("cx", "cy", "cz"),
        "tracked": (status[order] == STATUS_WORDS.index("tracked")).reshape(f, n),
        "sigma_px": grid("sigma_px")[..., 0],
        "sigma_mm": grid("sigma_mm")[..., 0],
    }


def _same_frames(path: Path, frame: np.ndarray, frames: np.ndarray, tracks: Path) -> None:
    if not np.array_equal(frame, frames):
        raise LoadError(
            f"{path} has {len(frame)} frames ({frame[0] if len(frame) else '-'}…), {tracks.name} "
            f"{len(frames)} ({frames[0] if len(frames) else '-'}…): they are not of one run; "
            f"process the take again"
        )


def _read_faps_csv(
    path: Path, frames: np.ndarray, tracks: Path
) -> tuple[tuple[int, ...], tuple[str, ...], np.ndarray]:
    """``X.faps.csv``: numbers and names from its ``<number>_<name>`` header, (F, K) values."""
    table = Csv.read(path)
    cols = table.columns
    if cols[:2] != ["frame", "time"]:
        raise LoadError(
            f"{path}: header must start frame,time, not {','.join(cols[:2])}; process the take "
            f"again"
        )
    numbers, names = [], []
    for c in cols[2:]:
        number, _, name = c.partition("_")
        if not (number.isdigit() and name):
            raise LoadError(
                f"{path}: column {c!r} is not <number>_<name> (3_open_jaw); process the take again"
            )
        numbers.append(int(number))
        names.append(name)
    _same_frames(path, table.integers("frame"), frames, tracks)
    values = np.column_stack([table.numbers[c] for c in cols[2:]]) if cols[2:] else None
    order = np.argsort(numbers, kind="stable")
    return (
        tuple(numbers[i] for i in order),
        tuple(names[i] for i in order),
        np.empty((len(frames), 0)) if values is None else values[:, order],
    )


def _faps_from_fap_file(
    path: Path, time_s: np.ndarray, report: Mapping[str, Any]
) -> tuple[tuple[int, ...], tuple[str, ...], np.ndarray]:
    """The ``.fap`` file's integers at the file frame nearest each video frame (frame k is at
    k / fps from the first video frame), NaN in the runs the report says were held."""
    from facecap.fap import FAP_NAMES

    fap = _read_fap_file(path)
    held = fap.values.astype(np.float64)
    not_measured = (report.get("faps") or {}).get("not_measured") or {}
    numbers = [int(n) for n in fap.numbers]
    for key, runs in not_measured.items():
        if int(key) in numbers:
            for first, last in runs:
                held[first : last + 1, numbers.index(int(key))] = np.nan
    at = np.clip(np.round(time_s * fap.fps).astype(np.int64), 0, len(held) - 1)
    names = tuple(FAP_NAMES.get(n, f"fap{n}") for n in numbers)
    return tuple(numbers), names, held[at]


def _read_fap_file(path: Path) -> FapFile:
    from facecap.process.fapfile import FapFileError, read_fap

    try:
        return read_fap(path)
    except FapFileError as e:
        raise LoadError(f"{e}; process the take again") from None


def _no_pose(f: int) -> dict[str, np.ndarray]:
    nan = np.full(f, np.nan)
    return {
        "ypr_deg": np.full((f, 3), np.nan),
        "shift_mm": np.full((f, 3), np.nan),
        "pose_quality": np.full(f, "", dtype="<U9"),
        "pose_reproj_px": nan,
        "pose_se_deg": nan.copy(),
        "pose_se_mm": nan.copy(),
    }


def _read_head(path: Path, frames: np.ndarray, tracks: Path) -> dict[str, np.ndarray]:
    """``X.head.csv``: yaw, pitch, roll, tx, ty, tz, and the pose's quality when written."""
    table = Csv.read(path, text=("quality",))
    cols = table.columns
    if cols not in (HEAD_COLUMNS, HEAD_COLUMNS + HEAD_QUALITY):
        raise LoadError(
            f"{path}: header {','.join(cols)!r} is not a head pose file's "
            f"({','.join(HEAD_COLUMNS + HEAD_QUALITY)}, the last four optional)"
        )
    _same_frames(path, table.integers("frame"), frames, tracks)
    out = _no_pose(len(frames))
    out["ypr_deg"] = np.column_stack([table.numbers[c] for c in ("yaw", "pitch", "roll")])
    out["shift_mm"] = np.column_stack([table.numbers[c] for c in ("tx", "ty", "tz")])
    if "quality" in cols:
        out["pose_quality"] = np.array(POSE_WORDS)[table.words("quality", POSE_WORDS)]
        out["pose_reproj_px"] = table.numbers["reproj_px"]
        out["pose_se_deg"] = table.numbers["pose_se_deg"]
        out["pose_se_mm"] = table.numbers["pose_se_mm"]
    return out
