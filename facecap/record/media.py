"""What every source delivers and is: frames, audio chunks, the two protocols, and the small
helpers the sources share (gray conversion, channel mapping, OpenCV's quiet mode, the emulated
camera's schedule, the emulation CPU timer).

The sources themselves: :mod:`~facecap.record.camera`, :mod:`~facecap.record.microphone`,
:mod:`~facecap.record.files`, :mod:`~facecap.record.synthetic`; which one a ``--source`` or
``--audio`` opens: :mod:`~facecap.record.sources`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from facecap.record.clock import Clock, Pacer

__all__ = [
    "BLOCKS_PER_SECOND",
    "CAMERA_BUFFER_FRAMES",
    "CAMERA_GIVE_UP_S",
    "MIC_TIMEOUT_S",
    "AudioChunk",
    "AudioSource",
    "VideoFrame",
    "VideoSource",
    "camera_pacer",
    "cpu_timer",
    "quiet_opencv",
    "source_info",
    "to_channels",
    "to_gray",
]

#: Audio blocks of emulated sound cards and of the microphone: 20 ms.
BLOCKS_PER_SECOND = 50
#: Frames an emulated camera queues for a late reader, as a V4L2 driver does.
CAMERA_BUFFER_FRAMES = 4
#: A camera that fails this long in a row has stopped (unplugged).
CAMERA_GIVE_UP_S = 1.0
#: No microphone block for this long: the device has stopped.
MIC_TIMEOUT_S = 2.0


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


def camera_pacer(clock: Clock, fps: float, t0_ns: int) -> Pacer:
    """The schedule of an emulated camera. Its frames are stamped with their deadlines (the
    exposure instants), so waking a little late costs nothing but delivery time: it sleeps
    without spinning, which would cost a few % of a core for no precision in the file."""
    return Pacer(clock, 1e9 / fps, t0_ns, buffer=CAMERA_BUFFER_FRAMES, spin_ns=0)


@contextmanager
def cpu_timer(owner: Any) -> Iterator[None]:
    """Add this thread's CPU time inside the block to ``owner.emulation_cpu_s``."""
    start = time.thread_time()
    try:
        yield
    finally:
        owner.emulation_cpu_s += time.thread_time() - start


@contextmanager
def quiet_opencv() -> Iterator[None]:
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


def to_channels(samples: np.ndarray, channels: int) -> np.ndarray:
    """(n, c) int16 to (n, channels): stereo mixed down to mono, mono duplicated."""
    have = samples.shape[1]
    if have == channels:
        return samples
    if channels == 1:
        return np.round(samples.mean(axis=1, keepdims=True)).astype(np.int16)
    return np.repeat(samples[:, :1], channels, axis=1)


def source_info(source: object) -> Mapping[str, str]:
    """A source's optional ``info`` map (empty if it has none)."""
    info = getattr(source, "info", None)
    return dict(info) if isinstance(info, Mapping) else {}
