"""Where frames and samples come from: cameras, microphones, files and the synthetic face.

Every video source is a :class:`VideoSource` and every audio source an :class:`AudioSource`,
two small protocols, so the recorder treats a webcam, a video file paced in real time and the
synthetic face alike, and tests can add their own fakes.

Specs (what ``--source`` and ``--audio`` take):

========================  =====================================================================
``camera:N``              OpenCV camera N; ``--size`` and ``--fps`` are requested from it
``/dev/video0``, URL      the same, by device path or stream URL (``rtsp://...``)
``file:PATH``             any video OpenCV reads, paced at its own frame rate (``--fps`` to
                          override), restarted at its end with ``loop``
``synthetic:SCENARIO``    the synthetic face (:class:`facecap.synth.SynthTake`), rendered at
                          the instant each frame is taken
``mic`` / ``mic:DEVICE``  a sound card input (the ``sounddevice`` package, extra ``live``)
``file:WAV``              any file soundfile reads, paced at its sample rate (resampled if
                          another rate is asked)
``synthetic``             the synthetic face's speech, with the sync click
``none``                  no audio
========================  =====================================================================

Times. A frame's ``time_ns`` is the middle of its exposure on the recorder's clock. An emulated
camera (file, synthetic) exposes frame k at ``t0 + k / fps`` exactly and delivers it when its
pacer wakes for it. A real camera's frame is stamped when OpenCV's ``grab()`` returns: the best
estimate available, late by the camera's transfer latency (a few ms to a frame; the sync flash
measures it). An audio chunk carries the source's estimate of its first sample's time from its
arrival; the recorder turns those into stamps that follow the sample count (see
:mod:`facecap.record.recorder`).
"""

from __future__ import annotations

import enum
import glob
import math
import queue
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import cv2
import numpy as np
import soundfile

from facecap.errors import ParameterError, SourceError
from facecap.record.clock import Clock, Pacer
from facecap.record.resample import Resampler
from facecap.synth import SCENARIOS, GroundTruth, SynthParams, SynthTake
from facecap.synth.audio import AudioTrack

__all__ = [
    "AudioChunk",
    "AudioKind",
    "AudioSource",
    "AudioSpec",
    "SourceParams",
    "Sources",
    "SyncFlash",
    "VideoFrame",
    "VideoKind",
    "VideoSource",
    "VideoSpec",
    "open_audio_file",
    "open_sources",
    "open_video_file",
    "parse_audio_spec",
    "parse_video_spec",
    "read_frame",
    "to_channels",
    "to_gray",
]

#: Audio blocks of emulated sound cards and of the microphone: 20 ms.
BLOCKS_PER_SECOND = 50
#: A synthetic take without --seconds is built this long (it ends the recording then).
SYNTHETIC_TAKE_S = 4 * 3600.0
#: Frames an emulated camera queues for a late reader, as a V4L2 driver does.
CAMERA_BUFFER_FRAMES = 4
#: A camera that fails this long in a row has stopped (unplugged).
CAMERA_GIVE_UP_S = 1.0
#: No microphone block for this long: the device has stopped.
MIC_TIMEOUT_S = 2.0


# --- what a source delivers, and the two protocols ---------------------------------------------


@dataclass(frozen=True, eq=False)
class VideoFrame:
    """One frame from a video source.

    Attributes
    ----------
    index : int
        Frame counter from 0; a gap means frames the source produced but the recorder missed.
    time_ns : int
        Middle of the exposure on the recorder's clock (best estimate; see the module notes).
    image : np.ndarray, shape (height, width), uint8 or uint16
        Gray image.
    """

    index: int
    time_ns: int
    image: np.ndarray


@dataclass(frozen=True, eq=False)
class AudioChunk:
    """One block of audio from an audio source.

    Attributes
    ----------
    samples : np.ndarray, shape (n, channels), int16
    first_sample_ns : int
        The source's estimate of its first sample's time on the recorder's clock (e.g. the
        arrival time minus the block's duration); only the earliest-consistent estimates count.
    overrun : bool
        The device reported losing samples before this block (its buffer overflowed; how many
        it does not say).
    lost_samples : int
        Samples known to be lost just before this block (the source's own queue was full);
        the recorder counts them, so later stamps stay right.
    """

    samples: np.ndarray
    first_sample_ns: int
    overrun: bool = False
    lost_samples: int = 0


class VideoSource(Protocol):
    """A camera or its stand-in.

    Attributes ``spec`` (what the session's metadata says it was), ``width``, ``height`` and
    ``fps`` (nominal) are known once it is open. Optional attributes the recorder reads if
    present: ``info`` (a ``str -> str`` map stored in the session metadata), ``notes`` (lines
    the user should see at start, e.g. a format the camera did not grant) and
    ``emulation_cpu_s`` (CPU seconds spent emulating hardware, e.g. rendering or decoding,
    which benchmarks leave out of the recorder's own cost).
    """

    spec: str
    width: int
    height: int
    fps: float

    def start(self, clock: Clock, t0_ns: int) -> None:
        """Begin delivering; paced sources put frame 0 at ``t0_ns``."""
        ...

    def read(self) -> VideoFrame | None:
        """Block until the next frame; None when the source has ended (a file's end).

        Raises SourceError when the source fails (a camera unplugged)."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


class AudioSource(Protocol):
    """A sound card or its stand-in; attributes as for :class:`VideoSource`."""

    spec: str
    sample_rate_hz: int
    channels: int

    def start(self, clock: Clock, t0_ns: int) -> None:
        """Begin delivering (the sample clock starts now)."""
        ...

    def read(self) -> AudioChunk | None:
        """Block until the next chunk; None when the source has ended.

        Raises SourceError when the device fails."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


# --- specs -----------------------------------------------------------------------------------


class VideoKind(enum.Enum):
    """Kinds of video source."""

    CAMERA = "camera"
    DEVICE = "device"
    FILE = "file"
    SYNTHETIC = "synthetic"


class AudioKind(enum.Enum):
    """Kinds of audio source."""

    MIC = "mic"
    FILE = "file"
    SYNTHETIC = "synthetic"
    NONE = "none"


@dataclass(frozen=True)
class VideoSpec:
    """A parsed ``--source``: its kind and target (camera index, device, path or scenario)."""

    kind: VideoKind
    target: str

    def __str__(self) -> str:
        return self.target if self.kind is VideoKind.DEVICE else f"{self.kind.value}:{self.target}"


@dataclass(frozen=True)
class AudioSpec:
    """A parsed ``--audio``: its kind and target (device, path; empty for the others)."""

    kind: AudioKind
    target: str = ""

    def __str__(self) -> str:
        return f"{self.kind.value}:{self.target}" if self.target else self.kind.value


def parse_video_spec(text: str) -> VideoSpec:
    """Parse a ``--source`` value (see the module notes).

    Raises
    ------
    ParameterError
        Not one of the forms; the message lists them and the scenarios.
    """
    kind, _, target = text.partition(":")
    if text.startswith("/dev/") or "://" in text:
        return VideoSpec(VideoKind.DEVICE, text)
    if kind == "camera":
        if not target:
            target = "0"
        if not target.isdigit():
            raise ParameterError(
                f"--source {text!r}: the camera index must be a number, e.g. camera:0"
            )
        return VideoSpec(VideoKind.CAMERA, str(int(target)))
    if kind == "file" and target:
        return VideoSpec(VideoKind.FILE, target)
    if kind == "synthetic":
        scenario = target or "speech"
        if scenario not in SCENARIOS:
            raise ParameterError(
                f"--source {text!r}: no scenario {scenario!r}; choose one of: "
                f"{', '.join(SCENARIOS)}"
            )
        return VideoSpec(VideoKind.SYNTHETIC, scenario)
    raise ParameterError(
        f"--source {text!r} is not a video source; use camera:N, a device path (/dev/video0) or "
        f"URL, file:VIDEO or synthetic:SCENARIO (scenarios: {', '.join(SCENARIOS)})"
    )


def parse_audio_spec(text: str) -> AudioSpec:
    """Parse an ``--audio`` value: ``mic[:DEVICE]``, ``file:WAV``, ``synthetic`` or ``none``.

    Raises
    ------
    ParameterError
        Not one of the forms.
    """
    kind, _, target = text.partition(":")
    if kind == "mic":
        return AudioSpec(AudioKind.MIC, target)
    if kind == "file" and target:
        return AudioSpec(AudioKind.FILE, target)
    if text in ("synthetic", "none"):
        return AudioSpec(AudioKind(text))
    raise ParameterError(
        f"--audio {text!r} is not an audio source; use mic, mic:DEVICE, file:WAV, synthetic or none"
    )


@dataclass(frozen=True)
class SourceParams:
    """Which sources to open, and the format to ask of them.

    Parameters
    ----------
    video : VideoSpec or str
        ``--source``; a string is parsed with :func:`parse_video_spec`.
    audio : AudioSpec or str
        ``--audio``; parsed with :func:`parse_audio_spec`.
    width, height : int, optional
        Frame size to ask of a camera, or to render the synthetic face at (default 640×480); a
        video file records at its own size. Both or neither.
    fps : float, optional
        Frame rate to ask of a camera (30, 60 and 120 are common), to render at (default 30),
        or to pace a file at (default: the rate its container states).
    audio_rate_hz : int, optional
        8000 to 48000; default 48000, or a WAV file's own rate (a WAV at another rate is
        resampled as it plays).
    audio_channels : int, optional
        1 or 2; default 1, or a WAV file's own (mixed down or duplicated if asked).
    loop : bool
        Restart file sources at their end; a video file and a WAV restart together, at the
        video's end (:class:`LoopPeriod`), so they never drift apart.
    seed : int
        The synthetic face's seed.
    take_s : float, optional
        Length of the synthetic take (the recording's duration; default 4 h).

    Raises
    ------
    ParameterError
        A spec or a value is out of range; the message names the option.
    """

    video: VideoSpec | str = "camera:0"
    audio: AudioSpec | str = "mic"
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    audio_rate_hz: int | None = None
    audio_channels: int | None = None
    loop: bool = False
    seed: int = 0
    take_s: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.video, str):
            object.__setattr__(self, "video", parse_video_spec(self.video))
        if isinstance(self.audio, str):
            object.__setattr__(self, "audio", parse_audio_spec(self.audio))
        if (self.width is None) != (self.height is None):
            raise ParameterError("--size needs both width and height, e.g. 640x480")
        if self.width is not None and self.height is not None:
            if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
                raise ParameterError(
                    f"--size {self.width}x{self.height}: width and height must be 16 to 8192"
                )
            if self.video_spec.kind is VideoKind.FILE:
                raise ParameterError(
                    f"--size: {self.video_spec} records at its own size; leave out --size "
                    "(--roi crops)"
                )
        if self.fps is not None and not (math.isfinite(self.fps) and 1.0 <= self.fps <= 240.0):
            raise ParameterError(f"--fps {self.fps}: must be 1 to 240 (30, 60, 120 are common)")
        if self.audio_rate_hz is not None and not 8000 <= self.audio_rate_hz <= 48000:
            raise ParameterError(f"--audio-rate {self.audio_rate_hz}: must be 8000 to 48000 Hz")
        if self.audio_channels is not None and self.audio_channels not in (1, 2):
            raise ParameterError(f"--audio-channels {self.audio_channels}: must be 1 or 2")
        if self.take_s is not None and not (math.isfinite(self.take_s) and self.take_s > 0):
            raise ParameterError(f"take_s must be > 0 seconds, got {self.take_s}")

    @property
    def video_spec(self) -> VideoSpec:
        """``video``, parsed."""
        return self.video if isinstance(self.video, VideoSpec) else parse_video_spec(self.video)

    @property
    def audio_spec(self) -> AudioSpec:
        """``audio``, parsed."""
        return self.audio if isinstance(self.audio, AudioSpec) else parse_audio_spec(self.audio)


class Sources(NamedTuple):
    """An open video source and, unless ``--audio none``, an audio source."""

    video: VideoSource
    audio: AudioSource | None


def open_sources(params: SourceParams) -> Sources:
    """Open the sources ``params`` names.

    The synthetic video and audio share one :class:`~facecap.synth.SynthTake` (speech moves
    the lips and makes the sound) and a :class:`SyncFlash`, so the click sits where the flash
    frame was exposed.

    Raises
    ------
    SourceError
        A device or file cannot be opened; the message says what can.
    ParameterError
        An option does not fit the source.
    """
    vspec, aspec = params.video_spec, params.audio_spec
    synthetic = vspec.kind is VideoKind.SYNTHETIC
    take = _synth_take(vspec.target, params) if synthetic else None
    flash = SyncFlash() if synthetic else None
    video: VideoSource
    if take is not None:
        video = SyntheticVideo(take, flash)
    elif vspec.kind is VideoKind.FILE:
        video = VideoFile(vspec.target, fps=params.fps, loop=params.loop)
    else:
        target: int | str = int(vspec.target) if vspec.kind is VideoKind.CAMERA else vspec.target
        video = Camera(target, width=params.width, height=params.height, fps=params.fps)
    try:
        audio = _open_audio(aspec, params, take, flash, getattr(video, "loop_period", None))
    except BaseException:
        video.close()
        raise
    return Sources(video, audio)


def _open_audio(
    spec: AudioSpec,
    params: SourceParams,
    take: SynthTake | None,
    flash: SyncFlash | None,
    loop_period: LoopPeriod | None,
) -> AudioSource | None:
    rate, channels = params.audio_rate_hz, params.audio_channels
    if spec.kind is AudioKind.NONE:
        return None
    if spec.kind is AudioKind.FILE:
        return WavFile(
            spec.target, rate_hz=rate, channels=channels, loop=params.loop, loop_period=loop_period
        )
    if spec.kind is AudioKind.MIC:
        return Microphone(spec.target or None, rate_hz=rate or 48000, channels=channels or 1)
    return SyntheticAudio(
        take or _synth_take("speech", params),
        rate_hz=rate or 48000,
        channels=channels or 1,
        flash=flash,
    )


def _synth_take(scenario: str, params: SourceParams) -> SynthTake:
    fps = params.fps or 30.0
    synth = SynthParams(
        seconds=min(max(params.take_s or SYNTHETIC_TAKE_S, 1.0), 86_400.0),
        seed=params.seed,
        fps=fps,
        width=params.width or 640,
        height=params.height or 480,
        exposure_ms=min(8.0, 800.0 / fps),
        jitter_ms=0.0,
        audio_channels=0,  # SyntheticAudio makes its own track at the recording's format
        pixel_floor=0,  # the recorder applies its own floor, as it does to a camera's frames
    )
    return SynthTake(scenario, synth)


# --- the synthetic face ----------------------------------------------------------------------


@dataclass
class SyncFlash:
    """When the synthetic face's sync flash lights, shared by its video and audio sources.

    The video source sets it when it starts (the deadline of the flash frame, the instant that
    frame is exposed); the audio source puts its click at that instant of its own sample clock.
    """

    time_ns: int | None = None


def _camera_pacer(clock: Clock, fps: float, t0_ns: int) -> Pacer:
    """The schedule of an emulated camera. Its frames are stamped with their deadlines (the
    exposure instants), so waking a little late costs nothing but delivery time: it sleeps
    without spinning, which would cost a few % of a core for no precision in the file."""
    return Pacer(clock, 1e9 / fps, t0_ns, buffer=CAMERA_BUFFER_FRAMES, spin_ns=0)


@contextmanager
def _cpu_timer(owner: Any) -> Iterator[None]:
    """Add this thread's CPU time inside the block to ``owner.emulation_cpu_s``."""
    start = time.thread_time()
    try:
        yield
    finally:
        owner.emulation_cpu_s += time.thread_time() - start


class SyntheticVideo:
    """The synthetic face as a camera whose frame k is exposed at ``t0 + k / fps``.

    The frame is rendered for that instant (take time = clock time since ``t0_ns``), stamped
    with it and delivered when the pacer wakes for it, plus the rendering time, like a camera's
    readout. Like a camera driver it queues ``CAMERA_BUFFER_FRAMES``: a reader late by a few
    frames gets them all (at once); frames beyond that are lost, leaving a sequence gap. The
    take's end ends the recording.
    """

    def __init__(self, take: SynthTake, flash: SyncFlash | None = None) -> None:
        p = take.params
        self.take = take
        self.flash = flash
        self.spec = f"synthetic:{take.scenario}"
        self.width, self.height, self.fps = p.width, p.height, p.fps
        self.info = {"synth.scenario": take.scenario, "synth.seed": str(p.seed)}
        self.notes: list[str] = []
        self.emulation_cpu_s = 0.0
        self._pacer: Pacer | None = None
        self.t0_ns = 0  # when frame 0 is exposed, once started
        take.render(0.0, 1)  # warm up (first calls allocate), then time a few
        started = time.perf_counter()
        for k in range(3):
            take.render(0.0, k + 2)
        per_frame_s = (time.perf_counter() - started) / 3
        if per_frame_s > 0.6 / p.fps:
            self.notes.append(
                f"rendering the synthetic face at {p.width}x{p.height} takes "
                f"{per_frame_s * 1e3:.0f} ms a frame, too slow for {p.fps:g} fps here: frames "
                "will be missed; pass a smaller --size (e.g. 320x240)"
            )

    def start(self, clock: Clock, t0_ns: int) -> None:
        self.t0_ns = t0_ns
        self._pacer = _camera_pacer(clock, self.fps, t0_ns)
        if self.flash is not None:
            self.flash.time_ns = self._pacer.deadline_ns(self.take.flash_frame)

    def read(self) -> VideoFrame | None:
        if self._pacer is None:
            raise SourceError(f"{self.spec} was read before start()")
        tick = self._pacer.wait()
        if tick.index >= self.take.params.n_frames:
            return None
        with _cpu_timer(self):
            image = self.take.render((tick.deadline_ns - self.t0_ns) / 1e9, tick.index)
        return VideoFrame(tick.index, tick.deadline_ns, image)

    def truth(self, time_ns: np.ndarray, **meta: Any) -> GroundTruth:
        """Ground truth of frames this camera delivered, given their timestamps in a session.

        Frame k of the take is exposed and stamped at ``t0 + k / fps``, so each timestamp names
        its frame whatever was dropped on the way: row i of the result is the session's frame
        i. ``flash_frame`` and ``flash_time_ns`` are the session's (the flash frame's index
        there, -1 if it was dropped), ``click_time_ns`` the flash instant (where the synthetic
        sound card puts its click); ``meta`` adds or replaces keys (``audio_start_ns``, ...).

        Raises
        ------
        SourceError
            Called before start(), or a timestamp is not one of this camera's frames.
        """
        if self._pacer is None:
            raise SourceError(f"{self.spec}: truth() needs the frames of a started take")
        t = np.asarray(time_ns, dtype=np.int64)
        k = np.rint((t - self.t0_ns) * self.fps / 1e9).astype(np.int64)
        n = self.take.params.n_frames
        deadlines = self.t0_ns + np.rint(k * (1e9 / self.fps)).astype(np.int64)
        if len(k) and (k.min() < 0 or k.max() >= n or np.any(np.abs(t - deadlines) > 1)):
            raise SourceError(
                f"{self.spec}: a timestamp is not one of its frames' (frames 0-{n - 1} from "
                f"{self.t0_ns} ns); pass the timestamps of the session it recorded"
            )
        flash = np.flatnonzero(k == self.take.flash_frame)
        flash_ns = self._pacer.deadline_ns(self.take.flash_frame)
        recorded = {
            "flash_frame": int(flash[0]) if len(flash) else -1,
            "flash_time_ns": flash_ns,
            "click_time_ns": flash_ns,
            "click_sample": None,
            "audio_start_ns": None,
            "audio_rate_hz": None,
        }
        return self.take.truth().at_frames(k, t, **(recorded | meta))

    def close(self) -> None:
        pass


class SyntheticAudio:
    """The synthetic face's speech as a sound card whose sample clock starts at :meth:`start`.

    Blocks of 20 ms are delivered when their last sample has been "recorded" (paced on the
    clock at ``rate_hz · (1 + rate_error_ppm·1e-6)`` true samples per second, so tests can
    emulate a sound card's crystal error). The sync click sits at the sample this card records
    at the instant of the video's flash (:class:`SyncFlash`), or at the take's own flash time
    without a synthetic video.
    """

    def __init__(
        self,
        take: SynthTake,
        *,
        rate_hz: int = 48000,
        channels: int = 1,
        flash: SyncFlash | None = None,
        rate_error_ppm: float = 0.0,
    ) -> None:
        self.take = take
        self.flash = flash
        self.spec = "synthetic"
        self.sample_rate_hz, self.channels = rate_hz, channels
        self.block = rate_hz // BLOCKS_PER_SECOND
        self.true_rate_hz = rate_hz * (1.0 + rate_error_ppm * 1e-6)
        self.emulation_cpu_s = 0.0
        self._pacer: Pacer | None = None
        self._track: AudioTrack | None = None
        self._t0_ns = self._start_ns = 0

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._t0_ns = t0_ns
        self._start_ns = clock.now_ns()
        period_ns = self.block * 1e9 / self.true_rate_hz
        # Tick k: the moment block k's last sample is recorded.
        self._pacer = Pacer(
            clock, period_ns, self._start_ns + round(period_ns), buffer=None, spin_ns=0
        )

    def _make_track(self) -> AudioTrack:
        """The track on this card's sample clock; made at the first read, once the video has
        started and knows its flash instant."""
        start_s = (self._start_ns - self._t0_ns) / 1e9
        if self.flash is not None and self.flash.time_ns is not None:
            # The sample recorded at the flash instant, on the card's own (true-rate) clock.
            sample = (self.flash.time_ns - self._start_ns) / 1e9 * self.true_rate_hz
            click_s = start_s + sample / self.sample_rate_hz
        else:
            click_s = float(self.take.frame_times_s[self.take.flash_frame])
        return AudioTrack(
            rate_hz=self.sample_rate_hz,
            channels=self.channels,
            start_s=start_s,
            syllables=self.take.motion.syllables,
            click_s=click_s,
            seed=self.take.params.seed,
        )

    def read(self) -> AudioChunk | None:
        if self._pacer is None:
            raise SourceError(f"{self.spec} audio was read before start()")
        tick = self._pacer.wait()
        if self._track is None:
            self._track = self._make_track()
        with _cpu_timer(self):
            samples = self._track.samples(tick.index * self.block, self.block)
        nominal_ns = round(self.block * 1e9 / self.sample_rate_hz)
        return AudioChunk(samples, tick.woke_ns - nominal_ns)

    def close(self) -> None:
        pass


# --- files -----------------------------------------------------------------------------------


@dataclass(eq=False)
class VideoFileInfo:
    """An opened video file: its capture, format, and its first frame (already read)."""

    capture: cv2.VideoCapture
    width: int
    height: int
    fps: float
    frame_count: int  # as the container states it; 0 if it does not
    first: np.ndarray = field(repr=False)


@contextmanager
def _quiet_opencv() -> Iterator[None]:
    """Keep OpenCV's own warnings (a camera that does not open, ...) off the terminal."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def to_gray(image: np.ndarray) -> np.ndarray:
    """(h, w) gray from what OpenCV decoded: gray, BGR or BGRA."""
    if image.ndim == 2:
        return image
    if image.shape[2] == 1:
        return image[:, :, 0]
    code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
    return np.asarray(cv2.cvtColor(image, code))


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
    with _quiet_opencv():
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
    with _quiet_opencv():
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
        self._pacer = _camera_pacer(clock, self.fps, t0_ns)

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
        with _cpu_timer(self):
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
        with _cpu_timer(self):  # reading and resampling stand in for the sound card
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


def to_channels(samples: np.ndarray, channels: int) -> np.ndarray:
    """(n, c) int16 to (n, channels): stereo mixed down to mono, mono duplicated."""
    have = samples.shape[1]
    if have == channels:
        return samples
    if channels == 1:
        return np.round(samples.mean(axis=1, keepdims=True)).astype(np.int16)
    return np.repeat(samples[:, :1], channels, axis=1)


# --- hardware --------------------------------------------------------------------------------


def openable_cameras() -> list[str]:
    """The camera specs that open on this machine (``camera:N``), probing quickly."""
    devices = sorted(glob.glob("/dev/video*"))
    if sys.platform.startswith("linux"):
        indexes = sorted(int(d[len("/dev/video") :]) for d in devices if d[10:].isdigit())
    else:
        indexes = list(range(5))
    found = []
    with _quiet_opencv():
        for index in indexes:
            capture = cv2.VideoCapture(index)
            if capture.isOpened():
                found.append(f"camera:{index}")
            capture.release()
    return found


class Camera:
    """An OpenCV camera (index, device path or stream URL), converted to gray.

    The requested size and rate are asked for; what the camera grants is what is recorded
    (a note says when it differs). A frame is stamped when ``grab()`` returns; a gap of more
    than half a period beyond the nominal one counts as frames lost in the camera or driver
    (a sequence gap). After ``CAMERA_GIVE_UP_S`` of failed grabs the camera has stopped.
    """

    def __init__(
        self,
        target: int | str,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
    ) -> None:
        self.spec = f"camera:{target}" if isinstance(target, int) else str(target)
        with _quiet_opencv():
            capture = cv2.VideoCapture(target)
            if not capture.isOpened():
                capture.release()
                raise SourceError(self._not_found())
            if width is not None and height is not None:
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            if fps is not None:
                capture.set(cv2.CAP_PROP_FPS, fps)
            ok, first = capture.read()
        if not ok or first is None:
            capture.release()
            raise SourceError(
                f"{self.spec} opens but gives no frames; is another program using it?"
            )
        self._capture = capture
        gray = to_gray(first)
        self.height, self.width = gray.shape
        granted = capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(granted) if math.isfinite(granted) and granted > 0 else (fps or 30.0)
        self.notes: list[str] = []
        if (width, height) != (None, None) and (width, height) != (self.width, self.height):
            self.notes.append(
                f"{self.spec} gives {self.width}x{self.height}, not the {width}x{height} asked"
            )
        if fps is not None and abs(self.fps - fps) > 0.01 * fps:
            self.notes.append(f"{self.spec} runs at {self.fps:g} fps, not the {fps:g} asked")
        self.info = {"video.backend": capture.getBackendName()}
        self._clock: Clock | None = None
        self._last: tuple[int, int] | None = None  # (index, time_ns) of the last frame

    def _not_found(self) -> str:
        others = [c for c in openable_cameras() if c != self.spec]
        if others:
            return (
                f"{self.spec} does not open; cameras that open: {', '.join(others)}: pass one "
                "of those to --source"
            )
        return (
            f"{self.spec} does not open, and no camera opens on this machine; pass --source "
            "file:VIDEO or synthetic:speech to record without one"
        )

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._clock = clock

    def read(self) -> VideoFrame | None:
        if self._clock is None:
            raise SourceError(f"{self.spec} was read before start()")
        failing_since = None
        while not self._capture.grab():
            now = self._clock.now_ns()
            failing_since = failing_since or now
            if now - failing_since > CAMERA_GIVE_UP_S * 1e9:
                raise SourceError(f"{self.spec} stopped delivering frames (unplugged?)")
            time.sleep(0.01)
        time_ns = self._clock.now_ns()
        try:
            ok, image = self._capture.retrieve()
        except cv2.error:
            ok, image = False, None
        if not ok or image is None:
            raise SourceError(f"{self.spec} delivered a frame that cannot be decoded")
        index = 0
        if self._last is not None:
            last_index, last_ns = self._last
            index = last_index + max(1, round((time_ns - last_ns) * self.fps / 1e9))
        self._last = (index, time_ns)
        return VideoFrame(index, time_ns, to_gray(image))

    def close(self) -> None:
        self._capture.release()


def _import_sounddevice() -> Any:
    try:
        import sounddevice  # the `live` extra
    except (ImportError, OSError) as error:  # OSError: the PortAudio library is missing
        raise SourceError(
            f"--audio mic needs the sounddevice package ({error}): pip install 'facecap[live]'; "
            "or pass --audio file:WAV, synthetic or none"
        ) from None
    return sounddevice


class Microphone:
    """A sound card input via sounddevice (PortAudio), 20 ms blocks of int16.

    The PortAudio callback copies each block onto a queue with its ADC time mapped to the
    recorder's clock; an input overflow marks the next block as an overrun.

    Raises
    ------
    SourceError
        sounddevice is not installed, the device is missing (the message lists the inputs) or
        cannot record the format asked.
    """

    def __init__(self, device: str | None, *, rate_hz: int = 48000, channels: int = 1) -> None:
        sd = self._sd = _import_sounddevice()
        self.sample_rate_hz, self.channels = rate_hz, channels
        self.block = rate_hz // BLOCKS_PER_SECOND
        self.device: int | str | None = int(device) if device and device.isdigit() else device
        self.spec = f"mic:{device}" if device else "mic"
        try:
            found = sd.query_devices(self.device, "input")
        except (ValueError, sd.PortAudioError):
            raise SourceError(self._not_found()) from None
        self.info = {"audio.device": str(found.get("name", ""))}
        self._queue: queue.Queue[AudioChunk] = queue.Queue(maxsize=BLOCKS_PER_SECOND * 10)
        self._clock: Clock | None = None
        self._lost = 0  # samples dropped since the last block queued
        try:
            self._stream = sd.InputStream(
                samplerate=rate_hz,
                channels=channels,
                dtype="int16",
                device=self.device,
                blocksize=self.block,
                callback=self._callback,
            )
        except (ValueError, sd.PortAudioError) as error:
            raise SourceError(
                f"{self.spec} cannot record {rate_hz} Hz with {channels} channel(s) ({error}); "
                "try another --audio-rate or --audio-channels"
            ) from None

    def _not_found(self) -> str:
        try:
            devices = self._sd.query_devices()
        except self._sd.PortAudioError:
            devices = []
        inputs = [
            f"{i} {d['name']!r}" for i, d in enumerate(devices) if d.get("max_input_channels", 0)
        ]
        what = f"inputs: {', '.join(inputs)}" if inputs else "this machine has no audio input"
        return (
            f"no microphone {self.device!r} ({what}); pass --audio mic:N or mic:NAME, or "
            "--audio file:WAV, synthetic or none"
        )

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._clock = clock
        self._stream.start()

    def _callback(self, indata: np.ndarray, frames: int, time_info: Any, status: Any) -> None:
        clock = self._clock
        if clock is None:
            return
        now = clock.now_ns()
        adc, current = getattr(time_info, "inputBufferAdcTime", 0), time_info.currentTime
        if adc and current and current >= adc:
            first_ns = now - round((current - adc) * 1e9)
        else:  # host API without timing: the block just ended
            first_ns = now - round(frames * 1e9 / self.sample_rate_hz)
        overrun = bool(getattr(status, "input_overflow", False))
        try:
            self._queue.put_nowait(AudioChunk(indata.copy(), first_ns, overrun, self._lost))
            self._lost = 0
        except queue.Full:  # the recorder is not reading: count what is lost
            self._lost += frames

    def read(self) -> AudioChunk | None:
        try:
            return self._queue.get(timeout=MIC_TIMEOUT_S)
        except queue.Empty:
            raise SourceError(
                f"{self.spec} delivered nothing for {MIC_TIMEOUT_S:g} s (unplugged?)"
            ) from None

    def close(self) -> None:
        try:
            self._stream.stop()
            self._stream.close()
        except self._sd.PortAudioError:
            pass


def source_info(source: object) -> Mapping[str, str]:
    """A source's optional ``info`` map (empty if it has none)."""
    info = getattr(source, "info", None)
    return dict(info) if isinstance(info, Mapping) else {}
