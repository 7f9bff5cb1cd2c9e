"""A real camera through OpenCV: what is asked of it, what it delivers, and its frames.

The settings a take needs fixed (:class:`CameraRequest`: pixel format, size, rate, exposure,
gain) are set through ``cv2.VideoCapture.set`` and read back with ``get`` once the first frame
has come; the session's metadata keeps both (``video.requested.*``, ``video.delivered.*``) and
a note warns of each setting the camera did not grant. Setting an exposure turns automatic
exposure off first (markers must not change brightness with the face). Exposure and gain are
in the camera driver's units: with V4L2 (Linux) exposure is in steps of 100 µs (50 = 5 ms) and
gain in the camera's own steps; ``facecap devices`` and ``v4l2-ctl --list-ctrls`` show them.
"""

from __future__ import annotations

import enum
import glob
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2

from facecap.errors import SourceError
from facecap.record.clock import Clock
from facecap.record.media import CAMERA_GIVE_UP_S, VideoFrame, quiet_opencv, to_gray

__all__ = ["Camera", "CameraRequest", "FourCC", "openable_cameras"]

#: ``CAP_PROP_AUTO_EXPOSURE`` for manual exposure: V4L2 takes its own menu value
#: (V4L2_EXPOSURE_MANUAL = 1); OpenCV's other backends take 0.25.
MANUAL_EXPOSURE = {"V4L2": 1.0}
MANUAL_EXPOSURE_OTHER = 0.25


class FourCC(enum.Enum):
    """Pixel formats to ask of a camera (``--fourcc``)."""

    MJPG = "MJPG"  #: JPEG-compressed by the camera: the high rates and sizes over USB 2
    YUYV = "YUYV"  #: uncompressed 4:2:2: no compression artefacts; USB limits size × rate
    GREY = "GREY"  #: 8-bit monochrome, as many IR cameras send


@dataclass(frozen=True)
class CameraRequest:
    """What to ask of a camera; None leaves a setting as the camera has it.

    Parameters
    ----------
    width, height : int, optional
        Frame size (both or neither).
    fps : float, optional
    fourcc : FourCC, optional
    exposure : float, optional
        In the driver's units (V4L2: 100 µs steps); turns automatic exposure off.
    gain : float, optional
        In the driver's units.
    """

    width: int | None = None
    height: int | None = None
    fps: float | None = None
    fourcc: FourCC | None = None
    exposure: float | None = None
    gain: float | None = None


def fourcc_of(code: float) -> str:
    """``CAP_PROP_FOURCC``'s number as its four characters ('' when the backend says 0)."""
    number = int(code) if math.isfinite(code) and code > 0 else 0
    return number.to_bytes(4, "little").decode("latin-1").rstrip("\0 ") if number else ""


def openable_cameras(open_capture: Callable[[Any], Any] = cv2.VideoCapture) -> list[str]:
    """The camera specs that open on this machine (``camera:N``), probing quickly."""
    devices = sorted(glob.glob("/dev/video*"))
    if sys.platform.startswith("linux"):
        indexes = sorted(int(d[len("/dev/video") :]) for d in devices if d[10:].isdigit())
    else:
        indexes = list(range(5))
    found = []
    with quiet_opencv():
        for index in indexes:
            capture = open_capture(index)
            if capture.isOpened():
                found.append(f"camera:{index}")
            capture.release()
    return found


class Camera:
    """An OpenCV camera (index, device path or stream URL), converted to gray.

    ``request`` is asked for; what the camera grants is what is recorded, read back after
    the first frame (see the module notes). A frame is stamped when ``grab()`` returns; a gap
    of more than half a period beyond the nominal one counts as frames lost in the camera or
    driver (a sequence gap). After ``CAMERA_GIVE_UP_S`` of failed grabs the camera has stopped.

    Parameters
    ----------
    target : int or str
    request : CameraRequest, optional
    open_capture : callable
        ``cv2.VideoCapture`` (tests pass a stand-in with the same ``set``/``get``/``grab``).

    Raises
    ------
    SourceError
        The camera does not open (the message lists those that do) or gives no frames.
    """

    def __init__(
        self,
        target: int | str,
        request: CameraRequest | None = None,
        *,
        open_capture: Callable[[Any], Any] = cv2.VideoCapture,
    ) -> None:
        self.spec = f"camera:{target}" if isinstance(target, int) else str(target)
        self.request = request = request or CameraRequest()
        self._open_capture = open_capture
        with quiet_opencv():
            capture = open_capture(target)
            if not capture.isOpened():
                capture.release()
                raise SourceError(self._not_found())
            backend = str(capture.getBackendName())
            _ask(capture, request, backend)
            ok, first = capture.read()
        if not ok or first is None:
            capture.release()
            raise SourceError(
                f"{self.spec} opens but gives no frames; is another program using it?"
            )
        self._capture = capture
        self.height, self.width = to_gray(first).shape
        granted = capture.get(cv2.CAP_PROP_FPS)
        self.fps = (
            float(granted) if math.isfinite(granted) and granted > 0 else (request.fps or 30.0)
        )
        delivered = {
            "fourcc": fourcc_of(capture.get(cv2.CAP_PROP_FOURCC)),
            "size": f"{self.width}x{self.height}",
            "fps": f"{self.fps:g}",
            "exposure": f"{capture.get(cv2.CAP_PROP_EXPOSURE):g}",
            "auto_exposure": f"{capture.get(cv2.CAP_PROP_AUTO_EXPOSURE):g}",
            "gain": f"{capture.get(cv2.CAP_PROP_GAIN):g}",
        }
        asked = _asked(request)
        self.info = {"video.backend": backend}
        self.info |= {f"video.requested.{key}": value for key, value in asked.items()}
        self.info |= {f"video.delivered.{key}": value for key, value in delivered.items()}
        self.notes = [
            f"{self.spec} delivers {key} {delivered[key]}, not the {want} asked "
            "(`facecap devices` lists what it offers)"
            for key, want in asked.items()
            if not _granted(key, want, delivered[key])
        ]
        self._clock: Clock | None = None
        self._last: tuple[int, int] | None = None  # (index, time_ns) of the last frame

    def _not_found(self) -> str:
        others = [c for c in openable_cameras(self._open_capture) if c != self.spec]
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


def _ask(capture: Any, request: CameraRequest, backend: str) -> None:
    """Set what ``request`` names, in the order drivers want: format, size, rate, exposure."""
    if request.fourcc is not None:
        capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*request.fourcc.value))
    if request.width is not None and request.height is not None:
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, request.width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, request.height)
    if request.fps is not None:
        capture.set(cv2.CAP_PROP_FPS, request.fps)
    if request.exposure is not None:
        manual = MANUAL_EXPOSURE.get(backend, MANUAL_EXPOSURE_OTHER)
        capture.set(cv2.CAP_PROP_AUTO_EXPOSURE, manual)
        capture.set(cv2.CAP_PROP_EXPOSURE, request.exposure)
    if request.gain is not None:
        capture.set(cv2.CAP_PROP_GAIN, request.gain)


def _asked(request: CameraRequest) -> dict[str, str]:
    """The settings asked for, as the metadata writes them."""
    asked = {}
    if request.fourcc is not None:
        asked["fourcc"] = request.fourcc.value
    if request.width is not None and request.height is not None:
        asked["size"] = f"{request.width}x{request.height}"
    for key in ("fps", "exposure", "gain"):
        value = getattr(request, key)
        if value is not None:
            asked[key] = f"{value:g}"
    return asked


def _granted(key: str, asked: str, delivered: str) -> bool:
    """A numeric setting within 1 % of what was asked; the others exactly."""
    if key in ("fps", "exposure", "gain"):
        want, got = float(asked), float(delivered)
        return abs(got - want) <= 0.01 * abs(want) + 1e-9
    return asked == delivered
