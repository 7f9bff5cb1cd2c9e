"""The subject's own geometry from a take, the subject file, and --subject (issue 12)."""

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from synth_faces import sloped_face, write_layout

from facecap.cli import main
from facecap.errors import LayoutError
from facecap.fap import FapuProfile
from facecap.layout import load_layout
from facecap.process.pipeline import ProcessParams, process_session, track_session
from facecap.process.rectify import RectifyParams, rectify
from facecap.process.subject import (
    FROM_MOTION,
    FROM_PRIOR,
    Subject,
    fit_rigid_model,
    load_subject,
    subject_layout,
    write_subject,
)
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.evaluate import head_angle_deg, neutral_error_mm, read_track_arrays
from facecap.synth.render import Camera

FACE = sloped_face()
FLAT = sloped_face(flat=True)  # the plate's size right, its slope not measured


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("subject")
    flat = write_layout(FLAT, root / "flat.toml")
    out = {"root": root, "flat": flat}
    for seed in (1, 2):
        r = synthesize(
            "turn30", root / f"turn{seed}.mcap", SynthParams(seconds=10.0, seed=seed), layout=FACE
        )
        out[seed] = (r.session_path, GroundTruth.load(r.truth_path))
    return out


def test_the_plates_slope_is_measured_from_head_motion(takes):
    path, truth = takes[1]
    take = track_session(Path(path), FLAT, ProcessParams(), takes["root"])
    rect = rectify(take.xy, 0, FLAT, RectifyParams(), take.image_size, 30.0)
    fit = rect.rigid_fit
    assert fit is not None and fit.depth_source == (FROM_MOTION,) * 4
    assert fit.improvement_chi2 > fit.accept_chi2  # the flat plate's model was replaced
    true = truth.neutral_mm[:4]
    # Depths relative to the plate's centre (the gauge fixes the neutral view, not the origin).
    err = (fit.xyz_mm - fit.xyz_mm.mean(0)) - (true - true.mean(0))
    assert np.abs(err[:, 2]).max() < 0.5  # the slope: ±2.95 mm, the flat prior said 0
    assert np.abs(err[:, :2]).max() < 0.3
    assert fit.depth_se_mm.max() < 0.3
    # The pose against the measured model follows the true one.
    ypr_err = rect.ypr_deg - truth.head_ypr_deg[take.frame]
    assert np.sqrt(np.nanmean(ypr_err**2, axis=0)).max() < 0.3
    # ... and turns about the same head origin: the plate's centre where the layout puts it.
    true_shift = truth.head_t_mm[take.frame] - truth.head_t_mm[take.frame[0]]
    assert np.linalg.norm(rect.shift_mm - true_shift, axis=1).max() < 1.0


def test_a_still_head_leaves_the_rigid_model_to_the_prior():
    cam = Camera()
    r, t = cam.head_to_camera(np.zeros(3), np.zeros(3))
    xy = cam.project(FACE.xyz_mm[:4] @ r.T + t)
    xy = xy[None] + np.random.default_rng(7).normal(0, 0.02, (120, 4, 2))
    rot, trans = np.repeat(r[None], 120, axis=0), np.repeat(t[None], 120, axis=0)
    # The prior a lab wrote is a 30 mm square: the wrong shape for this 44 × 34 mm plate.
    square = load_layout().xyz_mm[:4]
    fit = fit_rigid_model(xy, 0, cam.matrix, rot, trans, square, 0.02)
    assert fit.depth_source == (FROM_PRIOR,) * 4 and fit.frames == 0
    # Nothing tells the depths: the prior's (a flat plate) ...
    np.testing.assert_allclose(np.ptp(fit.xyz_mm[:, 2]), 0.0, atol=1e-9)
    # ... but the plate's shape is the neutral frame's, not the prior's square: its sides in
    # the ratio the image shows (all four at one depth), about 44 : 34 cos 10°.
    w = np.hypot(*(fit.xyz_mm[1, :2] - fit.xyz_mm[0, :2]))
    h = np.hypot(*(fit.xyz_mm[2, :2] - fit.xyz_mm[0, :2]))
    seen = np.mean(xy, axis=0)
    ratio = np.hypot(*(seen[1] - seen[0])) / np.hypot(*(seen[2] - seen[0]))
    assert w / h == pytest.approx(ratio, rel=0.005) and ratio > 1.25


def test_subject_file_round_trip(tmp_path):
    measured = {"take": "a.mcap", "rigid_depth": [FROM_MOTION] * 4, "rigid_rms_px": 0.0061}
    subject = Subject(FACE, FapuProfile(mw0_mm=51.25, es0_mm=61.0), measured)
    write_subject(tmp_path / "a.subject.toml", subject)
    back = load_subject(tmp_path / "a.subject.toml", FACE)
    assert back.fapu == subject.fapu and dict(back.measured) == measured
    assert back.layout.names == FACE.names and back.layout.sections == FACE.sections
    np.testing.assert_array_equal(back.layout.xyz_mm, FACE.xyz_mm)
    np.testing.assert_allclose(back.layout.normals, FACE.normals, atol=1e-12)
    assert [m.rigid for m in back.layout.markers] == [m.rigid for m in FACE.markers]
    assert load_layout(tmp_path / "a.subject.toml").names == FACE.names  # a layout file too


def test_a_subject_of_other_markers_is_refused(tmp_path):
    write_subject(tmp_path / "s.toml", Subject(FACE, FapuProfile(), {}))
    with pytest.raises(LayoutError, match=r"s\.toml.*measure the subject"):
        load_subject(tmp_path / "s.toml", load_layout("examples/layouts/two-squares.toml"))


def errors(result, truth):
    """Head pose error RMS (deg, worst axis) and rectified error RMS (mm) of moving markers."""
    frames, n = truth.visible.shape
    head = np.genfromtxt(
        str(result.tracks_path).replace(".tracks.csv", ".head.csv"),
        delimiter=",",
        names=True,
        dtype=None,
    )
    fr = head["frame"].astype(int)
    ypr = np.stack([head["yaw"], head["pitch"], head["roll"]], axis=1)
    pose = np.sqrt(np.nanmean((ypr - truth.head_ypr_deg[fr]) ** 2, axis=0)).max()
    arrays = read_track_arrays(result.tracks_path, frames, n)
    err = neutral_error_mm(arrays["rxy"], truth)[:, ~np.array(truth.meta["rigid"])]
    small = head_angle_deg(truth.head_ypr_deg) < 10
    return pose, float(np.sqrt(np.nanmean(err**2))), float(np.sqrt(np.nanmean(err[small] ** 2)))


def test_the_subject_from_one_take_serves_the_next(takes):
    root, flat = takes["root"], str(takes["flat"])
    first = process_session(takes[1][0], root / "one", ProcessParams(layout_path=flat))
    subject_file = root / "one" / "turn1.subject.toml"
    subject = load_subject(subject_file, FLAT)
    assert list(subject.measured["rigid_depth"]) == [FROM_MOTION] * 4
    second = process_session(
        takes[2][0], root / "two", ProcessParams(layout_path=flat, subject_path=str(subject_file))
    )
    pose1, rect1, still1 = errors(first, takes[1][1])
    pose2, rect2, still2 = errors(second, takes[2][1])
    assert pose1 < 0.3 and pose2 <= 1.25 * pose1 + 0.02
    assert rect2 <= 1.25 * rect1 + 0.05 and still2 <= 1.25 * still1 + 0.05
    report = json.loads(second.report_path.read_text())
    assert report["rectify"]["subject_geometry"]["source"] == "subject file"
    assert report["fapu_mm"]["mw0_mm"] == subject.fapu.mw0_mm


def test_cli_subject_writes_a_file_process_accepts(takes, tmp_path):
    flat = str(takes["flat"])
    out = tmp_path / "me.subject.toml"
    r = CliRunner().invoke(main, ["subject", str(takes[1][0]), "-o", str(out), "--layout", flat])
    assert r.exit_code == 0, r.output
    assert "rigid depths from head motion 4/4" in r.output
    r = CliRunner().invoke(
        main,
        [
            "process",
            str(takes[2][0]),
            "-o",
            str(tmp_path / "o"),
            "--layout",
            flat,
            "--subject",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output


def test_the_default_layout_on_another_plate_measures_it(tmp_path):
    # A 34 × 31 mm plate sloping 5°: the default layout's 30 × 30 flat square is wrong for it.
    face = sloped_face(34.0, 31.0, 5.0)
    face = subject_layout(
        face, np.where(FACE.section_index[:, None] == 1, load_layout().xyz_mm, face.xyz_mm)
    )
    r = synthesize("turn30", tmp_path / "mild.mcap", SynthParams(seconds=10.0, seed=5), layout=face)
    truth = GroundTruth.load(r.truth_path)
    res = process_session(r.session_path, tmp_path / "out", ProcessParams())  # default layout
    pose, rect, still = errors(res, truth)
    assert pose < 0.3  # the layout's own square gave 6-7° RMS here
    assert still < 0.35 and rect < 1.2
    geometry = json.loads(res.report_path.read_text())["rectify"]["subject_geometry"]
    assert set(geometry["rigid_depth"].values()) == {FROM_MOTION}
    # Relative depths of the plate: its 5° slope (±1.35 mm, ×30/32.5 in the layout's scale).
    z = np.array([geometry["xyz_mm"][n][2] for n in load_layout().names[:4]])
    true = face.xyz_mm[:4, 2] * 30.0 / 32.5
    np.testing.assert_allclose(z - z.mean(), true - true.mean(), atol=0.3)


def test_the_bundle_adjustment_reaches_the_least_squares_minimum(monkeypatch):
    """The rigid model's own solver (`_Adjustment`, Levenberg–Marquardt on the block-arrow
    normal equations with an analytic Jacobian) against finite differences and against SciPy's
    trust-region solver run to tight tolerances on the same residuals."""
    from scipy.optimize import least_squares

    import facecap.process.subject as subject

    cam = Camera()
    f = 60
    t = np.linspace(0.0, 1.0, f)
    ypr = np.stack([20 * np.sin(2 * np.pi * t), 5 * np.sin(4 * np.pi * t), 2 * t], axis=1)
    r, tr = cam.head_to_camera(ypr, np.zeros((f, 3)))
    xy = cam.project(np.einsum("fij,mj->fmi", r, FACE.xyz_mm[:4]) + tr[:, None])
    xy = xy + np.random.default_rng(3).normal(0, 0.02, xy.shape)
    runs = []
    solve = subject._Adjustment.solve

    def recorded(self, x, noise, **kw):
        out = solve(self, x, noise, **kw)
        runs.append((self, x, noise, out))
        return out

    monkeypatch.setattr(subject._Adjustment, "solve", recorded)
    square = load_layout().xyz_mm[:4]
    fit = fit_rigid_model(xy, 0, cam.matrix, r, tr, square, 0.02)
    assert fit.frames > 0 and runs
    adjust, x0, noise, x = runs[-1]
    # The analytic Jacobian is the residuals' derivative.
    j = adjust.full_jacobian(x0, noise)
    num = np.empty_like(j)
    for c in range(j.shape[1]):
        step = np.zeros_like(x0)
        step[c] = 1e-6
        num[:, c] = (adjust.residuals(x0 + step, noise) - adjust.residuals(x0 - step, noise)) / 2e-6
    assert np.abs(j - num).max() < 1e-4 * max(np.abs(j).max(), 1.0)
    # Its solution is SciPy's, run to tight tolerances on the same problem.
    ref = least_squares(
        adjust.residuals,
        x0,
        jac=adjust.full_jacobian,
        method="trf",
        tr_solver="exact",
        x_scale="jac",
        ftol=1e-14,
        xtol=1e-14,
        gtol=1e-14,
        args=(noise,),
    )
    cost = float(np.sum(adjust.residuals(x, noise) ** 2))
    assert cost <= 2 * ref.cost * (1 + 1e-8)  # scipy's cost is half the sum of squares
    m = adjust.m
    np.testing.assert_allclose(
        adjust.scaled(x[: 3 * m].reshape(m, 3)),
        adjust.scaled(ref.x[: 3 * m].reshape(m, 3)),
        atol=1e-4,
    )
    # And the plate measured is the true one's shape (its size is the prior's: one camera does
    # not tell it): sloping 10° back.
    slope = np.degrees(np.arctan2(np.ptp(fit.xyz_mm[:, 2]), np.ptp(fit.xyz_mm[:, 1])))
    assert slope == pytest.approx(10.0, abs=0.5)
