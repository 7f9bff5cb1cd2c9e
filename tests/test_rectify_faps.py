"""Head-motion removal and FAPs against the synthetic truth (the original FAP checks included)."""

from pathlib import Path

import numpy as np
import pytest

from facecap.fap import FapuProfile, faps_from_displacements
from facecap.layout import load_layout
from facecap.process.pipeline import ProcessParams, fapu_profile, track_session
from facecap.process.rectify import RectifyMethod, RectifyParams, rectify, ypr_from_rotation
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.render import rotation_matrix

LAYOUT = load_layout()


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    root = tmp_path_factory.mktemp("rect")
    out = {}
    for name in ("brow-left", "lips", "jaw", "speech", "turn30"):
        r = synthesize(name, root / f"{name}.mcap", SynthParams(seconds=8.0, seed=1234))
        take = track_session(Path(r.session_path), LAYOUT, ProcessParams(), root)
        out[name] = (take, GroundTruth.load(r.truth_path))
    return out


def fap_table(take, truth, method=RectifyMethod.POSE3D):
    rect = rectify(take.xy, 0, LAYOUT, RectifyParams(method=method), take.image_size)
    true_fapu = FapuProfile.from_dict(truth.meta["fapu_mm"])
    faps, values = faps_from_displacements(rect.disp_mm, LAYOUT, true_fapu)
    return {f.number: (values[:, j], truth.fap(f.number)[take.frame]) for j, f in enumerate(faps)}


@pytest.mark.parametrize(
    "scenario,expected",
    [
        ("brow-left", {31, 33, 35}),  # exactly: only the left brow moves
        ("jaw", {3, 5, 10, 11, 52, 57, 58}),  # at least: the jaw carries the lower lip along
    ],
)
def test_only_the_moving_part_drives_faps(tracked, scenario, expected):
    take, truth = tracked[scenario]
    table = fap_table(take, truth)
    moving = {n for n, (_, true) in table.items() if np.ptp(true) > 1.0}
    assert expected <= moving and (scenario != "brow-left" or moving == expected)
    smallest = min(np.ptp(table[m][1]) for m in expected)
    for n, (ours, true) in table.items():
        if n in moving:
            if np.ptp(true) > 50:
                assert np.corrcoef(ours, true)[0, 1] > 0.98, n
        else:
            # A FAP the truth holds still stays within noise: under 12 % of the moving range.
            # (The head's pitch from a 30 mm forehead square at 460 mm is good to about 0.4°,
            # which moves the chin, 130 mm below it, by up to 0.25 mm: ~15 FAPU of FAP 3.)
            assert np.max(np.abs(ours)) < 0.12 * smallest, n


def test_lips_only_leave_brows_and_jaw_still(tracked):
    take, truth = tracked["lips"]
    table = fap_table(take, truth)
    for n in (31, 32, 33, 34, 35, 36, 37, 38, 3):
        assert np.max(np.abs(table[n][0])) < 40, n  # FAPU; lips move hundreds
    assert np.corrcoef(*table[53])[0, 1] > 0.98


@pytest.mark.parametrize("number", [3, 5, 52, 53, 54, 57, 58])
def test_speech_jaw_and_lip_faps_follow_the_truth(tracked, number):
    take, truth = tracked["speech"]
    ours, true = fap_table(take, truth)[number]
    assert np.corrcoef(ours, true)[0, 1] >= 0.98
    assert np.sqrt(np.mean((ours - true) ** 2)) <= 0.05 * np.ptp(true)


def test_pose3d_removes_head_turns_far_better_than_the_square(tracked):
    take, truth = tracked["turn30"]
    r = rotation_matrix(truth.head_ypr_deg[take.frame])
    angle = np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    soft = ~LAYOUT.rigid
    mm_per_px = truth.xyz_cam_mm[0, :, 2] / truth.camera_matrix[0, 0]
    errs = {}
    for method in RectifyMethod:
        rect = rectify(take.xy, 0, LAYOUT, RectifyParams(method=method), take.image_size)
        e = np.hypot(*(rect.rxy_px - truth.neutral_xy_px[take.frame]).transpose(2, 0, 1))
        e = (e * mm_per_px)[:, soft]
        errs[method] = [
            float(np.sqrt(np.nanmean(e[(angle >= lo) & (angle < hi)] ** 2)))
            for lo, hi in ((0, 10), (10, 20), (20, 31))
        ]
    pose, square = errs[RectifyMethod.POSE3D], errs[RectifyMethod.SQUARE]
    assert pose[0] <= 0.3  # the bar within 10°
    assert all(p < 0.5 * s for p, s in zip(pose[1:], square[1:], strict=True))


def test_head_pose_is_measured(tracked):
    take, truth = tracked["turn30"]
    rect = rectify(take.xy, 0, LAYOUT, RectifyParams(), take.image_size)
    err = np.abs(rect.ypr_deg - truth.head_ypr_deg[take.frame])
    assert np.nanmax(err[:, 0]) < 1.0 and np.nanmax(err[:, 2]) < 0.5
    assert np.nanmax(np.abs(rect.ypr_deg[:, 0])) == pytest.approx(30.0, abs=1.0)


def test_ypr_decomposition_inverts_the_synthetic_rotation():
    rng = np.random.default_rng(1234)
    ypr = rng.uniform(-44, 44, size=(50, 3))
    np.testing.assert_allclose(ypr_from_rotation(rotation_matrix(ypr)), ypr, atol=1e-9)


def test_mouth_width_fapu_is_measured_from_the_lip_corners(tracked):
    take, truth = tracked["speech"]
    rect = rectify(take.xy, 0, LAYOUT, RectifyParams(), take.image_size)
    prof = fapu_profile(LAYOUT, rect.neutral_mm, None)
    assert prof.mw0_mm == pytest.approx(truth.meta["fapu_mm"]["mw0_mm"], abs=0.5)
    assert prof.es0_mm == FapuProfile().es0_mm  # the rest: documented defaults
