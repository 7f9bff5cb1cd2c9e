"""The live view: a Foxglove WebSocket client connects during a short take and gets the frames,
the markers, the audio level and the stats, with the schemas advertised.

The client speaks the Foxglove WebSocket protocol by hand (JSON control messages; binary
message data = opcode 0x01, uint32 subscription id, uint64 log time, payload) and decodes the
payloads with foxglove-schemas-protobuf, a package independent of the SDK under test."""

import base64
import json
import math
import socket
import struct
import sys
import threading
import time

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from record_fakes import FakeCamera, FakeSoundCard

from facecap.cli import main
from facecap.errors import ParameterError
from facecap.record import RecordParams, Sources, record

pytest.importorskip("foxglove")
websockets_sync = pytest.importorskip("websockets.sync.client")
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage  # noqa: E402
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations  # noqa: E402
from google.protobuf import descriptor_pb2  # noqa: E402

from facecap.record.live import TOPICS, LiveParams, LiveView, marker_positions  # noqa: E402

FAKE_SPOT_CORNERS = (12.0, 12.0)  # FakeCamera's spot covers pixels 10-13: centre 11.5, +0.5


def _take_in_background(tmp_path, view, seconds=2.5):
    sources = Sources(FakeCamera(fps=30, width=64, height=48), FakeSoundCard())
    params = RecordParams(tmp_path / "take.mcap", duration_s=seconds)
    out: dict = {}

    def run() -> None:
        out["result"] = record(params, sources=sources, observers=[view])

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 10
    while view.port == 0 and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    return thread, out


def _listen(port: int, subprotocol: str, until_s: float):
    """Connect, read the channels advertised, subscribe to all; (channels, messages by topic)."""
    with websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol]) as ws:
        assert ws.subprotocol == subprotocol
        channels: dict[str, dict] = {}
        while set(channels) < set(TOPICS):
            message = json.loads(ws.recv(timeout=5))
            if message["op"] == "advertise":
                channels |= {c["topic"]: c for c in message["channels"]}
        by_id = {c["id"]: c["topic"] for c in channels.values()}
        ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": i, "channelId": i} for i in by_id],
                }
            )
        )
        received: dict[str, list[tuple[int, bytes]]] = {t: [] for t in TOPICS}
        end = time.monotonic() + until_s
        while time.monotonic() < end:
            try:
                data = ws.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(data, bytes) and data[0] == 0x01:
                subscription, log_time = struct.unpack_from("<IQ", data, 1)
                received[by_id[subscription]].append((log_time, data[13:]))
        return channels, received


@pytest.mark.parametrize("subprotocol", ["foxglove.sdk.v1"])  # what the SDK speaks
def test_a_foxglove_client_watches_a_take(tmp_path, subprotocol):
    view = LiveView(LiveParams(port=0, max_fps=10))
    thread, out = _take_in_background(tmp_path, view)
    assert view.port, "the live server did not start"
    channels, received = _listen(view.port, subprotocol, until_s=2.0)
    thread.join()
    result = out["result"]
    assert f"live view at ws://127.0.0.1:{view.port}" in " ".join(result.notes)

    # Advertised: each topic with its schema; the protobuf ones carry their descriptor set.
    for topic, schema in TOPICS.items():
        channel = channels[topic]
        if schema == "json":
            assert (channel["encoding"], channel["schemaEncoding"]) == ("json", "jsonschema")
        else:
            assert (channel["encoding"], channel["schemaName"]) == ("protobuf", schema)
            files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
            assert schema.split(".")[1] in {m.name for f in files.file for m in f.message_type}

    # Images: JPEGs of the fake frame (its spot bright, its background floored to 0).
    assert len(received["/live/image"]) >= 5
    for log_time, payload in received["/live/image"]:
        message = CompressedImage.FromString(payload)
        assert message.format == "jpeg"
        assert message.timestamp.ToNanoseconds() == log_time
        image = cv2.imdecode(np.frombuffer(message.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (48, 64)
        assert image[11, 11] > 180 and image[30, 40] < 20
    # At most max_fps: frames 1/10 s apart or more (the camera gives one every 1/30 s).
    times = np.array([t for t, _ in received["/live/image"]])
    assert np.all(np.diff(times) >= 1e8 - 1e6)

    # Markers: the fake's one spot, at its centre in Foxglove's pixel-corner coordinates.
    assert received["/live/markers"]
    for _, payload in received["/live/markers"]:
        annotations = ImageAnnotations.FromString(payload)
        assert [(c.position.x, c.position.y) for c in annotations.circles] == [
            pytest.approx(FAKE_SPOT_CORNERS)
        ]
        assert annotations.texts[0].text == "1 markers"

    # Audio level: the fake card's ramp (sample n is n), so a window's peak is its last sample
    # and its RMS follows from where it starts.
    levels = [json.loads(p) for _, p in received["/live/audio"]]
    assert len(levels) >= 5
    for level in levels:
        last = round(32768 * 10 ** (level["peak_dbfs"] / 20))
        first = last - level["samples"] + 1
        assert (last + 1) % 160 == 0  # a window ends with a block
        ramp = np.arange(first, last + 1, dtype=np.float64)
        assert level["rms_dbfs"] == pytest.approx(
            20 * math.log10(math.sqrt(np.mean(ramp**2)) / 32768), abs=0.01
        )

    # Stats: the recorder's status once a second, with the drops.
    stats = [json.loads(p) for _, p in received["/live/stats"]]
    assert stats and {"fps", "dropped", "missed", "markers"} <= set(stats[-1])
    assert stats[-1]["markers"] == 1 and stats[-1]["dropped"] == 0


def test_marker_positions_are_pixel_corners_scaled():
    centres = np.array([[0.0, 0.0], [11.5, 3.0]])  # pixel centres at integers
    assert marker_positions(centres, 0.5).tolist() == [[0.25, 0.25], [6.0, 1.75]]
    assert marker_positions(np.empty((0, 2)), 1.0).shape == (0, 2)


def test_a_port_in_use_stops_before_a_file(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = tmp_path / "take.mcap"
        with pytest.raises(ParameterError, match=f"--live-port {port} on 127.0.0.1"):
            record(
                RecordParams(out, duration_s=1.0, live=LiveParams(port=port)),
                sources=Sources(FakeCamera(fps=30, frames=5), None),
            )
        assert not out.exists()


def test_live_options_are_checked():
    with pytest.raises(ParameterError, match="--live-port 70000: must be 0 to 65535"):
        LiveParams(port=70000)
    with pytest.raises(ParameterError, match="--live-fps 0"):
        LiveParams(max_fps=0)


def test_without_the_sdk_it_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import fails, as when not installed
    with pytest.raises(ParameterError, match=r"pip install 'facecap\[live\]'"):
        record(
            RecordParams(tmp_path / "take.mcap", duration_s=1.0, live=LiveParams()),
            sources=Sources(FakeCamera(fps=30, frames=5), None),
        )
    assert not (tmp_path / "take.mcap").exists()


def test_record_live_on_the_command_line(tmp_path):
    out = tmp_path / "take.mcap"
    args = ["record", "-o", str(out), "--source", "synthetic:speech", "--size", "160x120"]
    args += ["--audio", "none", "--duration", "1", "--live", "--live-port", "0"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "note: live view at ws://127.0.0.1:" in result.output
    assert out.exists()
    bad = CliRunner().invoke(main, [*args[:-1], "70000"])
    assert bad.exit_code == 2 and "--live-port" in bad.output  # a usage error
