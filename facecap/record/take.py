"""What a take is asked and what it reports: `RecordParams`, the once-a-second `RecordStatus`,
the `RecordResult` and why it stopped (`StopReason`), and `RecordObserver`, the hook through which
a live view or an LSL outlet watches each frame written (`facecap.record.recorder` runs the take).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from facecap.errors import ParameterError
from facecap.record.sources import SourceParams
from facecap.record.storage import PREVIEW_SUFFIXES, ZSTD_LEVEL, Roi
from facecap.session import Compression, SessionMeta

if TYPE_CHECKING:
    from facecap.record.live import LiveParams

__all__ = ["RecordObserver", "RecordParams", "RecordResult", "RecordStatus", "StopReason"]


class StopReason(enum.Enum):
    """Why a recording stopped."""

    DURATION = "duration"  #: --seconds reached
    INTERRUPTED = "interrupted"  #: Ctrl-C (SIGINT)
    TERMINATED = "terminated"  #: SIGTERM
    REQUESTED = "requested"  #: the caller's stop event
    SOURCE_ENDED = "source_ended"  #: a file (without loop) or the synthetic take ended
    SOURCE_FAILED = "source_failed"  #: a camera or microphone stopped (unplugged?)
    DISK_FULL = "disk_full"  #: the disk filled, or free space fell below min_free_mb
    WRITE_FAILED = "write_failed"  #: another error writing the file

    @property
    def is_fault(self) -> bool:
        """The take was cut short by something going wrong (record() raises RecordError)."""
        return self in (StopReason.SOURCE_FAILED, StopReason.DISK_FULL, StopReason.WRITE_FAILED)


@dataclass(frozen=True)
class RecordParams:
    """Options of a recording (``facecap record``).

    Parameters
    ----------
    output : Path
        Session file to write; its folder must exist and be writable.
    sources : SourceParams
        What to record from, and the format to ask for.
    duration_s : float, optional
        Stop after this long (> 0); None records until Ctrl-C, SIGTERM, the ``stop`` event or
        the end of a file source.
    pixel_floor : int
        Pixels below this (8-bit units, 0 to 255) are stored as 0; 0 keeps every pixel
        (lossless).
    roi : Roi, optional
        Keep only this region of each frame.
    compression : Compression
        Chunk compression.
    chunk_size_bytes : int
        Uncompressed chunk size, 64 KiB to 16 MiB; small chunks bound the write stall.
    subject, notes : str
        Stored in the session metadata.
    overwrite : bool
        Replace an existing output file.
    preview : Path, optional
        Rewrite this image (.png, .jpg, .bmp) once a second with the latest frame.
    queue_s : float
        Frames the writer may fall behind before frames are dropped, in seconds of video
        (0.1 to 60).
    min_free_mb : float
        Stop cleanly, with a finished file, when the output disk has less free space (>= 0).
    stall_timeout_s : float
        A source that delivers nothing for this long has stopped (>= 0.1).
    fsync : bool
        Also sync the file to the disk at every flush (survives a power cut).
    zstd_level : int
        Level of zstd chunk compression, 1 to 22: 1 (the default, zstd's fastest) keeps 99 % of
        the default level 3's ratio on noisy frames for about half its CPU.
    live : LiveParams, optional
        Serve the take to Foxglove as it is recorded (:mod:`facecap.record.live`, the ``live``
        extra).
    lsl_name : str, optional
        Publish each frame written (sequence, time) as a Lab Streaming Layer outlet of this
        name (`facecap.record.lsl`; the ``lsl`` extra); None: no outlet.
    lsl_wait_s : float
        With an outlet, wait up to this long for a consumer (LabRecorder) before starting.

    Raises
    ------
    ParameterError
        A value is out of range; the message names the option.
    """

    output: Path
    sources: SourceParams = field(default_factory=SourceParams)
    duration_s: float | None = None
    pixel_floor: int = 40
    roi: Roi | None = None
    compression: Compression = Compression.ZSTD
    chunk_size_bytes: int = 1 << 20
    subject: str = ""
    notes: str = ""
    overwrite: bool = False
    preview: Path | None = None
    queue_s: float = 2.0
    min_free_mb: float = 200.0
    stall_timeout_s: float = 2.0
    fsync: bool = True
    zstd_level: int = ZSTD_LEVEL
    live: LiveParams | None = None
    lsl_name: str | None = None
    lsl_wait_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "output", Path(self.output))
        if self.preview is not None:
            object.__setattr__(self, "preview", Path(self.preview))
        checks = [
            (
                "--seconds",
                self.duration_s,
                self.duration_s is None
                or (math.isfinite(self.duration_s) and 0 < self.duration_s <= 7 * 86_400),
                "a number of seconds > 0 (up to a week)",
            ),
            ("--floor", self.pixel_floor, 0 <= self.pixel_floor <= 255, "0 to 255"),
            (
                "--chunk-size",
                self.chunk_size_bytes,
                (1 << 16) <= self.chunk_size_bytes <= (1 << 24),
                "64 KiB to 16 MiB",
            ),
            ("--queue", self.queue_s, 0.1 <= self.queue_s <= 60.0, "0.1 to 60 seconds"),
            ("--min-free", self.min_free_mb, self.min_free_mb >= 0, ">= 0 MB"),
            ("--stall-timeout", self.stall_timeout_s, self.stall_timeout_s >= 0.1, ">= 0.1 s"),
            ("zstd_level", self.zstd_level, 1 <= self.zstd_level <= 22, "1 to 22 (1 is fastest)"),
            ("--lsl-wait", self.lsl_wait_s, 0 <= self.lsl_wait_s <= 3600, "0 to 3600 seconds"),
            ("--lsl-name", self.lsl_name, self.lsl_name is None or bool(self.lsl_name), "a name"),
        ]
        for option, value, ok, want in checks:
            if not ok:
                raise ParameterError(f"{option} {value}: must be {want}")
        if self.preview is not None and self.preview.suffix.lower() not in PREVIEW_SUFFIXES:
            raise ParameterError(
                f"--preview {self.preview}: name an image file ending in "
                f"{', '.join(PREVIEW_SUFFIXES)}"
            )
        if self.preview is not None and self.preview.resolve() == self.output.resolve():
            raise ParameterError("--preview must not be the output file")


@dataclass(frozen=True)
class RecordStatus:
    """The recorder's health, once a second: what ``/facecap/stats`` and the status line show.

    Attributes
    ----------
    elapsed_s : float
        Since the start of the take.
    frames : int
        Frames written.
    fps : float
        Frames written per second over the last second.
    dropped : int
        Frames dropped because the writer fell behind (queue full).
    missed : int
        Frames the source produced but capture was too late for (sequence gaps there).
    queue_depth, queue_max : int
        Items waiting for the writer now, and the most since the last status.
    period_error_ms : float
        Mean absolute deviation of frame intervals from the nominal period, last second.
    audio_samples, audio_overruns : int
        Samples written (per channel); blocks lost or flagged by the device.
    audio_rms_dbfs, audio_peak_dbfs : float
        Level over the last second (-120 for silence or no audio).
    drift_ppm : float or None
        Audio clock against the recorder's clock (None until 2 s of audio).
    av_lag_ms : float
        Latest arrival-based audio time minus its sample-count stamp.
    markers : int
        Bright spots in the latest frame (markers, most likely).
    bytes_written : int
        File size so far.
    """

    elapsed_s: float
    frames: int
    fps: float
    dropped: int
    missed: int
    queue_depth: int
    queue_max: int
    period_error_ms: float
    audio_samples: int
    audio_overruns: int
    audio_rms_dbfs: float
    audio_peak_dbfs: float
    drift_ppm: float | None
    av_lag_ms: float
    markers: int
    bytes_written: int

    def to_stats(self) -> dict[str, float | int]:
        """The ``/facecap/stats`` message (drift left out until it is measured)."""
        stats = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        return {k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()}

    def line(self) -> str:
        """One line for a terminal, e.g. ``00:01:23  30.0 fps  0 dropped  ...``."""
        minutes, seconds = divmod(int(self.elapsed_s), 60)
        hours, minutes = divmod(minutes, 60)
        audio = (
            f"audio {self.audio_rms_dbfs:.0f} dBFS (peak {self.audio_peak_dbfs:.0f})"
            if self.audio_samples
            else "no audio"
        )
        drift = f"  drift {self.drift_ppm:+.0f} ppm" if self.drift_ppm is not None else ""
        clip = "  CLIPPING" if self.audio_peak_dbfs >= -0.1 else ""
        return (
            f"{hours:02d}:{minutes:02d}:{seconds:02d}  {self.fps:5.1f} fps  "
            f"{self.dropped + self.missed} dropped  {audio}{clip}  {self.markers} markers"
            f"{drift}  {self.bytes_written / 1e6:.1f} MB"
        )


@dataclass(frozen=True)
class RecordResult:
    """What a recording wrote.

    Attributes
    ----------
    path : Path
    frames : int
        Frames in the file.
    dropped, missed : int
        As in :class:`RecordStatus`; their sum is the total of the file's sequence gaps.
    audio_samples, audio_overruns : int
    audio_rate_hz, audio_channels : int
        0 without audio.
    video_s : float
        Time from the first to just past the last frame (frames / nominal rate if none lost).
    drift_ppm : float or None
        Audio clock against the recorder's, fitted over the take (None: under 2 s of audio).
    stop_reason : StopReason
    stop_detail : str
        What happened, in words.
    bytes_written : int
    cpu_s : dict[str, float]
        CPU seconds of each recorder thread (``video``, ``audio``, ``writer``, ``main``).
    emulation_cpu_s : float
        Of those, what the sources spent emulating hardware (rendering, decoding).
    notes : tuple[str, ...]
        Things the user should know (a format the camera did not grant, ...).
    measured_fps : float or None
        Frames the source delivered a second over the take, as stamped, drops in the camera
        and the recorder included (None with under two frames); a camera's nominal rate is
        ``fps`` in the session's metadata.
    """

    path: Path
    frames: int
    dropped: int
    missed: int
    audio_samples: int
    audio_overruns: int
    audio_rate_hz: int
    audio_channels: int
    video_s: float
    drift_ppm: float | None
    stop_reason: StopReason
    stop_detail: str
    bytes_written: int
    cpu_s: dict[str, float]
    emulation_cpu_s: float
    notes: tuple[str, ...] = ()
    measured_fps: float | None = None

    @property
    def recorder_cpu_s(self) -> float:
        """CPU seconds of the recorder itself: its threads minus the emulated hardware."""
        return sum(self.cpu_s.values()) - self.emulation_cpu_s

    def summary(self) -> str:
        """One line: what was written and why it stopped."""
        audio = (
            f", {self.audio_samples / self.audio_rate_hz:.1f} s of audio"
            if self.audio_rate_hz
            else ", no audio"
        )
        drift = f", drift {self.drift_ppm:+.1f} ppm" if self.drift_ppm is not None else ""
        return (
            f"wrote {self.path}: {self.frames} frames ({self.video_s:.1f} s, "
            f"{self.dropped + self.missed} dropped){audio}{drift}, "
            f"{self.bytes_written / 1e6:.1f} MB; stopped: {self.stop_detail}"
        )


class RecordObserver:
    """Watches a take as it is written: a live view, a Lab Streaming Layer outlet, ...

    The recorder calls :meth:`start` once, before the output file is begun (so an observer
    that cannot start, e.g. a port in use, stops the take before anything is written); then,
    from its writer thread, :meth:`frame` for every frame written, :meth:`audio` for every
    block written and :meth:`status` once a second; and :meth:`close` once at the end, also
    after a fault or when :meth:`start` was never reached. Those run in the writer's thread:
    they must return within a fraction of a frame period (hand heavy work to a thread of
    your own) and must not raise. The methods here do nothing; override those you need. Lines
    in an optional ``notes`` attribute after :meth:`start` are shown to the user, as sources'
    are.
    """

    def start(self, meta: SessionMeta) -> None:
        """The take's format (size, rate, ``clock_origin_ns``); may raise a FacecapError."""

    def frame(self, sequence: int, time_ns: int, image: np.ndarray) -> None:
        """A frame as stored (floor applied, region cropped); ``time_ns`` on the recorder's
        monotonic clock (``+ meta.clock_origin_ns`` is Unix time). Do not modify ``image``."""

    def audio(self, time_ns: int, samples: np.ndarray) -> None:
        """An audio block as stored, (n, channels) int16, its first sample at ``time_ns``."""

    def status(self, status: RecordStatus) -> None:
        """The once-a-second :class:`RecordStatus` (also written as ``/facecap/stats``)."""

    def close(self) -> None:
        """The take has ended; release what :meth:`start` opened."""
