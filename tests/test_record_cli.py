"""`facecap record` as a researcher runs it: a real process, stopped by Ctrl-C, SIGTERM or
SIGKILL, and the commands' exit codes and one-line messages."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import FacecapWarning
from facecap.record.recorder import END_METADATA_NAME
from facecap.session import open_session

ROOT = Path(__file__).resolve().parents[1]
SYNTH = ["--source", "synthetic:speech", "--audio", "synthetic"]


@pytest.fixture
def recorder(tmp_path):
    """Start a recorder process; returns once it says it is recording. Killed at the end."""
    started: list[subprocess.Popen] = []

    def start(out: Path, *options: str) -> subprocess.Popen:
        path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
        proc = subprocess.Popen(
            [sys.executable, "-m", "facecap.cli", "record", *SYNTH, "-o", str(out), *options],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONPATH=path),
        )
        started.append(proc)
        assert proc.stderr is not None
        line = proc.stderr.readline()
        while line.startswith("note:"):
            line = proc.stderr.readline()
        assert line.startswith("recording synthetic:speech"), line
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def test_sigkill_leaves_a_file_readable_to_its_last_second_and_repair_indexes_it(
    tmp_path, recorder
):
    out = tmp_path / "killed.mcap"
    proc = recorder(out, "--seconds", "30")
    time.sleep(3.0)
    killed_ns = time.monotonic_ns()  # CLOCK_MONOTONIC: the recorder's clock too
    proc.kill()
    proc.wait()
    with pytest.warns(FacecapWarning, match="truncated"):
        session = open_session(out)
    with session:
        frames = list(session.frames())
        audio = sum(len(b.samples) for b in session.audio_blocks())
    elapsed_s = (killed_ns - frames[0].time_ns) / 1e9
    # Lost: at most the last second. (Sequences count the frames the emulated camera took; a
    # machine too busy to render them all leaves gaps, which is not what this checks.)
    sequences = [f.sequence for f in frames]
    assert sequences[-1] + 1 >= int((elapsed_s - 1.0) * 30)
    assert sequences == sorted(set(sequences))
    assert audio > 0

    fixed = tmp_path / "fixed.mcap"
    result = CliRunner().invoke(main, ["repair", str(out), "-o", str(fixed)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith(f"wrote {fixed} (")
    assert "bytes after its last complete chunk were lost" in result.output
    with open_session(fixed) as repaired:  # complete and indexed: no warning
        again = list(repaired.frames())
        assert repaired.meta.video_source == "synthetic:speech"
        assert "facecap.repair" in repaired.metadata
    assert [(f.sequence, f.time_ns) for f in again] == [(f.sequence, f.time_ns) for f in frames]
    assert all(
        np.array_equal(a.image, b.image) for a, b in zip(again[::20], frames[::20], strict=True)
    )


def _stop_with(tmp_path, recorder, *signals: signal.Signals) -> tuple[subprocess.Popen, str, Path]:
    out = tmp_path / "take.mcap"
    proc = recorder(out, "--size", "320x240")
    time.sleep(1.0)
    assert proc.stderr is not None
    proc.send_signal(signals[0])
    # Wait until the first signal is handled: two of one kind pending at once are one to Python.
    # (Status lines, once a second, may come first.)
    acknowledged = proc.stderr.readline()
    while acknowledged and "stopping, finishing the file" not in acknowledged:
        acknowledged = proc.stderr.readline()
    assert "stopping, finishing the file" in acknowledged, acknowledged
    for sig in signals[1:]:
        proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=20)
    return proc, acknowledged + stderr, out


def test_ctrl_c_finishes_the_file(tmp_path, recorder):
    proc, _, out = _stop_with(tmp_path, recorder, signal.SIGINT)
    assert proc.returncode == 0
    with open_session(out) as session:  # finished and indexed: no warning
        assert session.metadata[END_METADATA_NAME]["stop_reason"] == "interrupted"
        assert len(list(session.frames())) >= 25


def test_ctrl_c_twice_only_reminds_and_the_file_is_still_finished(tmp_path, recorder):
    proc, stderr, out = _stop_with(tmp_path, recorder, signal.SIGINT, signal.SIGINT)
    assert proc.returncode == 0
    assert "already stopping: the file is being finished and will be complete" in stderr
    with open_session(out) as session:
        assert session.metadata[END_METADATA_NAME]["stop_reason"] == "interrupted"
        assert not session.truncated


def test_sigterm_finishes_the_file(tmp_path, recorder):
    proc, _, out = _stop_with(tmp_path, recorder, signal.SIGTERM)
    assert proc.returncode == 0
    with open_session(out) as session:
        assert session.metadata[END_METADATA_NAME]["stop_reason"] == "terminated"


def test_record_command(tmp_path):
    out = tmp_path / "t.mcap"
    args = ["record", *SYNTH, "--size", "160x120", "--seconds", "1", "-o", str(out)]
    result = CliRunner().invoke(main, [*args, "--subject", "S3", "--floor", "0"])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}: 30 frames (1.0 s, 0 dropped), 1.0 s of audio" in result.output
    with open_session(out) as session:
        assert (session.meta.subject, session.meta.pixel_floor) == ("S3", 0)
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 1
    assert again.output.strip().splitlines()[-1] == (
        f"error: {out} exists; pass --overwrite or choose another name"
    )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--source", "take.avi"], "--source 'take.avi' is not a video source"),
        (["--audio", "speaker"], "--audio 'speaker' is not an audio source"),
        (["--size", "big"], "'big' is not WIDTHxHEIGHT, e.g. 640x480"),
        (["--roi", "1,2,3"], "--roi '1,2,3' is not X,Y,W,H in pixels"),
        (["--floor", "400"], "400 is not in the range 0<=x<=255"),
    ],
)
def test_bad_flags_are_usage_errors(tmp_path, options, message):
    result = CliRunner().invoke(main, ["record", "-o", str(tmp_path / "x.mcap"), *options])
    assert result.exit_code == 2
    assert message in result.output
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--source", "camera:97", "--audio", "none"], "error: camera:97 does not open"),
        (
            ["--source", "synthetic", "--audio", "mic"],
            "error: --audio mic needs the sounddevice package",
        ),
        (
            ["--source", "file:missing.avi", "--audio", "none"],
            "error: missing.avi does not exist; check the name and folder",
        ),
    ],
)
def test_missing_hardware_and_files_are_one_line(tmp_path, monkeypatch, options, message):
    monkeypatch.setitem(sys.modules, "sounddevice", None)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["record", "-o", "x.mcap", *options])
    assert result.exit_code == 1
    assert result.output.strip().startswith(message)
    assert len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


def test_the_recorder_with_a_fake_mic(tmp_path, monkeypatch):
    from record_fakes import fake_sounddevice

    monkeypatch.setitem(sys.modules, "sounddevice", fake_sounddevice())
    out = tmp_path / "mic.mcap"
    args = ["record", "--source", "synthetic", "--size", "96x72", "--audio", "mic:USB"]
    result = CliRunner().invoke(
        main, [*args, "--audio-rate", "16000", "--seconds", "1.5", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    with open_session(out) as session:
        blocks = list(session.audio_blocks())
        assert session.meta.audio_source == "mic:USB"
        assert session.meta.extra["audio.device"] == "Fake USB mic"
    samples = sum(len(b.samples) for b in blocks)
    assert samples == 24000  # 1.5 s from the start of the take, trimmed to its end
    assert max(b.samples.max() for b in blocks) > 7000  # the fake's tone came through
