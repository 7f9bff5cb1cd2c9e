"""``facecap report``: plots and an overlay video of a processed take, for a person to look at.

Library API (what ``facecap report`` and ``facecap demo`` call)::

    from facecap.report import write_report
    paths = write_report(out_dir, stem, session_path=None, video=True)  # -> list[Path]
    write_report(out_dir, stem, video=False, formats=(PlotFormat.PDF,))  # plots for a paper

reads the take with `facecap.load` (``OUT/X.report.json``, ``X.tracks.csv``, ``X.faps.csv`` or,
from older versions, ``X.fap``, ``X.head.csv``, ``X.wav``) and, for the video, the session the
report names (or `session_path`), and writes, each under a temporary name renamed when complete:

- ``OUT/X.faps.png`` — FAP curves over the audio waveform, a row per face region: in FAPU
  (head rotation in AU) on the left, in mm (degrees) on the right; gaps where not measured;
- ``OUT/X.tracking.png`` — tracked share per marker, and markers lost per frame;
- ``OUT/X.head.png`` — head pose over time (when the take has ``X.head.csv``);
- the same charts as ``.svg`` or ``.pdf`` with ``formats=`` (matplotlib: ``facecap[plots]``);
- ``OUT/X.overlay.mp4`` — the session's video (every tracked frame, one video frame per
  tracked frame, shown at twice the size of frames narrower than 800 px) with a circle and the
  name of every marker; a lost marker is an orange circle with a cross at its last tracked
  position. Where OpenCV cannot write MP4 (``mp4v``) it writes ``X.overlay.avi`` (MJPG) and
  warns; ``video=False`` skips it.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile

from facecap.errors import FacecapError, FacecapWarning, ParameterError
from facecap.fap import AU_RAD, FAP_NAMES, FAP_TABLE, HEAD_FAPS, FapuProfile
from facecap.load import FAP_FILE, FAPS, HEAD, TRACKS, WAV, LoadError, Take, load
from facecap.outputs import REPORT_SUFFIX, output_paths
from facecap.plot import (
    PALETTE,
    Band,
    BarChart,
    Figure,
    LineChart,
    PlotFormat,
    Series,
    draw,
    require,
    save_figure,
)
from facecap.process.fapfile import FapFile
from facecap.process.results import hold_last
from facecap.session import open_session

__all__ = [
    "FAP_PANELS",
    "FapCurves",
    "ReportError",
    "TakeOutputs",
    "fap_charts",
    "fap_figure",
    "fap_physical",
    "find_takes",
    "head_charts",
    "head_figure",
    "load_outputs",
    "tracking_charts",
    "tracking_figure",
    "write_overlay_video",
    "write_report",
]

#: The FAP figure's panels: a title and the FAPs drawn in it (those the take has).
FAP_PANELS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("Jaw and mid-lips", (3, 4, 5, 15)),
    ("Lip corners", (6, 7, 12, 13)),
    ("Eyebrows", (31, 32, 33, 34, 35, 36)),
    ("Cheeks and nose", (39, 40, 41, 42, 63, 64)),
    ("Head rotation", (48, 49, 50)),
)
CHART_WIDTH = 1400
#: Each of the FAP figure's two columns (FAPU, mm), px.
FAP_COLUMN_WIDTH = 1000
#: Video overlay colours (BGR): tracked green, lost orange, as in results.mcap.
TRACKED_BGR = (77, 230, 51)
LOST_BGR = (0, 115, 255)
RING_PX = 7.0  # ring radius round a marker, source pixels
SMALL_FRAME_PX = 800  # frames narrower than this are shown at twice the size


class ReportError(FacecapError):
    """A take's outputs are missing or unreadable; the message names the file."""


@dataclass(frozen=True)
class FapCurves:
    """A take's FAPs over time, as plotted.

    Attributes
    ----------
    path : Path
        The file read: ``X.faps.csv``, or ``X.fap`` for outputs of versions without it.
    numbers : (K,) int
        FAP numbers, ascending.
    time_s : (R,) float
        Seconds since the first video frame of each tracked video frame, and of a row put
        between two tracked frames where frames are missing (dropped, or not tracked).
    values : (R, K) float64
        FAPU (48-50: AU); NaN where not measured (a marker lost or hidden) and in the rows
        put where frames are missing, so that a line is broken there.
    rounded : bool
        The values are the ``.fap`` file's integers (at the ``.fap`` frame nearest each video
        frame: `facecap.load.Take.faps_rounded`).
    """

    path: Path
    numbers: np.ndarray
    time_s: np.ndarray
    values: np.ndarray
    rounded: bool


@dataclass(frozen=True)
class TakeOutputs:
    """What ``facecap process`` wrote for one take, loaded.

    Attributes
    ----------
    out_dir : Path
    stem : str
    report : dict
        ``X.report.json``.
    names : tuple of str
        Marker names, layout order.
    frame : (F,) int
        Session frame index of each tracked frame.
    time_s : (F,) float
        Seconds since the first video frame.
    xy_px : (F, n, 2) float
        Image positions (pixel centres at integers), NaN where lost.
    found : (F, n) bool
    fap : FapFile or None
        ``X.fap`` as written (`facecap.load.Take.fap_file`).
    head : dict of (F,) float arrays or None
        ``X.head.csv``'s numeric columns (``reproj_px``, ``pose_se_deg``, ``pose_se_mm`` NaN
        where the file has none).
    wav_path : Path or None
    faps : FapCurves or None
        ``X.faps.csv``'s values, else ``X.fap``'s (held frames blanked); None without FAPs.

    Read by `facecap.load.load`; `names` and the marker columns in the report's (the layout's)
    order.
    """

    out_dir: Path
    stem: str
    report: dict[str, Any]
    names: tuple[str, ...]
    frame: np.ndarray
    time_s: np.ndarray
    xy_px: np.ndarray
    found: np.ndarray
    fap: FapFile | None
    head: dict[str, np.ndarray] | None
    wav_path: Path | None
    faps: FapCurves | None = None


def fap_physical(
    numbers: Sequence[int], values: np.ndarray, fapu_mm: dict[str, float]
) -> tuple[np.ndarray, list[str]]:
    """FAP values in physical units: a displacement FAP in mm (value × its FAPU, which is its
    neutral-face distance in `fapu_mm` / 1024), a head rotation FAP (48-50, AU = 1e-5 rad) in
    degrees.

    Parameters
    ----------
    numbers : K FAP numbers.
    values : (F, K) FAPU (AU for 48-50).
    fapu_mm : the report's ``fapu_mm`` (``es0_mm``, ``ens0_mm``, ``mns0_mm``, ``mw0_mm``,
        ``irisd0_mm``).

    Returns
    -------
    (F, K) float64 values and the K units, ``"mm"`` or ``"degrees"``.

    Raises
    ------
    ParameterError : `fapu_mm` is not a FAPU profile.
    KeyError : a number is not a FAP facecap writes.
    """
    profile = FapuProfile.from_dict(fapu_mm)
    units = {f.number: f.unit for f in FAP_TABLE}
    head = {n for n, _ in HEAD_FAPS}
    scale = np.array(
        [math.degrees(AU_RAD) if n in head else profile.unit_mm(units[n]) for n in numbers]
    )
    out = np.asarray(values, dtype=np.float64) * scale
    return out, ["degrees" if n in head else "mm" for n in numbers]


def load_outputs(out_dir: str | Path, stem: str) -> TakeOutputs:
    """Load take `stem`'s outputs from `out_dir` (read by `facecap.load`).

    Raises
    ------
    ReportError : ``X.report.json`` or ``X.tracks.csv`` is missing, a file is unreadable or
        malformed, or the tracks are not of the report's markers (one line naming the file).
    """
    out = Path(out_dir)
    report_path = out / f"{stem}{REPORT_SUFFIX}"
    if not report_path.is_file():  # load would only warn: a report needs it
        raise ReportError(f"{report_path} not found; run `facecap process` on the take first")
    try:
        take = load(report_path)
        fap = take.fap_file
    except LoadError as e:
        raise ReportError(str(e)) from None
    names = tuple(take.report.get("tracked_share") or take.names)
    if set(names) != set(take.names):
        raise ReportError(
            f"{take.paths[TRACKS]} has markers {', '.join(take.names)}, the report "
            f"{', '.join(names)}; run `facecap process` again"
        )
    order = [take.names.index(name) for name in names]  # the layout's, as the report has them
    head = None
    if HEAD in take.paths:
        head = {"frame": take.frame.astype(np.float64), "time": take.time_s}
        head |= {k: take.ypr_deg[:, j] for j, k in enumerate(("yaw", "pitch", "roll"))}
        head |= {k: take.shift_mm[:, j] for j, k in enumerate(("tx", "ty", "tz"))}
        head |= {
            "reproj_px": take.pose_reproj_px,
            "pose_se_deg": take.pose_se_deg,
            "pose_se_mm": take.pose_se_mm,
        }
    return TakeOutputs(
        out_dir=out,
        stem=stem,
        report=take.report,
        names=names,
        frame=take.frame,
        time_s=take.time_s,
        xy_px=take.image_px[:, order],
        found=take.tracked[:, order],
        fap=fap,
        head=head,
        wav_path=take.paths.get(WAV),
        faps=_fap_curves(take),
    )


def _fap_curves(take: Take) -> FapCurves | None:
    """The take's FAPs as plotted: a NaN row between two frames that have frames missing
    between them (dropped, or not tracked), so that a line is broken there, not drawn across."""
    if FAPS in take.paths:
        path, rounded = take.paths[FAPS], False
    elif FAP_FILE in take.paths:
        path, rounded = take.paths[FAP_FILE], True
    else:
        return None
    after = np.flatnonzero(np.diff(take.frame) > 1) + 1  # rows after a jump in frame numbers
    time_s = np.insert(take.time_s, after, (take.time_s[after - 1] + take.time_s[after]) / 2)
    values = np.insert(take.faps, after, np.nan, axis=0)
    return FapCurves(path, np.array(take.fap_numbers, dtype=np.int64), time_s, values, rounded)


def audio_envelope(wav_path: Path, columns: int, block: int = 1 << 18) -> Band | None:
    """The WAV's min/max per column (channels mixed), streamed; None if it has no samples."""
    info = soundfile.info(os.fsencode(wav_path))
    total = int(info.frames)
    if total == 0:
        return None
    columns = min(columns, total)
    lo, hi = np.full(columns, np.inf), np.full(columns, -np.inf)
    start = 0
    for chunk in soundfile.blocks(
        os.fsencode(wav_path), blocksize=block, dtype="float32", always_2d=True
    ):
        mono = chunk.mean(axis=1)
        first = start * columns // total
        last = (start + len(mono) - 1) * columns // total
        bins = np.arange(first, last + 1)
        edges = np.maximum(-(-bins * total // columns) - start, 0)
        lo[first : last + 1] = np.minimum(lo[first : last + 1], np.minimum.reduceat(mono, edges))
        hi[first : last + 1] = np.maximum(hi[first : last + 1], np.maximum.reduceat(mono, edges))
        start += len(mono)
    x = (np.arange(columns) + 0.5) * total / columns / info.samplerate
    return Band(x, lo, hi, "audio", axis="audio (full scale)")


def _over_time(
    series: list[Series],
    title: str,
    ylabel: str,
    height: int = 260,
    width: int = CHART_WIDTH,
    **options: Any,
) -> LineChart:
    """A line chart against the take's time, as wide as every chart of the report."""
    return LineChart(
        tuple(series),
        title=title,
        xlabel="time since the first video frame (s)",
        ylabel=ylabel,
        size=(width, height),
        **options,
    )


def _fap_chart(
    stem: str,
    title: str,
    what: str,
    ylabel: str,
    time_s: np.ndarray,
    values: np.ndarray,
    names: list[str],
    xlim: tuple[float, float],
    band: Band | None,
) -> LineChart:
    """One panel of the FAP figure: `values` (F, k), a line per name."""
    return _over_time(
        [Series(time_s, v, n) for v, n in zip(values.T, names, strict=True)],
        f"{stem}: {title}, {what}",
        ylabel,
        width=FAP_COLUMN_WIDTH,
        xlim=xlim,
        band=band,
    )


def fap_charts(t: TakeOutputs) -> Figure | None:
    """FAP curves over the audio waveform, a row per face region (`FAP_PANELS`): FAPU (AU for
    head rotation) on the left, mm (degrees) on the right (when the report has ``fapu_mm``);
    gaps where not measured. None if the take has no FAPs."""
    c = t.faps
    if c is None or not len(c.values):
        return None
    band = audio_envelope(t.wav_path, FAP_COLUMN_WIDTH) if t.wav_path is not None else None
    end = np.nanmax(c.time_s) if np.isfinite(c.time_s).any() else 0.0
    xlim = (0.0, max(float(end), band.x[-1] if band is not None else 0.0, 1e-3))
    numbers = c.numbers.tolist()
    fapu_mm = t.report.get("fapu_mm")
    units = {f.number: f.unit.value for f in FAP_TABLE}
    faps_csv = output_paths(t.out_dir, t.stem, [FAPS])[FAPS].name
    source = f"{c.path.name}, rounded: no {faps_csv}" if c.rounded else c.path.name
    rows = []
    for title, wanted in FAP_PANELS:
        cols = [numbers.index(n) for n in wanted if n in numbers]
        if not cols:
            continue
        names = [FAP_NAMES[numbers[k]] for k in cols]
        kinds = sorted({units[numbers[k]] for k in cols if numbers[k] in units})
        fapu = f"FAPU ({', '.join(kinds)})" if kinds else "AU (1e-5 rad)"
        what = f"{fapu.split()[0]} ({source})"
        row = [
            _fap_chart(t.stem, title, what, fapu, c.time_s, c.values[:, cols], names, xlim, band)
        ]
        if fapu_mm:
            try:
                values, unit = fap_physical([numbers[k] for k in cols], c.values[:, cols], fapu_mm)
            except (ParameterError, TypeError) as e:
                raise ReportError(
                    f"{t.out_dir / (t.stem + REPORT_SUFFIX)}: fapu_mm is not a FAPU profile ({e})"
                ) from None
            row.append(
                _fap_chart(t.stem, title, unit[0], unit[0], c.time_s, values, names, xlim, band)
            )
        rows.append(tuple(row))
    return Figure(tuple(rows)) if rows else None


def fap_figure(t: TakeOutputs) -> np.ndarray | None:
    """`fap_charts` drawn (BGR image), as ``X.faps.png`` has it; None if no FAPs."""
    charts = fap_charts(t)
    return None if charts is None else draw(charts)


def tracking_charts(t: TakeOutputs) -> Figure:
    """Tracked share per marker (bars) and markers lost per frame (a line)."""
    share = t.found.mean(axis=0)
    colors = [PALETTE[2] if s >= 0.99 else PALETTE[4] if s >= 0.9 else PALETTE[1] for s in share]
    bars = BarChart(
        tuple(t.names),
        share,
        title=f"{t.stem}: share of frames each marker is tracked ({100 * share.mean():.2f} % "
        f"overall, {len(t.frame)} frames)",
        xlabel="tracked share (green: 99 % or more, orange: 90 % or more, red: less)",
        width=CHART_WIDTH,
        colors=tuple(colors),
    )
    lost = (~t.found).sum(axis=1).astype(np.float64)
    line = _over_time(
        [Series(t.time_s, lost, "markers lost")],
        f"{t.stem}: markers lost per frame",
        "markers",
        220,
        ylim=(0.0, max(float(lost.max()), 1.0) * 1.1),
    )
    return Figure(((bars,), (line,)))


def tracking_figure(t: TakeOutputs) -> np.ndarray:
    """`tracking_charts` drawn (BGR image), as ``X.tracking.png`` has it."""
    return draw(tracking_charts(t))


def head_charts(t: TakeOutputs) -> Figure | None:
    """Head yaw, pitch, roll (deg) and translation (mm) over time; None without X.head.csv."""
    if t.head is None or "time" not in t.head:
        return None
    time = t.head["time"]
    angles = [Series(time, t.head[k], k) for k in ("yaw", "pitch", "roll") if k in t.head]
    shifts = [Series(time, t.head[k], k) for k in ("tx", "ty", "tz") if k in t.head]
    rotation = _over_time(
        angles,
        f"{t.stem}: head rotation from the neutral frame (MPEG-4 signs: yaw + to the subject's "
        "left, pitch + down, roll + to the subject's right)",
        "degrees",
    )
    translation = _over_time(
        shifts, f"{t.stem}: head translation (camera axes: x right, y down, z away)", "mm"
    )
    return Figure(((rotation,), (translation,)))


def head_figure(t: TakeOutputs) -> np.ndarray | None:
    """`head_charts` drawn (BGR image), as ``X.head.png`` has it; None without X.head.csv."""
    charts = head_charts(t)
    return None if charts is None else draw(charts)


def _session_path(t: TakeOutputs, given: str | Path | None) -> Path:
    if given is not None:
        return Path(given)
    recorded = Path(t.report.get("input", {}).get("path", ""))
    for candidate in (recorded, t.out_dir / recorded.name, t.out_dir.parent / recorded.name):
        if recorded.name and candidate.is_file():
            return candidate
    raise ReportError(
        f"the session of {t.out_dir / (t.stem + REPORT_SUFFIX)} ({recorded}) is not found; pass "
        "--session PATH (or video=False)"
    )


def _open_writer(path: Path, fps: float, size: tuple[int, int]) -> tuple[Any, Path, Path]:
    """A cv2.VideoWriter on a temporary name: MP4 (mp4v), else AVI (MJPG) with a warning."""
    for fourcc, final in (("mp4v", path), ("MJPG", path.with_suffix(".avi"))):
        tmp = final.with_name(f".{final.stem}.{os.getpid()}.partial{final.suffix}")
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*fourcc), fps, size)
        if writer.isOpened():
            if final != path:
                warnings.warn(
                    f"this OpenCV build cannot write MP4 (mp4v); writing {final.name} (MJPG) "
                    "instead",
                    FacecapWarning,
                    stacklevel=3,
                )
            return writer, tmp, final
        writer.release()
        tmp.unlink(missing_ok=True)
    raise ReportError(
        f"this OpenCV build writes neither MP4 (mp4v) nor AVI (MJPG); no {path.name} "
        "(pass --no-video)"
    )


def _draw_overlay(
    image: np.ndarray,
    xy: np.ndarray,
    found: np.ndarray,
    names: tuple[str, ...],
    scale: int,
    caption: str,
) -> np.ndarray:
    """One video frame: gray → BGR, `scale`× larger, rings, names, crosses on lost markers."""
    gray = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
    big = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    out = cv2.cvtColor(big, cv2.COLOR_GRAY2BGR)
    # Pixel centres at integers in both images: x_big = (x + 0.5) * scale - 0.5.
    pos = (xy + 0.5) * scale - 0.5
    radius = RING_PX * scale
    for i, name in enumerate(names):
        x, y = pos[i]
        if not np.isfinite(x):
            continue
        colour = TRACKED_BGR if found[i] else LOST_BGR
        centre = (int(round(x * 16)), int(round(y * 16)))
        cv2.circle(out, centre, int(round(radius * 16)), colour, scale, cv2.LINE_AA, shift=4)
        if not found[i]:
            d = radius * 0.7
            for a, b in (((x - d, y - d), (x + d, y + d)), ((x - d, y + d), (x + d, y - d))):
                p0 = (int(round(a[0] * 16)), int(round(a[1] * 16)))
                p1 = (int(round(b[0] * 16)), int(round(b[1] * 16)))
                cv2.line(out, p0, p1, colour, scale, cv2.LINE_AA, shift=4)
        label = name if found[i] else f"{name} (lost)"
        org = (int(x + radius + 3), int(y + 4))
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.33, colour, 1, cv2.LINE_AA)
    cv2.putText(out, caption, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(
        out, caption, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
    )
    return out


def write_overlay_video(
    t: TakeOutputs,
    session_path: str | Path | None = None,
    *,
    scale: int | None = None,
    progress: Callable[[int, int | None], None] | None = None,
) -> Path:
    """Write ``X.overlay.mp4`` (or ``.avi``): every tracked frame with the markers drawn on it.

    Parameters
    ----------
    t : the take's outputs.
    session_path : the session; default: the one ``X.report.json`` names (or a file of that
        name in the output folder or beside it).
    scale : enlargement; default 2 for frames narrower than 800 px, else 1.
    progress : called as ``progress(frames_written, frames_total)`` after each frame.

    Raises
    ------
    ReportError : the session is not found, OpenCV cannot write video, or the session has
        fewer frames than the tracks.
    SessionError : the session cannot be read.
    """
    path = _session_path(t, session_path)
    held = hold_last(t.xy_px, t.found)
    wanted = {int(f): k for k, f in enumerate(t.frame.tolist())}
    written = 0
    with open_session(path, image_topic=t.report.get("parameters", {}).get("image_topic")) as s:
        fps = (s.meta.fps if s.meta is not None else 0.0) or (
            (len(t.time_s) - 1) / max(float(t.time_s[-1] - t.time_s[0]), 1e-9)
            if len(t.time_s) > 1
            else 30.0
        )
        writer = None
        tmp = final = None
        try:
            for frame in s.frames():
                k = wanted.get(frame.index)
                if k is None:
                    continue
                if writer is None:
                    height, width = frame.image.shape[:2]
                    zoom = scale or (2 if width < SMALL_FRAME_PX else 1)
                    size = (width * zoom, height * zoom)
                    writer, tmp, final = _open_writer(
                        t.out_dir / f"{t.stem}.overlay.mp4", fps, size
                    )
                caption = (
                    f"{t.stem}  frame {frame.index}  {t.time_s[k]:.3f} s  "
                    f"tracked {int(t.found[k].sum())}/{len(t.names)}"
                )
                writer.write(
                    _draw_overlay(frame.image, held[k], t.found[k], t.names, zoom, caption)
                )
                written += 1
                if progress is not None:
                    progress(written, len(t.frame))
            if writer is None or written != len(t.frame):
                tracks = output_paths(t.out_dir, t.stem, [TRACKS])[TRACKS].name
                raise ReportError(
                    f"{path} has {written} of the {len(t.frame)} frames {tracks} lists; is it "
                    "the session this take was processed from? (--session)"
                )
            writer.release()
            assert tmp is not None and final is not None
            os.replace(tmp, final)
            return final
        except BaseException:
            if writer is not None:
                writer.release()
            if tmp is not None:
                tmp.unlink(missing_ok=True)
            raise


def write_report(
    out_dir: str | Path,
    stem: str,
    *,
    session_path: str | Path | None = None,
    video: bool = True,
    formats: Sequence[PlotFormat] = (PlotFormat.PNG,),
    progress: Callable[[int, int | None], None] | None = None,
) -> list[Path]:
    """Write the plots (and the overlay video) of take `stem` processed into `out_dir`.

    Parameters
    ----------
    out_dir : the folder ``facecap process`` wrote into.
    stem : the take's name (``X`` of ``X.report.json``).
    session_path : the session, for the video; default: the one the report names.
    video : also write the overlay video.
    formats : the plots' formats, each plot written in each (SVG and PDF need matplotlib).
    progress : the overlay video's frames written, as ``progress(done, total)``.

    Returns
    -------
    The files written: ``X.faps.png`` (when the take has FAPs), ``X.tracking.png``,
    ``X.head.png`` (when it has ``X.head.csv``) — and ``.svg``, ``.pdf`` as `formats` asks,
    a plot's formats together — then ``X.overlay.mp4`` (or ``.avi``).

    Raises
    ------
    PlotError : SVG or PDF asked without matplotlib (before anything is written).
    ReportError : outputs missing or unreadable, the session not found (for the video).
    SessionError, FapFileError, ExportError : unreadable inputs, unwritable outputs.
    """
    for fmt in formats:
        require(fmt)
    t = load_outputs(out_dir, stem)
    written = []
    for suffix, figure in (
        ("faps", fap_charts(t)),
        ("tracking", tracking_charts(t)),
        ("head", head_charts(t)),
    ):
        if figure is not None:
            for fmt in dict.fromkeys(formats):
                path = t.out_dir / f"{stem}.{suffix}{fmt.suffix}"
                written.append(save_figure(path, figure, fmt))
    if video:
        written.append(write_overlay_video(t, session_path, progress=progress))
    return written


def find_takes(target: str | Path) -> list[tuple[Path, str]]:
    """The (output folder, stem) pairs `target` names: ``OUT/X.report.json``, ``OUT/X`` (a
    stem) or ``OUT`` (every report in it and its subfolders).

    Raises
    ------
    ReportError : nothing processed there.
    """
    p = Path(target)
    if p.is_dir():
        reports = sorted(p.rglob(f"*{REPORT_SUFFIX}"))  # batch outputs mirror the input folders
        takes = [(r.parent, r.name[: -len(REPORT_SUFFIX)]) for r in reports]
        if not takes:
            raise ReportError(f"no *{REPORT_SUFFIX} in {p}; run `facecap process -o {p}` first")
        return takes
    if p.name.endswith(REPORT_SUFFIX):
        if not p.is_file():
            raise ReportError(f"{p} not found; run `facecap process` on the take first")
        return [(p.parent, p.name[: -len(REPORT_SUFFIX)])]
    if (p.parent / f"{p.name}{REPORT_SUFFIX}").is_file():
        return [(p.parent, p.name)]
    raise ReportError(
        f"{p} is neither an output folder, a {REPORT_SUFFIX} nor a take's stem in one (e.g. "
        "OUT/take1)"
    )
