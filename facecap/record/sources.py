"""Where frames and samples come from: cameras, microphones, files and the synthetic face.

Every video source is a :class:`VideoSource` and every audio source an :class:`AudioSource`,
two small protocols (:mod:`~facecap.record.media`), so the recorder treats a webcam, a video
file paced in real time and the synthetic face alike, and tests can add their own fakes. This
module parses the specs and opens the source they name; the sources live one kind to a module
(:mod:`~facecap.record.camera`, :mod:`~facecap.record.microphone`,
:mod:`~facecap.record.files`, :mod:`~facecap.record.synthetic`), all importable from here.

Specs (what ``--source`` and ``--audio`` take):

========================  =====================================================================
``camera:N``              OpenCV camera N (:mod:`facecap.record.camera`); ``--size``,
                          ``--fps``, ``--fourcc``, ``--exposure`` and ``--gain`` are asked of it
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
import math
from dataclasses import dataclass
from typing import NamedTuple

from facecap.errors import ParameterError
from facecap.record.camera import Camera, CameraRequest, FourCC, openable_cameras
from facecap.record.files import (
    LoopPeriod,
    VideoFile,
    VideoFileInfo,
    WavFile,
    count_frames,
    open_audio_file,
    open_video_file,
    read_frame,
)
from facecap.record.media import (
    BLOCKS_PER_SECOND,
    CAMERA_BUFFER_FRAMES,
    CAMERA_GIVE_UP_S,
    MIC_TIMEOUT_S,
    AudioChunk,
    AudioSource,
    VideoFrame,
    VideoSource,
    quiet_opencv,
    source_info,
    to_channels,
    to_gray,
)
from facecap.record.microphone import Microphone
from facecap.record.synthetic import SyncFlash, SyntheticAudio, SyntheticVideo
from facecap.synth import SCENARIOS, SynthParams, SynthTake

__all__ = [
    "BLOCKS_PER_SECOND",
    "CAMERA_BUFFER_FRAMES",
    "CAMERA_GIVE_UP_S",
    "MIC_TIMEOUT_S",
    "SYNTHETIC_TAKE_S",
    "AudioChunk",
    "AudioKind",
    "AudioSource",
    "AudioSpec",
    "Camera",
    "CameraRequest",
    "FourCC",
    "LoopPeriod",
    "Microphone",
    "SourceParams",
    "Sources",
    "SyncFlash",
    "SyntheticAudio",
    "SyntheticVideo",
    "VideoFile",
    "VideoFileInfo",
    "VideoFrame",
    "VideoKind",
    "VideoSource",
    "VideoSpec",
    "WavFile",
    "count_frames",
    "open_audio_file",
    "open_sources",
    "open_video_file",
    "openable_cameras",
    "parse_audio_spec",
    "parse_video_spec",
    "quiet_opencv",
    "read_frame",
    "source_info",
    "to_channels",
    "to_gray",
]

#: A synthetic take without --seconds is built this long (it ends the recording then).
SYNTHETIC_TAKE_S = 4 * 3600.0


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
    fourcc : FourCC or str, optional
        Pixel format to ask of a camera (MJPG, YUYV, GREY).
    exposure, gain : float, optional
        To set on a camera, in its driver's units (V4L2 exposure: 100 µs steps); an exposure
        turns automatic exposure off (:mod:`facecap.record.camera`).
    synth_av_offset_ms : float
        The synthetic face's click lag behind its flash (ms), for `facecap sync` to find.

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
    fourcc: FourCC | str | None = None
    exposure: float | None = None
    gain: float | None = None
    synth_av_offset_ms: float = 0.0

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
        self._check_camera_settings()

    def _check_camera_settings(self) -> None:
        if isinstance(self.fourcc, str):
            try:
                object.__setattr__(self, "fourcc", FourCC(self.fourcc.upper()))
            except ValueError:
                raise ParameterError(
                    f"--fourcc {self.fourcc}: choose one of {', '.join(f.value for f in FourCC)}"
                ) from None
        for option, value in (("--exposure", self.exposure), ("--gain", self.gain)):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ParameterError(f"{option} {value}: must be >= 0 (the camera's units)")
        asked = [
            option
            for option, value in (
                ("--fourcc", self.fourcc),
                ("--exposure", self.exposure),
                ("--gain", self.gain),
            )
            if value is not None
        ]
        if asked and self.video_spec.kind not in (VideoKind.CAMERA, VideoKind.DEVICE):
            raise ParameterError(
                f"{asked[0]}: only a camera takes it, not {self.video_spec}; leave it out"
            )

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
        request = CameraRequest(
            width=params.width,
            height=params.height,
            fps=params.fps,
            fourcc=FourCC(params.fourcc) if params.fourcc is not None else None,
            exposure=params.exposure,
            gain=params.gain,
        )
        video = Camera(target, request)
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
        av_offset_ms=params.synth_av_offset_ms,
    )
    return SynthTake(scenario, synth)
