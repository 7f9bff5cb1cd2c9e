"""facecap process up to tracks: identities, lost markers, hidden markers, the tracks.csv format."""

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import FacecapWarning
from facecap.layout import load_layout
from facecap.process.detect import DetectParams, Method
from facecap.process.export import TRACKS_HEADER, read_tracks
from facecap.process.identify import IdentifyError
from facecap.process.pipeline import NeutralParams, ProcessParams, process_session
from facecap.synth import GroundTruth, SynthParams, synthesize


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("takes")
    out = {}
    for name, seconds in (("speech", 12.0), ("turn30", 8.0), ("still", 2.5)):
        r = synthesize(name, root / f"{name}.mcap", SynthParams(seconds=seconds, seed=1234))
        out[name] = (r.session_path, GroundTruth.load(r.truth_path))
    return out


def score(tracks_path, truth):
    t = read_tracks(tracks_path)
    m = len(truth.meta["marker_names"])
    frames = t["frame"].reshape(-1, m)[:, 0]
    x, y = t["x"].reshape(-1, m), t["y"].reshape(-1, m)
    true = truth.image_xy_px[frames]
    vis = truth.visible[frames]
    found = ~np.isnan(x)
    err = np.hypot(x - true[..., 0], y - true[..., 1])
    # A reported point nearer another marker's true position than its own: identity switch.
    d_all = np.hypot(x[..., None] - true[:, None, :, 0], y[..., None] - true[:, None, :, 1])
    own = np.take_along_axis(d_all, np.arange(m)[None, :, None].repeat(len(x), 0), axis=2)[..., 0]
    switches = found & (np.nanmin(np.where(np.eye(m, dtype=bool)[None], np.inf, d_all), 2) < own)
    return {
        "rms": float(np.sqrt(np.mean(err[found & vis] ** 2))),
        "lost": float((vis & ~found).sum() / vis.sum()),
        "on_hidden": int((found & ~vis).sum()),
        "switches": int(switches.sum()),
        "frames": frames,
        "status": t["status"].reshape(-1, m),
    }


@pytest.mark.parametrize("name", ["speech", "turn30"])
def test_tracking_keeps_identities_and_finds_visible_markers(takes, tmp_path, name):
    path, truth = takes[name]
    res = process_session(path, tmp_path)
    s = score(res.tracks_path, truth)
    assert res.neutral_frame == 0
    assert s["switches"] == 0
    assert s["on_hidden"] == 0
    assert s["lost"] <= 0.005
    # Issue 4's target is 0.025 px; seed 1234 measures 0.018 (speech) and 0.0205 (turn30) with
    # each spot fitted every frame (0.021 and 0.026 with centroids less a neutral-frame bias).
    assert s["rms"] < {"speech": 0.021, "turn30": 0.023}[name]
    assert res.frames == len(truth.time_ns)
    # The reflection's offset tracking used, fitted (the synthetic rig's: 9 px straight down).
    report = json.loads(res.report_path.read_text())
    assert report["reflection_offset_px"] == pytest.approx([0.0, 9.0], abs=0.1)


@pytest.mark.parametrize(
    "name,seed,seconds", [("turn45", 1234, 6.0), ("mixed", 1234, 6.0), ("turn45", 2, 10.0)]
)
def test_a_head_turned_45_degrees_or_coming_closer_keeps_every_identity(
    tmp_path, name, seed, seconds
):
    # turn45: lip markers pass behind one another; mixed: turn, nod, tilt and a head moving
    # 60 mm toward the camera (every spot grows) while speaking. Seed 2 at 7.6 s: the upper
    # lip's middle covers its neighbour, and the two estimates on its one spot must not be
    # deblended apart (each subtracting the other's model) into two reported points.
    r = synthesize(name, tmp_path / f"{name}.mcap", SynthParams(seconds=seconds, seed=seed))
    truth = GroundTruth.load(r.truth_path)
    s = score(process_session(r.session_path, tmp_path / "out").tracks_path, truth)
    assert s["switches"] == 0
    assert s["on_hidden"] == 0
    assert s["lost"] <= 0.01
    # Measured: 0.028 / 0.026 / 0.025 px (0.072 for mixed with neutral-frame biases: the spots
    # grow as the head comes closer, and the fit follows them).
    assert s["rms"] < {"turn45": 0.031, "mixed": 0.03}[name]


def test_a_reflection_on_a_marker_is_subtracted_not_cut_off(tmp_path):
    # turn30, seed 5: at the turn the upper lip's reflection falls within 1 px of the lip
    # corner's centre. Cut off at the bisector it halves the corner's own spot (1.2 px off;
    # RMS 0.042 over the take); subtracted as a model, the corner is measured right.
    r = synthesize("turn30", tmp_path / "t.mcap", SynthParams(seconds=10.0, seed=5))
    truth = GroundTruth.load(r.truth_path)
    s = score(process_session(r.session_path, tmp_path / "out").tracks_path, truth)
    assert s["switches"] == 0
    assert s["rms"] < 0.024  # measured 0.0205


def test_without_a_pixel_floor_dim_turned_markers_are_kept(tmp_path):
    # Stored without a pixel floor the skin shows (~20 in 8-bit units): the share-out's
    # threshold counts from the face's usual level, not from this frame's, or the dimmest
    # markers of a head turned 45° fall under it (1.8 % lost on turn45 seed 1 that way).
    params = SynthParams(seconds=6.0, seed=1, pixel_floor=0)
    r = synthesize("turn45", tmp_path / "t.mcap", params)
    truth = GroundTruth.load(r.truth_path)
    s = score(process_session(r.session_path, tmp_path / "out").tracks_path, truth)
    assert s["switches"] == 0
    assert s["on_hidden"] == 0
    assert s["lost"] <= 0.005
    assert s["rms"] < 0.025  # measured 0.021 (10 s take)


def test_dropped_frames_are_bridged_by_the_motion_model(takes, tmp_path):
    from facecap.session import SessionWriter, open_session

    path, truth = takes["speech"]
    # Two frames dropped right after each of the lower lip's 12 fastest steps: the next frame
    # is 3 frame periods on, where the lip has moved furthest.
    lip = truth.meta["marker_names"].index("lip_lower_mid")
    speed = np.hypot(*np.diff(truth.image_xy_px[:, lip], axis=0).T)
    dropped = {int(k) + d for k in np.argsort(-speed)[:12] for d in (1, 2)}
    thinned = tmp_path / "dropped.mcap"
    with open_session(path) as src, SessionWriter(thinned, src.meta) as dst:
        for frame in src.frames():
            if frame.index not in dropped:
                dst.write_frame(frame.image, frame.time_ns, frame.index)
    # The thinned session's frame k is the original frame kept[k].
    kept = np.array([i for i in range(len(truth.time_ns)) if i not in dropped])
    seen = replace(truth, image_xy_px=truth.image_xy_px[kept], visible=truth.visible[kept])
    with pytest.warns(FacecapWarning, match=f"{len(dropped)} frames .* missing"):
        res = process_session(thinned, tmp_path / "out")
    s = score(res.tracks_path, seen)
    assert len(s["frames"]) == len(kept)
    assert s["switches"] == 0
    assert s["lost"] <= 0.0004  # 0.0008 when the tracker takes every gap for one period


def test_speech_is_fast_yet_tracked_at_30_fps(takes):
    _, truth = takes["speech"]
    step = np.hypot(*np.diff(truth.image_xy_px, axis=0).transpose(2, 0, 1))
    names = truth.meta["marker_names"]
    xy0 = truth.image_xy_px[0]
    i = names.index("lip_lower_mid")
    gap = np.delete(np.hypot(*(xy0 - xy0[i]).T), i).min()
    # The lower lip moves more than half way to its nearest neighbour in one frame ...
    assert step[:, i].max() > 0.5 * gap
    # ... and test_tracking_keeps_identities_and_finds_visible_markers tracks it anyway.


def test_tracks_csv_follows_the_design_format(takes, tmp_path):
    path, truth = takes["turn30"]
    res = process_session(path, tmp_path)
    lines = res.tracks_path.read_text().splitlines()
    assert lines[0] == TRACKS_HEADER
    m = len(truth.meta["marker_names"])
    assert len(lines) - 1 == m * len(truth.time_ns)
    t = read_tracks(res.tracks_path)
    assert t["time"][0] == 0.0
    assert np.allclose(
        t["time"].reshape(-1, m)[:, 0], (truth.time_ns - truth.time_ns[0]) / 1e9, atol=1e-6
    )
    assert list(t["point"][:m]) == truth.meta["marker_names"]
    assert set(t["status"]) <= {"tracked", "lost"}
    lost = t["status"] == "lost"
    assert np.all(np.isnan(t["x"][lost])) and np.all(~np.isnan(t["x"][~lost]))
    # Head motion removed: rx, ry exactly where x, y are, and the neutral frame maps to itself.
    assert np.array_equal(np.isnan(t["rx"]), np.isnan(t["x"]))
    assert np.allclose(t["rx"][:m], t["x"][:m], atol=0.02)
    assert not list(tmp_path.glob("*.part"))
    report = res.report
    assert report["neutral_frame"] == 0 and len(report["input"]["sha256"]) == 64
    assert report["parameters"]["detect"]["threshold"] == 90.0


def test_a_given_neutral_frame_is_used(takes, tmp_path):
    path, _ = takes["still"]
    res = process_session(path, tmp_path, ProcessParams(neutral=NeutralParams(frame=20)))
    assert res.neutral_frame == 20
    tracks = read_tracks(res.tracks_path)
    # The frames before it are tracked backwards from it: every frame has its rows.
    assert tracks["frame"][0] == 0 and len(np.unique(tracks["frame"])) == 75
    assert json.loads(res.report_path.read_text())["neutral_frame"] == 20


def test_the_neutral_frame_is_the_first_with_the_face_still(takes, tmp_path):
    from facecap.session import SessionWriter, open_session

    path, truth = takes["turn30"]
    # The head turning for 20 frames, then still: the neutral frame is the first still one.
    speed = np.hypot(*np.diff(truth.image_xy_px, axis=0).T).max(axis=0)
    moving = [int(k) for k in np.flatnonzero(speed > 1.5)[:20]]
    assert len(moving) == 20
    order = moving + list(range(40))
    spliced = tmp_path / "spliced.mcap"
    with open_session(path) as src, SessionWriter(spliced, src.meta) as dst:
        frames = {f.index: f for f in src.frames() if f.index in set(order)}
        period = int(truth.time_ns[1] - truth.time_ns[0])
        for k, i in enumerate(order):
            dst.write_frame(frames[i].image, int(truth.time_ns[0]) + k * period, k)
    res = process_session(spliced, tmp_path / "out")
    assert res.neutral_frame == 20


def test_layout_not_found_names_frame_sections_and_writes_a_png(takes, tmp_path):
    path, _ = takes["still"]
    p = ProcessParams(detect=DetectParams(threshold=230.0), neutral=NeutralParams(search_s=0.5))
    with pytest.raises(IdentifyError) as e:
        process_session(path, tmp_path, p)
    msg = str(e.value)
    assert "still.mcap" in msg and "best was frame" in msg and "reference" in msg and "lip" in msg
    assert "(expected 23)" in msg and "detect.threshold" in msg
    assert (tmp_path / "still.identify.png").stat().st_size > 1000


def test_sixteen_bit_sessions_track_like_eight_bit(tmp_path):
    r = synthesize("speech", tmp_path / "s16.mcap", SynthParams(seconds=3.0, seed=5, bits=16))
    s = score(process_session(r.session_path, tmp_path).tracks_path, GroundTruth.load(r.truth_path))
    assert s["switches"] == 0 and s["lost"] == 0 and s["rms"] < 0.06


def test_seed_method_identifies_by_the_original_sort_and_tracks_a_still_face(takes, tmp_path):
    path, truth = takes["still"]
    p = ProcessParams(detect=DetectParams(method=Method.SEED, threshold=125.0))
    t = read_tracks(process_session(path, tmp_path, p).tracks_path)
    layout = load_layout()
    m = len(layout)
    xy = np.stack([t["x"], t["y"]], axis=1).reshape(-1, m, 2)
    # Each track follows one marker's truth the whole take (binary centroids: tenths of a px) ...
    d = np.hypot(*(xy[:, :, None] - truth.image_xy_px[:, None]).transpose(3, 0, 1, 2))
    follows = np.argmin(d[0], axis=1)
    err = np.take_along_axis(d, follows[None, :, None], axis=2)
    assert np.sqrt(np.mean(err**2)) < 0.5 and err.max() < 2.0
    # ... and it is the one the original sort names, as the seed describes it: sections by
    # height (the first 4 points the reference, ...), each section left to right. Markers
    # sharing a template x (the square's columns, the lip midpoints) it cannot tell apart.
    sec = layout.section_index
    assert np.array_equal(sec[follows], sec)
    true0 = truth.image_xy_px[0]
    for s_ in range(len(layout.sections)):
        members = np.flatnonzero(sec == s_)
        lx = layout.xyz_mm[members, 0]
        ix = true0[follows[members], 0]
        apart = np.abs(lx[:, None] - lx[None]) > 1.0
        assert np.all((np.sign(lx[:, None] - lx[None]) == np.sign(ix[:, None] - ix[None]))[apart])


def test_cli_process_prints_one_line_per_take(takes, tmp_path):
    path, _ = takes["still"]
    r = CliRunner().invoke(main, ["process", str(path), "-o", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    assert "still.mcap: 75 frames from neutral frame 0" in r.output
    for ext in ("tracks.csv", "fap", "wav", "report.json", "head.csv"):
        assert (tmp_path / "out" / f"still.{ext}").exists(), ext
    head = (tmp_path / "out" / "still.head.csv").read_text().splitlines()
    assert head[0].startswith("frame,time,yaw,pitch,roll,tx,ty,tz,") and len(head) == 76
    assert head[0].endswith(",quality") and head[1].endswith(",ok")
    assert (tmp_path / "out" / "still.subject.toml").exists()


def test_cli_process_errors_are_one_line(tmp_path):
    r = CliRunner().invoke(main, ["process", str(tmp_path / "nope.mcap"), "-o", str(tmp_path)])
    assert r.exit_code == 1
    assert r.output.strip().count("\n") == 0 and "nope.mcap" in r.output


def test_bad_track_parameters_name_the_key():
    from facecap.errors import ParameterError
    from facecap.process.track import TrackParams

    with pytest.raises(ParameterError, match=r"track\.reach_share"):
        TrackParams(reach_share=3.0)
    assert replace(TrackParams(), velocity_gain=0.5).velocity_gain == 0.5
