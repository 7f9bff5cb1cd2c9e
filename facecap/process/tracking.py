"""Tracking a whole session: the neutral frame found, then every marker tracked from it — on
to the end, and back to the first frame when the take did not start still and head-on.

Streams the session (the video never loads into memory; the frames before a late neutral frame
are read again a block at a time, backwards); the tracks of the whole take, about 0.5 KB a
frame, are kept for rectification.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facecap.errors import FacecapWarning, SessionError
from facecap.layout import Layout
from facecap.process.detect import (
    Detections,
    Method,
    estimate_reflection_offset,
    find_markers,
    nearest_others,
    refine,
)
from facecap.process.identify import (
    IdentifyError,
    describe_mismatch,
    draw_found,
    identify,
    identify_by_sort,
)
from facecap.process.spotmodel import Reflection, bias_at, centre_bias
from facecap.process.track import SeedTracker, Tracker
from facecap.session import IMAGE_TOPIC, Frame, open_session

if TYPE_CHECKING:
    from facecap.process.audio import AudioStream
    from facecap.process.pipeline import ProcessParams

#: Frames before a late neutral frame are read back this many seconds at a time.
BACKWARD_BLOCK_S = 10.0

#: The frame rates a session's metadata may give (fps); outside, the record is damaged.
FPS_RANGE = (1.0, 10_000.0)


@dataclass
class _Neutral:
    frame: Frame
    xy: np.ndarray  # (n, 2) in layout order
    peak: np.ndarray
    diameter: np.ndarray
    reflection: tuple[float, float] | None


def _identify_frame(frame: Frame, layout: Layout, p: ProcessParams) -> tuple[Detections, Any]:
    det = find_markers(frame.image, p.detect)
    if p.detect.method is Method.SEED:
        return det, identify_by_sort(det.xy, layout)
    return det, identify(det.xy, layout, area_px=det.area_px)


def _still(frame: Frame, buffered: list[Any], p: ProcessParams) -> bool:
    """Every marker of the candidate neutral frame (`buffered[0]`) is found again in `frame`,
    bright like a marker, within the stillness tolerance of where it was."""
    start, last = buffered[0][1], buffered[-1][1]
    d = p.detect
    xy, peak, _ = refine(
        frame.image,
        last,
        half=d.window_half_px,
        peak_fraction=d.peak_fraction,
        others=nearest_others(last),
    )
    bright = bool((peak >= np.maximum(d.min_peak, 0.5 * buffered[0][2])).all())
    return bright and float(np.max(np.hypot(*(xy - start).T))) <= p.neutral.still_px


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
        if buffered and _still(frame, buffered, p):
            # Confirmed by refining where the markers were, not by searching the whole frame.
            buffered.append((frame, *buffered[-1][1:]))
            if len(buffered) > n.still_frames:
                return _Neutral(*buffered[0]), [b[0] for b in buffered[1:]], int(t0)
            continue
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
        if p.detect.method is Method.SEED:
            # The original design initializes on the first frame it identifies: no stillness
            # test (its binary centres jitter by tenths of a pixel anyway).
            diameter = 2.0 * np.sqrt(np.maximum(det.area_px[ident.index], 1) / np.pi)
            return _Neutral(frame, xy, det.peak[ident.index], diameter, refl), [], int(t0)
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


@dataclass(frozen=True)
class TrackedTake:
    """Tracking result of a whole take, one row per frame tracked, in frame order: from the
    first frame when frames before the neutral one were tracked backwards, else from the
    neutral frame; `neutral_row` is the neutral frame's row.

    frame (F,) session frame indices; time_s (F,) since the first video frame; xy (F, n, 2)
    image px (NaN where lost); found (F, n) bool; first_ns: the first video frame's time.
    """

    frame: np.ndarray
    time_s: np.ndarray
    xy: np.ndarray
    found: np.ndarray
    first_ns: int
    image_size: tuple[int, int]
    nominal_fps: float
    neutral: _Neutral
    rescans: int
    skipped: list[str]
    seconds: float
    image_topic: str = IMAGE_TOPIC
    centre_bias: np.ndarray | None = None  # (n, 2, k, k, 2) px off every centre (`bias_at`)
    reflection_model: Reflection | None = None
    identity_corrections: int = 0  # frames where the tracker's identities were put right
    neutral_row: int = 0
    reordered: list[str] = field(default_factory=list)  # frames stored out of capture order
    #: The session's audio, read with the frames (`track_session`'s ``keep_audio``); None: not
    #: kept (the WAV is exported from the session).
    audio: AudioStream | None = None

    @property
    def dropped(self) -> tuple[int, int]:
        """(frames missing between the tracked ones, gaps they fall in): the camera's or the
        recorder's dropped frames, from the timestamps and the nominal rate."""
        if len(self.time_s) < 2 or not self.nominal_fps:
            return 0, 0
        steps = np.round(np.diff(self.time_s) * self.nominal_fps).astype(np.int64)
        missing = np.maximum(steps - 1, 0)
        return int(missing.sum()), int(np.count_nonzero(missing))


#: Called as ``progress(frames_read, frames_total)``; the total is None when the file has no index.
Progress = Callable[[int, int | None], None]


def _clear_spots(
    xy: np.ndarray, reflection: tuple[float, float] | None, half: int, rigid: np.ndarray
) -> np.ndarray:
    """Indices of the markers whose spot and second reflection no other marker's spot or
    reflection comes near (within the window they are fitted in): each says what the rig's
    reflection looks like, and the more of them, the surer. Fewer than 3: the `rigid` ones."""
    if reflection is None:
        return np.flatnonzero(rigid)
    lights = np.vstack([xy, xy + np.asarray(reflection)])  # spots, then their reflections
    reach = float(np.hypot(*reflection)) + 2.0 * half + 2.0
    d = np.hypot(*(xy[:, None] - lights[None]).transpose(2, 0, 1))
    n = len(xy)
    d[np.arange(n), np.arange(n)] = np.inf
    d[np.arange(n), n + np.arange(n)] = np.inf
    clear = np.flatnonzero(d.min(axis=1) > reach)
    return clear if len(clear) >= 3 else np.flatnonzero(rigid)


def _backwards(session: Any, first_ns: int, stop_ns: int) -> Iterator[Frame]:
    """The frames before `stop_ns`, last first, read ``BACKWARD_BLOCK_S`` at a time."""
    block = int(BACKWARD_BLOCK_S * 1e9)
    end = stop_ns
    while end > first_ns:
        start = max(end - block, first_ns)
        frames = list(session.frames(start_ns=start, stop_ns=end))
        yield from reversed(frames)
        end = start


def _follow(
    tracker: Tracker | SeedTracker,
    frames: Iterator[Frame],
    start: Frame,
    period_ns: float | None,
    skipped: list[str],
) -> Iterator[tuple[Frame, np.ndarray, np.ndarray]]:
    """Track `frames` (onward or backward in time) from `start`, the frame the tracker is at:
    each frame with its points (float32) and found flags. A frame of another size is skipped
    (and said in `skipped`)."""
    shape, last_ns = start.image.shape, start.time_ns
    for frame in frames:
        if frame.image.shape != shape:
            skipped.append(f"frame {frame.index}: size {frame.image.shape}, not {shape}")
            continue
        # Frame periods since the last frame tracked: more than one after a dropped frame.
        gap = 1 if period_ns is None else round(abs(frame.time_ns - last_ns) / period_ns)
        xy, found = tracker.step(frame.image, max(gap, 1))
        last_ns = frame.time_ns
        yield frame, xy.astype(np.float32), found


def track_session(
    path: Path,
    layout: Layout,
    p: ProcessParams,
    out: Path,
    progress: Progress | None = None,
    *,
    keep_audio: bool = False,
) -> TrackedTake:
    """Find the neutral frame and track every marker through the take (streamed).

    `keep_audio`: keep the session's audio blocks, read with the frames, in
    `TrackedTake.audio` (for the WAV), when the session is read through its index."""
    started = time.perf_counter()
    with open_session(path, image_topic=p.image_topic) as session:
        nominal = session.meta.fps if session.meta is not None else 0.0
        if nominal and not FPS_RANGE[0] <= nominal <= FPS_RANGE[1]:
            raise SessionError(
                f"{path}: its metadata gives fps = {nominal:g}, not a camera's frame rate "
                f"({FPS_RANGE[0]:g}-{FPS_RANGE[1]:g}); the metadata record is damaged: copy "
                "the file again from where it was recorded"
            )
        total = session.frame_count
        # A file read in file order (cut short, or its index damaged) has its audio read on its
        # own, as without `keep_audio`.
        audio = None
        if keep_audio and session.indexed:
            from facecap.process.audio import AudioStream

            audio = AudioStream(path)
        frames = session.frames(audio_to=None if audio is None else audio.add)
        neutral, pending, t0 = find_neutral(frames, layout, p, path, out)
        bias, refl_model, shapes = np.zeros((len(layout), 1, 1, 1, 2)), None, None
        floor = 0.0
        if p.detect.method is not Method.SEED and p.detect.centre_bias:
            image = neutral.frame.image
            floor = (session.meta.pixel_floor if session.meta is not None else 0) / (
                257.0 if image.dtype == np.uint16 else 1.0
            )
            bias, refl_model, shapes = centre_bias(
                image,
                neutral.xy,
                neutral.reflection,
                floor=floor,
                half=p.detect.window_half_px,
                peak_fraction=(p.detect.peak_fraction, p.detect.isolated_peak_fraction),
                anchors=_clear_spots(
                    neutral.xy, neutral.reflection, p.detect.window_half_px, layout.rigid
                ),
            )

        def new_tracker() -> Tracker | SeedTracker:
            if p.detect.method is Method.SEED:
                return SeedTracker(neutral.xy, p.detect)
            return Tracker(
                layout,
                neutral.xy,
                neutral.peak,
                neutral.diameter,
                p.detect,
                p.track,
                neutral.reflection if refl_model is None else refl_model.offset_px,
                centre_bias=bias,
                spots=shapes,
                reflection_model=refl_model,
                pixel_floor=floor,
                neutral_image=neutral.frame.image,
            )

        tracker = new_tracker()
        shape = neutral.frame.image.shape
        index, times = [neutral.frame.index], [neutral.frame.time_ns]
        sequences = [neutral.frame.sequence]
        first = neutral.xy - bias_at(bias, neutral.xy)
        if p.detect.method is not Method.SEED:
            # The neutral frame measured as every other frame is (the spot model fitted, not
            # the detector's centroid less its bias): head poses are taken relative to it, and
            # a few hundredths of a pixel there would tilt every one of them alike.
            fitted, ok = tracker.step(neutral.frame.image, 1)
            first = np.where(ok[:, None], fitted, first)
        xys = [first.astype(np.float32)]
        founds = [np.ones(len(layout), dtype=bool)]
        skipped: list[str] = []

        def rest() -> Iterator[Frame]:
            yield from pending
            yield from frames

        period_ns = 1e9 / nominal if nominal else None
        for frame, xy, found in _follow(tracker, rest(), neutral.frame, period_ns, skipped):
            index.append(frame.index)
            times.append(frame.time_ns)
            sequences.append(frame.sequence)
            xys.append(xy)
            founds.append(found)
            if progress is not None:
                progress(frame.index + 1, total)
        rescans = tracker.rescans
        before: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        corrections = tracker.identity.corrections if isinstance(tracker, Tracker) else 0
        if neutral.frame.index > 0 and p.detect.method is not Method.SEED:
            # The take did not start with its neutral frame: the frames before it are tracked
            # backwards from it, by a tracker of their own.
            back = new_tracker()
            back.step(neutral.frame.image, 1)
            earlier = _backwards(session, t0, neutral.frame.time_ns)
            for frame, xy, found in _follow(back, earlier, neutral.frame, period_ns, skipped):
                before.append((frame.index, frame.time_ns, xy, found))
                sequences.insert(0, frame.sequence)
            assert isinstance(back, Tracker)
            corrections += back.identity.corrections
            rescans += back.rescans
    before.reverse()
    index = [b[0] for b in before] + index
    times = [b[1] for b in before] + times
    xys = [b[2] for b in before] + xys
    founds = [b[3] for b in before] + founds
    t = np.array(times, dtype=np.int64)
    reordered = _out_of_order(np.array(index), np.array(sequences, dtype=np.int64))
    _warn_skipped(path, skipped, reordered)
    if not nominal and len(t) > 1:
        nominal = float((len(t) - 1) / ((t[-1] - t[0]) / 1e9))
    return TrackedTake(
        frame=np.array(index, dtype=np.int64),
        time_s=(t - t0) / 1e9,
        xy=np.stack(xys).astype(np.float64),
        found=np.stack(founds),
        first_ns=t0,
        image_size=(shape[1], shape[0]),
        nominal_fps=nominal,
        neutral=neutral,
        rescans=rescans,
        skipped=skipped,
        seconds=time.perf_counter() - started,
        image_topic=session.image_topic,
        centre_bias=bias,
        reflection_model=refl_model,
        identity_corrections=corrections,
        neutral_row=len(before),
        reordered=reordered,
        audio=audio,
    )


def _out_of_order(index: np.ndarray, sequence: np.ndarray) -> list[str]:
    """The frames (in time order) whose capture counter goes back: their timestamps put them
    before frames captured earlier, so the reader, which goes by time, re-sorted them."""
    back = np.flatnonzero(np.diff(sequence) < 0) + 1
    return [
        f"frame {index[k]}: sequence {sequence[k]} after {sequence[k - 1]} (timestamps out of "
        "capture order)"
        for k in back
    ]


def _warn_skipped(path: Path, skipped: list[str], reordered: list[str]) -> None:
    """One warning for frames of another size (not tracked), one for frames out of order."""
    if skipped:
        warnings.warn(
            f"{path.name}: {len(skipped)} frame(s) not tracked, of another size than the "
            f"neutral frame's ({skipped[0]}{', ...' if len(skipped) > 1 else ''}); the report "
            "lists them (skipped_frames)",
            FacecapWarning,
            stacklevel=3,
        )
    if reordered:
        warnings.warn(
            f"{path.name}: {len(reordered)} frame(s) stored out of capture order, taken in "
            f"timestamp order ({reordered[0]}{', ...' if len(reordered) > 1 else ''}); the "
            "report lists them (reordered_frames)",
            FacecapWarning,
            stacklevel=3,
        )
