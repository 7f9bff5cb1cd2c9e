"""X.c3d and X.trc: written from a processed synthetic take, read back by other routes.

The C3D is written with the `c3d` package and read here with ezc3d, and its residuals (which
ezc3d does not read by the C3D rules) by a few lines that follow the rules alone; the TRC is
parsed here by hand. Both are compared with X.tracks.csv, the WAV and the take's results.
"""

from dataclasses import replace

import ezc3d
import numpy as np
import pytest
import soundfile

from facecap.errors import FacecapWarning
from facecap.outputs import write_outputs
from facecap.outputs.c3d import audio_for_c3d
from facecap.process.export import read_tracks
from facecap.process.pipeline import compute_take
from facecap.process.sync import measure_sync, sync_path_for, write_sync
from facecap.session import SessionWriter, open_session
from facecap.synth import GroundTruth, SynthParams, synthesize


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """3 s of speech, frames dropped after the neutral start, processed into tracks, WAV,
    C3D and TRC; its sync flash measured into the sync file beside it (`facecap sync`)."""
    root = tmp_path_factory.mktemp("c3d")
    r = synthesize("speech", root / "s.mcap", SynthParams(seconds=3.0, seed=1234, drop=0.1))
    truth = GroundTruth.load(r.truth_path)
    write_sync(measure_sync(r.session_path), sync_path_for(r.session_path))
    with pytest.warns(FacecapWarning, match="missing"):
        result = compute_take(r.session_path)
    # A marker lost for a while (this take loses none): NaN points, as tracking reports them.
    lost = (slice(40, 46), 7)
    for a in (result.head_mm, result.camera_mm, result.sigma_mm, result.xy_px):
        a[lost] = np.nan
    result.found[lost] = False
    # A marker of unknown uncertainty (tracked in fewer than 5 runs of 5 frames).
    result.sigma_mm[:, 9] = result.sigma_px[:, 9] = np.nan
    write_outputs(result, root, ["tracks", "wav", "c3d", "trc"])
    return result, truth, root


def ez(path):
    c = ezc3d.c3d(str(path))
    value = {
        g: {k: v["value"] for k, v in p.items() if k != "__METADATA__"}
        for g, p in c["parameters"].items()
    }
    return c, value


def raw_points(path):
    """(S, P, 4) x, y, z, residual (mm; -1 invalid) by the C3D rules: an Intel floating-point
    file's header words and its data blocks, the 4th word's low byte × |POINT:SCALE|."""
    data = path.read_bytes()
    words = np.frombuffer(data[:24], "<u2")
    points, analog, first, last, start = words[1], words[2], words[3], words[4], words[8]
    scale = abs(float(np.frombuffer(data[12:16], "<f4")[0]))
    per_frame = 4 * int(points) + int(analog)
    n = int(last) - int(first) + 1
    block = np.frombuffer(data, "<f4", count=n * per_frame, offset=(int(start) - 1) * 512)
    p = block.reshape(n, per_frame)[:, : 4 * points].reshape(n, points, 4).astype(np.float64)
    word = p[..., 3].astype(np.int32)
    p[..., 3] = np.where(word < 0, -1.0, (word & 0xFF) * scale)
    return p, scale


def tracks_grid(root, result, cols):
    """tracks.csv's `cols` on the C3D's frame grid, (S, n, len(cols)); NaN where no frame."""
    t = read_tracks(root / f"{result.stem}.tracks.csv")
    n = len(result.names)
    slot = np.rint(t["time"].reshape(-1, n)[:, 0] * result.fps).astype(int)
    grid = np.full((slot.max() + 1, n, len(cols)), np.nan)
    grid[slot] = np.stack([t[c].reshape(-1, n) for c in cols], axis=2)
    return grid, slot


def test_c3d_points_are_the_tracks_head_and_camera_frame(take):
    result, _, root = take
    c, _ = ez(root / "s.c3d")
    pts = c["data"]["points"][:3].transpose(2, 1, 0)  # (S, 2n, 3)
    n = len(result.names)
    head, slot = tracks_grid(root, result, ["hx", "hy", "hz"])
    cam, _ = tracks_grid(root, result, ["cx", "cy", "cz"])
    assert pts.shape == (len(head), 2 * n, 3)
    # The same points where known (tracks.csv has 3 decimals), invalid (NaN) where not.
    np.testing.assert_allclose(pts[:, :n], head, atol=6e-4)
    np.testing.assert_allclose(pts[:, n:], cam, atol=6e-4)
    assert np.array_equal(np.isnan(pts[:, :n, 0]), np.isnan(head[..., 0]))
    # Frame k at k / fps: the dropped frames' slots are empty, the rest full.
    missing = np.setdiff1d(np.arange(len(head)), slot)
    assert len(missing) == result.take.dropped[0] > 0
    assert np.isnan(pts[missing]).all() and np.isfinite(pts[slot]).any(axis=(1, 2)).all()
    # Exactly the take's numbers, to float32.
    np.testing.assert_allclose(pts[slot, :n], result.head_mm, rtol=1e-6, atol=1e-5)


def test_c3d_residuals_are_the_points_uncertainty(take):
    result, _, root = take
    p, scale = raw_points(root / "s.c3d")
    sigma, slot = tracks_grid(root, result, ["sigma_mm"])
    hx, _ = tracks_grid(root, result, ["hx"])
    n = len(result.names)
    res = p[:, :n, 3]
    lost = np.isnan(hx[..., 0])
    assert lost[slot].any()  # lost in tracked frames, not only in dropped ones
    assert np.all(res[lost] == -1.0) and np.all(p[:, n:, 3][lost] == -1.0)
    # The take's sigma_mm to half a step of |POINT:SCALE| (a residual of 0: not measured).
    want = np.where(np.isnan(result.sigma_mm), 0.0, result.sigma_mm)[~lost[slot]]
    assert np.abs(res[slot][~lost[slot]] - want).max() <= scale / 2 * 1.001
    assert np.all(res[slot][:, 9][~lost[slot][:, 9]] == 0.0)  # C3D's "not measured"
    assert scale < 0.02 * np.nanmedian(result.sigma_mm)  # residuals keep their precision
    assert np.abs(res[~lost] - np.nan_to_num(sigma[..., 0][~lost])).max() <= 5e-4 + scale / 2


def test_a_tiny_uncertainty_is_one_step_and_the_largest_fits_the_byte(take, tmp_path):
    result = take[0]
    sigma = result.sigma_mm.copy()
    sigma[:, 3] = 1e-7  # far below a step: still a measured point, not C3D's 0
    sigma[:, 4] = 50 * np.nanmax(result.sigma_mm)
    write_outputs(replace(result, sigma_mm=sigma), tmp_path, ["c3d"])
    p, scale = raw_points(tmp_path / "s.c3d")
    res = p[:, : len(result.names), 3]
    valid = res >= 0
    assert scale == pytest.approx(sigma[:, 4].max() / 255, rel=1e-6)
    assert np.all(res[:, 3][valid[:, 3]] == pytest.approx(scale))
    assert np.allclose(res[:, 4][valid[:, 4]], 255 * scale)


def test_c3d_audio_is_the_wav_sample_for_sample(take):
    _, _, root = take
    c, par = ez(root / "s.c3d")
    wav, rate = soundfile.read(root / "s.wav", dtype="int16", always_2d=True)
    analog = c["data"]["analogs"][0]
    frames = c["data"]["points"].shape[2]
    assert rate == 48000 and par["ANALOG"]["RATE"][0] == 48000 and par["POINT"]["RATE"][0] == 30
    assert analog.shape == (1, frames * 1600)
    m = min(len(wav), analog.shape[1])
    assert np.array_equal(analog[0, :m] * 32768, wav[:m, 0])  # exact: int16 / 32768
    assert not analog[0, m:].any()
    assert par["ANALOG"]["LABELS"] == ["AUDIO"] and par["ANALOG"]["UNITS"] == ["V"]
    assert par["FACECAP"]["AUDIO_RATE_HZ"][0] == 48000 and par["FACECAP"]["RESAMPLED"][0] == 0


def test_c3d_labels_events_and_facecap_group(take):
    result, truth, root = take
    _, par = ez(root / "s.c3d")
    names = result.names
    assert par["POINT"]["LABELS"] == names + [f"{n}_cam" for n in names]
    assert par["POINT"]["UNITS"] == ["mm"]
    assert par["EVENT"]["LABELS"] == ["Neutral", "Sync flash"]
    times = par["EVENT"]["TIMES"]
    seconds = times[0] * 60 + times[1]
    neutral_s = (truth.time_ns[result.take.neutral.frame.index] - truth.time_ns[0]) / 1e9
    flash_s = (truth.time_ns[truth.meta["flash_frame"]] - truth.time_ns[0]) / 1e9
    # The neutral frame on the frames (k / fps), within the frames' timing jitter; the flash at
    # its measured time (the flash frame's, jitter and all).
    np.testing.assert_allclose(seconds, [neutral_s, flash_s], atol=1e-3)
    assert seconds[0] * 30 == pytest.approx(round(seconds[0] * 30), abs=1e-4)
    assert seconds[1] == pytest.approx(flash_s, abs=2e-6)  # float32 seconds
    f = par["FACECAP"]
    assert f["SESSION"] == ["s.mcap"] and f["Z_SOURCE"] == [result.z_source]
    assert f["SOFTWARE"][0].startswith("facecap ")
    assert f["EMPTY_FRAMES"][0] == result.take.dropped[0]
    assert f["FIRST_FRAME_NS"] == [str(truth.time_ns[0])]


def test_c3d_without_a_wav_exports_the_audio_itself_and_without_audio_has_none(take, tmp_path):
    result, _, root = take
    write_outputs(replace(result, written={}), tmp_path, ["c3d"])
    a, b = ez(root / "s.c3d")[0], ez(tmp_path / "s.c3d")[0]
    assert np.array_equal(a["data"]["analogs"], b["data"]["analogs"])
    silent = tmp_path / "silent.mcap"
    with open_session(result.session_path) as src:
        meta = replace(src.meta, audio_sample_rate_hz=0, audio_channels=0, audio_source="")
        with SessionWriter(silent, meta) as dst:
            for frame in src.frames():
                dst.write_frame(frame.image, frame.time_ns, frame.sequence)
    write_outputs(
        replace(result, written={}, session_path=silent, stem="silent"), tmp_path, ["c3d"]
    )
    c, par = ez(tmp_path / "silent.c3d")
    assert c["data"]["analogs"].shape[1] == 0 and par["FACECAP"]["AUDIO_RATE_HZ"][0] == 0
    assert np.array_equal(c["data"]["points"], a["data"]["points"], equal_nan=True)


def test_audio_at_a_rate_not_a_multiple_of_the_video_is_resampled(take, tmp_path):
    fps = np.float32(30000 / 1001)  # 48000 / 29.97 = 1601.6: not a whole number
    t = np.arange(48000) / 48000
    tone = np.rint(16000 * np.sin(2 * np.pi * 440 * t)).astype(np.int16)[:, None]
    out, per_frame, resampled = audio_for_c3d(tone, 48000, float(fps), 25)
    assert resampled and per_frame == 1602 and out.shape == (1, 25 * 1602)
    rate = per_frame * float(fps)
    t2 = np.arange(out.shape[1]) / rate
    want = np.rint(16000 * np.sin(2 * np.pi * 440 * t2)) / 32768
    inner = slice(500, -500)  # the filter's edges aside
    assert np.abs(out[0, inner] - want[inner]).max() < 2e-3
    result = take[0]
    write_outputs(replace(result, fps=float(fps)), tmp_path, ["c3d"])
    _, par = ez(tmp_path / "s.c3d")
    assert par["FACECAP"]["RESAMPLED"][0] == 1
    # 1602 per frame, to float32 (how C3D keeps the rates)
    assert par["ANALOG"]["RATE"][0] / par["POINT"]["RATE"][0] == pytest.approx(1602, rel=1e-7)


def parse_trc(path):
    lines = path.read_text(encoding="utf-8").split("\n")
    assert lines[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=True))
    labels = [c for c in lines[3].split("\t") if c]
    xyz = [c for c in lines[4].split("\t") if c]
    assert lines[5] == "" and lines[-1] == ""
    rows = [line.split("\t") for line in lines[6:-1]]
    return header, labels, xyz, rows


def test_trc_follows_opensim_and_holds_the_head_frame_points(take):
    result, _, root = take
    header, labels, xyz, rows = parse_trc(root / "s.trc")
    n = len(result.names)
    head, _ = tracks_grid(root, result, ["hx", "hy", "hz"])
    assert header == {
        "DataRate": "30",
        "CameraRate": "30",
        "NumFrames": str(len(head)),
        "NumMarkers": str(n),
        "Units": "mm",
        "OrigDataRate": "30",
        "OrigDataStartFrame": "1",
        "OrigNumFrames": str(len(head)),
    }
    assert labels == ["Frame#", "Time", *result.names]
    assert xyz == [f"{a}{i}" for i in range(1, n + 1) for a in "XYZ"]
    # Every row has every column, each ended by a tab (OpenSim drops a trailing empty one).
    assert len(rows) == len(head) and all(len(r) == 3 * n + 3 and r[-1] == "" for r in rows)
    assert [int(r[0]) for r in rows] == list(range(1, len(head) + 1))
    np.testing.assert_allclose([float(r[1]) for r in rows], np.arange(len(head)) / 30, atol=1e-6)
    cells = np.array([[float(v) if v else np.nan for v in r[2:-1]] for r in rows])
    np.testing.assert_allclose(cells.reshape(len(head), n, 3), head, atol=6e-4)
    assert np.array_equal(np.isnan(cells).reshape(len(head), n, 3), np.isnan(head))
    assert np.isnan(head).all(axis=(1, 2)).sum() == result.take.dropped[0] > 0
