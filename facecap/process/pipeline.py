"""``facecap process``: a session file in, point tracks (and, as stages land, FAPs) out.

Streams the session frame by frame (an hour-long take never loads into memory): finds the neutral
frame (the first where the whole layout is identified with the face still, or the one asked
for), then tracks every marker from there on, writing ``OUT/X.tracks.csv`` as it goes. Outputs are
written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facecap import __version__
from facecap.errors import FacecapError, ParameterError
from facecap.layout import Layout, load_layout
from facecap.process.detect import (
    Detections,
    DetectParams,
    Method,
    estimate_reflection_offset,
    find_markers,
)
from facecap.process.export import TracksWriter
from facecap.process.identify import IdentifyError, describe_mismatch, draw_found, identify
from facecap.process.track import SeedTracker, Tracker, TrackParams
from facecap.session import Frame, open_session


@dataclass(frozen=True)
class NeutralParams:
    """How the neutral (initialization) frame is chosen.

    Attributes
    ----------
    frame : int or None
        Use this frame index.
    time_s : float or None
        Or the first frame at/after this time (s since the first video frame).
    still_px : float
        Otherwise: the first frame where the whole layout is found and no marker moves more
        than this between it and each of the next `still_frames` frames.
    still_frames : int
    search_s : float
        Give up looking after this many seconds of video.
    """

    frame: int | None = None
    time_s: float | None = None
    still_px: float = 1.0
    still_frames: int = 3
    search_s: float = 20.0

    def __post_init__(self) -> None:
        if self.frame is not None and self.frame < 0:
            raise ParameterError(f"neutral.frame = {self.frame} must be ≥ 0")
        if self.time_s is not None and self.time_s < 0:
            raise ParameterError(f"neutral.time_s = {self.time_s} must be ≥ 0")
        if not 0 < self.still_px <= 20:
            raise ParameterError(f"neutral.still_px = {self.still_px} must be in (0, 20]")
        if not 1 <= self.still_frames <= 100:
            raise ParameterError(f"neutral.still_frames = {self.still_frames} must be 1-100")


@dataclass(frozen=True)
class ProcessParams:
    detect: DetectParams = field(default_factory=DetectParams)
    track: TrackParams = field(default_factory=TrackParams)
    neutral: NeutralParams = field(default_factory=NeutralParams)
    layout_path: str | None = None
    image_topic: str | None = None


@dataclass(frozen=True)
class ProcessResult:
    tracks_path: Path
    report_path: Path
    frames: int
    neutral_frame: int
    tracked_share: float
    seconds: float
    report: dict[str, Any]


@dataclass
class _Neutral:
    frame: Frame
    xy: np.ndarray  # (n, 2) in layout order
    peak: np.ndarray
    diameter: np.ndarray
    reflection: tuple[float, float] | None


def _identify_frame(frame: Frame, layout: Layout, p: ProcessParams) -> tuple[Detections, Any]:
    det = find_markers(frame.image, p.detect)
    return det, identify(det.xy, layout)


def find_neutral(
    frames: Iterator[Frame], layout: Layout, p: ProcessParams, path: Path, out_dir: Path
) -> tuple[_Neutral, list[Frame], int]:
    """Consume `frames` up to the neutral frame and the frames needed to confirm it.

    Returns the neutral frame's identification, the frames after it already read (to be
    tracked next) and the first video frame's time (ns). Raises IdentifyError naming what was
    found vs expected, the frame, and a PNG.
    """
    n = p.neutral
    buffered: list[tuple[Frame, np.ndarray, np.ndarray, np.ndarray, Any]] = []
    best: tuple[int, Frame, Detections, Any] | None = None
    looked = 0
    t0: int | None = None
    for frame in frames:
        t0 = frame.time_ns if t0 is None else t0
        t = (frame.time_ns - t0) / 1e9
        if n.frame is not None and frame.index < n.frame:
            continue
        if n.time_s is not None and t < n.time_s:
            continue
        if t > (n.time_s or 0.0) + n.search_s and n.frame is None:
            break
        det, ident = _identify_frame(frame, layout, p)
        looked += 1
        if best is None or ident.found > best[0]:
            best = (ident.found, frame, det, ident)
        if not ident.complete:
            buffered.clear()
            if n.frame is not None:
                break
            continue
        xy = det.xy[ident.index]
        refl = p.detect.reflection_offset_px or estimate_reflection_offset(frame.image, det.xy)
        if buffered and np.max(np.hypot(*(xy - buffered[0][1]).T)) > n.still_px:
            buffered.clear()
        diameter = 2.0 * np.sqrt(det.area_px[ident.index] / np.pi)
        buffered.append((frame, xy, det.peak[ident.index], diameter, refl))
        if n.frame is not None or n.time_s is not None or len(buffered) > n.still_frames:
            return _Neutral(*buffered[0]), [b[0] for b in buffered[1:]], int(t0)
    if best is None:
        raise IdentifyError(f"{path}: no video frames to initialize from")
    _found, frame, det, ident = best
    png = out_dir / f"{path.stem}.identify.png"
    draw_found(frame.image, det.xy, ident, layout, str(png))
    what = "still and complete" if ident.complete else "complete"
    raise IdentifyError(
        f"{path}: no {what} layout in {looked} frame(s) searched; best was frame "
        f"{frame.index}: {describe_mismatch(ident, layout, len(det))} (expected "
        f"{len(layout)}); see {png}; tune --set detect.threshold or give --neutral-frame"
    )


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def process_session(
    path: str | Path, out_dir: str | Path, params: ProcessParams | None = None
) -> ProcessResult:
    """Track the markers of session `path` and write ``OUT/X.tracks.csv`` and ``X.report.json``.

    Raises
    ------
    SessionError : the session cannot be read.
    IdentifyError : the layout is not found (the message names the frame and a PNG).
    ParameterError : bad parameters.
    """
    p = params or ProcessParams()
    path, out = Path(path), Path(out_dir)
    if not out.is_dir():
        try:
            out.mkdir(parents=True)
        except OSError as e:
            raise FacecapError(f"cannot create output folder {out}: {e.strerror}") from None
    layout = load_layout(p.layout_path)
    started = time.perf_counter()
    tracks = out / f"{path.stem}.tracks.csv"
    report_path = out / f"{path.stem}.report.json"
    tmp = tracks.with_name(tracks.name + ".part")
    with open_session(path, image_topic=p.image_topic) as session:
        frames = session.frames()
        neutral, pending, t0 = find_neutral(frames, layout, p, path, out)
        t_init = time.perf_counter() - started
        tracker: Tracker | SeedTracker = (
            SeedTracker(neutral.xy, p.detect)
            if p.detect.method is Method.SEED
            else Tracker(
                layout,
                neutral.xy,
                neutral.peak,
                neutral.diameter,
                p.detect,
                p.track,
                neutral.reflection,
            )
        )
        writer = TracksWriter(tmp, layout.names)
        n = len(layout)
        found_count = np.zeros(n, dtype=np.int64)
        nan2 = np.full((n, 2), np.nan)
        bad_frames: list[str] = []
        try:
            writer.add(
                neutral.frame.index,
                (neutral.frame.time_ns - t0) / 1e9,
                neutral.xy,
                nan2,
                np.ones(n, dtype=bool),
            )
            found_count += 1
            frames_done = 1

            def rest() -> Iterator[Frame]:
                yield from pending
                yield from frames

            for frame in rest():
                if frame.image.shape != neutral.frame.image.shape:
                    bad_frames.append(f"frame {frame.index}: size {frame.image.shape}")
                    continue
                xy, found = tracker.step(frame.image)
                writer.add(frame.index, (frame.time_ns - t0) / 1e9, xy, nan2, found)
                found_count += found
                frames_done += 1
        finally:
            writer.close()
        os.replace(tmp, tracks)
    seconds = time.perf_counter() - started
    share = found_count / max(frames_done, 1)
    report: dict[str, Any] = {
        "software_version": __version__,
        "input": {"path": str(path), "sha256": _file_hash(path)},
        "parameters": _params_dict(p),
        "layout": layout.name,
        "neutral_frame": neutral.frame.index,
        "reflection_offset_px": neutral.reflection,
        "frames": frames_done,
        "skipped_frames": bad_frames,
        "tracked_share": {name: float(s) for name, s in zip(layout.names, share, strict=True)},
        "tracked_share_all": float(share.mean()),
        "rescans": tracker.rescans,
        "timings_s": {
            "initialize": t_init,
            "total": seconds,
            "fps": frames_done / max(seconds, 1e-9),
        },
    }
    tmp_r = report_path.with_name(report_path.name + ".part")
    tmp_r.write_text(json.dumps(report, indent=2), encoding="utf-8")
    os.replace(tmp_r, report_path)
    return ProcessResult(
        tracks, report_path, frames_done, neutral.frame.index, float(share.mean()), seconds, report
    )


def _params_dict(p: ProcessParams) -> dict[str, Any]:
    def conv(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v.value if hasattr(v, "value") and not isinstance(v, (int, float)) else v

    return conv(asdict(p))
