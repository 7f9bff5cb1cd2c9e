"""Video and audio files played as a camera and a sound card, paced in real time; and the
checks :mod:`facecap.record.importer` shares to open them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import soundfile

from facecap.errors import SourceError
from facecap.record.clock import Clock, Pacer
from facecap.record.media import (
    BLOCKS_PER_SECOND,
    AudioChunk,
    VideoFrame,
    camera_pacer,
    cpu_timer,
    quiet_opencv,
    to_channels,
    to_gray,
)
from facecap.record.resample import Resampler

__all__ = [
    "LoopPeriod",
    "VideoFile",
    "VideoFileInfo",
    "WavFile",
    "count_frames",
    "open_audio_file",
    "open_video_file",
    "read_frame",
]


@dataclass(eq=False)
class VideoFileInfo:
    """An opened video file: its capture, format, and its first frame (already read)."""

    capture: cv2.VideoCapture
    width: int
    height: int
    fps: float
    frame_count: int  # as the container states it; 0 if it does not
    first: np.ndarray = field(repr=False)


def open_video_file(path: str | Path) -> VideoFileInfo:
    """Open a video file and read its first frame, to know it is readable.

    Raises
    ------
    SourceError
        The file is missing, a folder, not a video OpenCV decodes, or has no frames.
    """
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path} does not exist; check the name and folder")
    if path.is_dir():
        raise SourceError(f"{path} is a folder; pass a video file (AVI, MP4, ...)")
    with quiet_opencv():
        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            raise SourceError(
                f"OpenCV cannot read {path}: not a video, or a codec it lacks; convert it "
                "(e.g. ffmpeg -i IN -c:v mjpeg OUT.avi)"
            )
        ok, first = capture.read()
    if not ok or first is None:
        capture.release()
        raise SourceError(f"{path} has no frames; pass a video with at least one frame")
    fps = capture.get(cv2.CAP_PROP_FPS)
    count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
    gray = to_gray(first)
    return VideoFileInfo(
        capture,
        width=gray.shape[1],
        height=gray.shape[0],
        fps=fps if math.isfinite(fps) and fps > 0 else 0.0,
        frame_count=int(count) if math.isfinite(count) and count > 0 else 0,
        first=gray,
    )


def read_frame(capture: cv2.VideoCapture, path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    """The next frame of an opened video file, gray; None at its end.

    Raises
    ------
    SourceError
        The frame is not of ``shape`` (height, width), the size of the file's first frame.
    """
    try:
        ok, image = capture.read()
    except cv2.error as error:
        raise SourceError(
            f"{path}: a frame cannot be decoded ({error.msg}); the file is damaged"
        ) from None
    if not ok or image is None:
        return None
    gray = to_gray(image)
    if gray.shape != shape:
        raise SourceError(
            f"{path} changes frame size mid-file ({gray.shape[1]}x{gray.shape[0]}, not "
            f"{shape[1]}x{shape[0]}); re-encode it at one size"
        )
    return gray


@dataclass(frozen=True)
class LoopPeriod:
    """What a looped video file and WAV file restart at together: every ``frames`` frames at
    ``fps``, so the sound stays on its frames however many times they loop."""

    frames: int
    fps: float

    def start_sample(self, loop: int, rate_hz: int) -> int:
        """The first sample of loop ``loop`` (from 0) at ``rate_hz``; exact over any number."""
        return round(loop * self.frames * rate_hz / self.fps)


def count_frames(path: Path) -> int:
    """Frames in a video file, counted by reading through it (for containers that do not say)."""
    with quiet_opencv():
        capture = cv2.VideoCapture(str(path))
        count = 0
        while capture.grab():
            count += 1
        capture.release()
    return count


class VideoFile:
    """A video file played as a camera: frame k at ``t0 + k / fps``, paced in real time.

    Each frame is decoded before its deadline and stamped with it. Like a camera driver it
    queues ``CAMERA_BUFFER_FRAMES`` for a late reader; a frame beyond that is skipped (a
    sequence gap). With ``loop`` the frame counter runs on and the file restarts every
    ``loop_period.frames`` frames: the count its container states (read through once if it
    states none), the last frame held if it has fewer.
    """

    def __init__(self, path: str | Path, *, fps: float | None = None, loop: bool = False) -> None:
        self.path = Path(path)
        info = open_video_file(self.path)
        self._capture = info.capture
        self._pending: np.ndarray | None = info.first
        if not (fps or info.fps):
            self._capture.release()
            raise SourceError(f"{self.path} does not state its frame rate; pass --fps")
        self.fps = float(fps or info.fps)
        self.width, self.height = info.width, info.height
        self.loop = loop
        self.spec = f"file:{self.path}"
        self.info = {"video.file_fps": f"{info.fps:g}", "video.file_frames": str(info.frame_count)}
        self.emulation_cpu_s = 0.0
        self._pacer: Pacer | None = None
        self.loop_period: LoopPeriod | None = None
        if loop:
            self.loop_period = LoopPeriod(info.frame_count or count_frames(self.path), self.fps)
        self._last = info.first
        self._in_pass = 1  # frames of this pass through the file decoded (the first is)

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._pacer = camera_pacer(clock, self.fps, t0_ns)

    def read(self) -> VideoFrame | None:
        if self._pacer is None:
            raise SourceError(f"{self.spec} was read before start()")
        if self._pending is None:
            self._pending = self._decode()
        tick = self._pacer.wait()
        for _ in range(tick.skipped):  # frames whose moment has passed
            self._pending = self._decode()
        frame, self._pending = self._pending, None
        if frame is None:
            return None
        return VideoFrame(tick.index, tick.deadline_ns, frame)

    def _decode(self) -> np.ndarray | None:
        """The next frame of the file (with ``loop``: of the loop); None at its end."""
        with cpu_timer(self):
            if self.loop_period is not None and self._in_pass >= self.loop_period.frames:
                self._capture.release()
                again = open_video_file(self.path)
                self._capture, self._last, self._in_pass = again.capture, again.first, 1
                return again.first
            image = read_frame(self._capture, self.path, (self.height, self.width))
            if image is None and self.loop_period is not None:
                image = self._last  # fewer frames than the container states
            self._in_pass += 1
            self._last = image if image is not None else self._last
            return image

    def close(self) -> None:
        self._capture.release()


class WavFile:
    """An audio file played as a sound card: 20 ms blocks paced at its sample rate, its first
    sample at the start of the take (with a video file, as the two were recorded).

    Parameters
    ----------
    path : str or Path
    rate_hz : int, optional
        The rate to play it at (None: the file's own). Another rate than the file's is
        resampled as it plays (:class:`~facecap.record.resample.Resampler`) and said so in
        ``notes``.
    channels : int, optional
        1 or 2; a stereo file is mixed down to mono, a mono one duplicated (None: the file's).
    loop : bool
        Restart at the end.
    loop_period : LoopPeriod, optional
        With ``loop``: restart with the video file instead, at each of its loops (the file
        cut short there, or silence after its end until then).

    Raises
    ------
    SourceError
        Missing or unreadable, empty, outside 8-48 kHz or with more than 2 channels.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        rate_hz: int | None = None,
        channels: int | None = None,
        loop: bool = False,
        loop_period: LoopPeriod | None = None,
    ) -> None:
        self.path = Path(path)
        self.file = open_audio_file(self.path)
        file_rate = self.file.samplerate
        self.sample_rate_hz = rate = rate_hz or file_rate
        self.file_channels = self.file.channels
        self.channels = channels or self.file_channels
        self.loop = loop
        self.loop_period = loop_period if loop else None
        self.block = rate // BLOCKS_PER_SECOND
        self.spec = f"file:{self.path}"
        self.info = {
            "audio.file_channels": str(self.file_channels),
            "audio.file_rate_hz": str(file_rate),
        }
        self.notes: list[str] = []
        self._file_rate_hz = file_rate
        self._resampler: Resampler | None = None
        self._played = 0  # samples handed out (at the rate played)
        self._loops = 0  # loops begun after the first
        if rate != file_rate:
            self._resampler = self._new_resampler()
            self.notes.append(
                f"{self.path} is {file_rate} Hz: resampled to the {rate} Hz asked as it plays "
                "(leave out --audio-rate to record it as it is)"
            )
        self.emulation_cpu_s = 0.0
        self._pacer: Pacer | None = None
        self._start_ns = 0

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._start_ns = t0_ns  # sample 0 with frame 0, as the two files were recorded
        period_ns = self.block * 1e9 / self.sample_rate_hz
        self._pacer = Pacer(
            clock, period_ns, self._start_ns + round(period_ns), buffer=None, spin_ns=0
        )

    def read(self) -> AudioChunk | None:
        if self._pacer is None:
            raise SourceError(f"{self.spec} was read before start()")
        tick = self._pacer.wait()
        with cpu_timer(self):  # reading and resampling stand in for the sound card
            data = self._next(self.block)
        if len(data) == 0:
            return None
        samples = to_channels(data, self.channels)
        duration_ns = round(len(samples) * 1e9 / self.sample_rate_hz)
        return AudioChunk(samples, tick.woke_ns - duration_ns)

    def _next(self, n: int) -> np.ndarray:
        """The next ``n`` samples played, (m, file channels) int16; fewer only at the end
        (without ``loop``)."""
        parts: list[np.ndarray] = []
        want = n
        while want:
            if self.loop_period is not None:
                end = self.loop_period.start_sample(self._loops + 1, self.sample_rate_hz)
                take = min(want, end - self._played)
                data = self._pass(take)
                gap = np.zeros((take - len(data), self.file_channels), np.int16)  # silence
                data = np.concatenate([data, gap]) if len(gap) else data
            else:
                data = self._pass(want)
                end = self._played + len(data) if len(data) < want else -1
            parts.append(data)
            want -= len(data)
            self._played += len(data)
            if self._played == end:
                if not self.loop:
                    break
                self._loops += 1
                self._restart()
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def _pass(self, n: int) -> np.ndarray:
        """Up to ``n`` more samples of this pass through the file, at the rate played."""
        if self._resampler is not None:
            return self._resampler.read(n)
        return self._read_file(n)

    def _read_file(self, n: int) -> np.ndarray:
        return self.file.read(n, dtype="int16", always_2d=True)

    def _new_resampler(self) -> Resampler:
        return Resampler(
            self._read_file, self._file_rate_hz, self.sample_rate_hz, self.file_channels
        )

    def _restart(self) -> None:
        """The file from its start again."""
        self.file.seek(0)
        if self._resampler is not None:
            self._resampler = self._new_resampler()

    def close(self) -> None:
        self.file.close()


def open_audio_file(path: Path) -> soundfile.SoundFile:
    """Open an audio file for reading and check it fits a session.

    Raises
    ------
    SourceError
        Missing, unreadable, empty, outside 8000-48000 Hz or more than 2 channels.
    """
    if not path.exists():
        raise SourceError(f"{path} does not exist; check the name and folder")
    try:
        f = soundfile.SoundFile(path)
    except (soundfile.LibsndfileError, RuntimeError) as error:
        raise SourceError(f"cannot read {path} as audio ({error}); pass a WAV file") from None
    problem = None
    if f.frames == 0:
        problem = f"{path} has no samples; pass a WAV with audio in it"
    elif not 8000 <= f.samplerate <= 48000:
        problem = (
            f"{path} is {f.samplerate} Hz; sessions take 8000 to 48000 Hz: resample it first "
            f"(e.g. sox IN.wav -r 48000 OUT.wav)"
        )
    elif f.channels > 2:
        problem = f"{path} has {f.channels} channels; sessions take mono or stereo"
    if problem is not None:
        f.close()
        raise SourceError(problem)
    return f
