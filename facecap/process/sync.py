"""A/V sync: the flash-vs-click offset of a clapper or LED take, its file, and applying it.

:func:`measure_sync` finds each sync flash in the video (a step in the mean brightness of the
frame, or of an LED's region) and the click (or clap) in the audio near it, and reports
``offset = audio onset − video onset`` per flash, in ms, with its uncertainty. The audio is
read as ``process`` aligns it (`facecap.process.audio.export_wav`: sample 0 at the first
video frame's time), so an offset measured here is the one ``process`` must remove.
:func:`write_sync` / :func:`read_sync` keep it in ``X.sync.json`` beside the take (strict
JSON, docs/sync.md), and :func:`resolve_av_sync` chooses what ``process`` applies: the
``av_offset_ms`` option, a given sync file, the take's own sync file, or nothing.

The video onset's precision: a frame's brightness says when, inside that frame's exposure, a
light that stays on began (the share of the exposure it lit), given the exposure time; without
it, or for a flash shorter than three frames, the onset is only known to the frame, ± half the
frame interval. Frame times are the session's (the exposure's middle, for facecap's sources).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
import soundfile

from facecap import __version__
from facecap.errors import check_fields
from facecap.process.audio import SyncError, export_wav
from facecap.process.fapfile import atomic_output
from facecap.session import open_session

__all__ = [
    "SYNC_FORMAT",
    "SYNC_SUFFIX",
    "AvSync",
    "Click",
    "Flash",
    "Precision",
    "SyncEvent",
    "SyncMeasurement",
    "SyncParams",
    "SyncSource",
    "find_clicks",
    "find_flashes",
    "measure_sync",
    "read_sync",
    "resolve_av_sync",
    "sync_files",
    "sync_path_for",
    "write_sync",
]

SYNC_FORMAT = 1
SYNC_SUFFIX = ".sync.json"
_NS = 1_000_000_000
_BASELINE_FRAMES = 5  # a flash's rise is over the median of the frames before it
_FULL_LIT = 0.95  # a first frame lit this much is taken as wholly lit (the onset fell before it)
_BACKGROUND_S = 0.020  # a click rises over the RMS of the audio just before it
_REFRACTORY_S = 0.100  # a clap rings on: the next onset is at least this much later
_BLOCK = 1 << 16
_FULL_SCALE = 32768.0
_NOISE_SIGMAS = 3.0  # how far a brightness's noise may move a sub-frame onset, in sigmas
#: A frame's lit share is taken to be off by this much besides the noise: a response not quite
#: in proportion to the light (saturated markers, dark pixels' noise clipped at 0).
_LINEARITY = 0.02


class Precision(Enum):
    """How well a flash's onset is known."""

    FRAME = "frame"  # to the frame: ± half the frame interval
    SUB_FRAME = "sub-frame"  # from the lit share of a frame's exposure


class SyncSource(Enum):
    """Where the A/V offset that ``process`` applied came from."""

    OPTION = "option"
    SYNC_FILE = "sync file"
    NONE = "none"


@dataclass(frozen=True)
class SyncParams:
    """How :func:`measure_sync` looks for flashes and clicks.

    Attributes
    ----------
    roi : (x, y, width, height) or None
        Pixels whose mean brightness is watched (an LED's region); None: the whole frame.
    exposure_ms : float or None
        The camera's exposure time: with it, a light that stays on for three frames or more
        is timed inside the frame (sub-frame). It assumes the brightness grows in proportion
        to the light (a region that neither saturates nor falls under the pixel floor).
    min_rise : float
        Smallest brightness step (8-bit levels) taken for a flash, whatever the noise.
    min_click : float
        Smallest click peak, as a share of full scale.
    max_offset_ms : float
        A click is paired with a flash only this close to it.
    max_flash_s : float
        A light on longer than this is not a flash (a lamp switched on).
    max_seconds : float or None
        Look only at the take's first seconds.
    image_topic, audio_topic : str or None
        The channels, when the file has several.
    """

    roi: tuple[int, int, int, int] | None = None
    exposure_ms: float | None = None
    min_rise: float = 5.0
    min_click: float = 0.05
    max_offset_ms: float = 500.0
    max_flash_s: float = 2.0
    max_seconds: float | None = None
    image_topic: str | None = None
    audio_topic: str | None = None

    def __post_init__(self) -> None:
        roi = self.roi
        check_fields(
            self,
            "sync option ",
            [
                (
                    "roi",
                    roi is None or (len(roi) == 4 and min(roi[:2]) >= 0 and min(roi[2:]) >= 1),
                    "X,Y,W,H with X, Y ≥ 0 and W, H ≥ 1 (pixels)",
                ),
                (
                    "exposure_ms",
                    self.exposure_ms is None or 0.0 < self.exposure_ms <= 1000.0,
                    "in (0, 1000] ms (at most the frame interval)",
                ),
                ("min_rise", 0.0 < self.min_rise <= 255.0, "in (0, 255] (8-bit levels)"),
                ("min_click", 0.0 < self.min_click < 1.0, "in (0, 1) (a share of full scale)"),
                ("max_offset_ms", 0.0 < self.max_offset_ms <= 10_000.0, "in (0, 10000] ms"),
                ("max_flash_s", 0.0 < self.max_flash_s <= 60.0, "in (0, 60] s"),
                (
                    "max_seconds",
                    self.max_seconds is None or self.max_seconds > 0,
                    "> 0 (seconds of the take)",
                ),
            ],
        )


@dataclass(frozen=True)
class Flash:
    """One sync flash in the video.

    Attributes
    ----------
    frame : int
        0-based index (among the session's video frames) of the first frame it lit.
    frames : int
        Frames it lit.
    time_ns : int
        Its onset, session time (ns).
    uncertainty_ms : float
        Half the interval the onset lies in.
    precision : Precision
    rise : float
        The brightness step, 8-bit levels.
    """

    frame: int
    frames: int
    time_ns: int
    uncertainty_ms: float
    precision: Precision
    rise: float


@dataclass(frozen=True)
class Click:
    """One click (clap) onset in the aligned audio.

    Attributes
    ----------
    sample : int
        Its first sample in the aligned audio (sample 0 at the first video frame's time).
    time_ns : int
        That sample's session time (ns).
    peak : float
        Its loudest sample in the next 10 ms, a share of full scale.
    """

    sample: int
    time_ns: int
    peak: float


@dataclass(frozen=True)
class SyncEvent:
    """A flash, its click and ``offset_ms = click − flash`` (ms), ± ``uncertainty_ms``."""

    flash: Flash
    click: Click
    offset_ms: float
    uncertainty_ms: float


@dataclass(frozen=True)
class SyncMeasurement:
    """What :func:`measure_sync` found in one take (``X.sync.json``).

    Attributes
    ----------
    take : str
        The session's file name.
    first_frame_ns : int
        Session time of its first video frame.
    fps : float
        Its nominal frame rate.
    audio_rate_hz : int
    events : tuple of SyncEvent
        Every flash with its click, in time order.
    unpaired_flashes : tuple of Flash
        Flashes with no click within ``max_offset_ms``.
    """

    take: str
    first_frame_ns: int
    fps: float
    audio_rate_hz: int
    events: tuple[SyncEvent, ...]
    unpaired_flashes: tuple[Flash, ...] = ()

    @property
    def offset_ms(self) -> float:
        """The events' mean offset, ms."""
        return float(np.mean([e.offset_ms for e in self.events]))

    @property
    def uncertainty_ms(self) -> float:
        """The largest of the events' uncertainties, ms (their errors need not be
        independent: the same camera, the same exposure)."""
        return max(e.uncertainty_ms for e in self.events)

    @property
    def spread_ms(self) -> float:
        """Largest minus smallest offset, ms (0 for one event)."""
        offsets = [e.offset_ms for e in self.events]
        return max(offsets) - min(offsets)

    @property
    def consistent(self) -> bool:
        """The offsets agree within their uncertainties (a drifting latency, or a click
        paired with the wrong flash, would not)."""
        return self.spread_ms <= 2.0 * self.uncertainty_ms

    def to_dict(self) -> dict[str, Any]:
        """The ``X.sync.json`` content (docs/sync.md)."""
        return {
            "format": SYNC_FORMAT,
            "software_version": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "take": self.take,
            "first_frame_ns": self.first_frame_ns,
            "fps": self.fps,
            "audio_rate_hz": self.audio_rate_hz,
            "offset_ms": round(self.offset_ms, 4),
            "uncertainty_ms": round(self.uncertainty_ms, 4),
            "spread_ms": round(self.spread_ms, 4),
            "consistent": self.consistent,
            "events": [
                {
                    "offset_ms": round(e.offset_ms, 4),
                    "uncertainty_ms": round(e.uncertainty_ms, 4),
                    "flash": _flash_dict(e.flash, self.first_frame_ns),
                    "click": {
                        "sample": e.click.sample,
                        "time_ns": e.click.time_ns,
                        "time_s": round((e.click.time_ns - self.first_frame_ns) / _NS, 6),
                        "peak": round(e.click.peak, 4),
                    },
                }
                for e in self.events
            ],
            "unpaired_flashes": [
                _flash_dict(f, self.first_frame_ns) for f in self.unpaired_flashes
            ],
        }

    def line(self) -> str:
        """One line for the CLI."""
        n = len(self.events)
        spread = f", spread {self.spread_ms:.2f} ms over {n} flashes" if n > 1 else ""
        return (
            f"A/V offset {self.offset_ms:+.2f} ± {self.uncertainty_ms:.2f} ms (audio − video)"
            f"{spread}" + ("" if self.consistent else "; the flashes disagree: see the file")
        )


def _flash_dict(f: Flash, first_ns: int) -> dict[str, Any]:
    return {
        "frame": f.frame,
        "frames": f.frames,
        "time_ns": f.time_ns,
        "time_s": round((f.time_ns - first_ns) / _NS, 6),
        "uncertainty_ms": round(f.uncertainty_ms, 4),
        "precision": f.precision.value,
        "rise": round(f.rise, 3),
    }


# --- the video side ---------------------------------------------------------------------------


def _brightness(image: np.ndarray, roi: tuple[int, int, int, int] | None) -> float:
    """Mean of the frame (or its region), in 8-bit levels."""
    if roi is not None:
        x, y, w, h = roi
        image = image[y : y + h, x : x + w]
    scale = 257.0 if image.dtype == np.uint16 else 1.0
    return float(image.mean()) / scale


def find_flashes(
    brightness: np.ndarray,
    time_ns: np.ndarray,
    frame: np.ndarray,
    fps: float,
    params: SyncParams | None = None,
) -> list[Flash]:
    """The flashes in a brightness series: rises over the frames before, then a fall.

    Parameters
    ----------
    brightness : (F,) float
        Each frame's mean brightness (8-bit levels).
    time_ns : (F,) int64
        Each frame's time (the exposure's middle), ns.
    frame : (F,) int64
        Each frame's index among the session's frames.
    fps : float
        The nominal frame rate (the frame interval where neighbours are missing).
    params : SyncParams, optional

    Returns
    -------
    list of Flash
        In time order; empty when none rises above the noise.
    """
    p = params or SyncParams()
    b = np.asarray(brightness, dtype=np.float64)
    t = np.asarray(time_ns, dtype=np.int64)
    if len(b) < 2:
        return []
    period_ns = 1e9 / fps
    noise = 1.4826 * float(np.median(np.abs(np.diff(b)))) / math.sqrt(2.0)
    threshold = max(6.0 * noise, p.min_rise)
    padded = np.concatenate([np.full(_BASELINE_FRAMES, b[0]), b])
    windows = np.lib.stride_tricks.sliding_window_view(padded, _BASELINE_FRAMES)[:-1]
    base = np.median(windows, axis=1)  # base[k]: the median of the frames before k
    lit = b - base > threshold
    flashes: list[Flash] = []
    k, n = 1, len(b)
    while k < n:
        if not (lit[k] and not lit[k - 1]):
            k += 1
            continue
        level = base[k]
        end = k + 1
        while end < n and b[end] - level > threshold / 2:
            end += 1
        if (t[end - 1] - t[k]) / 1e9 > p.max_flash_s or end == n:
            k = end  # a light switched on (or still on at the end): not a flash
            continue
        flash = _timed(b, t, k, end, level, noise, period_ns, p.exposure_ms)
        flashes.append(replace(flash, frame=int(frame[k])))
        k = end + 1
    return flashes


def _timed(
    b: np.ndarray,
    t: np.ndarray,
    k: int,
    end: int,
    level: float,
    noise: float,
    period_ns: float,
    exposure_ms: float | None,
) -> Flash:
    """The onset of the flash lighting frames k .. end-1 over `level`: an interval, its middle.

    With e the exposure (centred on the frame time t), or its upper bound, the frame interval
    T, where it is not known:

    - a light that stays on (three frames or more, the middle ones alike) lit a share s of
      frame k's exposure: onset = t_k + e (1/2 − s); with e unknown, between t_k and
      t_k + T (1/2 − s). A first frame wholly lit puts the onset between the exposures:
      after t_(k-1) + e/2, by t_k − e/2 (e unknown: after t_(k-1), by t_k);
    - a flash that lit one frame (a strobe) was inside its exposure: t_k ± T/2, for a flash
      shorter than (T − e) / 2;
    - one that lit two frames began after frame k-1's exposure and by the end of frame k's:
      between t_(k-1) + e/2 and t_k + e/2 (e unknown: between t_(k-1) and t_k + T/2).
    """
    rise = float(np.max(b[k:end]) - level)
    tk = 0.0  # times relative to frame k's (float64 would round a Unix ns time to 256 ns)
    known = exposure_ms is not None
    # e: the exposure, or its upper bound (the frame interval) where it is not known.
    e = period_ns if exposure_ms is None else exposure_ms * 1e6
    before = float(t[k - 1] - t[k]) if k > 0 else tk - period_ns
    lo, hi = tk - period_ns / 2, tk + period_ns / 2
    if end - k == 2:
        lo, hi = (before + e / 2, tk + e / 2) if known else (before, tk + period_ns / 2)
    elif end - k >= 3:
        plateau = float(np.median(b[k + 1 : end - 1])) - level
        rise = plateau
        share = float(np.clip((b[k] - level) / plateau, 0.0, 1.0)) if plateau > 0 else 1.0
        # How far the noise of three brightnesses (frame k, baseline, plateau) moves the share,
        # and a response not quite in proportion.
        noisy = _NOISE_SIGMAS * noise * math.sqrt(3.0) / plateau if plateau > 0 else 1.0
        slack = e * (noisy + _LINEARITY)
        if share < _FULL_LIT:
            late = tk + e * (0.5 - share)
            lo, hi = (late, late) if known else (min(tk, late), max(tk, late))
        else:
            lo = before + e / 2 if known else before
            hi = (tk - e / 2 if known else tk) + (1.0 - _FULL_LIT) * e
        lo, hi = lo - slack, max(hi, lo) + slack
    precision = Precision.SUB_FRAME if hi - lo < period_ns * 0.999 else Precision.FRAME
    onset_ns = int(t[k]) + round((lo + hi) / 2)
    return Flash(int(k), end - k, onset_ns, float(hi - lo) / 2e6, precision, float(rise))


# --- the audio side ---------------------------------------------------------------------------


def find_clicks(samples: np.ndarray, rate_hz: int, *, min_click: float = 0.05) -> list[Click]:
    """Click onsets in audio: a sample 20 dB above the RMS of the 20 ms before it, and above
    `min_click` of full scale; onsets closer than 100 ms belong to one click.

    Parameters
    ----------
    samples : (S, C) int16
        The aligned audio (sample 0 at the first video frame).
    rate_hz : int
    min_click : float
        Share of full scale.

    Returns
    -------
    list of Click
        ``time_ns`` is 0 here (the caller knows the time of sample 0).
    """
    x = np.abs(np.asarray(samples, dtype=np.float64)).max(axis=1) / _FULL_SCALE
    window = max(int(_BACKGROUND_S * rate_hz), 1)
    power = np.concatenate([[0.0], np.cumsum(x * x)])
    i = np.arange(len(x))
    start = np.maximum(i - window, 0)
    count = np.maximum(i - start, 1)
    background = np.sqrt((power[i] - power[start]) / count)
    onsets = np.flatnonzero((x > 10.0 * background) & (x > min_click))
    clicks: list[Click] = []
    refractory = int(_REFRACTORY_S * rate_hz)
    ten_ms = max(int(0.010 * rate_hz), 1)
    last = -refractory - 1
    for s in onsets.tolist():
        if s - last <= refractory:
            continue
        if s < window:  # no audio before it to rise over: the recording's start
            continue
        clicks.append(Click(int(s), 0, float(x[s : s + ten_ms].max())))
        last = s
    return clicks


def _aligned_clicks(path: Path, params: SyncParams, first_ns: int) -> tuple[list[Click], int]:
    """The clicks of session `path`'s audio as `process` aligns it, and its rate."""
    with tempfile.TemporaryDirectory(prefix="facecap-sync-") as tmp:
        wav_path = Path(tmp) / "audio.wav"
        export = export_wav(path, wav_path, first_frame_ns=first_ns)
        if export is None:
            raise SyncError(f"{path} has no audio: a sync check needs the click's sound")
        rate = export.sample_rate_hz
        clicks: list[Click] = []
        window, refractory = int(_BACKGROUND_S * rate), int(_REFRACTORY_S * rate)
        limit = None if params.max_seconds is None else int(params.max_seconds * rate)
        with soundfile.SoundFile(wav_path) as wav:
            history = np.zeros((0, wav.channels), np.int16)
            offset = 0  # sample index of history[0]
            for block in wav.blocks(blocksize=_BLOCK, dtype="int16", always_2d=True):
                data = np.concatenate([history, block])
                for c in find_clicks(data, rate, min_click=params.min_click):
                    s = offset + c.sample
                    if c.sample < len(history) or (clicks and s - clicks[-1].sample <= refractory):
                        continue  # seen with the block before, or the same click ringing on
                    clicks.append(Click(s, first_ns + s * _NS // rate, c.peak))
                keep = min(window, len(data))
                offset += len(data) - keep
                history = data[len(data) - keep :]
                if limit is not None and offset >= limit:
                    break
    return [c for c in clicks if limit is None or c.sample < limit], rate


# --- measuring --------------------------------------------------------------------------------


def measure_sync(
    session_path: str | os.PathLike[str], params: SyncParams | None = None
) -> SyncMeasurement:
    """Measure the A/V offset of a clapper or LED take: every flash, its click, their offset.

    Raises
    ------
    SyncError
        No flash in the video, no audio, or no click near any flash; the message says what
        to try (an LED region, a longer search, the clapper recorded).
    SessionError
        The session cannot be read.
    ParameterError
        The region is not inside the frame.
    """
    p = params or SyncParams()
    path = Path(session_path)
    values: list[float] = []
    times: list[int] = []
    index: list[int] = []
    with open_session(path, image_topic=p.image_topic, audio_topic=p.audio_topic) as reader:
        fps = float(reader.meta.fps) if reader.meta is not None else 0.0
        for frame in reader.frames():
            if (
                p.max_seconds is not None
                and times
                and frame.time_ns - times[0] > (p.max_seconds * _NS)
            ):
                break
            if p.roi is not None and not index:
                _check_roi(p.roi, frame.image.shape, path)
            values.append(_brightness(frame.image, p.roi))
            times.append(frame.time_ns)
            index.append(frame.index)
    if len(times) < 2:
        raise SyncError(f"{path} has {len(times)} video frame(s); a flash needs neighbours")
    t = np.asarray(times, dtype=np.int64)
    if fps <= 0:
        fps = 1e9 / float(np.median(np.diff(t)))
    flashes = find_flashes(np.asarray(values), t, np.asarray(index), fps, p)
    where = "the frame" if p.roi is None else f"region {','.join(map(str, p.roi))}"
    if not flashes:
        raise SyncError(
            f"no sync flash in {path}: the brightness of {where} never steps up by "
            f"{p.min_rise:g} levels (and over its noise) and back within {p.max_flash_s:g} s; "
            "pass --roi X,Y,W,H around the LED, or a smaller --min-rise"
        )
    first_ns = int(t[0])
    clicks, rate = _aligned_clicks(path, p, first_ns)
    events, unpaired = _pair(flashes, clicks, p.max_offset_ms, rate)
    if not events:
        at = ", ".join(f"{(f.time_ns - first_ns) / 1e9:.3f}" for f in flashes[:5])
        raise SyncError(
            f"no sync click in {path} within {p.max_offset_ms:g} ms of the flash(es) at {at} s "
            f"(none {p.min_click:g} of full scale and 20 dB over the sound before it); was the "
            "clapper recorded? try a larger --max-offset-ms or a smaller --min-click"
        )
    return SyncMeasurement(path.name, first_ns, fps, rate, tuple(events), tuple(unpaired))


def _check_roi(roi: tuple[int, int, int, int], shape: tuple[int, ...], path: Path) -> None:
    x, y, w, h = roi
    if x + w > shape[1] or y + h > shape[0]:
        raise SyncError(
            f"--roi {x},{y},{w},{h} is not inside the {shape[1]}x{shape[0]} frames of {path}"
        )


def _pair(
    flashes: list[Flash], clicks: list[Click], max_offset_ms: float, rate_hz: int
) -> tuple[list[SyncEvent], list[Flash]]:
    """Each flash with the loudest unused click within `max_offset_ms` of it; an offset's
    uncertainty is its flash's and half a sample's."""
    half_sample_ms = 500.0 / rate_hz
    used: set[int] = set()
    events: list[SyncEvent] = []
    unpaired: list[Flash] = []
    for f in flashes:
        near = [
            i
            for i, c in enumerate(clicks)
            if i not in used and abs(c.time_ns - f.time_ns) <= max_offset_ms * 1e6
        ]
        if not near:
            unpaired.append(f)
            continue
        best = max(near, key=lambda i: clicks[i].peak)
        used.add(best)
        c = clicks[best]
        events.append(
            SyncEvent(f, c, (c.time_ns - f.time_ns) / 1e6, f.uncertainty_ms + half_sample_ms)
        )
    return events, unpaired


# --- the file -------------------------------------------------------------------------------


def sync_path_for(session_path: str | os.PathLike[str]) -> Path:
    """``X.sync.json`` beside session ``X.mcap``."""
    path = Path(session_path)
    return path.with_name(path.stem + SYNC_SUFFIX)


def write_sync(measurement: SyncMeasurement, path: str | os.PathLike[str]) -> Path:
    """Write ``X.sync.json`` (strict JSON: no NaN), atomically.

    Raises
    ------
    ExportError
        It cannot be written.
    """
    text = json.dumps(measurement.to_dict(), indent=2, allow_nan=False) + "\n"
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


@dataclass(frozen=True)
class SyncFile:
    """What ``process`` takes from a sync file: its offset and its take's flashes."""

    path: Path
    take: str
    first_frame_ns: int
    offset_ms: float
    uncertainty_ms: float
    flash_times_ns: tuple[int, ...]


def read_sync(path: str | os.PathLike[str]) -> SyncFile:
    """Read a sync file written by :func:`write_sync`.

    Raises
    ------
    SyncError
        It is missing, not JSON, of another format, or lacks a key (the message names it).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SyncError(f"sync file {path} not found; run `facecap sync TAKE` first") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise SyncError(f"cannot read sync file {path} ({error}); run facecap sync again") from None
    if not isinstance(data, dict) or data.get("format") != SYNC_FORMAT:
        raise SyncError(
            f"{path} is not a facecap sync file of format {SYNC_FORMAT}; run facecap sync again"
        )
    try:
        offset, uncertainty = float(data["offset_ms"]), float(data["uncertainty_ms"])
        flashes = tuple(int(e["flash"]["time_ns"]) for e in data["events"])
        take, first = str(data["take"]), int(data["first_frame_ns"])
    except (KeyError, TypeError, ValueError) as error:
        raise SyncError(f"sync file {path} lacks or garbles {error}; run facecap sync again") from (
            None
        )
    if not (math.isfinite(offset) and math.isfinite(uncertainty)):
        raise SyncError(f"sync file {path}: offset_ms {offset} is not a number")
    return SyncFile(path, take, first, offset, uncertainty, flashes)


@dataclass(frozen=True)
class AvSync:
    """The A/V offset ``process`` applies to a take, and where it came from.

    Attributes
    ----------
    source : SyncSource
    offset_ms : float
        Audio − video, ms: the WAV's and the C3D's sample 0 is the audio recorded this much
        after the first video frame (0 for none).
    uncertainty_ms : float or None
        The sync file's; None from the option or none.
    path : Path or None
        The sync file used.
    flash_times_ns : tuple of int
        This take's own sync flashes (from its sync file), session ns: the C3D's events.
    files_sha256 : dict
        The sync files it was resolved from, by path (`sync_files`): a batch re-makes a take
        whose sync files changed.
    """

    source: SyncSource
    offset_ms: float = 0.0
    uncertainty_ms: float | None = None
    path: Path | None = None
    flash_times_ns: tuple[int, ...] = ()
    files_sha256: dict[str, str] = field(default_factory=dict)

    @property
    def offset_ns(self) -> int:
        return int(round(self.offset_ms * 1e6))

    def to_report(self) -> dict[str, Any]:
        """The report's ``sync`` block."""
        return {
            "source": self.source.value,
            "offset_ms": self.offset_ms,
            "uncertainty_ms": self.uncertainty_ms,
            "sync_file": None if self.path is None else str(self.path),
            "flash_time_ns": list(self.flash_times_ns),
            "files_sha256": dict(self.files_sha256),
        }


def resolve_av_sync(
    session_path: str | os.PathLike[str],
    first_frame_ns: int,
    *,
    av_offset_ms: float | None = None,
    sync_path: str | os.PathLike[str] | None = None,
) -> AvSync:
    """What to apply to a take: ``av_offset_ms`` if given, else the sync file `sync_path`
    (e.g. measured on a clapper take of the same rig), else the take's own ``X.sync.json``,
    else nothing. The C3D's flash events come from the take's own sync file (or from
    `sync_path` when it was measured on this take).

    Raises
    ------
    SyncError
        `sync_path` (or the take's own sync file) cannot be read.
    """
    session = Path(session_path)
    own_path = sync_path_for(session)
    chosen = read_sync(sync_path) if sync_path is not None else None
    own = None
    if chosen is not None and _same_take(chosen, session, first_frame_ns):
        own = chosen
    elif own_path.exists():
        own = read_sync(own_path)
        if not _same_take(own, session, first_frame_ns):
            own = None
    flashes = () if own is None else own.flash_times_ns
    files = sync_files(session, sync_path)
    if av_offset_ms is not None:
        return AvSync(SyncSource.OPTION, float(av_offset_ms), None, None, flashes, files)
    measured = chosen if chosen is not None else own
    if measured is None:
        return AvSync(SyncSource.NONE, flash_times_ns=flashes, files_sha256=files)
    return AvSync(
        SyncSource.SYNC_FILE,
        measured.offset_ms,
        measured.uncertainty_ms,
        measured.path,
        flashes,
        files,
    )


def sync_files(
    session_path: str | os.PathLike[str], sync_path: str | os.PathLike[str] | None = None
) -> dict[str, str]:
    """SHA-256 of each sync file `resolve_av_sync` reads for a take, by absolute path:
    `sync_path` and the take's own ``X.sync.json``, those that exist."""
    paths = [Path(sync_path)] if sync_path is not None else []
    paths.append(sync_path_for(session_path))
    return {
        str(path): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in dict.fromkeys(p.resolve() for p in paths)
        if path.is_file()
    }


def _same_take(sync: SyncFile, session: Path, first_frame_ns: int) -> bool:
    return sync.take == session.name and sync.first_frame_ns == first_frame_ns
