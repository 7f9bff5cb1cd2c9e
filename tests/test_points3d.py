"""3-D trajectories in mm, per-point uncertainty and the output formats chosen (issue 14)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.layout import load_layout
from facecap.outputs import parse_formats
from facecap.process.export import read_tracks
from facecap.process.pipeline import process_session
from facecap.synth import GroundTruth, SynthParams, synthesize

LAYOUT = load_layout()


@pytest.fixture(scope="module")
def speech(tmp_path_factory):
    root = tmp_path_factory.mktemp("p3d")
    r = synthesize("speech", root / "speech.mcap", SynthParams(seconds=6.0, seed=77))
    res = process_session(r.session_path, root / "out")
    return res, GroundTruth.load(r.truth_path)


def columns(tracks_path, *keys):
    t = read_tracks(tracks_path)
    m = len(LAYOUT)
    frames = t["frame"].reshape(-1, m)[:, 0]
    return frames, [t[k].reshape(-1, m) for k in keys]


def test_head_frame_points_match_the_truth_in_mm(speech):
    res, truth = speech
    frames, (hx, hy, hz) = columns(res.tracks_path, "hx", "hy", "hz")
    true = truth.xyz_head_mm[frames]  # the synthetic head's axes: x left, y up, z to camera
    found = np.isfinite(hx)
    assert found.mean() > 0.99
    ex, ey = hx - true[..., 0], hy - true[..., 1]
    assert np.sqrt(np.nanmean(ex**2)) < 0.3
    assert np.sqrt(np.nanmean(ey**2)) < 0.3
    # z is the neutral depth: off by what the lips push out, never by centimetres.
    assert np.nanmax(np.abs(hz - true[..., 2])) < 10.0
    report = json.loads(res.report_path.read_text())
    assert report["points_3d"]["z_source"] == "subject neutral depth"


def test_camera_frame_points_reproject_onto_the_image(speech):
    res, truth = speech
    frames, cols = columns(res.tracks_path, "x", "y", "cx", "cy", "cz")
    x, y, cx, cy, cz = cols
    true = truth.xyz_cam_mm[frames]
    assert np.sqrt(np.nanmean((cx - true[..., 0]) ** 2)) < 0.3
    assert np.sqrt(np.nanmean((cy - true[..., 1]) ** 2)) < 0.3
    k = truth.camera_matrix
    u = k[0, 0] * cx / cz + k[0, 2]
    v = k[1, 1] * cy / cz + k[1, 2]
    # A moving marker's point lies on the ray through its tracked point; a reference marker's is
    # the rigid model's at the head pose, within the pose's reprojection error.
    off = np.hypot(u - x, v - y)
    assert np.nanmax(off[:, ~LAYOUT.rigid]) < 0.02
    assert np.nanmax(off[:, LAYOUT.rigid]) < 0.3


def test_point_uncertainty_is_the_size_of_the_centre_error(speech):
    res, truth = speech
    frames, (x, y, s_px, s_mm) = columns(res.tracks_path, "x", "y", "sigma_px", "sigma_mm")
    err = np.hypot(x - truth.image_xy_px[frames][..., 0], y - truth.image_xy_px[frames][..., 1])
    rig = LAYOUT.rigid
    per_axis = np.sqrt(np.nanmean(err[:, rig] ** 2) / 2)
    sigma = np.nanmedian(s_px[:, rig])
    assert 0.5 * per_axis < sigma < 2.0 * per_axis
    assert np.isnan(s_px[np.isnan(x)]).all()
    scale = res.report["rectify"]["px_per_mm"]
    assert np.nanmax(np.abs(s_mm - s_px / scale)) < 0.0011  # the file's 3 decimals


def test_formats_choose_the_outputs(speech, tmp_path):
    res, _ = speech
    session = res.report["input"]["path"]
    r = CliRunner().invoke(
        main, ["process", session, "-o", str(tmp_path), "--formats", "tracks,fap"]
    )
    assert r.exit_code == 0, r.output
    stem = res.tracks_path.name.split(".")[0]
    got = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(stem))
    assert got == sorted([f"{stem}.tracks.csv", f"{stem}.fap", f"{stem}.report.json"])
    report = json.loads((tmp_path / f"{stem}.report.json").read_text())
    assert report["outputs"] == [f"{stem}.tracks.csv", f"{stem}.fap"]
    r = CliRunner().invoke(main, ["process", session, "-o", str(tmp_path), "--formats", "tracks,x"])
    assert r.exit_code != 0 and "unknown format 'x'" in r.output
    assert "trc" not in parse_formats(None) and "tracks" in parse_formats("all")
    # The option's help names every format (it is written out, to keep the CLI's start light).
    usage = " ".join(CliRunner().invoke(main, ["process", "--help"]).output.split())
    assert all(f" {name}," in usage or f" {name} " in usage for name in parse_formats("all"))


def test_without_a_3d_pose_the_3d_columns_are_empty_and_the_report_strict_json(speech, tmp_path):
    res, _ = speech
    session = res.report["input"]["path"]
    r = CliRunner().invoke(main, ["process", session, "-o", str(tmp_path), "--rectify", "multi"])
    assert r.exit_code == 0, r.output
    stem = res.tracks_path.name.split(".")[0]
    text = (tmp_path / f"{stem}.report.json").read_text()
    report = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in report.json"))
    assert report["points_3d"]["z_source"] == "none"
    assert report["points_3d"]["reference_plate_mm"] == [30.0, 30.0]
    assert not (tmp_path / f"{stem}.c3d").exists()
    # Asked for by name, a format it cannot write is said so.
    out2 = tmp_path / "asked"
    args = ["process", session, "-o", str(out2), "--rectify", "multi", "--formats", "tracks,c3d"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0 and "c3d not written (a 3-D head pose is needed" in r.output
    _, (hx, sx) = columns(tmp_path / f"{stem}.tracks.csv", "hx", "sigma_px")
    assert np.isnan(hx).all() and np.isfinite(sx).any()


def test_faps_csv_holds_the_unrounded_faps(speech):
    res, truth = speech
    path = res.tracks_path.with_name(res.tracks_path.name.replace(".tracks.csv", ".faps.csv"))
    head = path.read_text().splitlines()[0].split(",")
    assert head[:3] == ["frame", "time", "3_open_jaw"]
    data = np.genfromtxt(path, delimiter=",", skip_header=1)
    jaw = data[:, 2]
    frames = data[:, 0].astype(int)
    true = truth.fap(3)[frames]
    assert np.corrcoef(jaw, true)[0, 1] > 0.95
    assert np.any(np.abs(jaw - np.round(jaw)) > 0.01)  # not the .fap file's integers
