"""What a Linux camera offers, asked of its driver through V4L2 ioctls (no dependency).

OpenCV opens a camera but cannot list its modes; the driver can. For one ``/dev/videoN``,
:func:`query_camera` asks ``VIDIOC_QUERYCAP`` (name, driver, bus; whether it captures video),
then enumerates ``VIDIOC_ENUM_FMT`` (pixel formats: MJPG, YUYV, GREY, ...),
``VIDIOC_ENUM_FRAMESIZES`` per format and ``VIDIOC_ENUM_FRAMEINTERVALS`` per size, each until
the driver answers EINVAL; and ``VIDIOC_QUERYCTRL`` gives the range of the exposure and gain
controls (in the units ``record --exposure`` and ``--gain`` take). The structures are decoded
by hand from their layout in the kernel's ``linux/videodev2.h`` (all fields 32-bit integers or
byte strings, so no padding: the same on every architecture Linux runs cameras on); the
``decode_*`` functions take the bytes.
"""

from __future__ import annotations

import errno
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass

__all__ = [
    "CameraModes",
    "Control",
    "FormatModes",
    "SizeModes",
    "decode_capability",
    "decode_fmtdesc",
    "decode_frmivalenum",
    "decode_frmsizeenum",
    "decode_queryctrl",
    "query_camera",
]

# struct layouts (videodev2.h) and the ioctl numbers _IOR/_IOWR('V', nr, struct) make of them
_CAPABILITY = struct.Struct("<16s32s32sIII12x")  # driver, card, bus_info, version, caps, dev caps
_FMTDESC = struct.Struct("<III32sII12x")  # index, type, flags, description, pixelformat, mbus
_FRMSIZE = struct.Struct("<III24s8x")  # index, pixel_format, type, union (6 x u32)
_FRMIVAL = struct.Struct("<IIIII24s8x")  # index, pixel_format, width, height, type, union
_QUERYCTRL = struct.Struct("<II32siiiiI8x")  # id, type, name, min, max, step, default, flags


def _ioc(direction: int, nr: int, size: int) -> int:
    return (direction << 30) | (size << 16) | (ord("V") << 8) | nr


_READ, _READ_WRITE = 2, 3
VIDIOC_QUERYCAP = _ioc(_READ, 0, _CAPABILITY.size)
VIDIOC_ENUM_FMT = _ioc(_READ_WRITE, 2, _FMTDESC.size)
VIDIOC_ENUM_FRAMESIZES = _ioc(_READ_WRITE, 74, _FRMSIZE.size)
VIDIOC_ENUM_FRAMEINTERVALS = _ioc(_READ_WRITE, 75, _FRMIVAL.size)
VIDIOC_QUERYCTRL = _ioc(_READ_WRITE, 36, _QUERYCTRL.size)
#: The controls ``record`` sets, by the names it gives them: exposure_absolute (100 µs) and gain.
CONTROLS = {"exposure": 0x009A0902, "gain": 0x00980913}
V4L2_CTRL_FLAG_DISABLED = 0x0001
V4L2_BUF_TYPE_VIDEO_CAPTURE = 1
V4L2_CAP_VIDEO_CAPTURE = 0x00000001
V4L2_CAP_DEVICE_CAPS = 0x80000000
_DISCRETE, _CONTINUOUS, _STEPWISE = 1, 2, 3
#: Enumeration stops here whatever the driver says (a driver that never answers EINVAL).
MAX_ENTRIES = 256

#: ``ioctl(fd, request, buffer)``: fills ``buffer`` in place or raises OSError (EINVAL: no more).
Ioctl = Callable[[int, int, bytearray], object]


@dataclass(frozen=True)
class SizeModes:
    """One frame size of a format and the frame rates the driver offers at it.

    ``fps`` lists discrete rates, fastest first; for a stepwise or continuous range it holds
    the range's ends ``(max, min)`` and ``fps_range`` is True.
    """

    width: int
    height: int
    fps: tuple[float, ...]
    fps_range: bool = False

    def __str__(self) -> str:
        rates = "-".join if self.fps_range else ", ".join
        fps = rates(f"{f:g}" for f in self.fps) if self.fps else "? "
        return f"{self.width}x{self.height} @ {fps} fps"


@dataclass(frozen=True)
class FormatModes:
    """A pixel format (FOURCC such as ``MJPG``, ``YUYV``, ``GREY``) and its sizes.

    For a stepwise size range ``sizes`` holds its two ends and ``size_range`` is True."""

    fourcc: str
    description: str
    sizes: tuple[SizeModes, ...]
    size_range: bool = False


@dataclass(frozen=True)
class Control:
    """A control's range in the driver's units (``exposure``: 100 µs steps)."""

    name: str
    minimum: int
    maximum: int
    step: int
    default: int

    def __str__(self) -> str:
        step = f" by {self.step}" if self.step > 1 else ""
        return f"{self.name} {self.minimum}-{self.maximum}{step} (default {self.default})"


@dataclass(frozen=True)
class CameraModes:
    """A V4L2 device: who it is, whether it captures video, what it offers, and the range of
    the controls ``record`` sets (those it has)."""

    path: str
    card: str
    driver: str
    bus_info: str
    captures_video: bool
    formats: tuple[FormatModes, ...] = ()
    controls: tuple[Control, ...] = ()


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def fourcc_text(code: int) -> str:
    """A V4L2 pixel format number as its four characters (``0x47504A4D`` -> ``MJPG``)."""
    return code.to_bytes(4, "little").decode("latin-1").rstrip("\0 ")


def decode_capability(buf: bytes) -> tuple[str, str, str, bool]:
    """``struct v4l2_capability`` -> (driver, card, bus_info, captures video)."""
    driver, card, bus, _version, caps, device_caps = _CAPABILITY.unpack(bytes(buf))
    own = device_caps if caps & V4L2_CAP_DEVICE_CAPS else caps
    return _text(driver), _text(card), _text(bus), bool(own & V4L2_CAP_VIDEO_CAPTURE)


def decode_fmtdesc(buf: bytes) -> tuple[int, str, str]:
    """``struct v4l2_fmtdesc`` -> (pixel format number, its FOURCC, description)."""
    _index, _type, _flags, description, pixelformat, _mbus = _FMTDESC.unpack(bytes(buf))
    return pixelformat, fourcc_text(pixelformat), _text(description)


def decode_frmsizeenum(buf: bytes) -> tuple[int, tuple[int, ...]]:
    """``struct v4l2_frmsizeenum`` -> (type, sizes): discrete ``(w, h)``; stepwise or
    continuous ``(min_w, max_w, step_w, min_h, max_h, step_h)``."""
    _index, _fmt, kind, union = _FRMSIZE.unpack(bytes(buf))
    values = struct.unpack("<6I", union)
    return kind, values[:2] if kind == _DISCRETE else values


def decode_frmivalenum(buf: bytes) -> tuple[int, tuple[float, ...]]:
    """``struct v4l2_frmivalenum`` -> (type, rates in fps): discrete ``(fps,)``; stepwise or
    continuous ``(fastest, slowest)`` (an interval's inverse: denominator / numerator)."""
    _index, _fmt, _w, _h, kind, union = _FRMIVAL.unpack(bytes(buf))
    n = struct.unpack("<6I", union)
    fractions = [(n[0], n[1])] if kind == _DISCRETE else [(n[0], n[1]), (n[2], n[3])]
    rates = tuple(den / num for num, den in fractions if num)
    return kind, tuple(sorted(rates, reverse=True))


def decode_queryctrl(buf: bytes) -> tuple[int, int, int, int, int, bool]:
    """``struct v4l2_queryctrl`` -> (id, minimum, maximum, step, default, disabled)."""
    cid, _type, _name, low, high, step, default, flags = _QUERYCTRL.unpack(bytes(buf))
    return cid, low, high, step, default, bool(flags & V4L2_CTRL_FLAG_DISABLED)


def _controls(ioctl: Ioctl, fd: int) -> tuple[Control, ...]:
    found = []
    for name, cid in CONTROLS.items():
        buf = bytearray(_QUERYCTRL.pack(cid, 0, b"", 0, 0, 0, 0, 0))
        try:
            ioctl(fd, VIDIOC_QUERYCTRL, buf)
        except OSError as error:
            if error.errno == errno.EINVAL:  # the camera has no such control
                continue
            raise
        _cid, low, high, step, default, disabled = decode_queryctrl(bytes(buf))
        if not disabled:
            found.append(Control(name, low, high, step, default))
    return tuple(found)


def _enumerate(ioctl: Ioctl, fd: int, request: int, make: Callable[[int], bytes]) -> list[bytes]:
    """Ask ``request`` for index 0, 1, ... until EINVAL; the filled buffers."""
    found = []
    for index in range(MAX_ENTRIES):
        buf = bytearray(make(index))
        try:
            ioctl(fd, request, buf)
        except OSError as error:
            if error.errno == errno.EINVAL:
                break
            raise
        found.append(bytes(buf))
    return found


def _sizes(ioctl: Ioctl, fd: int, pixelformat: int) -> tuple[tuple[SizeModes, ...], bool]:
    entries = _enumerate(
        ioctl,
        fd,
        VIDIOC_ENUM_FRAMESIZES,
        lambda i: _FRMSIZE.pack(i, pixelformat, 0, bytes(24)),
    )
    sizes: list[tuple[int, int]] = []
    ranged = False
    for entry in entries:
        kind, values = decode_frmsizeenum(entry)
        if kind == _DISCRETE:
            sizes.append((values[0], values[1]))
        else:  # one stepwise entry: its two ends
            sizes += [(values[0], values[3]), (values[1], values[4])]
            ranged = True
            break
    return tuple(_rates(ioctl, fd, pixelformat, w, h) for w, h in sizes), ranged


def _rates(ioctl: Ioctl, fd: int, pixelformat: int, width: int, height: int) -> SizeModes:
    entries = _enumerate(
        ioctl,
        fd,
        VIDIOC_ENUM_FRAMEINTERVALS,
        lambda i: _FRMIVAL.pack(i, pixelformat, width, height, 0, bytes(24)),
    )
    rates: list[float] = []
    for entry in entries:
        kind, values = decode_frmivalenum(entry)
        if kind != _DISCRETE:
            return SizeModes(width, height, values, fps_range=True)
        rates += values
    return SizeModes(width, height, tuple(sorted(set(rates), reverse=True)))


def _system_ioctl(fd: int, request: int, buf: bytearray) -> object:
    import fcntl

    return fcntl.ioctl(fd, request, buf, True)


def query_camera(path: str, *, ioctl: Ioctl | None = None, fd: int | None = None) -> CameraModes:
    """What the V4L2 device at ``path`` is and offers.

    Parameters
    ----------
    path : str
        ``/dev/videoN``.
    ioctl, fd : optional
        Stand-ins for the system's ``fcntl.ioctl`` and an open descriptor (tests); by default
        the device is opened read-only and non-blocking, which does not start streaming.

    Raises
    ------
    OSError
        The device cannot be opened or does not answer ``VIDIOC_QUERYCAP`` (not V4L2).
    """
    call = ioctl or _system_ioctl
    own = fd is None
    handle = os.open(path, os.O_RDONLY | os.O_NONBLOCK) if fd is None else fd
    try:
        cap = bytearray(_CAPABILITY.size)
        call(handle, VIDIOC_QUERYCAP, cap)
        driver, card, bus, captures = decode_capability(bytes(cap))
        formats = []
        controls: tuple[Control, ...] = ()
        if captures:
            controls = _controls(call, handle)
            for entry in _enumerate(
                call,
                handle,
                VIDIOC_ENUM_FMT,
                lambda i: _FMTDESC.pack(i, V4L2_BUF_TYPE_VIDEO_CAPTURE, 0, b"", 0, 0),
            ):
                code, fourcc, description = decode_fmtdesc(entry)
                sizes, ranged = _sizes(call, handle, code)
                formats.append(FormatModes(fourcc, description, sizes, ranged))
        return CameraModes(path, card, driver, bus, captures, tuple(formats), controls)
    finally:
        if own:
            os.close(handle)
