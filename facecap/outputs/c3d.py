"""``X.c3d``: the take's 3-D points, its audio as analog channels and its events, for C3D tools.

C3D needs one rate for every frame: C3D frame k (numbered k + 1) is at k / fps from the first
video frame, which is also the WAV's sample 0. Frames the camera dropped, and frames before
tracking began, are written with every point invalid (residual -1); the audio runs on through
them. Points are in mm: the head frame under the marker names, the camera frame under
``NAME_cam``. A valid point's residual is its uncertainty ``sigma_mm`` (0 where unknown, C3D's
"not measured"). The audio is one analog channel per WAV channel, 1 = the converter's full scale
(int16 sample / 32768), resampled to a multiple of the video rate only where its own rate is not
one (group FACECAP says so), the A/V offset removed as in the WAV. Events: the neutral frame, and
each sync flash of the take's sync file (at its measured time, not rounded to a frame).

Written with the `c3d` package: it follows the C3D rules for floating-point residuals, which
ezc3d 1.7 does not (standard readers find 0 where ezc3d writes a residual).
"""

from __future__ import annotations

import math
import os
import tempfile
import warnings
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from facecap import __version__
from facecap.outputs import TakeResults, Writer, register
from facecap.paths import printable

__all__ = ["audio_for_c3d", "frame_slots", "write"]

_RESIDUAL_STEPS = 255  # a residual is one byte times |POINT:SCALE|
_INT_RANGE = 32000  # C3D: |POINT:SCALE| = the largest coordinate / 32000
_MAX_RATIO_DENOMINATOR = 10_000  # resampling ratio p/q: error < 1e-8 (36 µs an hour)


def frame_slots(result: TakeResults) -> tuple[np.ndarray, np.ndarray, int]:
    """Where the tracked frames go on a uniform grid of frames at ``fps`` from time 0.

    Returns
    -------
    slot : (F,) int64, each row's grid frame (0-based): its time × fps, rounded.
    rows : (R,) int64, the rows written, one per grid frame that has one, ascending (of rows
        on the same grid frame, from a camera faster than its nominal rate, the first).
    count : int, grid frames in all (the last row's + 1; 0 for no rows).
    """
    dt_ns = np.asarray(result.time_ns, dtype=np.int64) - int(result.first_ns)
    slot = np.rint(dt_ns * (result.fps / 1e9)).astype(np.int64)
    _, rows = np.unique(slot, return_index=True)
    return slot, rows.astype(np.int64), int(slot.max()) + 1 if len(slot) else 0


def _resample_ratio(rate_hz: float, target_hz: float) -> Fraction:
    return Fraction(target_hz / rate_hz).limit_denominator(_MAX_RATIO_DENOMINATOR)


def audio_for_c3d(
    samples: np.ndarray, rate_hz: int, point_rate: float, frames: int
) -> tuple[np.ndarray, int, bool]:
    """The audio as C3D analog samples: `frames` × samples-per-frame of each channel.

    Parameters
    ----------
    samples : (S, C) int16, the WAV's samples (sample 0 at frame 0's time).
    rate_hz : the WAV's rate.
    point_rate : the C3D frame rate (as stored, float32).
    frames : C3D frames.

    Returns
    -------
    analog : (C, frames · per_frame) float32, 1 = full scale; zeros past the WAV's end.
    per_frame : analog samples per C3D frame (the analog rate is per_frame · point_rate).
    resampled : whether `rate_hz` was not a multiple of `point_rate`.
    """
    from scipy.signal import resample_poly

    per_frame = max(round(rate_hz / point_rate), 1)
    resampled = abs(per_frame * point_rate - rate_hz) > 1e-9 * rate_hz
    x = samples.T.astype(np.float32) / np.float32(32768.0)  # exact: a power of two
    if resampled:
        ratio = _resample_ratio(rate_hz, per_frame * point_rate)
        x = resample_poly(x, ratio.numerator, ratio.denominator, axis=1).astype(np.float32)
    out = np.zeros((x.shape[0], frames * per_frame), np.float32)
    n = min(out.shape[1], x.shape[1])
    out[:, :n] = x[:, :n]
    return out, per_frame, resampled


def _read_wav(result: TakeResults, tmp_dir: str) -> tuple[np.ndarray, int] | None:
    """The take's WAV as (S, C) int16 and its rate: the wav writer's, else exported here."""
    import soundfile

    from facecap.outputs.wav import export

    wav = result.written.get("wav")
    if wav is None:
        exported = export(result, Path(tmp_dir) / "audio.wav")
        if exported is None:
            return None
        wav = exported.path
    data, rate = soundfile.read(os.fsencode(wav), dtype="int16", always_2d=True)
    return data, int(rate)


def _points(result: TakeResults, rows: np.ndarray, slots: np.ndarray, count: int) -> np.ndarray:
    """(count, 2n, 5) float32: x, y, z, residual (mm; -1: invalid), camera byte (1: camera 1)."""
    xyz = np.concatenate([result.head_mm, result.camera_mm], axis=1)[rows]
    sigma = np.concatenate([result.sigma_mm, result.sigma_mm], axis=1)[rows]
    valid = np.isfinite(xyz).all(axis=2)
    out = np.zeros((count, xyz.shape[1], 5), np.float32)
    out[..., 3] = -1.0
    block = out[slots]
    block[..., :3] = np.where(valid[..., None], xyz, 0.0)
    block[..., 3] = np.where(valid, np.where(np.isfinite(sigma), sigma, 0.0), -1.0)
    block[..., 4] = np.where(valid, 1.0, 0.0)  # camera 1 saw it
    out[slots] = block
    return out


def _scale(points: np.ndarray) -> float:
    """|POINT:SCALE|, as float32 (what readers multiply the residual byte by): the largest
    residual over 255, so that residuals keep their precision. Coordinates do not use it in a
    floating-point file; C3D's own choice, the largest coordinate over 32000 (for a conversion
    to integers), would be 0.015 mm for a camera 480 mm away, more than a synthetic point's
    whole uncertainty. Without residuals, that choice."""
    valid = points[..., 3] >= 0
    worst = float(points[..., 3][valid].max(initial=0.0))
    if worst > 0:
        return float(np.float32(worst / _RESIDUAL_STEPS))
    biggest = float(np.abs(points[..., :3][valid]).max(initial=0.0))
    return float(np.float32(max(biggest / _INT_RANGE, 1e-4)))


def _fit_residuals(points: np.ndarray, scale: float) -> None:
    """Residuals within one byte of steps, and a measured point at least one step (0 means
    "not measured" in C3D)."""
    r = points[..., 3]
    measured = r > 0
    r[measured] = np.clip(r[measured], scale, _RESIDUAL_STEPS * scale)


def _add_strings(group: Any, name: str, desc: str, values: list[str]) -> None:
    """A C3D character array (one string per entry, padded to the longest, UTF-8)."""
    raw = [v.encode("utf-8") for v in values]
    width = max([len(r) for r in raw] + [1])
    data = b"".join(r.ljust(width) for r in raw)
    group.add_param(name, desc=desc, bytes_per_element=-1, bytes=data, dimensions=[width, len(raw)])


def _set_strings(group: Any, name: str, desc: str, values: list[str]) -> None:
    if name in group:
        group.remove_param(name)
    _add_strings(group, name, desc, values)


def _add_events(writer: Any, events: list[tuple[str, str, float]]) -> None:
    """EVENT: label, description and time (s from frame 1) of each event, context General."""
    g = writer.get_create("EVENT")
    n = len(events)
    # Whole minutes and seconds, as C3D keeps them, so that float32 keeps the time to µs.
    times = [(float(math.floor(t / 60)), t - 60 * math.floor(t / 60)) for _, _, t in events]
    g.add("USED", "events", 2, "<h", n)
    g.add("TIMES", "minutes, seconds", 4, "<f", np.asarray(times, "<f4").tobytes(), 2, n)
    _add_strings(g, "CONTEXTS", "context", ["General"] * n)
    _add_strings(g, "LABELS", "label", [e[0] for e in events])
    _add_strings(g, "DESCRIPTIONS", "description", [e[1] for e in events])
    _add_strings(g, "SUBJECTS", "subject", [""] * n)
    g.add("ICON_IDS", "icons", 2, "<h", np.zeros(n, "<i2").tobytes(), n)
    g.add("GENERIC_FLAGS", "flags", 2, "<h", np.zeros(n, "<i2").tobytes(), n)


def _label_points(w: Any, names: list[str]) -> None:
    head = "head frame: x the subject's left, y up, z toward the camera"
    cam = "camera frame: x right, y down, z away"
    g = w.point_group
    _add_strings(g, "LABELS", "labels", names + [f"{n}_cam" for n in names])
    _add_strings(g, "DESCRIPTIONS", "axes", [head] * len(names) + [cam] * len(names))
    _set_strings(g, "UNITS", "units", ["mm"])
    w.set_screen_axis("+X", "+Y")  # the head frame seen from the camera


def _label_audio(w: Any, channels: int) -> None:
    g = w.analog_group
    labels = ["AUDIO"] if channels == 1 else [f"AUDIO_{i + 1}" for i in range(channels)]
    _add_strings(g, "LABELS", "labels", labels)
    _add_strings(g, "UNITS", "units", ["V"] * channels)
    _add_strings(g, "DESCRIPTIONS", "channels", ["audio, 1 = full scale"] * channels)
    w.set_analog_scales([1.0] * channels)
    w.set_analog_offsets([0] * channels)


def _events(
    result: TakeResults, slot: np.ndarray, count: int, point_rate: float
) -> list[tuple[str, str, float]]:
    """(label, description, seconds) of the neutral frame (on its frame) and of each sync flash
    inside the take (at its measured onset)."""
    events = [("Neutral", "neutral frame", int(slot[result.neutral_row]) / point_rate)]
    flashes = () if result.av_sync is None else result.av_sync.flash_times_ns
    for flash_ns in flashes:
        t = (flash_ns - result.first_ns) / 1e9
        if 0 <= t < count / point_rate:
            events.append(("Sync flash", "sync flash onset (the video side of A/V sync)", t))
    return events


def _add_facecap(
    w: Any, result: TakeResults, rate_hz: int, resampled: bool, empty_frames: int
) -> None:
    g = w.get_create("FACECAP")
    _add_strings(g, "SOFTWARE", "writer", [f"facecap {__version__}"])
    _add_strings(g, "SESSION", "session file", [printable(result.session_path.name)])
    _add_strings(g, "Z_SOURCE", "where z comes from", [result.z_source])
    # C3D has no 64-bit numbers.
    _add_strings(g, "FIRST_FRAME_NS", "session time of frame 1, ns", [str(result.first_ns)])
    g.add("AUDIO_RATE_HZ", "the WAV's rate (0: no audio)", 4, "<f", float(rate_hz))
    offset = 0.0 if result.av_sync is None else result.av_sync.offset_ms
    g.add("AV_OFFSET_MS", "audio - video offset removed from the audio, ms", 4, "<f", offset)
    g.add("RESAMPLED", "1: audio resampled to ANALOG:RATE", 2, "<h", int(resampled))
    g.add("EMPTY_FRAMES", "frames with no tracked video frame", 4, "<f", float(empty_frames))


def write(result: TakeResults, path: Path) -> None:
    """Write `result` as the C3D file `path` (see the module's docstring).

    Raises
    ------
    SessionError
        The take has no WAV written and its session's audio cannot be read.
    """
    import c3d as pyc3d

    slot, rows, count = frame_slots(result)
    points = _points(result, rows, slot[rows], count)
    scale = _scale(points)
    _fit_residuals(points, scale)
    point_rate = float(np.float32(result.fps))  # as the file keeps it
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".c3d-audio-") as tmp:
        wav = _read_wav(result, tmp)
    rate_hz, analog, per_frame, resampled = 0, np.zeros((0, 0), np.float32), 0, False
    if wav is not None:
        rate_hz = wav[1]
        analog, per_frame, resampled = audio_for_c3d(wav[0], rate_hz, point_rate, count)
    w = pyc3d.Writer(point_rate=point_rate, analog_rate=per_frame * point_rate, point_scale=-scale)
    _label_points(w, result.names)
    _label_audio(w, len(analog))
    _add_events(w, _events(result, slot, count, point_rate))
    _add_facecap(w, result, rate_hz, resampled, count - len(rows))
    w.add_frames(
        [(points[k], analog[:, k * per_frame : (k + 1) * per_frame]) for k in range(count)]
    )
    with open(path, "wb") as f, warnings.catch_warnings():
        # The c3d package warns of a file without analog channels: a take without audio.
        warnings.filterwarnings("ignore", "No analog data found", UserWarning)
        w.write(f)


register(Writer("c3d", ".c3d", write, pose3d_only=True))
