"""What the recorder's writer thread tallies: the frames a source delivered, the sound card's
clock drift against the recorder's, and the audio level and frame timing between two statuses.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from facecap.record.storage import find_bright_spots
from facecap.record.take import RecordStatus

if TYPE_CHECKING:
    from facecap.record.recorder import _Recording

SECOND_NS = 1_000_000_000


class Delivered(NamedTuple):
    """Frames a source delivered, and the span of their stamps."""

    frames: int = 0
    first_ns: int = 0
    last_ns: int = 0

    def add(self, time_ns: int) -> Delivered:
        return Delivered(self.frames + 1, self.first_ns if self.frames else time_ns, time_ns)

    def fps(self) -> float | None:
        span_ns = self.last_ns - self.first_ns
        return (self.frames - 1) * 1e9 / span_ns if self.frames >= 2 and span_ns > 0 else None


class _Line(NamedTuple):
    """A least-squares line through points added one at a time (Welford's update: exact over
    hours, where sums of squares would lose the slope)."""

    n: int = 0
    mean_x: float = 0.0
    mean_y: float = 0.0
    sxx: float = 0.0
    sxy: float = 0.0

    def add(self, x: float, y: float) -> _Line:
        n = self.n + 1
        dx = x - self.mean_x
        mean_x = self.mean_x + dx / n
        mean_y = self.mean_y + (y - self.mean_y) / n
        return _Line(n, mean_x, mean_y, self.sxx + dx * (x - mean_x), self.sxy + dx * (y - mean_y))

    def slope(self) -> float | None:
        return self.sxy / self.sxx if self.n >= 3 and self.sxx > 0 else None


class DriftFit:
    """Drift of the audio clock: the slope of audio lag against elapsed time.

    x: a block's arrival-based time since the audio start (s); y: that time minus the block's
    sample-count stamp (s). Arrival is late by a varying amount but never early, so the line
    goes through each second's smallest lag. The lag shrinks when the sound card's clock runs
    fast: the drift is minus the slope.
    """

    def __init__(self) -> None:
        self.line = _Line()
        self.window: tuple[int, float, float] | None = None  # second, x, smallest y

    def add(self, x: float, y: float) -> None:
        second = int(x)
        if self.window is not None and self.window[0] != second:
            self.line = self.line.add(*self.window[1:])
            self.window = None
        if self.window is None or y < self.window[2]:
            self.window = (second, x, y)

    def ppm(self) -> float | None:
        """Drift in parts per million (+: the sound card runs fast); None before 3 seconds."""
        line = self.line if self.window is None else self.line.add(*self.window[1:])
        slope = line.slope()
        return None if slope is None else -slope * 1e6


class Monitor:
    """What the writer thread tallies between two statuses."""

    def __init__(self, recording: _Recording) -> None:
        self.r = recording
        self.next_ns = recording.t0_ns + SECOND_NS
        self.last_ns = recording.t0_ns
        self.last_frames = 0
        self.period_ns = 1e9 / recording.video.fps
        self.prev: tuple[int, int] | None = None  # sequence, time of the previous frame
        self.period_errors: list[float] = []
        self.queue_max = 0
        self.sum_sq = 0.0
        self.count = 0
        self.peak = 0
        self.rms_dbfs = self.peak_dbfs = -120.0
        self.last_image: np.ndarray | None = None
        self.spots = np.empty((0, 2))

    def frame(self, sequence: int, time_ns: int, image: np.ndarray) -> None:
        if self.prev is not None and sequence > self.prev[0]:
            interval = (time_ns - self.prev[1]) / (sequence - self.prev[0])
            self.period_errors.append(abs(interval - self.period_ns))
        self.prev = (sequence, time_ns)
        self.last_image = image
        self.queue_max = max(self.queue_max, self.r.queue.qsize())

    def audio(self, block: np.ndarray) -> None:
        wide = block.astype(np.float64)
        self.sum_sq += float(np.sum(wide * wide))
        self.count += block.size
        self.peak = max(self.peak, int(np.abs(wide).max()))

    def status(self, now_ns: int) -> RecordStatus:
        r = self.r
        seconds = max((now_ns - self.last_ns) / 1e9, 1e-9)
        if self.count:
            self.rms_dbfs = dbfs(math.sqrt(self.sum_sq / self.count))
            self.peak_dbfs = dbfs(self.peak)
        if self.last_image is not None:
            self.spots = find_bright_spots(self.last_image)
        status = RecordStatus(
            elapsed_s=max(0.0, (now_ns - r.t0_ns) / 1e9),
            frames=r.frames_written,
            fps=(r.frames_written - self.last_frames) / seconds,
            dropped=r.dropped,
            missed=r.missed,
            queue_depth=r.queue.qsize(),
            queue_max=self.queue_max,
            period_error_ms=float(np.mean(self.period_errors)) / 1e6 if self.period_errors else 0.0,
            audio_samples=r.audio_written,
            audio_overruns=r.audio_overruns,
            audio_rms_dbfs=self.rms_dbfs,
            audio_peak_dbfs=self.peak_dbfs,
            drift_ppm=r.drift.ppm(),
            av_lag_ms=r.av_lag_ms,
            markers=len(self.spots),
            bytes_written=r.writer.bytes_written,
        )
        self.last_ns, self.last_frames = now_ns, r.frames_written
        self.next_ns = max(self.next_ns + SECOND_NS, now_ns + SECOND_NS // 2)
        self.period_errors.clear()
        self.queue_max = 0
        self.sum_sq, self.count, self.peak = 0.0, 0, 0
        return status


def dbfs(level: float) -> float:
    """Level of int16 samples in dB relative to full scale (-120 for silence)."""
    return max(-120.0, 20 * math.log10(level / 32768.0)) if level > 0 else -120.0
