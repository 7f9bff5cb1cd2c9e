"""Import an archived video (AVI, MP4, ... and optionally its WAV) into a session, at full speed.

Older set-ups recorded a video file and a WAV file side by side. ``import_video`` writes them as
a session like ``facecap record`` does (gray frames, pixel floor, region of interest, the same
metadata), without pacing: frame k is stamped ``k / fps`` after the first, ``fps`` being the
container's frame rate, and the audio's first sample is at the first frame's time (shifted by
``audio_offset_ms`` if the two did not start together).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile

from facecap.errors import ParameterError, SourceError
from facecap.paths import check_not_inputs
from facecap.record.sources import open_audio_file, open_video_file, read_frame
from facecap.record.storage import Roi, apply_floor
from facecap.session import Compression, SessionMeta, SessionWriter

__all__ = ["ImportParams", "ImportResult", "import_video"]

AUDIO_BLOCK = 1024


@dataclass(frozen=True)
class ImportParams:
    """Options of ``facecap import``.

    Parameters
    ----------
    video : Path
        The video file (any format OpenCV reads).
    output : Path
        Session file to write.
    audio : Path, optional
        The WAV (or any file soundfile reads, 8-48 kHz, mono or stereo) recorded with it.
    fps : float, optional
        Frame rate to use instead of the container's (needed when it states none).
    audio_offset_ms : float
        The audio's first sample is this much after the first frame (negative: before).
    pixel_floor : int
        As for ``facecap record``: pixels below it are stored as 0 (0 to 255).
    roi : Roi, optional
        Keep only this region.
    compression : Compression
    subject, notes : str
    overwrite : bool

    Raises
    ------
    ParameterError
        A value is out of range; the message names the option.
    """

    video: Path
    output: Path
    audio: Path | None = None
    fps: float | None = None
    audio_offset_ms: float = 0.0
    pixel_floor: int = 40
    roi: Roi | None = None
    compression: Compression = Compression.ZSTD
    subject: str = ""
    notes: str = ""
    overwrite: bool = False

    def __post_init__(self) -> None:
        for name in ("video", "output", "audio"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, Path(value))
        if self.fps is not None and not (math.isfinite(self.fps) and 0 < self.fps <= 1000):
            raise ParameterError(f"--fps {self.fps}: must be > 0 (up to 1000)")
        if not 0 <= self.pixel_floor <= 255:
            raise ParameterError(f"--floor {self.pixel_floor}: must be 0 to 255")
        if not math.isfinite(self.audio_offset_ms) or abs(self.audio_offset_ms) > 3_600_000:
            raise ParameterError(f"--audio-offset {self.audio_offset_ms}: must be within an hour")


@dataclass(frozen=True)
class ImportResult:
    """What ``import_video`` wrote.

    ``container_frames`` is the frame count the container states (0 if it states none);
    ``frames`` the frames actually decoded and written.
    """

    path: Path
    frames: int
    container_frames: int
    width: int
    height: int
    fps: float
    audio_samples: int
    audio_rate_hz: int
    seconds_taken: float
    bytes_written: int

    def summary(self) -> str:
        """One line for the terminal."""
        audio = (
            f", {self.audio_samples / self.audio_rate_hz:.1f} s of audio"
            if self.audio_rate_hz
            else ""
        )
        stated = (
            ""
            if self.container_frames in (0, self.frames)
            else f" (the container says {self.container_frames})"
        )
        return (
            f"wrote {self.path}: {self.frames} frames{stated} {self.width}x{self.height} at "
            f"{self.fps:g} fps{audio}, {self.bytes_written / 1e6:.1f} MB in "
            f"{self.seconds_taken:.1f} s"
        )


def import_video(params: ImportParams) -> ImportResult:
    """Write ``params.video`` (and ``params.audio``) as a session file.

    Raises
    ------
    SourceError
        The video or audio cannot be read, is empty, or the video states no frame rate (pass
        ``fps``).
    ParameterError
        The region of interest does not fit the frames, or the output is the video or the WAV
        (by file identity: links too).
    SessionError
        The output exists (without ``overwrite``) or cannot be created.
    """
    check_not_inputs([params.output], [params.video, *([params.audio] if params.audio else [])])
    started = time.perf_counter()
    with contextlib.ExitStack() as files:
        info = open_video_file(params.video)
        files.callback(info.capture.release)
        fps = params.fps or info.fps
        if not fps:
            raise SourceError(f"{params.video} does not state its frame rate; pass --fps")
        roi = params.roi
        if roi is not None:
            roi.check_inside(info.width, info.height, str(params.video))
        width, height = (roi.width, roi.height) if roi else (info.width, info.height)
        wav = None
        if params.audio is not None:
            wav = files.enter_context(open_audio_file(params.audio))
        offset_ns = round(params.audio_offset_ms * 1e6)
        video_t0 = max(0, -offset_ns)  # times stay >= 0
        meta = SessionMeta(
            width=width,
            height=height,
            fps=fps,
            video_source=f"file:{params.video}",
            audio_source=f"file:{params.audio}" if params.audio is not None else "none",
            pixel_floor=params.pixel_floor,
            audio_sample_rate_hz=wav.samplerate if wav is not None else 0,
            audio_channels=wav.channels if wav is not None else 0,
            subject=params.subject,
            notes=params.notes,
            # Unknown: take the file's modification time as the end of the recording.
            clock_origin_ns=params.video.stat().st_mtime_ns
            - round(info.frame_count * 1e9 / fps)
            - video_t0,
            extra={
                "recorder": "facecap import",
                "timestamp": "frame k at k / fps, from the container's frame rate",
                "video.file_frames": str(info.frame_count),
                "video.file_fps": f"{info.fps:g}",
                "audio_offset_ms": f"{params.audio_offset_ms:g}",
                "compression": params.compression.value,
            }
            | ({"roi": str(roi)} if roi else {}),
        )
        writer = files.enter_context(
            SessionWriter(
                params.output, meta, compression=params.compression, overwrite=params.overwrite
            )
        )
        audio = _AudioFeed(wav, writer, video_t0 + offset_ns) if wav is not None else None
        image: np.ndarray | None = info.first
        frames = 0
        while image is not None:
            time_ns = video_t0 + round(frames * 1e9 / fps)
            if audio is not None:
                audio.write_until(time_ns)
            stored = roi.crop(image) if roi else image
            writer.write_frame(apply_floor(stored, params.pixel_floor), time_ns, frames)
            frames += 1
            image = read_frame(info.capture, params.video, image.shape)
        if audio is not None:
            audio.write_until(None)
    return ImportResult(
        path=params.output,
        frames=frames,
        container_frames=info.frame_count,
        width=width,
        height=height,
        fps=fps,
        audio_samples=audio.samples if audio is not None else 0,
        audio_rate_hz=wav.samplerate if wav is not None else 0,
        seconds_taken=time.perf_counter() - started,
        bytes_written=writer.bytes_written,
    )


class _AudioFeed:
    """Writes an audio file's blocks into the session, in time order with the frames."""

    def __init__(self, wav: soundfile.SoundFile, writer: SessionWriter, t0_ns: int) -> None:
        self.wav, self.writer, self.t0_ns = wav, writer, t0_ns
        self.samples = 0

    def write_until(self, time_ns: int | None) -> None:
        """Write the blocks that start at or before ``time_ns`` (all that is left if None)."""
        while time_ns is None or self._stamp() <= time_ns:
            block = self.wav.read(AUDIO_BLOCK, dtype="int16", always_2d=True)
            if len(block) == 0:
                return
            self.writer.write_audio(block, self._stamp())
            self.samples += len(block)

    def _stamp(self) -> int:
        return self.t0_ns + round(self.samples * 1e9 / self.wav.samplerate)
