"""Stand-ins for hardware in the recorder's tests: a camera, a sound card, and disks that fill
up or crawl. Each implements the same small interface as the real thing."""

from __future__ import annotations

import errno
import threading
import time
import types
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import SourceError
from facecap.record.clock import Clock, Pacer
from facecap.record.sources import AudioChunk, VideoFrame


class FakeCamera:
    """A VideoSource: a free-running camera at ``fps`` whose frame k shows a bright spot and
    the value k % 200 in its corner (so tests can tell frames apart).

    ``lost`` are frame indexes the camera produces but never delivers (a driver drop: the next
    frame's index jumps); after ``frames`` frames it ends (None), fails (``fail``: SourceError,
    an unplugged camera) or hangs (``hang``: read blocks until closed).
    """

    spec = "fake:camera"

    def __init__(
        self,
        *,
        fps: float = 50.0,
        width: int = 64,
        height: int = 48,
        frames: int | None = None,
        lost: tuple[int, ...] = (),
        then: str = "end",
    ) -> None:
        self.fps, self.width, self.height = fps, width, height
        self.frames, self.lost, self.then = frames, set(lost), then
        self.delivered = 0
        self.closed = threading.Event()
        self._pacer: Pacer | None = None

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._pacer = Pacer(clock, 1e9 / self.fps, t0_ns)

    def read(self) -> VideoFrame | None:
        assert self._pacer is not None
        while True:
            tick = self._pacer.wait()
            if self.frames is not None and tick.index >= self.frames:
                if self.then == "fail":
                    raise SourceError(f"{self.spec} stopped delivering frames (unplugged?)")
                if self.then == "hang":
                    self.closed.wait()
                return None
            if tick.index not in self.lost:
                break
        self.delivered += 1
        return VideoFrame(tick.index, tick.deadline_ns, self.image(tick.index))

    def image(self, k: int) -> np.ndarray:
        image = np.full((self.height, self.width), 20, np.uint8)
        image[10:14, 10:14] = 220
        image[0, 0] = k % 200 + 50
        return image

    def close(self) -> None:
        self.closed.set()


class FakeSoundCard:
    """An AudioSource: blocks of ``block`` samples of a ramp (sample n has value n % 30000),
    paced at ``rate_hz``. Blocks in ``lose`` are lost in the driver, which says so."""

    spec = "fake:card"
    channels = 1

    def __init__(self, *, rate_hz: int = 8000, block: int = 160, lose: tuple[int, ...] = ()):
        self.sample_rate_hz, self.block, self.lose = rate_hz, block, set(lose)
        self._pacer: Pacer | None = None

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._pacer = Pacer(clock, self.block * 1e9 / self.sample_rate_hz, t0_ns, buffer=None)

    def read(self) -> AudioChunk:
        assert self._pacer is not None
        lost = 0
        while (tick := self._pacer.wait()).index in self.lose:
            lost += self.block
        first = tick.index * self.block
        ramp = (np.arange(first, first + self.block) % 30000).astype(np.int16)[:, None]
        return AudioChunk(
            ramp, tick.woke_ns - round(self.block * 1e9 / self.sample_rate_hz), lost_samples=lost
        )

    def close(self) -> None:
        pass


class FillingDisk:
    """A file on a disk with ``capacity`` bytes: the write that would pass it writes what fits,
    then fails with ENOSPC, as a real full disk does. Unbuffered, so every write reaches it."""

    def __init__(self, path: Path, capacity: int) -> None:
        self._f = open(path, "xb", buffering=0)
        self.capacity = capacity

    def write(self, data: Any) -> int:
        data = bytes(data)
        room = self.capacity - self._f.tell()
        if len(data) > room:
            self._f.write(data[: max(room, 0)])
            raise OSError(errno.ENOSPC, "No space left on device")
        return self._f.write(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        pass

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


class SlowDisk(FillingDisk):
    """A disk that takes ``delay_s`` for every write (a stalled USB drive)."""

    def __init__(self, path: Path, delay_s: float) -> None:
        super().__init__(path, capacity=1 << 40)
        self.delay_s = delay_s

    def write(self, data: Any) -> int:
        time.sleep(self.delay_s)
        return super().write(data)


def fake_sounddevice(*, inputs: tuple[str, ...] = ("Fake USB mic",), rate_error_ppm: float = 0.0):
    """A module that looks like sounddevice to facecap: ``query_devices``, ``InputStream`` (a
    thread calling the callback every block with a 440 Hz tone), ``PortAudioError``."""

    class PortAudioError(Exception):
        pass

    devices = [{"name": name, "max_input_channels": 2} for name in inputs] + [
        {"name": "Fake speakers", "max_input_channels": 0}
    ]

    def query_devices(device: Any = None, kind: str | None = None) -> Any:
        if device is None and kind is None:
            return devices
        candidates = [
            (i, d) for i, d in enumerate(devices) if d["max_input_channels"] and kind == "input"
        ]
        for i, d in candidates:
            if device is None or device == i or (isinstance(device, str) and device in d["name"]):
                return d
        raise ValueError(f"No input device matching {device!r}")

    class InputStream:
        def __init__(self, *, samplerate, channels, dtype, device, blocksize, callback):
            if samplerate > 48000:
                raise PortAudioError("Invalid sample rate")
            self.rate, self.channels, self.block = samplerate, channels, blocksize
            self.callback = callback
            self.stopped = threading.Event()
            self.thread = threading.Thread(target=self._run, daemon=True)

        def start(self) -> None:
            self.thread.start()

        def _run(self) -> None:
            start = time.monotonic()
            true_rate = self.rate * (1 + rate_error_ppm * 1e-6)
            n = 0
            while not self.stopped.is_set():
                due = start + (n + self.block) / true_rate
                time.sleep(max(0.0, due - time.monotonic()))
                t = (n + np.arange(self.block)) / self.rate
                tone = (8000 * np.sin(2 * np.pi * 440 * t)).astype(np.int16)
                data = np.repeat(tone[:, None], self.channels, axis=1)
                now = time.monotonic()
                info = types.SimpleNamespace(
                    inputBufferAdcTime=start + n / true_rate, currentTime=now
                )
                self.callback(data, self.block, info, types.SimpleNamespace(input_overflow=False))
                n += self.block

        def stop(self) -> None:
            self.stopped.set()
            self.thread.join()

        def close(self) -> None:
            pass

    return types.SimpleNamespace(
        query_devices=query_devices, InputStream=InputStream, PortAudioError=PortAudioError
    )


def write_video(
    path: Path, images: list[np.ndarray], fps: float = 30.0, codec: str = "raw"
) -> Path:
    """Write gray ``images`` as a video: ``raw`` (uncompressed AVI), ``mjpg`` or ``mp4v``."""
    import cv2

    fourcc = 0 if codec == "raw" else cv2.VideoWriter_fourcc(*codec.upper()[:4])
    if codec == "mp4v":  # the four-character codes are case-sensitive
        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
    height, width = images[0].shape if images else (48, 64)
    writer = cv2.VideoWriter(str(path), fourcc, fps, (width, height), isColor=False)
    assert writer.isOpened(), f"cannot write {codec} to {path}"
    for image in images:
        writer.write(image)
    writer.release()
    return path


def numbered_frames(n: int, width: int = 64, height: int = 48) -> list[np.ndarray]:
    """Frames a lossy codec cannot confuse: frame k is flat at level 2k + 20, with a marker."""
    frames = []
    for k in range(n):
        image = np.full((height, width), (2 * k + 20) % 250, np.uint8)
        image[20:26, 30:36] = 240
        frames.append(image)
    return frames


def write_wav(path: Path, seconds: float, rate: int = 16000, channels: int = 1) -> Path:
    """A tone of ``seconds`` at ``rate`` Hz; stereo channels differ (left louder)."""
    import soundfile

    t = np.arange(round(seconds * rate)) / rate
    tone = np.sin(2 * np.pi * 300 * t)
    data = np.stack([0.5 * tone, 0.25 * tone][:channels], axis=1)
    soundfile.write(path, data, rate, subtype="PCM_16")
    return path


class FakeCapture:
    """A ``cv2.VideoCapture`` of a camera that grants what ``grants`` says ({property: value})
    and the rest of what it is asked; it delivers frames of the granted size at the granted
    rate, or at ``deliver_fps`` (on a schedule from its first grab). ``asked`` lists every
    ``set`` in order."""

    def __init__(
        self,
        grants: dict[int, float] | None = None,
        backend: str = "V4L2",
        *,
        deliver_fps: float | None = None,
    ) -> None:
        import cv2

        self.grants = dict(grants or {})
        self.deliver_fps = deliver_fps  # a camera slower than the rate it states
        self.backend = backend
        self.asked: list[tuple[int, float]] = []
        self.defaults = {
            cv2.CAP_PROP_FRAME_WIDTH: 640.0,
            cv2.CAP_PROP_FRAME_HEIGHT: 480.0,
            cv2.CAP_PROP_FPS: 30.0,
            cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter.fourcc(*"YUYV")),
            cv2.CAP_PROP_EXPOSURE: 156.0,
            cv2.CAP_PROP_AUTO_EXPOSURE: 3.0,
            cv2.CAP_PROP_GAIN: 0.0,
        }
        self._start: float | None = None
        self._grabbed = 0

    def isOpened(self) -> bool:  # OpenCV's names
        return True

    def getBackendName(self) -> str:
        return self.backend

    def set(self, prop: int, value: float) -> bool:
        self.asked.append((prop, float(value)))
        return True

    def get(self, prop: int) -> float:
        if prop in self.grants:
            return self.grants[prop]
        asked = [value for p, value in self.asked if p == prop]
        return asked[-1] if asked else self.defaults.get(prop, 0.0)

    def grab(self) -> bool:
        import cv2

        now = time.monotonic()
        self._start = now if self._start is None else self._start
        due = self._start + self._grabbed / (self.deliver_fps or self.get(cv2.CAP_PROP_FPS))
        time.sleep(max(0.0, due - now))
        self._grabbed += 1
        return True

    def retrieve(self) -> tuple[bool, np.ndarray]:
        import cv2

        width, height = (
            int(self.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(self.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        image = np.full((height, width, 3), 20, np.uint8)
        image[10:14, 10:14] = 220
        return True, image

    def read(self) -> tuple[bool, np.ndarray]:
        self.grab()
        return self.retrieve()

    def release(self) -> None:
        pass
