"""Live view of a running take in Foxglove (``facecap record --live``).

A :class:`LiveView` is a :class:`~facecap.record.recorder.RecordObserver` that serves the take
over the Foxglove WebSocket protocol with the ``foxglove-sdk`` package (the ``live`` extra).
Open Foxglove, "Open connection", ``ws://HOST:PORT`` (8765 by default), and add an Image panel
on ``/live/image`` with ``/live/markers`` ticked. Channels (:data:`TOPICS`):

- ``/live/image`` (``foxglove.CompressedImage``): the latest frame as JPEG, at most
  ``max_fps`` a second, scaled down to ``max_width``;
- ``/live/markers`` (``foxglove.ImageAnnotations``): the bright spots of that frame (the
  finder of the PNG preview), circled, and their count;
- ``/live/audio`` (JSON): ``rms_dbfs`` and ``peak_dbfs`` over all channels, and ``samples``
  (per channel), ten times a second;
- ``/live/stats`` (JSON): the recorder's status once a second (``fps``, ``dropped``,
  ``missed``, ``markers``, ...).

Cost. The writer thread only keeps a reference to a frame at most ``max_fps`` times a second;
the JPEG, the spot finder and the sending run in a thread of their own, and only while a
client subscribes to the image or the markers. A frame is never waited for: when the live
thread is busy, the next frame replaces the one waiting. Times are Unix nanoseconds (the
frame's recorder time plus the session's ``clock_origin_ns``), as in the session file.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from facecap.errors import ParameterError
from facecap.record.monitor import dbfs
from facecap.record.storage import find_bright_spots
from facecap.record.take import RecordObserver, RecordStatus
from facecap.session import SessionMeta

__all__ = ["AUDIO_LEVELS_PER_S", "TOPICS", "LiveParams", "LiveView"]

#: The channels a live view advertises, and their schemas ("json": a JSON object).
TOPICS = {
    "/live/image": "foxglove.CompressedImage",
    "/live/markers": "foxglove.ImageAnnotations",
    "/live/audio": "json",
    "/live/stats": "json",
}
#: Audio level messages a second.
AUDIO_LEVELS_PER_S = 10
#: Drawn size of a marker's circle in the live image, pixels.
MARKER_CIRCLE_PX = 12.0
_AUDIO_SCHEMA = {
    "type": "object",
    "properties": {
        "rms_dbfs": {"type": "number"},
        "peak_dbfs": {"type": "number"},
        "samples": {"type": "integer"},
    },
}
_STATS_SCHEMA = {"type": "object", "additionalProperties": {"type": "number"}}


@dataclass(frozen=True)
class LiveParams:
    """Options of the live view (``record --live``).

    Parameters
    ----------
    host : str
        Address to listen on: ``127.0.0.1`` (this computer only, the default) or ``0.0.0.0``
        (any computer on the network, e.g. a laptop beside the rig).
    port : int
        TCP port, 1 to 65535 (0: any free one, for tests: :attr:`LiveView.port` tells it).
    max_fps : float
        Frames sent a second at most, 1 to 60 (the recording keeps every frame).
    max_width : int
        Frames wider than this are scaled down before JPEG, 64 to 4096 pixels.
    jpeg_quality : int
        1 to 100.

    Raises
    ------
    ParameterError
        A value is out of range; the message names the option.
    """

    host: str = "127.0.0.1"
    port: int = 8765
    max_fps: float = 10.0
    max_width: int = 640
    jpeg_quality: int = 75

    def __post_init__(self) -> None:
        checks = [
            ("--live-port", self.port, 0 <= self.port <= 65535, "0 to 65535"),
            (
                "--live-fps",
                self.max_fps,
                math.isfinite(self.max_fps) and 1 <= self.max_fps <= 60,
                "1 to 60 frames a second",
            ),
            ("max_width", self.max_width, 64 <= self.max_width <= 4096, "64 to 4096 pixels"),
            ("jpeg_quality", self.jpeg_quality, 1 <= self.jpeg_quality <= 100, "1 to 100"),
        ]
        for option, value, ok, want in checks:
            if not ok:
                raise ParameterError(f"{option} {value}: must be {want}")


def _import_foxglove() -> Any:
    try:
        import foxglove  # the `live` extra
    except ImportError as error:
        raise ParameterError(
            f"--live needs the foxglove-sdk package ({error}): pip install 'facecap[live]'"
        ) from None
    return foxglove


class LiveView(RecordObserver):
    """Serve a running take to Foxglove; pass it to :func:`~facecap.record.record` as an
    observer (``RecordParams(live=LiveParams())`` does).

    Raises
    ------
    ParameterError
        (from :meth:`start`) foxglove-sdk is not installed, or the port is in use.
    """

    def __init__(self, params: LiveParams | None = None) -> None:
        self.params = params or LiveParams()
        self.port = 0  #: the port listened on, once started
        self.notes: list[str] = []  #: where to watch it, once started
        self.frames_sent = 0
        self._server: Any = None
        self._origin_ns = 0
        self._min_interval_ns = round(1e9 / self.params.max_fps)
        self._last_kept_ns: int | None = None
        self._pending: tuple[int, np.ndarray] | None = None
        self._wake = threading.Condition()
        self._closing = False
        self._thread: threading.Thread | None = None
        self._audio_every = 0
        self._audio_next_ns: int | None = None
        self._sum_sq, self._count, self._peak = 0.0, 0, 0
        self._samples = 0  # per channel, since the last level

    # --- the recorder's calls (writer thread) -------------------------------------------------

    def start(self, meta: SessionMeta) -> None:
        foxglove = _import_foxglove()
        from foxglove.channels import CompressedImageChannel, ImageAnnotationsChannel

        p = self.params
        self._origin_ns = meta.clock_origin_ns
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="facecap record", host=p.host, port=p.port, context=self._context
            )
        except RuntimeError as error:  # the SDK's FoxgloveError: cannot bind
            raise ParameterError(
                f"--live-port {p.port} on {p.host}: cannot listen ({error}); pass another "
                "--live-port, or stop the program using it"
            ) from None
        self.port = int(self._server.port)
        self.notes = [
            f"live view at ws://{p.host}:{self.port}: open it in Foxglove (Open connection, "
            "Foxglove WebSocket)"
        ]
        ctx = self._context
        self._image = CompressedImageChannel("/live/image", context=ctx)
        self._markers = ImageAnnotationsChannel("/live/markers", context=ctx)
        self._audio = foxglove.Channel("/live/audio", schema=_AUDIO_SCHEMA, context=ctx)
        self._stats = foxglove.Channel("/live/stats", schema=_STATS_SCHEMA, context=ctx)
        self._audio_every = round(1e9 / AUDIO_LEVELS_PER_S)
        self._thread = threading.Thread(target=self._run, name="facecap-live", daemon=True)
        self._thread.start()

    def frame(self, sequence: int, time_ns: int, image: np.ndarray) -> None:
        last = self._last_kept_ns
        if last is not None and time_ns - last < self._min_interval_ns:
            return
        self._last_kept_ns = time_ns
        with self._wake:
            self._pending = (time_ns, image)  # replaces one the live thread has not taken
            self._wake.notify()

    def audio(self, time_ns: int, samples: np.ndarray) -> None:
        wide = samples.astype(np.float64)
        self._sum_sq += float(np.sum(wide * wide))
        self._count += samples.size
        self._samples += len(samples)
        self._peak = max(self._peak, int(np.abs(wide).max()) if samples.size else 0)
        if self._audio_next_ns is None:
            self._audio_next_ns = time_ns + self._audio_every
        if time_ns < self._audio_next_ns:
            return
        self._audio_next_ns += self._audio_every * max(
            1, (time_ns - self._audio_next_ns) // self._audio_every + 1
        )
        if self._audio.has_sinks():
            level = {
                "rms_dbfs": dbfs(math.sqrt(self._sum_sq / max(self._count, 1))),
                "peak_dbfs": dbfs(self._peak),
                "samples": self._samples,
            }
            self._audio.log(level, log_time=time_ns + self._origin_ns)
        self._sum_sq, self._count, self._peak, self._samples = 0.0, 0, 0, 0

    def status(self, status: RecordStatus) -> None:
        if self._server is not None and self._stats.has_sinks():
            self._stats.log(status.to_stats())

    def close(self) -> None:
        with self._wake:
            self._closing = True
            self._wake.notify()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    # --- the live thread ---------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closing:
                    self._wake.wait()
                if self._closing:
                    return
                assert self._pending is not None
                (time_ns, image), self._pending = self._pending, None
            if self._image.has_sinks() or self._markers.has_sinks():
                self._send(time_ns, image)

    def _send(self, time_ns: int, image: np.ndarray) -> None:
        from foxglove.messages import (
            CircleAnnotation,
            Color,
            CompressedImage,
            ImageAnnotations,
            Point2,
            TextAnnotation,
            Timestamp,
        )

        unix_ns = time_ns + self._origin_ns
        stamp = Timestamp(sec=unix_ns // 1_000_000_000, nsec=unix_ns % 1_000_000_000)
        shown, scale = scaled_8bit(image, self.params.max_width)
        if self._image.has_sinks():
            ok, jpeg = cv2.imencode(
                ".jpg", shown, [cv2.IMWRITE_JPEG_QUALITY, self.params.jpeg_quality]
            )
            if ok:
                self._image.log(
                    CompressedImage(
                        timestamp=stamp, frame_id="camera", data=jpeg.tobytes(), format="jpeg"
                    ),
                    log_time=unix_ns,
                )
        if self._markers.has_sinks():
            green = Color(r=0.1, g=0.9, b=0.2, a=1.0)
            corners = marker_positions(find_bright_spots(image), scale)
            circles = [
                CircleAnnotation(
                    timestamp=stamp,
                    position=Point2(x=float(x), y=float(y)),
                    diameter=MARKER_CIRCLE_PX,
                    thickness=1.5,
                    outline_color=green,
                )
                for x, y in corners
            ]
            label = TextAnnotation(
                timestamp=stamp,
                position=Point2(x=4.0, y=16.0),
                text=f"{len(corners)} markers",
                font_size=14.0,
                text_color=green,
                background_color=Color(r=0.0, g=0.0, b=0.0, a=0.6),
            )
            self._markers.log(ImageAnnotations(circles=circles, texts=[label]), log_time=unix_ns)
        self.frames_sent += 1


def scaled_8bit(image: np.ndarray, max_width: int) -> tuple[np.ndarray, float]:
    """An 8-bit copy of a gray frame no wider than ``max_width``, and its scale (<= 1)."""
    gray = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
    width = gray.shape[1]
    if width <= max_width:
        return gray, 1.0
    scale = max_width / width
    size = (max_width, max(1, round(gray.shape[0] * scale)))
    return np.asarray(cv2.resize(gray, size, interpolation=cv2.INTER_AREA)), scale


def marker_positions(spots: np.ndarray, scale: float) -> np.ndarray:
    """Spot centres (pixel centres at integers) in a scaled image's Foxglove coordinates,
    which put pixel corners at integers: ``(x + 0.5) * scale``. Shape (n, 2)."""
    return (np.asarray(spots, dtype=np.float64).reshape(-1, 2) + 0.5) * scale
