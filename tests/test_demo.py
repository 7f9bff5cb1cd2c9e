"""`facecap demo`: record → process → score against the truth; and the scoring itself."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import FacecapError, ParameterError, SourceError
from facecap.record import Clock, SourceParams, open_sources
from facecap.session import open_session
from facecap.synth import GroundTruth, SynthParams, SynthTake
from facecap.synth.evaluate import score_tracking


def test_the_demo_records_processes_and_scores_a_short_take(tmp_path):
    out = tmp_path / "demo"
    run = CliRunner().invoke(
        main, ["demo", "-o", str(out), "--seconds", "4", "--scenario", "speech"]
    )
    assert run.exit_code == 0, run.output
    assert "recording synthetic:speech 640x480 at 30 fps" in run.output
    assert "markers: centre error RMS" in run.output and "FAPs: correlation" in run.output
    for name in ("take.mcap", "take.truth.npz", "take.fap", "take.tracks.csv", "take.wav"):
        assert (out / name).stat().st_size > 0, name
    for name in ("take.faps.png", "take.tracking.png", "take.head.png"):  # facecap report's
        assert (out / name).stat().st_size > 0, name
    assert [p.stat().st_size > 0 for p in out.glob("take.overlay.*")] == [True]
    acc = json.loads((out / "accuracy.json").read_text())
    truth = GroundTruth.load(out / "take.truth.npz")
    with open_session(out / "take.mcap") as session:
        frames = list(session.frames())
    # The truth is the recorded session's, frame for frame: its flash frame is the bright one.
    assert acc["frames"] == len(frames) == len(truth.time_ns) == acc["recorded_frames"]
    assert [f.time_ns for f in frames] == truth.time_ns.tolist()
    brightest = int(np.argmax([f.image.mean() for f in frames]))
    assert truth.meta["flash_frame"] == brightest
    t = acc["tracking"]
    assert t["rms_px"] < 0.1 and t["wrong"] == 0 and t["switches"] == 0 and t["on_hidden"] == 0
    assert t["lost_pct"] < 1.0 and t["visible"] > 0.9 * 23 * (len(frames) - acc["start"])
    assert acc["rectify"]["rms_mm"] < 0.5
    assert max(acc["head"]["rms_deg"]) < 1.0
    moving = {f["number"]: f for f in acc["faps"]}
    assert {3, 52, 57} <= moving.keys()  # jaw, lower and upper lip
    corr = [f["correlation"] for f in moving.values()]
    assert np.median(corr) > 0.95 and min(corr) > 0.8
    assert abs(acc["av_sync_ms"]) < 1.0


def test_the_truth_of_a_recording_follows_timestamps_across_dropped_frames():
    sources = open_sources(
        SourceParams(video="synthetic:speech", audio="none", width=160, height=120, take_s=2.0)
    )
    video = sources.video
    t0 = Clock.now_ns() + 10**9
    video.start(Clock(), t0)
    kept = np.array([0, 1, 3, 4, 15, 59])  # frames 2 and 5-14 dropped; 15 is the flash
    times = t0 + np.rint(kept * 1e9 / 30).astype(np.int64)
    truth = video.truth(times, audio_start_ns=123)
    whole = video.take.truth()
    np.testing.assert_array_equal(truth.image_xy_px, whole.image_xy_px[kept])
    np.testing.assert_array_equal(truth.fap_values, whole.fap_values[kept])
    assert truth.time_ns.tolist() == times.tolist()
    assert (truth.meta["flash_frame"], truth.meta["frames"]) == (4, 6)
    assert truth.meta["audio_start_ns"] == 123
    with pytest.raises(SourceError, match="not one of its frames"):
        video.truth(times + 10**9 // 60)  # between two frames


def test_tracking_scores_count_error_losses_and_switches():
    truth = SynthTake("speech", SynthParams(seconds=2.0)).truth()
    xy = truth.image_xy_px.copy()
    xy[~truth.visible] = np.nan
    assert score_tracking(xy, truth).rms_px == 0.0
    xy[:, :, 0] += 0.05
    xy[10:, 0] = np.nan  # marker 0 lost from frame 10
    xy[20, [5, 6]] = xy[20, [6, 5]]  # two markers swapped on one frame
    s = score_tracking(xy, truth)
    visible = int(truth.visible.sum())
    assert s.rms_px == pytest.approx(0.05) and s.visible == visible
    assert s.lost_pct == pytest.approx(100 * truth.visible[10:, 0].sum() / visible)
    assert (s.switches, s.wrong, s.on_hidden) == (2, 2, 0)
    xy[30, 7] = truth.image_xy_px[30, 7]
    truth.visible[30, 7] = False
    assert score_tracking(xy, truth).on_hidden == 1


def test_faps_are_scored_on_the_frames_a_session_kept(tmp_path):
    from facecap.process.fapfile import write_fap
    from facecap.synth.evaluate import fap_series, score_faps

    whole = SynthTake("speech", SynthParams(seconds=3.0, jitter_ms=0.0)).truth()
    kept = np.delete(np.arange(len(whole.time_ns)), [70, 71])  # two frames dropped
    truth = whole.at_frames(kept, whole.time_ns[kept])
    values = whole.fap_values.copy()
    values[70:72] = 1000.0  # what a .fap holds there is not scored: nothing was measured
    write_fap(tmp_path / "t.fap", "t", 30, whole.fap_numbers.tolist(), values)
    series = fap_series(tmp_path / "t.fap", truth.meta["fapu_mm"], truth)
    assert {n for n, _, _ in series} == set(whole.fap_numbers.tolist()) - {48, 49, 50}
    for _, ours, true in series:
        assert len(ours) == len(kept)  # the grid frames in the gap are left out
        np.testing.assert_allclose(ours, true, atol=0.5)  # the file's integer rounding
    assert min(f.correlation for f in score_faps(series)) > 0.999


def test_a_demo_stopped_while_recording_keeps_the_take_and_processes_nothing(tmp_path):
    from facecap.demo import DemoParams, run_demo

    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    with pytest.raises(
        FacecapError, match=r"demo stopped \(stop requested\) after .* not processed"
    ):
        run_demo(DemoParams(out_dir=tmp_path, seconds=20), stop=stop)
    with open_session(tmp_path / "take.mcap") as session:
        assert 0 < session.summary().frames < 60
    assert not (tmp_path / "take.tracks.csv").exists()
    assert not (tmp_path / "accuracy.json").exists()


def test_demo_options_are_checked():
    from facecap.demo import DemoParams

    with pytest.raises(ParameterError, match="--seconds 2"):
        DemoParams(seconds=2)
    with pytest.raises(ParameterError, match="--scenario 'walk'"):
        DemoParams(scenario="walk")
