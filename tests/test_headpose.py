"""The head pose over a take: the planar ambiguity resolved, quality flagged (issue 12)."""

import json
from pathlib import Path

import numpy as np
import pytest
from synth_faces import sloped_face, write_layout

from facecap.process.headpose import PoseQuality, PoseSettings, candidate_poses, solve_head_pose
from facecap.process.pipeline import ProcessParams, process_session
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.evaluate import neutral_error_mm, read_track_arrays
from facecap.synth.render import Camera

PLATE = sloped_face().xyz_mm[:4]  # 44 × 34 mm, sloping back 10°
CAMERA = Camera()


def still_plate(frames: int, noise_px: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Image positions (frames, 4, 2) of the still plate with Gaussian noise, and the pose."""
    r, t = CAMERA.head_to_camera(np.zeros(3), np.zeros(3))
    xy = CAMERA.project(PLATE @ r.T + t)
    rng = np.random.default_rng(seed)
    return xy[None] + rng.normal(0.0, noise_px, (frames, *xy.shape)), r


def relative_error(pose):
    """Angle (deg) and shift (mm) of each pose from frame 0's (the truth: still)."""
    rel = pose.rot @ pose.rot[0].T
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return angle, np.linalg.norm(pose.trans_mm - pose.trans_mm[0], axis=1)


def test_a_still_sloped_plate_does_not_flip_between_its_two_poses():
    xy, r_true = still_plate(360, 0.05, 1234)
    rot, _, sse, _ = candidate_poses(PLATE, xy, CAMERA.matrix)
    # The data is ambiguous: the better-fitting candidate of a frame is often the wrong one.
    greedy = rot[np.arange(len(xy)), np.argmin(sse, axis=1)]
    wrong = np.degrees(np.arccos(np.clip((np.einsum("fij,ij->f", greedy, r_true) - 1) / 2, -1, 1)))
    assert np.sum(wrong > 0.3) > 10
    pose = solve_head_pose(PLATE, xy, CAMERA.matrix, 0, 30.0, PoseSettings())
    angle, shift = relative_error(pose)
    assert angle.max() < 0.3 and shift.max() < 1.0
    assert np.all(pose.quality == PoseQuality.OK)


def test_frames_without_four_markers_have_no_pose():
    xy, _ = still_plate(60, 0.02, 5)
    xy[30:33, 1:] = np.nan
    pose = solve_head_pose(PLATE, xy, CAMERA.matrix, 0, 30.0, PoseSettings())
    assert np.all(pose.quality[30:33] == PoseQuality.NONE)
    assert np.isnan(pose.rot[30:33]).all() and np.isfinite(pose.rot[33:]).all()
    assert pose.counts()["none"] == 3


def test_a_poorly_determined_pose_is_flagged_not_reported_as_ok():
    xy, _ = still_plate(90, 1.5, 6)  # 1.5 px of noise: pitch from a small plate is lost
    pose = solve_head_pose(PLATE, xy, CAMERA.matrix, 0, 30.0, PoseSettings())
    assert np.mean(pose.quality == PoseQuality.OK) < 0.1
    assert np.median(pose.se_deg) > PoseSettings().uncertain_deg


@pytest.fixture(scope="module")
def still_sloped(tmp_path_factory):
    root = tmp_path_factory.mktemp("still")
    layout = write_layout(sloped_face(), root / "sloped.toml")
    r = synthesize(
        "still", root / "still.mcap", SynthParams(seconds=12.0, seed=3), layout=sloped_face()
    )
    res = process_session(r.session_path, root / "out", ProcessParams(layout_path=str(layout)))
    return res, GroundTruth.load(r.truth_path)


def test_a_still_head_on_the_sloped_face_stays_still(still_sloped):
    res, truth = still_sloped
    head = np.genfromtxt(
        Path(res.tracks_path).with_name("still.head.csv"), delimiter=",", names=True, dtype=None
    )
    frames = head["frame"].astype(int)
    ypr = np.stack([head["yaw"], head["pitch"], head["roll"]], axis=1)
    shift = np.stack([head["tx"], head["ty"], head["tz"]], axis=1)
    true_shift = truth.head_t_mm[frames] - truth.head_t_mm[frames[0]]
    assert np.abs(ypr - truth.head_ypr_deg[frames]).max() < 0.3
    assert np.linalg.norm(shift - true_shift, axis=1).max() < 1.0
    assert set(head["quality"].astype(str)) == {"ok"}
    report = json.loads(res.report_path.read_text())
    assert report["rectify"]["pose"]["frames"]["ok"] == len(frames)
    assert report["rectify"]["subject_geometry"]["rigid_depth"]["ref_l_top"].startswith("prior")


def test_a_still_head_adds_nothing_beyond_tracking_noise(still_sloped):
    res, truth = still_sloped
    frames, n = truth.visible.shape
    arrays = read_track_arrays(res.tracks_path, frames, n)
    soft = ~np.array(truth.meta["rigid"])
    rect = neutral_error_mm(arrays["rxy"], truth)[:, soft]
    mm_per_px = truth.xyz_cam_mm[0, soft, 2] / truth.camera_matrix[0, 0]
    track = np.hypot(*(arrays["xy"] - truth.image_xy_px).transpose(2, 0, 1))[:, soft] * mm_per_px
    excess = np.sqrt(max(np.nanmean(rect**2) - np.nanmean(track**2), 0.0))
    assert excess < 0.05


def test_a_model_that_is_not_the_subjects_is_not_taken_for_tracking_noise():
    xy, _ = still_plate(120, 0.02, 8)
    square = np.array([[-15, 80, 0], [15, 80, 0], [-15, 50, 0], [15, 50, 0]], dtype=float)
    pose = solve_head_pose(square, xy, CAMERA.matrix, 0, 30.0, PoseSettings())
    assert np.median(pose.reproj_px) > 10 * 0.02  # the misfit shows where it belongs ...
    assert 0.7 * 0.02 < pose.noise_px < 1.3 * 0.02  # ... not in the noise
    assert np.all(pose.quality == PoseQuality.OK)


def test_candidates_residuals_and_sums_are_the_reprojections_own():
    """Residuals against OpenCV's projection of each candidate, and their sums of squares as
    NumPy adds them, with markers lost and a fifth marker off the plate (the fit refined)."""
    import cv2

    xy4, _ = still_plate(40, 0.05, 9)
    model = np.concatenate([PLATE, [[0.0, 20.0, 15.0]]])
    r, t = CAMERA.head_to_camera(np.zeros(3), np.zeros(3))
    fifth = CAMERA.project(model[4:] @ r.T + t)
    xy = np.concatenate([xy4, np.broadcast_to(fifth, (40, 1, 2))], axis=1)
    rng = np.random.default_rng(10)
    xy[rng.random((40, 5)) < 0.15] = np.nan
    rot, trans, sse, residual = candidate_poses(model, xy, CAMERA.matrix)
    for k in range(40):
        seen = ~np.isnan(xy[k, :, 0])
        for j in range(2):
            if seen.sum() < 4 or not np.isfinite(sse[k, j]):
                assert np.isinf(sse[k, j]) and np.isnan(residual[k, j]).all()
                continue
            proj, _ = cv2.projectPoints(
                model[seen], cv2.Rodrigues(rot[k, j])[0], trans[k, j], CAMERA.matrix, None
            )
            res = residual[k, j, seen]
            np.testing.assert_array_equal(res, proj.reshape(-1, 2) - xy[k, seen])
            assert np.isnan(residual[k, j, ~seen]).all()
            assert sse[k, j] == np.sum(res**2)
    assert np.isfinite(sse[:, 0]).sum() > 20
