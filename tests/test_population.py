"""Synthetic subjects drawn from a population: ranges, the layout's rule, identity, truth.

Expected values come from the layout file, the draw's specification (issue 12: scale 0.85-1.15,
proportions ±20 %, plate sides 20-60 mm with aspect ≤ 1.3 sloping back 0-25°, placement ±4 mm)
and geometry measured here from the drawn positions, not from the code's own bookkeeping.
"""

import json
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from numpy.testing import assert_allclose

from facecap.cli import main
from facecap.errors import LayoutError, ParameterError
from facecap.layout import layout_toml, load_layout, parse_layout
from facecap.session import open_session
from facecap.synth import SynthParams, SynthTake, synthesize
from facecap.synth.face import Face
from facecap.synth.scenarios import NEUTRAL_S
from facecap.synth.subject import POPULATION, draw_subject

LAYOUT = load_layout()
N_DRAWS = 200
#: The default camera (`Camera()`): 460 mm from the forehead, aimed at head y = -3 mm.
DISTANCE_MM, AIM_Y_MM = 460.0, -3.0


@pytest.fixture(scope="module")
def subjects():
    return [draw_subject(LAYOUT, n) for n in range(N_DRAWS)]


def xyz(subject, name):
    return subject.neutral_mm[LAYOUT.names.index(name)]


def head_on_mm(p):
    """Pinhole head-on view by hand: (x, y up) in mm at the forehead's distance."""
    k = DISTANCE_MM / (DISTANCE_MM - p[:, 2])
    return np.stack([p[:, 0] * k, (p[:, 1] - AIM_Y_MM) * k], axis=1)


def plate(subject):
    """Sides (x, y), slope back (deg) and centroid of the reference plate, measured."""
    rt, lt = xyz(subject, "ref_r_top"), xyz(subject, "ref_l_top")
    rb, lb = xyz(subject, "ref_r_bottom"), xyz(subject, "ref_l_bottom")
    side_x = np.linalg.norm(lt - rt)
    side_y = np.linalg.norm(lt - lb)
    up = (lt + rt - lb - rb) / 2
    slope = np.degrees(np.arctan2(-up[2], up[1]))
    return side_x, side_y, slope, (rt + lt + rb + lb) / 4


def test_draws_stay_in_their_ranges(subjects):
    for s in subjects:
        w, h, slope, centroid = plate(s)
        assert 0.85 <= s.scale <= 1.15
        assert 20 - 1e-9 <= w <= 60 + 1e-9 and 20 - 1e-9 <= h <= 60 + 1e-9
        assert max(w, h) / min(w, h) <= 1.3 + 1e-9
        assert -1e-9 <= slope <= 25 + 1e-9
        assert abs(centroid[0]) <= 2.0 + 1e-9 and abs(centroid[2]) < 1e-9  # midline, z = 0
        # The plate is a rigid rectangle: square corners, flat.
        rt, lt, rb = xyz(s, "ref_r_top"), xyz(s, "ref_l_top"), xyz(s, "ref_r_bottom")
        assert abs(np.dot(lt - rt, rb - rt)) < 1e-9
        # What the subject says about itself is what its geometry shows.
        info = s.to_dict()
        assert_allclose(
            [info["reference_size_x_mm"], info["reference_size_y_mm"], info["reference_slope_deg"]],
            [w, h, slope],
            atol=1e-9,
        )
        for name, d in info["sections"].items():
            for key in ("width", "height", "gap"):
                if key in d:
                    assert 0.8 <= d[key] <= 1.2, (name, key)
        for side in ("left", "right"):
            assert 0.97 <= info["asymmetry"][side]["width"] <= 1.03
            assert abs(info["asymmetry"][side]["dy_mm"]) <= 1.5


def test_the_ranges_are_used_not_just_respected(subjects):
    scale = np.array([s.scale for s in subjects])
    sides = np.array([plate(s)[:2] for s in subjects])
    slope = np.array([plate(s)[2] for s in subjects])
    assert scale.min() < 0.88 and scale.max() > 1.12
    # Uniform in scale: each third of the range holds about a third of the subjects.
    thirds = np.histogram(scale, bins=3, range=(0.85, 1.15))[0]
    assert thirds.min() > N_DRAWS / 3 * 0.6
    assert sides.min() < 23 and sides.max() > 57
    assert (np.max(sides, 1) / np.min(sides, 1)).max() > 1.25
    assert slope.min() < 2 and slope.max() > 23


def test_face_depth_follows_the_face_scale(subjects):
    z0 = dict(zip(LAYOUT.names, LAYOUT.xyz_mm[:, 2], strict=True))
    for s in subjects:
        for name in ("nose_tip", "cheek_l", "lip_upper_mid", "brow_r_outer", "chin_l"):
            # Scaled with the face, plus at most 1.5 mm of placement error in depth.
            assert abs(xyz(s, name)[2] - s.scale * z0[name]) <= 1.5 + 1e-9, name
        assert 12 <= xyz(s, "nose_tip")[2] <= 25


def test_soft_markers_keep_near_the_average_face_shape(subjects):
    """Each soft marker sits where its section's scale, proportions and gap put it, ±4 mm
    placement, ±3 % and ±1.5 mm asymmetry: checked against the layout, section by section."""
    sec, x0 = LAYOUT.section_index, LAYOUT.xyz_mm
    for s in subjects:
        info = s.to_dict()["sections"]
        for k, name in enumerate(LAYOUT.sections[1:], start=1):
            idx = sec == k
            width0 = np.ptp(x0[idx, 0])
            width = np.ptp(s.neutral_mm[idx, 0])
            expect = s.scale * info[name]["width"] * width0
            assert abs(width - expect) <= 8 + 0.03 * expect + 1e-9, name


def test_every_draw_keeps_the_layout_rule_in_the_head_on_view(subjects):
    sec, x0 = LAYOUT.section_index, LAYOUT.xyz_mm[:, 0]
    for s in subjects:
        v = head_on_mm(s.neutral_mm)
        for k in range(len(LAYOUT.sections) - 1):
            lowest = v[sec == k, 1].min()
            highest_next = v[sec == k + 1, 1].max()
            assert lowest - highest_next >= 3.0 - 1e-9, (s.number, LAYOUT.sections[k])
            idx = np.flatnonzero(sec == k + 1)
            apart = x0[idx][:, None] < x0[idx][None, :] - 1.0
            left_of = v[idx, 0][:, None] < v[idx, 0][None, :]
            assert left_of[apart].all(), (s.number, LAYOUT.sections[k + 1])
        d = np.linalg.norm(v[:, None] - v[None], axis=-1) + np.eye(len(v)) * 1e9
        assert d.min() >= 2.5 * 4.0 - 1e-9, s.number
        # All of the face in the 640x480 frame (800 px focal length, centre at 319.5, 239.5).
        px = v * 800.0 / DISTANCE_MM
        assert (np.abs(px[:, 0]) < 319.5 - 2).all() and (np.abs(px[:, 1]) < 239.5 - 2).all()


def test_plate_normals_tilt_up_with_the_slope(subjects):
    ref = LAYOUT.rigid
    n0 = LAYOUT.normals[ref]
    for s in subjects[:50]:
        slope = np.radians(plate(s)[2])
        n = s.normals[ref]
        assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-12)
        # The layout's normal turned up by the slope: the angle above the z axis grows by it.
        tilt0 = np.arctan2(n0[:, 1], n0[:, 2])
        assert_allclose(np.arctan2(n[:, 1], n[:, 2]), tilt0 + slope, atol=1e-9)
        assert_allclose(n[:, 0], 0.0, atol=1e-12)
        # Perpendicular to the plate's x edge; non-rigid normals are the layout's.
        edge = xyz(s, "ref_l_top") - xyz(s, "ref_r_top")
        assert_allclose(n @ edge, 0.0, atol=1e-9)
        assert_allclose(s.normals[~ref], LAYOUT.normals[~ref], atol=1e-12)


def test_same_number_same_subject_other_number_other_subject():
    a, b, c = draw_subject(LAYOUT, 17), draw_subject(LAYOUT, 17), draw_subject(LAYOUT, 18)
    assert np.array_equal(a.neutral_mm, b.neutral_mm) and a.to_dict() == b.to_dict()
    assert np.abs(a.neutral_mm - c.neutral_mm).max() > 1.0


def test_subject_17_is_the_same_whatever_the_take_seed_and_scenario():
    one = SynthTake("speech", SynthParams(seconds=2.0, seed=1, subject="17"))
    two = SynthTake("turn30", SynthParams(seconds=2.0, seed=99, subject="17"))
    assert np.array_equal(one.face.neutral_mm, two.face.neutral_mm)
    assert np.array_equal(one.face.neutral_mm, draw_subject(LAYOUT, 17).neutral_mm)
    assert one.truth().meta["subject"] == two.truth().meta["subject"]
    # Only the face is shared: the motion is each take's own.
    t = np.array([3.0])
    assert not np.allclose(one.motion.pose(t)[0], two.motion.pose(t)[0])


def test_subject_seed_is_the_population_subject_of_the_seed():
    from_seed = SynthTake("still", SynthParams(seconds=2.0, seed=5, subject="seed"))
    numbered = SynthTake("still", SynthParams(seconds=2.0, seed=8, subject="5"))
    assert np.array_equal(from_seed.face.neutral_mm, numbered.face.neutral_mm)
    other = SynthTake("still", SynthParams(seconds=2.0, seed=6, subject="seed"))
    assert not np.allclose(other.face.neutral_mm, from_seed.face.neutral_mm)


def test_default_subject_is_the_average_face_as_before():
    take = SynthTake("still", SynthParams(seconds=2.0, seed=1234))
    assert take.params.subject == "default"
    face = take.face
    ref = LAYOUT.rigid
    # The plate exact, the rest the layout's face scaled 0.95-1.05 about it with ~0.8 mm noise.
    assert np.array_equal(face.neutral_mm[ref], LAYOUT.xyz_mm[ref])
    c = LAYOUT.xyz_mm[ref].mean(axis=0)
    noise = face.neutral_mm[~ref] - (c + (LAYOUT.xyz_mm[~ref] - c) * face.scale)
    assert 0.95 <= face.scale <= 1.05 and np.abs(noise).max() < 4 * 0.8
    assert_allclose(face.normals, LAYOUT.normals)
    info = take.truth().meta["subject"]
    assert (info["kind"], info["id"], info["reference_size_x_mm"]) == ("default", None, 30.0)
    assert face.fapu.mns0_mm == pytest.approx(17.0 * face.scale)


def test_expressions_scale_with_the_face():
    for n in (3, 11):
        face = Face.from_subject(LAYOUT, draw_subject(LAYOUT, n))
        one = {a: np.ones(1) for a in ("brow_l",)}
        up = face.positions(one)[0] - face.neutral_mm
        # Inner brow up 12 mm at weight 1 on the average face (facecap.synth.face).
        assert up[LAYOUT.index("brow_l_inner"), 1] == pytest.approx(12.0 * face.scale)
        wide = face.positions({"smile": np.ones(1)})[0] - face.neutral_mm
        assert wide[LAYOUT.index("lip_corner_l"), 0] == pytest.approx(15.0 * face.scale)


def test_truth_carries_the_subjects_geometry_and_fapu():
    g = SynthTake("still", SynthParams(seconds=2.0, seed=3, subject="42")).truth()
    s = g.meta["subject"]
    json.dumps(g.meta)  # JSON-ready
    assert (s["kind"], s["id"]) == ("population", 42)
    names = g.meta["marker_names"]
    p = dict(zip(names, g.neutral_mm, strict=True))
    assert s["reference_size_x_mm"] == pytest.approx(
        np.linalg.norm(p["ref_l_top"] - p["ref_r_top"])
    )
    assert s["reference_size_y_mm"] == pytest.approx(
        np.linalg.norm(p["ref_l_top"] - p["ref_l_bottom"])
    )
    up = p["ref_l_top"] - p["ref_l_bottom"]
    assert s["reference_slope_deg"] == pytest.approx(np.degrees(np.arctan2(-up[2], up[1])))
    fapu = g.meta["fapu_mm"]
    mouth_mid_y = (p["lip_upper_mid"][1] + p["lip_lower_mid"][1]) / 2
    # MNS0 from the nose's bottom, 10.5 mm (times the scale) below the tip on the average face.
    assert fapu["mns0_mm"] == pytest.approx(p["nose_tip"][1] - mouth_mid_y - 10.5 * s["scale"])
    assert fapu["mw0_mm"] == pytest.approx(p["lip_corner_l"][0] - p["lip_corner_r"][0])
    assert fapu["es0_mm"] == pytest.approx(64.0 * s["scale"])
    assert fapu["ens0_mm"] == pytest.approx(45.0 * s["scale"])
    # The neutral start shows every marker of this face too.
    t = (g.time_ns - g.time_ns[0]) / 1e9
    assert g.visible[t < NEUTRAL_S].all()


def test_subject_layout_is_the_true_geometry_and_round_trips():
    take = SynthTake("still", SynthParams(seconds=2.0, seed=3, subject="9"))
    sub = take.subject_layout()
    assert sub.names == LAYOUT.names and sub.sections == LAYOUT.sections
    assert [(m.fp, m.rigid, m.jaw, m.follows_jaw, m.section) for m in sub.markers] == [
        (m.fp, m.rigid, m.jaw, m.follows_jaw, m.section) for m in LAYOUT.markers
    ]
    assert np.array_equal(sub.xyz_mm, take.truth().neutral_mm)
    w, h, _, _ = plate(draw_subject(LAYOUT, 9))
    assert sub.reference_size_mm == pytest.approx((w + h) / 2)
    assert sub.derived_points == LAYOUT.derived_points
    text = layout_toml(sub, {"fapu_mm": take.face.fapu.to_dict()})
    data = tomllib.loads(text)
    assert parse_layout(data, "subject") == sub
    assert data["fapu_mm"]["mw0_mm"] == take.face.fapu.mw0_mm


def test_population_ranges_are_checked_by_name():
    with pytest.raises(ParameterError, match=r"population plate_aspect_max = 0\.5"):
        replace(POPULATION, plate_aspect_max=0.5)


@pytest.mark.parametrize("bad", ["abc", "-3", "1.5", "", " 7", "٣", 17])
def test_bad_subject_is_refused_by_name(bad):
    with pytest.raises(ParameterError, match="synth option subject"):
        SynthParams(subject=bad)


def test_a_layout_without_a_plate_first_cannot_draw_and_an_impossible_rule_gives_up():
    flat = replace(LAYOUT, markers=tuple(replace(m, rigid=False) for m in LAYOUT.markers))
    with pytest.raises(LayoutError, match="rigid"):
        draw_subject(flat, 1)
    with pytest.raises(ParameterError, match="20 draws"):
        draw_subject(LAYOUT, 1, replace(POPULATION, min_spacing_mm=200.0, max_draws=20))


def test_population_take_session_says_which_subject(tmp_path):
    r = synthesize("still", tmp_path / "p.mcap", SynthParams(seconds=1.0, seed=2, subject="17"))
    with open_session(r.session_path) as s:
        meta = s.meta
    assert "population subject 17" in meta.subject
    assert meta.extra["synth.subject"] == "17"


def test_cli_synth_draws_from_the_seed_unless_told(tmp_path):
    runner = CliRunner()
    base = ["synth", "still", "--seconds", "1", "--seed", "4", "--audio-channels", "0"]
    r = runner.invoke(main, [*base, "-o", str(tmp_path / "a.mcap")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(main, [*base, "-o", str(tmp_path / "b.mcap"), "--subject", "default"])
    assert r.exit_code == 0, r.output
    with open_session(tmp_path / "a.mcap") as a, open_session(tmp_path / "b.mcap") as b:
        assert a.meta.extra["synth.subject"] == "4" and "population subject 4" in a.meta.subject
        assert b.meta.extra["synth.subject"] == "default"
    r = runner.invoke(main, [*base, "-o", str(tmp_path / "c.mcap"), "--subject", "tall"])
    assert r.exit_code == 2 and "--subject" in r.output
