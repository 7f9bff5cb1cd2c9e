"""``record --lsl``: each frame written is published on a Lab Streaming Layer outlet.

An LSL inlet (what LabRecorder uses) resolves the stream by name and pulls every sample; the
samples must be the session's frames — sequence and time — stamped on LSL's clock."""

import sys
import threading
import time
import uuid

import numpy as np
import pytest
from click.testing import CliRunner
from record_fakes import FakeCamera

from facecap.cli import main
from facecap.errors import ParameterError, SourceError
from facecap.record import RecordParams, Sources, record
from facecap.record.lsl import CHANNELS, STREAM_TYPE, FrameOutlet, measure_offset_s
from facecap.session import open_session

pylsl = pytest.importorskip("pylsl")


def clock_offset_s():
    """LSL's clock minus facecap's, read here by a route of its own: many plain readings."""
    return float(np.median([pylsl.local_clock() - time.monotonic_ns() / 1e9 for _ in range(99)]))


def test_an_inlet_receives_every_frame_written_with_its_time(tmp_path):
    name = f"facecap-test-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "lsl.mcap"
    # 40 frames at 50 fps; the camera loses 10 and 11: sequence gaps, as in the file.
    camera = FakeCamera(frames=40, lost=(10, 11))
    params = RecordParams(out, lsl_name=name, lsl_wait_s=20.0, fsync=False)
    done: dict = {}
    worker = threading.Thread(
        target=lambda: done.setdefault("result", record(params, sources=Sources(camera, None)))
    )
    worker.start()
    try:
        streams = pylsl.resolve_byprop("name", name, 1, 20.0)
        assert len(streams) == 1
        info = streams[0]
        assert (info.type(), info.channel_count(), info.nominal_srate()) == (STREAM_TYPE, 2, 50.0)
        assert info.source_id() == "facecap:lsl.mcap"
        inlet = pylsl.StreamInlet(info)
        inlet.open_stream(20.0)
        full = inlet.info(20.0)
        labels = []
        ch = full.desc().child("channels").child("channel")
        while not ch.empty():
            labels.append(ch.child_value("label"))
            ch = ch.next_sibling()
        assert tuple(labels) == CHANNELS
        samples, stamps = [], []
        while True:
            sample, stamp = inlet.pull_sample(timeout=1.0)
            if sample is None and not worker.is_alive():
                break  # the take is over and nothing more came for a second
            if sample is not None:
                samples.append(sample)
                stamps.append(stamp)
    finally:
        worker.join(timeout=30)
    assert done["result"].frames == 38
    with open_session(out) as session:
        frames = list(session.frames())
    sequence = [f.sequence for f in frames]
    assert sequence == [k for k in range(40) if k not in (10, 11)]
    got = np.array(samples)
    assert got[:, 0].astype(int).tolist() == sequence
    assert got[:, 1].tolist() == [f.time_ns / 1e9 for f in frames]
    # Stamped on LSL's clock: the frame's time plus the two clocks' offset (to well under a ms).
    expected = np.array([f.time_ns / 1e9 for f in frames]) + clock_offset_s()
    np.testing.assert_allclose(stamps, expected, rtol=0, atol=5e-4)


def test_the_offset_is_that_of_the_clock_it_reads():
    shifted = measure_offset_s(lambda: time.monotonic_ns() / 1e9 + 1234.5)
    assert shifted == pytest.approx(1234.5, abs=1e-3)


def test_lsl_options_are_checked(tmp_path):
    with pytest.raises(ParameterError, match="--lsl-wait"):
        RecordParams(tmp_path / "x.mcap", lsl_name="x", lsl_wait_s=-1)
    with pytest.raises(ParameterError, match="--lsl-name"):
        RecordParams(tmp_path / "x.mcap", lsl_name="")


def test_a_frame_is_stamped_with_the_measured_offset():
    pushed = []

    class Sink:
        def push_sample(self, sample, timestamp):
            pushed.append((sample, timestamp))

    outlet = FrameOutlet("x", offset_s=2.25, _outlet=Sink())
    outlet.frame(7, 3_500_000_000)
    assert pushed == [([7.0, 3.5], 5.75)] and outlet.frames == 1


def test_record_lsl_on_the_command_line(tmp_path):
    name = f"facecap-cli-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "cli.mcap"
    args = ["record", "-o", str(out), "--source", "synthetic:speech", "--audio", "none"]
    args += ["--size", "160x120", "--duration", "1", "--lsl", "--lsl-name", name]
    args += ["--lsl-wait", "20"]
    done: dict = {}
    worker = threading.Thread(target=lambda: done.setdefault("r", CliRunner().invoke(main, args)))
    worker.start()
    try:
        (info,) = pylsl.resolve_byprop("name", name, 1, 20.0)
        inlet = pylsl.StreamInlet(info)
        inlet.open_stream(20.0)
        got = []
        while True:
            sample, _ = inlet.pull_sample(timeout=1.0)
            if sample is None and not worker.is_alive():
                break
            if sample is not None:
                got.append(sample)
    finally:
        worker.join(timeout=30)
    assert done["r"].exit_code == 0, done["r"].output
    with open_session(out) as session:
        frames = [(f.sequence, f.time_ns / 1e9) for f in session.frames()]
    assert frames and [(int(s), t) for s, t in got] == frames
    bad = CliRunner().invoke(main, ["record", "-o", str(tmp_path / "x.mcap"), "--lsl-wait", "-1"])
    assert bad.exit_code == 2


def test_without_pylsl_the_message_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pylsl", None)  # as if not installed
    with pytest.raises(SourceError, match=r"needs pylsl: pip install 'facecap\[lsl\]'"):
        FrameOutlet.open("x", 30.0, tmp_path / "x.mcap")
