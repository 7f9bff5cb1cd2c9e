"""A/V sync: `facecap sync` finds a known flash-vs-click offset; `process` removes it.

Truth comes from the synthetic face (the flash and the click it rendered, their times in its
truth file) and from hand-made sessions whose flashes and clicks sit at chosen frames and
samples; the applied shift is checked on the WAV's and the C3D's samples, read back."""

import hashlib
import json

import ezc3d
import numpy as np
import pytest
import soundfile
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import ParameterError
from facecap.process.audio import SyncError
from facecap.process.batch import Take, stale_reason
from facecap.process.config import Setting, build_params
from facecap.process.pipeline import ProcessParams
from facecap.process.sync import (
    Precision,
    SyncParams,
    SyncSource,
    measure_sync,
    read_sync,
    resolve_av_sync,
    sync_path_for,
    write_sync,
)
from facecap.record import RecordParams, SourceParams, record
from facecap.session import SessionMeta, SessionWriter
from facecap.synth import GroundTruth, SynthParams, synthesize

OFFSET_MS = 37.3  # the synthetic rig's click lag, not a whole number of samples or frames
T0 = 7_000_000_000
RATE = 8000


def true_offset_ms(truth):
    return (truth.meta["click_time_ns"] - truth.meta["flash_time_ns"]) / 1e6


def first_loud(samples, level=0.5):
    """Index of the first sample beyond `level` of full scale (any channel)."""
    loud = np.flatnonzero(np.any(np.abs(samples) > level, axis=1))
    return int(loud[0])


@pytest.fixture(scope="module")
def strobe(tmp_path_factory):
    """2 s of speech whose one-frame flash the click follows by OFFSET_MS."""
    root = tmp_path_factory.mktemp("sync")
    r = synthesize(
        "speech", root / "take.mcap", SynthParams(seconds=2.0, seed=7, av_offset_ms=OFFSET_MS)
    )
    return r.session_path, GroundTruth.load(r.truth_path)


def led_take(tmp_path, exposure_ms=30.0, flash_s=0.52, flash_ms=200.0):
    """An LED on from `flash_s` for `flash_ms` (not on a frame's time), lossless frames."""
    params = SynthParams(
        seconds=2.0,
        seed=3,
        flash_ms=flash_ms,
        flash_s=flash_s,
        exposure_ms=exposure_ms,
        pixel_floor=0,
        av_offset_ms=-12.0,
    )
    r = synthesize("speech", tmp_path / "led.mcap", params)
    return r.session_path, GroundTruth.load(r.truth_path)


# --- measuring -----------------------------------------------------------------------------


def test_a_strobe_take_gives_its_offset_within_half_a_frame(strobe):
    session, truth = strobe
    assert true_offset_ms(truth) == pytest.approx(OFFSET_MS, abs=1e-6)
    m = measure_sync(session)
    (event,) = m.events
    assert event.flash.frame == truth.meta["flash_frame"] and event.flash.frames == 1
    assert event.flash.precision is Precision.FRAME
    assert event.uncertainty_ms == pytest.approx(1000 / 30 / 2 + 500 / 48000, rel=1e-3)
    assert abs(event.offset_ms - OFFSET_MS) <= event.uncertainty_ms
    # The strobe lights while its frame is exposed: its time is the frame's, and the click's
    # first sample is found to the sample.
    assert abs(event.offset_ms - OFFSET_MS) <= 1000 / 48000
    assert (m.offset_ms, m.spread_ms, m.consistent) == (event.offset_ms, 0.0, True)


def test_an_led_that_stays_on_is_timed_inside_the_frame(tmp_path):
    session, truth = led_take(tmp_path)
    flash_ns = truth.meta["flash_time_ns"]
    # Between frames: 0.52 s is 13 ms past frame 15, inside frame 16's 30 ms exposure.
    assert truth.meta["flash_frame"] == 16
    timed = measure_sync(session, SyncParams(exposure_ms=30.0, roi=(0, 0, 40, 40)))
    (event,) = timed.events
    assert event.flash.precision is Precision.SUB_FRAME
    assert event.uncertainty_ms < 1.0
    assert abs(event.flash.time_ns - flash_ns) / 1e6 <= event.flash.uncertainty_ms
    assert abs(event.offset_ms - true_offset_ms(truth)) <= event.uncertainty_ms
    # Without the exposure the onset is only bounded (by an exposure up to the frame
    # interval): still inside its stated interval, which is wider.
    bounded = measure_sync(session, SyncParams(roi=(0, 0, 40, 40))).events[0]
    assert 1.0 < bounded.uncertainty_ms < 1000 / 30 / 2
    assert abs(bounded.offset_ms - true_offset_ms(truth)) <= bounded.uncertainty_ms


def test_an_led_lit_between_exposures_is_timed_to_the_gap(tmp_path):
    # 8 ms exposures: 0.512 s falls after frame 15's ends (0.504) and before frame 16's starts.
    session, truth = led_take(tmp_path, exposure_ms=8.0, flash_s=0.512)
    event = measure_sync(session, SyncParams(exposure_ms=8.0)).events[0]
    assert event.flash.frame == 16
    assert abs(event.offset_ms - true_offset_ms(truth)) <= event.uncertainty_ms
    assert event.uncertainty_ms < 1000 / 30 / 2  # the gap is shorter than a frame interval


def test_a_real_time_synthetic_take_gives_its_lag(tmp_path):
    # The recorder's sources: the synthetic camera and sound card on the recorder's clock.
    sources = SourceParams(
        video="synthetic:speech", audio="synthetic", width=160, height=120, synth_av_offset_ms=25.0
    )
    out = tmp_path / "live.mcap"
    record(RecordParams(out, sources=sources, duration_s=1.0))
    (event,) = measure_sync(out).events
    assert abs(event.offset_ms - 25.0) <= event.uncertainty_ms
    # The strobe is timed to its frame; the recorder stamps the audio to within a few ms
    # (test_record's bound), so the lag is found that well.
    assert abs(event.offset_ms - 25.0) < 5.0


def test_a_flash_over_two_frames_is_bounded_by_their_exposures(tmp_path):
    # 50 ms from 0.52 s: the ends of frame 16's and frame 17's 30 ms exposures.
    session, truth = led_take(tmp_path, flash_ms=50.0)
    event = measure_sync(session, SyncParams(exposure_ms=30.0)).events[0]
    assert (event.flash.frame, event.flash.frames) == (16, 2)
    # After frame 15's exposure ends, by frame 16's end: one (jittered) frame interval wide.
    interval_ms = (truth.time_ns[16] - truth.time_ns[15]) / 1e6
    assert event.flash.uncertainty_ms == pytest.approx(interval_ms / 2, abs=1e-3)
    assert abs(event.offset_ms - true_offset_ms(truth)) <= event.uncertainty_ms


def flash_session(path, *, flashes, clicks_ms, frames=90, audio=True, level=80.0):
    """Frames at 30 fps from T0 (flat, seeded noise), each frame in `flashes` lifted by
    `level`; 8 kHz audio with hiss, a click at each time in `clicks_ms` (ms after T0)."""
    rng = np.random.default_rng(1234)
    meta = SessionMeta(
        width=64,
        height=48,
        fps=30.0,
        audio_sample_rate_hz=RATE if audio else 0,
        audio_channels=1 if audio else 0,
    )
    n = int(frames / 30 * RATE) + RATE
    sound = rng.normal(0, 30, n)
    for c in clicks_ms:
        s = round(c * RATE / 1000)
        sound[s : s + 40] += 20000 * np.exp(-np.arange(40) / 8.0)
    pcm = np.clip(np.rint(sound), -32768, 32767).astype(np.int16)[:, None]
    with SessionWriter(path, meta) as w:
        for k in range(frames):
            lift = level if k in flashes else 0.0
            image = np.clip(40 + lift + rng.normal(0, 2, (48, 64)), 0, 255).astype(np.uint8)
            w.write_frame(image, T0 + round(k * 1e9 / 30), k)
        if audio:
            for b in range(0, n, 800):
                w.write_audio(pcm[b : b + 800], T0 + b * 1_000_000_000 // RATE)
    return [T0 + round(k * 1e9 / 30) for k in flashes]


def test_several_flashes_give_each_offset_and_their_spread(tmp_path):
    lags = [10.0, 12.5, 11.0]
    flash_ns = flash_session(
        tmp_path / "three.mcap",
        flashes=[20, 50, 75],
        clicks_ms=[k * 1000 / 30 + lag for k, lag in zip([20, 50, 75], lags, strict=True)],
    )
    m = measure_sync(tmp_path / "three.mcap")
    assert [e.flash.time_ns for e in m.events] == flash_ns
    got = [e.offset_ms for e in m.events]
    # A click's sample is rounded (0.125 ms at 8 kHz).
    np.testing.assert_allclose(got, lags, atol=1000 / RATE)
    assert m.spread_ms == pytest.approx(max(got) - min(got))
    assert m.spread_ms == pytest.approx(2.5, abs=2000 / RATE)
    assert m.offset_ms == pytest.approx(np.mean(got))
    assert m.consistent and m.unpaired_flashes == ()


def test_a_flash_without_its_click_is_listed_apart(tmp_path):
    flash_session(tmp_path / "two.mcap", flashes=[20, 70], clicks_ms=[20 * 1000 / 30 + 5])
    m = measure_sync(tmp_path / "two.mcap")
    assert [e.flash.frame for e in m.events] == [20]
    assert [f.frame for f in m.unpaired_flashes] == [70]
    assert m.to_dict()["unpaired_flashes"][0]["frame"] == 70


def test_refuses_a_take_without_a_flash_a_click_or_audio(tmp_path):
    flash_session(tmp_path / "dark.mcap", flashes=[], clicks_ms=[500])
    with pytest.raises(SyncError, match=r"no sync flash in .*dark\.mcap.*--roi"):
        measure_sync(tmp_path / "dark.mcap")
    flash_session(tmp_path / "quiet.mcap", flashes=[30], clicks_ms=[])
    with pytest.raises(SyncError, match=r"no sync click in .*quiet\.mcap.*1\.000 s"):
        measure_sync(tmp_path / "quiet.mcap")
    # A click too far from the flash is not its click.
    flash_session(tmp_path / "late.mcap", flashes=[30], clicks_ms=[1000 + 700])
    with pytest.raises(SyncError, match="within 500 ms"):
        measure_sync(tmp_path / "late.mcap")
    assert measure_sync(tmp_path / "late.mcap", SyncParams(max_offset_ms=800)).events
    flash_session(tmp_path / "mute.mcap", flashes=[30], clicks_ms=[], audio=False)
    with pytest.raises(SyncError, match=r"mute\.mcap has no audio"):
        measure_sync(tmp_path / "mute.mcap")
    with pytest.raises(ParameterError, match="exposure_ms"):
        SyncParams(exposure_ms=0.0)


# --- the file --------------------------------------------------------------------------------


def strict(text):
    def no_constant(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=no_constant)


def test_the_cli_writes_a_strict_json_sync_file_beside_the_take(strobe, tmp_path):
    session, truth = strobe
    runner = CliRunner()
    out = tmp_path / "s.sync.json"
    r = runner.invoke(main, ["sync", str(session), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "A/V offset +37.3" in r.output and str(out) in r.output
    data = strict(out.read_text())
    assert data["format"] == 1 and data["take"] == "take.mcap"
    assert abs(data["offset_ms"] - OFFSET_MS) <= data["uncertainty_ms"]
    assert data["events"][0]["flash"]["time_ns"] == truth.meta["flash_time_ns"]
    assert data["events"][0]["flash"]["precision"] == "frame"
    again = runner.invoke(main, ["sync", str(session), "-o", str(out)])
    assert again.exit_code == 1 and "--overwrite" in again.output
    bad = runner.invoke(main, ["sync", str(session), "--roi", "1,2,3"])
    assert bad.exit_code == 2 and "X,Y,W,H" in bad.output
    outside = runner.invoke(main, ["sync", str(session), "--roi", "600,0,80,80", "-o", "x.json"])
    assert outside.exit_code == 1 and "not inside the 640x480 frames" in outside.output
    sync = read_sync(out)
    assert (sync.offset_ms, sync.take) == (data["offset_ms"], "take.mcap")


def test_a_bad_sync_file_is_named(tmp_path):
    with pytest.raises(SyncError, match=r"none\.sync\.json not found; run `facecap sync"):
        read_sync(tmp_path / "none.sync.json")
    (tmp_path / "junk.json").write_text("{offset")
    with pytest.raises(SyncError, match=r"cannot read sync file .*junk\.json"):
        read_sync(tmp_path / "junk.json")
    (tmp_path / "other.json").write_text('{"format": 9}')
    with pytest.raises(SyncError, match="not a facecap sync file"):
        read_sync(tmp_path / "other.json")
    (tmp_path / "short.json").write_text('{"format": 1, "offset_ms": 3}')
    with pytest.raises(SyncError, match="lacks or garbles"):
        read_sync(tmp_path / "short.json")


def test_what_process_applies_and_whose_flashes_it_marks(strobe, tmp_path):
    session, truth = strobe
    first = int(truth.time_ns[0])
    m = measure_sync(session)
    clapper = write_sync(m, tmp_path / "clapper.sync.json")  # this take's, kept elsewhere
    none = resolve_av_sync(session, first)
    assert (none.source, none.offset_ms, none.flash_times_ns) == (SyncSource.NONE, 0.0, ())
    option = resolve_av_sync(session, first, av_offset_ms=5.0, sync_path=clapper)
    assert (option.source, option.offset_ns) == (SyncSource.OPTION, 5_000_000)
    assert option.flash_times_ns == (truth.meta["flash_time_ns"],)
    given = resolve_av_sync(session, first, sync_path=clapper)
    assert (given.source, given.offset_ms, given.path) == (
        SyncSource.SYNC_FILE,
        round(m.offset_ms, 4),
        clapper,
    )
    # Another take of the rig gets the offset, not this take's flash times.
    other = resolve_av_sync(tmp_path / "next.mcap", first + 10**10, sync_path=clapper)
    assert other.offset_ms == given.offset_ms and other.flash_times_ns == ()
    params = build_params([Setting("av_offset_ms", 4.5, "--av-offset-ms 4.5")])
    assert params.av_offset_ms == 4.5
    with pytest.raises(ParameterError, match="av_offset_ms"):
        ProcessParams(av_offset_ms=float("nan"))


# --- process applies it ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def processed(strobe, tmp_path_factory):
    """The strobe take with its own sync file beside it, processed into WAV and C3D; and
    without the sync file, for the unshifted WAV."""
    session, truth = strobe
    out = tmp_path_factory.mktemp("sync-out")
    runner = CliRunner()
    plain = runner.invoke(
        main, ["process", str(session), "-o", str(out / "plain"), "--formats", "wav"]
    )
    assert plain.exit_code == 0, plain.output
    r = runner.invoke(main, ["sync", str(session)])
    assert r.exit_code == 0, r.output
    try:
        done = runner.invoke(
            main, ["process", str(session), "-o", str(out / "synced"), "--formats", "wav,c3d"]
        )
        assert done.exit_code == 0, done.output
        opt = runner.invoke(
            main,
            [
                "process",
                str(session),
                "-o",
                str(out / "opt"),
                "--formats",
                "wav",
                "--av-offset-ms",
                "-20",
            ],
        )
        assert opt.exit_code == 0, opt.output
    finally:
        sync_path_for(session).unlink()
    return session, truth, out


def test_process_shifts_the_wav_and_the_c3d_audio_by_the_measured_offset(processed):
    _, truth, out = processed
    report = json.loads((out / "synced" / "take.report.json").read_text())
    sync = report["sync"]
    assert sync["source"] == "sync file" and sync["sync_file"].endswith("take.sync.json")
    offset_ms = sync["offset_ms"]
    assert abs(offset_ms - OFFSET_MS) <= sync["uncertainty_ms"]
    first_ns = int(truth.time_ns[0])
    rate = truth.meta["audio_rate_hz"]
    # The click's place from the truth alone: its time after the first frame, less the offset.
    expected = round((truth.meta["click_time_ns"] - first_ns - offset_ms * 1e6) * rate / 1e9)
    wav, wav_rate = soundfile.read(out / "synced" / "take.wav", always_2d=True)
    plain, _ = soundfile.read(out / "plain" / "take.wav", always_2d=True)
    assert wav_rate == rate
    assert abs(first_loud(wav) - expected) <= 1
    assert first_loud(plain) - first_loud(wav) == pytest.approx(offset_ms * rate / 1000, abs=1)
    # After the shift, the click sits on the flash frame's time, as a rig without latency's.
    flash_s = (truth.meta["flash_time_ns"] - first_ns) / 1e9
    assert abs(first_loud(wav) / rate - flash_s) <= 1 / rate + 1e-4
    assert report["audio"]["start_ns"] == first_ns + round(offset_ms * 1e6)
    # The C3D, read by the other library: its audio is the shifted WAV's, sample for sample
    # (48 kHz is 1600 samples a frame at 30 fps: not resampled).
    c = ezc3d.c3d(str(out / "synced" / "take.c3d"))
    analog = c["data"]["analogs"][0].T  # (samples, channels)
    n = min(len(analog), len(wav))
    assert first_loud(analog) == first_loud(wav)
    np.testing.assert_allclose(analog[:n], wav[:n], atol=1e-6)
    par = c["parameters"]
    assert par["FACECAP"]["AV_OFFSET_MS"]["value"][0] == pytest.approx(offset_ms, abs=1e-4)
    # Its sync-flash event is the sync file's flash, at its time (issue 14).
    labels = par["EVENT"]["LABELS"]["value"]
    assert labels == ["Neutral", "Sync flash"]
    times = par["EVENT"]["TIMES"]["value"]
    assert times[0][1] * 60 + times[1][1] == pytest.approx(flash_s, abs=1e-5)


def test_the_option_overrides_the_sync_file(processed):
    _, truth, out = processed
    report = json.loads((out / "opt" / "take.report.json").read_text())
    assert report["sync"]["source"] == "option" and report["sync"]["offset_ms"] == -20.0
    assert report["parameters"]["av_offset_ms"] == -20.0
    rate = truth.meta["audio_rate_hz"]
    wav, _ = soundfile.read(out / "opt" / "take.wav", always_2d=True)
    plain, _ = soundfile.read(out / "plain" / "take.wav", always_2d=True)
    assert first_loud(wav) - first_loud(plain) == round(20.0 * rate / 1000)
    none = json.loads((out / "plain" / "take.report.json").read_text())["sync"]
    assert none == {
        "source": "none",
        "offset_ms": 0.0,
        "uncertainty_ms": None,
        "sync_file": None,
        "flash_time_ns": [],
        "files_sha256": {},
    }


def test_a_batch_remakes_a_take_whose_sync_file_changed(processed):
    session, _, out = processed
    take = Take(session.resolve(), (out / "plain").resolve(), "take.mcap", "take")
    digest = hashlib.sha256(session.read_bytes()).hexdigest()
    assert stale_reason(take, ProcessParams(formats="wav"), digest) is None
    own = sync_path_for(session)
    write_sync(measure_sync(session), own)
    try:
        assert stale_reason(take, ProcessParams(formats="wav"), digest) == "sync file changed"
    finally:
        own.unlink()
    assert stale_reason(take, ProcessParams(formats="wav"), digest) is None
