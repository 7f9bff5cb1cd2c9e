"""The real-time recorder: what a take writes, timing, dropping, stopping and faults.

Takes are 1-3 s of real time; cameras, disks and sound cards are the fakes of record_fakes."""

import errno
import json
import shutil
import threading
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from record_fakes import FakeCamera, FakeSoundCard, FillingDisk, SlowDisk, write_video, write_wav

from facecap.errors import ParameterError, RecordError, SessionError, StorageError
from facecap.record import RecordParams, Roi, SourceParams, Sources, StopReason, record
from facecap.record.recorder import END_METADATA_NAME
from facecap.record.sources import SyntheticAudio
from facecap.session import STATS_TOPIC, SessionReader, open_session, repair
from facecap.synth import SynthParams, SynthTake

SYNTH = SourceParams(video="synthetic:speech", audio="synthetic", width=160, height=120)


def _stats(path: Path) -> list[dict]:
    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages([STATS_TOPIC])]


def _frames(path: Path):
    with open_session(path) as session:
        return list(session.frames())


def test_a_synthetic_take(tmp_path):
    out = tmp_path / "take.mcap"
    statuses, events = [], []
    params = RecordParams(
        out,
        sources=SourceParams(
            video="synthetic:speech",
            audio="synthetic",
            width=160,
            height=120,
            audio_rate_hz=16000,
            audio_channels=2,
        ),
        duration_s=2.0,
        subject="S07",
        notes="pilot",
        preview=tmp_path / "preview.png",
    )
    r = record(params, on_status=statuses.append, on_event=events.append)
    assert (r.frames, r.dropped, r.missed, r.stop_reason) == (60, 0, 0, StopReason.DURATION)
    assert r.audio_samples == 32000 and (r.audio_rate_hz, r.audio_channels) == (16000, 2)
    assert r.bytes_written == out.stat().st_size
    assert r.summary().startswith(f"wrote {out}: 60 frames (2.0 s, 0 dropped), 2.0 s of audio")
    assert (
        events[0]
        == f"recording synthetic:speech 160x120 at 30 fps + synthetic 16000 Hz x2 to {out}; 2 s"
    )
    assert statuses and "fps" in statuses[-1].line() and statuses[-1].frames > 0

    with open_session(out) as session:  # finished and indexed: no truncation warning
        frames = list(session.frames())
        blocks = list(session.audio_blocks())
        meta, end = session.meta, session.metadata[END_METADATA_NAME]
    # Frame k exposed at t0 + k/30 s exactly, sequence k
    times = np.array([f.time_ns for f in frames])
    assert [f.sequence for f in frames] == list(range(60))
    assert np.array_equal(times - times[0], np.round(np.arange(60) * 1e9 / 30).astype(np.int64))
    # Audio blocks follow the sample count from the start of the take, and add up exactly.
    counts = np.cumsum([0] + [len(b.samples) for b in blocks])
    expected = blocks[0].time_ns + np.round(counts[:-1] * 1e9 / 16000).astype(np.int64)
    assert [b.time_ns for b in blocks] == expected.tolist()
    assert counts[-1] == 32000 and abs(blocks[0].time_ns - times[0]) < 1e9 / 16000
    # The pixel floor: nothing stored between 0 and 40
    assert all(not np.any((f.image > 0) & (f.image < 40)) for f in frames)
    assert (meta.width, meta.height, meta.fps, meta.pixel_floor) == (160, 120, 30.0, 40)
    assert (meta.video_source, meta.audio_source) == ("synthetic:speech", "synthetic")
    assert (meta.subject, meta.notes, meta.extra["synth.scenario"]) == ("S07", "pilot", "speech")
    assert meta.audio_sample_rate_hz == 16000 and meta.audio_channels == 2
    assert end["frames"] == "60" and end["stop_reason"] == "duration"
    assert end["dropped"] == end["missed"] == end["audio_overruns"] == "0"
    assert (tmp_path / "preview.png").stat().st_size > 0
    stats = _stats(out)
    assert (
        len(stats) >= 2
        and {"frames", "dropped", "queue_depth", "audio_overruns"} <= stats[0].keys()
    )


def test_the_click_sits_on_the_flash_frame(tmp_path):
    out = tmp_path / "sync.mcap"
    record(RecordParams(out, sources=SYNTH, duration_s=1.0))
    frames = _frames(out)
    flash = max(frames, key=lambda f: f.image.astype(float).mean())
    with open_session(out) as session:
        blocks = list(session.audio_blocks())
    samples = np.concatenate([b.samples[:, 0] for b in blocks])
    times = np.concatenate([b.time_ns + np.arange(len(b.samples)) * 1e9 / 48000 for b in blocks])
    click = times[np.argmax(np.abs(samples.astype(float)) > 0.3 * 32767)]
    assert flash.index == 15
    # The benchmark measures this to the microsecond; here a broken stamp (a block or a frame
    # off, 20-33 ms) must fail while scheduling noise on a busy machine must not.
    assert abs(click - flash.time_ns) < 5e6


def test_floor_zero_is_lossless_and_roi_crops(tmp_path):
    camera = FakeCamera(fps=50, frames=20, width=64, height=48)
    out = tmp_path / "roi.mcap"
    r = record(
        RecordParams(out, pixel_floor=0, roi=Roi(8, 4, 32, 24)), sources=Sources(camera, None)
    )
    assert r.stop_reason is StopReason.SOURCE_ENDED and r.frames == 20
    frames = _frames(out)
    for frame in frames:
        assert np.array_equal(frame.image, camera.image(frame.sequence)[4:28, 8:40])
    with open_session(out) as session:
        assert (session.meta.width, session.meta.height) == (32, 24)
        assert session.meta.extra["roi"] == "8,4,32,24"
        assert session.meta.extra["source_width"] == "64"
        assert session.meta.extra["compression_level"] == "1"  # zstd at its fastest
    with pytest.raises(ParameterError, match=r"--roi 40,0,32,24 reaches outside the 64x48 frames"):
        record(
            RecordParams(tmp_path / "x.mcap", roi=Roi(40, 0, 32, 24)),
            sources=Sources(FakeCamera(frames=1), None),
        )
    assert not (tmp_path / "x.mcap").exists()


def test_frames_lost_by_the_camera_are_sequence_gaps(tmp_path):
    out = tmp_path / "gaps.mcap"
    camera = FakeCamera(fps=50, frames=30, lost=(5, 6, 20))
    r = record(RecordParams(out), sources=Sources(camera, None))
    assert (r.frames, r.missed, r.dropped) == (27, 3, 0)
    with open_session(out) as session:
        summary = session.summary()
    assert summary.sequence_gaps == ((4, 2), (19, 1)) and summary.dropped_frames == 3


def test_a_full_queue_drops_and_counts_but_never_blocks_capture(tmp_path):
    # A chunk and a 30 ms write a frame, a frame every 20 ms: the writer falls behind. (At
    # 100 fps a loaded machine's stall of ~40 ms also made the camera itself skip a frame.)
    camera = FakeCamera(fps=50, frames=100, width=320, height=240)
    out = tmp_path / "slow.mcap"
    r = record(
        RecordParams(out, queue_s=0.1, chunk_size_bytes=1 << 16, fsync=False),
        sources=Sources(camera, None),
        opener=lambda path, overwrite: SlowDisk(path, delay_s=0.03),
    )
    assert r.dropped > 0 and r.missed == 0
    assert r.frames + r.dropped == camera.delivered == 100  # every frame read on time
    with open_session(out) as session:
        summary = session.summary()
        last = list(session.frames())[-1].sequence
    # Every drop is a sequence gap, but those after the last frame written.
    assert summary.frames == r.frames and summary.dropped_frames + (99 - last) == r.dropped


def test_refuses_to_overwrite_and_needs_a_folder(tmp_path):
    out = tmp_path / "take.mcap"
    out.write_bytes(b"precious")
    with pytest.raises(SessionError, match=r"take\.mcap exists; pass --overwrite"):
        record(RecordParams(out, sources=SYNTH, duration_s=1))
    assert out.read_bytes() == b"precious"
    r = record(RecordParams(out, overwrite=True), sources=Sources(FakeCamera(frames=3), None))
    assert r.frames == 3
    missing = tmp_path / "no" / "take.mcap"
    with pytest.raises(SessionError, match=r"output folder .*no does not exist; create it"):
        record(RecordParams(missing, sources=SYNTH, duration_s=1))


def test_an_output_folder_that_is_not_writable(tmp_path):
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        probe = folder / "probe"
        try:
            probe.write_bytes(b"")
            probe.unlink()
            pytest.skip("this user (root?) can write to read-only folders")
        except PermissionError:
            pass
        with pytest.raises(SessionError, match=r"cannot create take\.mcap in folder .*locked \("):
            record(RecordParams(folder / "take.mcap", sources=SYNTH, duration_s=1))
    finally:
        folder.chmod(0o700)


def test_a_camera_unplugged_mid_take_finishes_the_file_and_says_why(tmp_path):
    out = tmp_path / "unplugged.mcap"
    with pytest.raises(RecordError) as error:
        record(RecordParams(out), sources=Sources(FakeCamera(frames=25, then="fail"), None))
    assert str(error.value) == (
        f"fake:camera stopped delivering frames (unplugged?); recording stopped, {out} keeps "
        "25 frames (0.5 s)"
    )
    assert error.value.result.stop_reason is StopReason.SOURCE_FAILED
    with open_session(out) as session:  # finished: no warning
        end = session.metadata[END_METADATA_NAME]
        assert len(list(session.frames())) == 25
    assert end["stop_reason"] == "source_failed" and "unplugged" in end["stop_detail"]


def test_a_camera_that_hangs_is_given_up_on(tmp_path):
    out = tmp_path / "hung.mcap"
    with pytest.raises(RecordError, match=r"no frame from fake:camera for 0.3 s \(unplugged\?\)"):
        record(
            RecordParams(out, stall_timeout_s=0.3),
            sources=Sources(FakeCamera(frames=10, then="hang"), None),
        )
    assert len(_frames(out)) == 10


def _filling(capacity: int):
    return lambda path, overwrite: FillingDisk(path, capacity)


def test_the_disk_filling_mid_take_keeps_a_readable_file(tmp_path):
    out = tmp_path / "full.mcap"
    params = RecordParams(out, sources=SYNTH, pixel_floor=0, chunk_size_bytes=1 << 16)
    with pytest.raises(RecordError) as error:
        record(params, opener=_filling(400_000))
    message = str(error.value)
    assert message.startswith(f"disk full writing {out}; free space or write to another disk; ")
    assert message.endswith("; `facecap repair` indexes it once there is space")
    assert error.value.result.stop_reason is StopReason.DISK_FULL
    kept = int(message.split(" keeps ")[1].split(" frames")[0])
    assert 0 < kept < error.value.result.frames + 1
    assert out.stat().st_size <= 400_000 + 100  # cut back, plus the footer
    with open_session(out) as session:  # readable to its end without a warning
        frames = list(session.frames())
        assert not session.truncated
    assert len(frames) == kept and [f.sequence for f in frames] == list(range(kept))
    fixed = repair(out, tmp_path / "fixed.mcap")
    with SessionReader(fixed.path) as session:
        assert [f.sequence for f in session.frames()] == list(range(kept))


def test_low_free_space_stops_cleanly_with_an_indexed_file(tmp_path, monkeypatch):
    usage = namedtuple("usage", "total used free")
    free = [10e9]
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(0, 0, free[0]))
    threading.Timer(0.5, lambda: free.__setitem__(0, 50e6)).start()  # the disk fills up
    out = tmp_path / "low.mcap"
    with pytest.raises(RecordError) as error:
        record(RecordParams(out, min_free_mb=100), sources=Sources(FakeCamera(), None))
    assert str(error.value).startswith(
        f"disk nearly full: only 50 MB free on the disk of {out} (--min-free 100 MB); "
        f"recording stopped, {out} keeps "
    )
    assert "repair" not in str(error.value)  # finished properly, with its index
    with open_session(out) as session:
        assert session.metadata[END_METADATA_NAME]["stop_reason"] == "disk_full"
    free[0] = 50e6
    with pytest.raises(StorageError, match=r"only 50 MB free .* free space, record to another"):
        record(RecordParams(tmp_path / "b.mcap", min_free_mb=100), sources=SYNTH_SOURCES())
    assert not (tmp_path / "b.mcap").exists()


def SYNTH_SOURCES() -> Sources:
    return Sources(FakeCamera(frames=1), None)


def test_a_stop_event_from_another_thread(tmp_path):
    stop = threading.Event()

    def started(line: str) -> None:
        if line.startswith("recording"):
            threading.Timer(0.4, stop.set).start()

    r = record(RecordParams(tmp_path / "s.mcap", sources=SYNTH), on_event=started, stop=stop)
    assert r.stop_reason is StopReason.REQUESTED and 6 <= r.frames <= 30
    assert r.stop_detail == "stop requested"


def test_audio_lost_by_the_driver_leaves_a_gap_and_later_times_hold(tmp_path):
    out = tmp_path / "gap.mcap"
    card = FakeSoundCard(rate_hz=8000, block=160, lose=(40, 41))
    r = record(RecordParams(out, duration_s=1.2), sources=Sources(FakeCamera(), card))
    assert r.audio_overruns == 1
    with open_session(out) as session:
        blocks = list(session.audio_blocks())
    start = blocks[0].time_ns - round(blocks[0].samples[0, 0] * 1e9 / 8000)
    for block in blocks:  # every sample where its index says, the gap included
        assert block.time_ns == start + round(int(block.samples[0, 0]) * 1e9 / 8000)
    values = np.concatenate([b.samples[:, 0] for b in blocks])
    assert np.count_nonzero(np.diff(values.astype(int)) != 1) == 1  # the one gap: 320 samples
    assert r.audio_samples == 9600 - 320


def test_audio_drift_is_measured(tmp_path):
    take = SynthTake("still", SynthParams(seconds=5, width=64, height=64))
    fast_card = SyntheticAudio(take, rate_hz=8000, rate_error_ppm=3000.0)
    r = record(
        RecordParams(tmp_path / "d.mcap", duration_s=2.5),
        sources=Sources(FakeCamera(fps=25), fast_card),
    )
    assert r.drift_ppm == pytest.approx(3000, abs=300)
    with open_session(tmp_path / "d.mcap") as session:
        recorded = float(session.metadata[END_METADATA_NAME]["audio_drift_ppm"])
    assert recorded == pytest.approx(r.drift_ppm, abs=1e-3)


def test_a_file_source_ends_the_take_and_a_short_wav_does_not(tmp_path):
    video = write_video(tmp_path / "v.avi", [np.full((48, 64), 60, np.uint8)] * 30, fps=30)
    wav = write_wav(tmp_path / "a.wav", 0.4, rate=8000)
    out = tmp_path / "f.mcap"
    events = []
    r = record(
        RecordParams(out, sources=SourceParams(video=f"file:{video}", audio=f"file:{wav}")),
        on_event=events.append,
    )
    assert r.stop_reason is StopReason.SOURCE_ENDED and r.frames == 30
    assert r.audio_samples == 3200
    assert f"note: file:{wav} ended; video goes on" in events
    with open_session(out) as session:
        assert session.metadata[END_METADATA_NAME]["audio_ended_early"] == "true"
        assert session.meta.video_source == f"file:{video}"


def test_a_storage_error_that_is_not_a_full_disk(tmp_path):
    class Broken(FillingDisk):
        writes = 0

        def write(self, data):
            self.writes += 1
            if self.writes > 8:  # the header, then a few chunks
                raise OSError(errno.EIO, "Input/output error")
            return super().write(data)

    with pytest.raises(RecordError, match=r"cannot write .* \(Input/output error\)") as error:
        record(
            RecordParams(tmp_path / "io.mcap", pixel_floor=0, chunk_size_bytes=1 << 16),
            sources=Sources(FakeCamera(width=320, height=240), None),
            opener=lambda path, overwrite: Broken(path, 1 << 40),
        )
    assert error.value.result.stop_reason is StopReason.WRITE_FAILED


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"duration_s": 0}, "--seconds 0: must be a number of seconds > 0"),
        ({"pixel_floor": 300}, "--floor 300: must be 0 to 255"),
        ({"preview": "p.gif"}, "--preview p.gif: name an image file ending in .png"),
        ({"min_free_mb": -1}, "--min-free -1: must be >= 0 MB"),
        ({"zstd_level": 0}, "zstd_level 0: must be 1 to 22"),
    ],
)
def test_record_params_name_the_option(changes, message):
    with pytest.raises(ParameterError, match=message):
        RecordParams("x.mcap", **changes)


class _Glitchy(FakeCamera):
    """Frame 5 comes at another size; frame 12 raises what a bug would."""

    def image(self, k):
        if k == 12:
            raise RuntimeError("a bug in a driver binding")
        return np.zeros((24, 32), np.uint8) if k == 5 else super().image(k)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_frame_of_another_size_is_dropped_and_a_crashing_source_stops_the_take(tmp_path):
    out = tmp_path / "glitch.mcap"
    with pytest.raises(RecordError, match="capture from fake:camera stopped unexpectedly") as e:
        record(RecordParams(out), sources=Sources(_Glitchy(), None))
    assert e.value.result.dropped == 1 and e.value.result.frames == 11
    with open_session(out) as session:  # finished all the same
        assert [f.sequence for f in session.frames()] == [0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11]
