"""facecap devices: V4L2 enumeration against a driver built here from the kernel's layouts
(linux/videodev2.h), the audio inputs through a fake sounddevice, and the command on a
machine without any."""

import errno
import struct
import sys

import pytest
from click.testing import CliRunner
from record_fakes import fake_sounddevice

from facecap.cli import main
from facecap.record import devices, v4l2
from facecap.record.devices import Devices, list_audio_inputs

# The ioctl numbers as the kernel defines them (_IOR/_IOWR('V', nr, struct)), written out.
QUERYCAP, ENUM_FMT, ENUM_FRAMESIZES, ENUM_FRAMEINTERVALS, QUERYCTRL = (
    0x80685600,
    0xC0405602,
    0xC02C564A,
    0xC034564B,
    0xC0445624,
)
CID_EXPOSURE_ABSOLUTE, CID_GAIN, CTRL_FLAG_DISABLED = 0x009A0902, 0x00980913, 0x0001
MJPG = ord("M") | ord("J") << 8 | ord("P") << 16 | ord("G") << 24
YUYV = ord("Y") | ord("U") << 8 | ord("Y") << 16 | ord("V") << 24
CAP_VIDEO_CAPTURE, CAP_META_CAPTURE, CAP_DEVICE_CAPS = 0x1, 0x00800000, 0x80000000


class FakeDriver:
    """Answers V4L2 ioctls as a UVC camera would: MJPG at two discrete sizes (with discrete
    intervals), YUYV at a stepwise size range with a continuous interval range; an exposure
    control of 1-5000 (100 µs) and a gain of 0-100 by 2, unless ``gain`` is "disabled" or
    "absent"."""

    def __init__(self, device_caps: int = CAP_VIDEO_CAPTURE, gain: str = "enabled") -> None:
        self.device_caps = device_caps
        self.gain = gain
        self.calls: list[int] = []

    def __call__(self, fd: int, request: int, buf: bytearray) -> None:
        self.calls.append(request)
        if request == QUERYCAP:  # driver[16] card[32] bus_info[32] version caps device_caps
            assert len(buf) == 104
            buf[:] = (
                b"uvcvideo".ljust(16, b"\0")
                + b"HD USB Camera".ljust(32, b"\0")
                + b"usb-0000:00:14.0-1".ljust(32, b"\0")
                + struct.pack("<III", 0x60000, CAP_DEVICE_CAPS | 0x04200001, self.device_caps)
                + bytes(12)
            )
            return
        index = struct.unpack_from("<I", buf, 0)[0]
        if request == QUERYCTRL:  # id type name[32] min max step default flags reserved[2]
            assert len(buf) == 68
            controls = {CID_EXPOSURE_ABSOLUTE: (b"Exposure (Absolute)", 1, 5000, 1, 156, 0)}
            if self.gain != "absent":
                flags = CTRL_FLAG_DISABLED if self.gain == "disabled" else 0
                controls[CID_GAIN] = (b"Gain", 0, 100, 2, 0, flags)
            if index not in controls:
                raise OSError(errno.EINVAL, "Invalid argument")
            buf[:] = struct.pack("<II32siiiiI8x", index, 1, *controls[index])
        elif request == ENUM_FMT:  # index type flags description[32] pixelformat mbus reserved[3]
            assert len(buf) == 64 and struct.unpack_from("<I", buf, 4)[0] == 1  # VIDEO_CAPTURE
            formats = [(MJPG, b"Motion-JPEG"), (YUYV, b"YUYV 4:2:2")]
            self._check(index, formats)
            code, name = formats[index]
            buf[:] = struct.pack("<III32sII12x", index, 1, 0, name, code, 0)
        elif request == ENUM_FRAMESIZES:  # index pixel_format type union[6 u32] reserved[2]
            assert len(buf) == 44
            code = struct.unpack_from("<I", buf, 4)[0]
            if code == MJPG:
                sizes = [(1280, 720), (640, 480)]
                self._check(index, sizes)
                buf[:] = struct.pack("<III6I8x", index, code, 1, *sizes[index], 0, 0, 0, 0)
            else:  # stepwise: 160-640 by 16 x 120-480 by 8
                self._check(index, [None])
                buf[:] = struct.pack("<III6I8x", index, code, 3, 160, 640, 16, 120, 480, 8)
        elif request == ENUM_FRAMEINTERVALS:  # index fmt width height type union reserved[2]
            assert len(buf) == 52
            code, width, height = struct.unpack_from("<III", buf, 4)
            if code == MJPG:
                intervals = {(1280, 720): [(1, 30)], (640, 480): [(1, 30), (1, 60), (1, 120)]}
                self._check(index, intervals[(width, height)])
                num, den = intervals[(width, height)][index]
                buf[:] = struct.pack("<IIIII6I8x", index, code, width, height, 1, num, den,
                                     0, 0, 0, 0)  # fmt: skip
            else:  # continuous: 1/30 s to 1/5 s
                self._check(index, [None])
                buf[:] = struct.pack("<IIIII6I8x", index, code, width, height, 2, 1, 30, 1, 5,
                                     1, 1)  # fmt: skip
        else:
            raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")

    @staticmethod
    def _check(index: int, entries: list) -> None:
        if index >= len(entries):
            raise OSError(errno.EINVAL, "Invalid argument")


def test_a_camera_s_modes_are_read_from_its_driver():
    driver = FakeDriver()
    camera = v4l2.query_camera("/dev/video0", ioctl=driver, fd=99)
    assert (camera.card, camera.driver, camera.bus_info) == (
        "HD USB Camera",
        "uvcvideo",
        "usb-0000:00:14.0-1",
    )
    assert camera.captures_video
    mjpg, yuyv = camera.formats
    assert (mjpg.fourcc, mjpg.description, mjpg.size_range) == ("MJPG", "Motion-JPEG", False)
    assert [(s.width, s.height, s.fps) for s in mjpg.sizes] == [
        (1280, 720, (30.0,)),
        (640, 480, (120.0, 60.0, 30.0)),
    ]
    assert (yuyv.fourcc, yuyv.size_range) == ("YUYV", True)
    assert [(s.width, s.height, s.fps, s.fps_range) for s in yuyv.sizes] == [
        (160, 120, (30.0, 5.0), True),
        (640, 480, (30.0, 5.0), True),
    ]
    assert str(mjpg.sizes[1]) == "640x480 @ 120, 60, 30 fps"
    assert str(yuyv.sizes[0]) == "160x120 @ 30-5 fps"
    exposure, gain = camera.controls
    assert (exposure.name, exposure.minimum, exposure.maximum, exposure.default) == (
        "exposure",
        1,
        5000,
        156,
    )
    assert str(gain) == "gain 0-100 by 2 (default 0)"


@pytest.mark.parametrize("gain", ["disabled", "absent"])
def test_a_control_disabled_or_absent_is_left_out(gain):
    camera = v4l2.query_camera("/dev/video0", ioctl=FakeDriver(gain=gain), fd=99)
    assert [c.name for c in camera.controls] == ["exposure"]


def test_a_metadata_node_is_not_a_camera():
    driver = FakeDriver(device_caps=CAP_META_CAPTURE)
    camera = v4l2.query_camera("/dev/video1", ioctl=driver, fd=99)
    assert not camera.captures_video and camera.formats == ()
    assert driver.calls == [QUERYCAP]  # its formats are not asked


def test_another_error_than_einval_is_raised():
    def broken(fd, request, buf):
        if request != QUERYCAP:
            raise OSError(errno.EIO, "Input/output error")
        FakeDriver()(fd, request, buf)

    with pytest.raises(OSError, match="Input/output"):
        v4l2.query_camera("/dev/video0", ioctl=broken, fd=99)


def test_the_listing_names_what_record_takes(monkeypatch):
    monkeypatch.setattr(devices, "_video_nodes", lambda: ["/dev/video0", "/dev/video1"])
    drivers = {"/dev/video0": FakeDriver(), "/dev/video1": FakeDriver(CAP_META_CAPTURE)}
    real = v4l2.query_camera
    monkeypatch.setattr(
        devices, "query_camera", lambda path: real(path, ioctl=drivers[path], fd=99)
    )
    monkeypatch.setattr(sys, "platform", "linux")
    inputs, why = list_audio_inputs(fake_sounddevice(inputs=("USB mic", "Built-in")))
    cameras, notes = devices.list_cameras()
    lines = Devices(cameras, inputs, why, notes).lines()
    assert lines == [
        "camera:0  HD USB Camera (uvcvideo, usb-0000:00:14.0-1)",
        "    MJPG (Motion-JPEG): 1280x720 @ 30 fps, 640x480 @ 120, 60, 30 fps",
        "    YUYV (YUYV 4:2:2): 160x120 @ 30-5 fps ... 640x480 @ 30-5 fps",
        "    controls: exposure 1-5000 (default 156), gain 0-100 by 2 (default 0)",
        "mic:0  USB mic  (2 ch)",
        "mic:1  Built-in  (2 ch)",
    ]


def test_where_modes_cannot_be_listed_it_says_so():
    opencv_only = v4l2.CameraModes("camera:1", "", "OpenCV", "", True)
    mic = devices.AudioInput(3, "Line in", 2, 44100.0)
    assert Devices((opencv_only,), (mic,)).lines() == [
        "camera:1 (OpenCV)",
        "    modes: not listed on this system",
        "mic:3  Line in  (2 ch, 44100 Hz)",
    ]


def test_a_device_that_cannot_be_opened_is_noted(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(devices, "_video_nodes", lambda: ["/dev/video0"])

    def denied(path):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(devices, "query_camera", denied)
    cameras, notes = devices.list_cameras()
    assert cameras == () and notes == (
        "/dev/video0: cannot be asked (Permission denied); check its permissions (the video group)",
    )


def test_devices_on_a_machine_without_any(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(devices, "_video_nodes", lambda: [])
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # not installed
    result = CliRunner().invoke(main, ["devices"])
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == [
        "no cameras found",
        "audio inputs: not listed: the sounddevice package is not installed: pip install "
        "'facecap[live]'",
    ]
    inputs, why = list_audio_inputs(fake_sounddevice(inputs=()))
    assert Devices((), inputs, why).lines() == ["no cameras found", "no audio inputs found"]
