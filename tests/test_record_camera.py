"""A camera's settings: asked through VideoCapture.set, read back with get, and what it
delivered kept in the session's metadata (with a warning for what it did not grant)."""

import re

import cv2
import pytest
from record_fakes import FakeCapture

from facecap.errors import ParameterError
from facecap.record import RecordParams, SourceParams, Sources, record
from facecap.record.camera import Camera, CameraRequest
from facecap.record.recorder import END_METADATA_NAME
from facecap.record.sources import FourCC
from facecap.session import open_session

ASK = CameraRequest(width=1280, height=720, fps=60, fourcc=FourCC.MJPG, exposure=50, gain=10)


def _fourcc(text: str) -> float:
    return float(cv2.VideoWriter.fourcc(*text))


def test_what_the_camera_delivers_is_recorded_with_a_warning(tmp_path):
    capture = FakeCapture(
        grants={
            cv2.CAP_PROP_FOURCC: _fourcc("YUYV"),
            cv2.CAP_PROP_FRAME_WIDTH: 640,
            cv2.CAP_PROP_FRAME_HEIGHT: 480,
            cv2.CAP_PROP_FPS: 30,
            cv2.CAP_PROP_EXPOSURE: 50.2,  # within 1 %: granted
            cv2.CAP_PROP_GAIN: 4,
        }
    )
    camera = Camera(0, ASK, open_capture=lambda target: capture)
    out = tmp_path / "take.mcap"
    result = record(RecordParams(out, duration_s=1.5), sources=Sources(camera, None))

    # Asked in the order drivers want, automatic exposure off (V4L2's "manual" is 1) first.
    props = [p for p, _ in capture.asked]
    assert props == [
        cv2.CAP_PROP_FOURCC,
        cv2.CAP_PROP_FRAME_WIDTH,
        cv2.CAP_PROP_FRAME_HEIGHT,
        cv2.CAP_PROP_FPS,
        cv2.CAP_PROP_AUTO_EXPOSURE,
        cv2.CAP_PROP_EXPOSURE,
        cv2.CAP_PROP_GAIN,
    ]
    assert dict(capture.asked)[cv2.CAP_PROP_AUTO_EXPOSURE] == 1.0
    assert dict(capture.asked)[cv2.CAP_PROP_FOURCC] == _fourcc("MJPG")

    with open_session(out) as session:
        meta, end = session.meta, session.metadata[END_METADATA_NAME]
        first = next(iter(session.frames()))
    extra = meta.extra
    assert {k: v for k, v in extra.items() if k.startswith("video.requested.")} == {
        "video.requested.fourcc": "MJPG",
        "video.requested.size": "1280x720",
        "video.requested.fps": "60",
        "video.requested.exposure": "50",
        "video.requested.gain": "10",
    }
    assert {k: v for k, v in extra.items() if k.startswith("video.delivered.")} == {
        "video.delivered.fourcc": "YUYV",
        "video.delivered.size": "640x480",
        "video.delivered.fps": "30",
        "video.delivered.exposure": "50.2",
        "video.delivered.auto_exposure": "1",
        "video.delivered.gain": "4",
    }
    assert (meta.width, meta.height, meta.fps) == (640, 480, 30)
    assert first.image.shape == (480, 640)
    warnings = [n for n in result.notes if "asked" in n]
    assert [w.split(",")[0] for w in warnings] == [
        "camera:0 delivers fourcc YUYV",
        "camera:0 delivers size 640x480",
        "camera:0 delivers fps 30",
        "camera:0 delivers gain 4",
    ]
    assert "not the MJPG asked" in warnings[0]
    # The rate it delivered, measured from the frames' stamps: the fake's 30 (±10 %, load).
    assert float(end["video_measured_fps"]) == pytest.approx(30, rel=0.1)
    assert result.measured_fps == pytest.approx(float(end["video_measured_fps"]), abs=1e-3)


def test_a_camera_slower_than_it_states_is_measured_and_said(tmp_path):
    capture = FakeCapture(deliver_fps=20)  # states 30
    camera = Camera(0, open_capture=lambda target: capture)
    events: list[str] = []
    out = tmp_path / "take.mcap"
    result = record(
        RecordParams(out, duration_s=1.5), sources=Sources(camera, None), on_event=events.append
    )
    with open_session(out) as session:
        meta, end = session.meta, session.metadata[END_METADATA_NAME]
    assert meta.fps == 30 and meta.extra["video.delivered.fps"] == "30"
    assert float(end["video_measured_fps"]) == pytest.approx(20, rel=0.1)
    said = re.match(r"camera:0 delivered ([\d.]+) frames a second over the take, not the 30 it "
                    r"states", result.notes[-1])  # fmt: skip
    assert said and float(said.group(1)) == pytest.approx(20, rel=0.1)
    assert f"note: {result.notes[-1]}" in events


def test_a_camera_that_grants_everything_has_no_warning():
    capture = FakeCapture(backend="DSHOW")
    camera = Camera(0, ASK, open_capture=lambda target: capture)
    assert camera.notes == []
    assert (camera.width, camera.height, camera.fps) == (1280, 720, 60)
    assert camera.info["video.delivered.fourcc"] == "MJPG"
    assert dict(capture.asked)[cv2.CAP_PROP_AUTO_EXPOSURE] == 0.25  # other backends' manual
    camera.close()


def test_nothing_asked_leaves_the_camera_as_it_is():
    capture = FakeCapture()
    camera = Camera("/dev/video0", open_capture=lambda target: capture)
    assert capture.asked == [] and camera.notes == []
    assert not any(k.startswith("video.requested.") for k in camera.info)
    assert camera.info["video.delivered.auto_exposure"] == "3"


def test_camera_options_are_checked():
    assert SourceParams(video="camera:1", fourcc="mjpg").fourcc is FourCC.MJPG
    with pytest.raises(ParameterError, match="--fourcc H264: choose one of MJPG, YUYV, GREY"):
        SourceParams(video="camera:0", fourcc="H264")
    with pytest.raises(ParameterError, match="--gain: only a camera takes it, not synthetic"):
        SourceParams(video="synthetic:speech", gain=3)
    with pytest.raises(ParameterError, match="--exposure -1: must be >= 0"):
        SourceParams(video="camera:0", exposure=-1)
