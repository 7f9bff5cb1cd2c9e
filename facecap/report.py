"""``facecap report``: plots and an overlay video of a processed take, for a person to look at.

Library API (what ``facecap report`` and ``facecap demo`` call)::

    from facecap.report import write_report
    paths = write_report(out_dir, stem, session_path=None, video=True)  # -> list[Path]

reads ``OUT/X.report.json``, ``X.fap``, ``X.wav``, ``X.head.csv`` and ``X.tracks.csv`` (and the
session the report names, or `session_path`, for the video) and writes, each under a temporary
name renamed when complete:

- ``OUT/X.faps.png`` — FAP curves over the audio waveform, a panel per face region;
- ``OUT/X.tracking.png`` — tracked share per marker, and markers lost per frame;
- ``OUT/X.head.png`` — head pose over time (when the take has ``X.head.csv``);
- ``OUT/X.overlay.mp4`` — the session's video (every tracked frame, one video frame per
  tracked frame, shown at twice the size of frames narrower than 800 px) with a circle and the
  name of every marker; a lost marker is an orange circle with a cross at its last tracked
  position. Where OpenCV cannot write MP4 (``mp4v``) it writes ``X.overlay.avi`` (MJPG) and
  warns; ``video=False`` skips it.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile

from facecap.errors import FacecapError, FacecapWarning
from facecap.fap import FAP_NAMES
from facecap.plot import PALETTE, Band, Series, bar_chart, line_chart, save_png, stack
from facecap.process.export import read_tracks
from facecap.process.fapfile import FapFile, read_fap
from facecap.process.results import hold_last
from facecap.session import open_session

__all__ = [
    "FAP_PANELS",
    "ReportError",
    "TakeOutputs",
    "find_takes",
    "load_outputs",
    "write_overlay_video",
    "write_report",
]

#: The FAP figure's panels: a title and the FAPs drawn in it (those the take has).
FAP_PANELS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("Jaw and mid-lips", (3, 4, 5, 15)),
    ("Lip corners", (6, 7, 12, 13)),
    ("Eyebrows", (31, 32, 33, 34, 35, 36)),
    ("Cheeks and nose", (39, 40, 41, 42, 63, 64)),
)
CHART_WIDTH = 1400
#: Video overlay colours (BGR): tracked green, lost orange, as in results.mcap.
TRACKED_BGR = (77, 230, 51)
LOST_BGR = (0, 115, 255)
RING_PX = 7.0  # ring radius round a marker, source pixels
SMALL_FRAME_PX = 800  # frames narrower than this are shown at twice the size


class ReportError(FacecapError):
    """A take's outputs are missing or unreadable; the message names the file."""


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
    head : dict of (F,) float arrays or None
        ``X.head.csv``'s columns.
    wav_path : Path or None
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


def load_outputs(out_dir: str | Path, stem: str) -> TakeOutputs:
    """Load take `stem`'s outputs from `out_dir`.

    Raises
    ------
    ReportError : ``X.report.json`` or ``X.tracks.csv`` is missing or unreadable.
    FapFileError : ``X.fap`` is broken.
    """
    out = Path(out_dir)
    report_path = out / f"{stem}.report.json"
    try:
        report = json.loads(report_path.read_text("utf-8"))
    except FileNotFoundError:
        raise ReportError(
            f"{report_path} not found; run `facecap process` on the take first"
        ) from None
    except (OSError, json.JSONDecodeError) as e:
        raise ReportError(f"cannot read {report_path}: {e}") from None
    tracks_path = out / f"{stem}.tracks.csv"
    try:
        t = read_tracks(tracks_path)
    except FileNotFoundError:
        raise ReportError(f"{tracks_path} not found; run `facecap process` again") from None
    except (OSError, KeyError, ValueError) as e:
        raise ReportError(f"cannot read {tracks_path}: {e}") from None
    names = tuple(report.get("tracked_share") or dict.fromkeys(t["point"]))
    n = len(names)
    if n == 0 or len(t["frame"]) % n or list(t["point"][:n]) != list(names):
        raise ReportError(f"{tracks_path} does not list the report's {n} markers frame by frame")
    fap_path, head_path, wav_path = (out / f"{stem}.{ext}" for ext in ("fap", "head.csv", "wav"))
    head = None
    if head_path.exists():
        rows = np.genfromtxt(head_path, delimiter=",", names=True, ndmin=1)
        head = {k: np.asarray(rows[k], dtype=np.float64) for k in rows.dtype.names or ()}
    return TakeOutputs(
        out_dir=out,
        stem=stem,
        report=report,
        names=names,
        frame=t["frame"].reshape(-1, n)[:, 0],
        time_s=t["time"].reshape(-1, n)[:, 0],
        xy_px=np.stack([t["x"], t["y"]], axis=1).reshape(-1, n, 2),
        found=(t["status"] == "tracked").reshape(-1, n),
        fap=read_fap(fap_path) if fap_path.exists() else None,
        head=head,
        wav_path=wav_path if wav_path.exists() else None,
    )


def audio_envelope(wav_path: Path, columns: int, block: int = 1 << 18) -> Band | None:
    """The WAV's min/max per column (channels mixed), streamed; None if it has no samples."""
    info = soundfile.info(str(wav_path))
    total = int(info.frames)
    if total == 0:
        return None
    columns = min(columns, total)
    lo, hi = np.full(columns, np.inf), np.full(columns, -np.inf)
    start = 0
    for chunk in soundfile.blocks(str(wav_path), blocksize=block, dtype="float32", always_2d=True):
        mono = chunk.mean(axis=1)
        first = start * columns // total
        last = (start + len(mono) - 1) * columns // total
        bins = np.arange(first, last + 1)
        edges = np.maximum(-(-bins * total // columns) - start, 0)
        lo[first : last + 1] = np.minimum(lo[first : last + 1], np.minimum.reduceat(mono, edges))
        hi[first : last + 1] = np.maximum(hi[first : last + 1], np.maximum.reduceat(mono, edges))
        start += len(mono)
    x = (np.arange(columns) + 0.5) * total / columns / info.samplerate
    return Band(x, lo, hi, "audio")


def _over_time(
    series: list[Series], title: str, ylabel: str, height: int = 260, **options: Any
) -> np.ndarray:
    """A line chart against the take's time, as wide as every chart of the report."""
    return line_chart(
        series,
        title=title,
        xlabel="time since the first video frame (s)",
        ylabel=ylabel,
        size=(CHART_WIDTH, height),
        **options,
    )


def fap_figure(t: TakeOutputs) -> np.ndarray | None:
    """FAP curves (FAPU) over the audio waveform, one panel per face region; None if no FAPs."""
    if t.fap is None or not len(t.fap.values):
        return None
    times = np.arange(len(t.fap.values)) / t.fap.fps
    band = audio_envelope(t.wav_path, CHART_WIDTH) if t.wav_path is not None else None
    xlim = (0.0, max(float(times[-1]), band.x[-1] if band is not None else 0.0, 1e-3))
    numbers = t.fap.numbers.tolist()
    panels = []
    for title, wanted in FAP_PANELS:
        cols = [numbers.index(n) for n in wanted if n in numbers]
        if not cols:
            continue
        series = [
            Series(times, t.fap.values[:, c].astype(np.float64), FAP_NAMES[numbers[c]])
            for c in cols
        ]
        panels.append(
            _over_time(
                series,
                f"{t.stem}: {title} (FAPs over the audio waveform)",
                "FAPU",
                xlim=xlim,
                band=band,
            )
        )
    return stack(panels) if panels else None


def tracking_figure(t: TakeOutputs) -> np.ndarray:
    """Tracked share per marker (bars) and markers lost per frame (a line)."""
    share = t.found.mean(axis=0)
    colors = [PALETTE[2] if s >= 0.99 else PALETTE[4] if s >= 0.9 else PALETTE[1] for s in share]
    bars = bar_chart(
        list(t.names),
        share,
        title=f"{t.stem}: share of frames each marker is tracked ({100 * share.mean():.2f} % "
        f"overall, {len(t.frame)} frames)",
        xlabel="tracked share (green: 99 % or more, orange: 90 % or more, red: less)",
        width=CHART_WIDTH,
        colors=colors,
    )
    lost = (~t.found).sum(axis=1).astype(np.float64)
    line = _over_time(
        [Series(t.time_s, lost, "markers lost")],
        f"{t.stem}: markers lost per frame",
        "markers",
        220,
        ylim=(0.0, max(float(lost.max()), 1.0) * 1.1),
    )
    return stack([bars, line])


def head_figure(t: TakeOutputs) -> np.ndarray | None:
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
    return stack([rotation, translation])


def _session_path(t: TakeOutputs, given: str | Path | None) -> Path:
    if given is not None:
        return Path(given)
    recorded = Path(t.report.get("input", {}).get("path", ""))
    for candidate in (recorded, t.out_dir / recorded.name, t.out_dir.parent / recorded.name):
        if recorded.name and candidate.is_file():
            return candidate
    raise ReportError(
        f"the session of {t.out_dir / t.stem}.report.json ({recorded}) is not found; pass "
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
    t: TakeOutputs, session_path: str | Path | None = None, *, scale: int | None = None
) -> Path:
    """Write ``X.overlay.mp4`` (or ``.avi``): every tracked frame with the markers drawn on it.

    Parameters
    ----------
    t : the take's outputs.
    session_path : the session; default: the one ``X.report.json`` names (or a file of that
        name in the output folder or beside it).
    scale : enlargement; default 2 for frames narrower than 800 px, else 1.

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
            if writer is None or written != len(t.frame):
                raise ReportError(
                    f"{path} has {written} of the {len(t.frame)} frames {t.stem}.tracks.csv "
                    "lists; is it the session this take was processed from? (--session)"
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
    out_dir: str | Path, stem: str, *, session_path: str | Path | None = None, video: bool = True
) -> list[Path]:
    """Write the plots (and the overlay video) of take `stem` processed into `out_dir`.

    Parameters
    ----------
    out_dir : the folder ``facecap process`` wrote into.
    stem : the take's name (``X`` of ``X.report.json``).
    session_path : the session, for the video; default: the one the report names.
    video : also write the overlay video.

    Returns
    -------
    The files written: ``X.faps.png`` (when the take has FAPs), ``X.tracking.png``,
    ``X.head.png`` (when it has ``X.head.csv``), ``X.overlay.mp4`` (or ``.avi``).

    Raises
    ------
    ReportError : outputs missing or unreadable, the session not found (for the video).
    SessionError, FapFileError, ExportError : unreadable inputs, unwritable outputs.
    """
    t = load_outputs(out_dir, stem)
    written = []
    for suffix, figure in (
        ("faps", fap_figure(t)),
        ("tracking", tracking_figure(t)),
        ("head", head_figure(t)),
    ):
        if figure is not None:
            written.append(save_png(t.out_dir / f"{stem}.{suffix}.png", figure))
    if video:
        written.append(write_overlay_video(t, session_path))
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
        reports = sorted(p.rglob("*.report.json"))  # batch outputs mirror the input folders
        takes = [(r.parent, r.name[: -len(".report.json")]) for r in reports]
        if not takes:
            raise ReportError(f"no *.report.json in {p}; run `facecap process -o {p}` first")
        return takes
    if p.name.endswith(".report.json"):
        if not p.is_file():
            raise ReportError(f"{p} not found; run `facecap process` on the take first")
        return [(p.parent, p.name[: -len(".report.json")])]
    if (p.parent / f"{p.name}.report.json").is_file():
        return [(p.parent, p.name)]
    raise ReportError(
        f"{p} is neither an output folder, a .report.json nor a take's stem in one (e.g. OUT/take1)"
    )
