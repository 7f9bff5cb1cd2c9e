"""Identification against the layout template: sort guess, tilted heads, missing, extra points."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from facecap.layout import load_layout
from facecap.process.detect import find_markers
from facecap.process.identify import describe_mismatch, identify, sort_guess, template_xy
from facecap.synth import SynthParams, SynthTake
from facecap.synth.scenarios import Motion

LAYOUT = load_layout()


def neutral_points(seed=1234, roll_deg=0.0):
    take = SynthTake("still", SynthParams(seconds=2.0, seed=seed))
    if roll_deg:
        take.motion = Motion(roll=lambda t: np.full_like(np.asarray(t, float), roll_deg))
    g = take.truth()
    det = find_markers(take.render(0.0, 0))
    return det.xy, g.image_xy_px[0]


def assert_correct(ident, pts, truth):
    assert ident.complete
    assert np.all(np.hypot(*(pts[ident.index] - truth).T) < 0.5)


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_head_on_neutral_frame_is_identified(seed):
    pts, truth = neutral_points(seed)
    assert_correct(identify(pts, LAYOUT), pts, truth)


@pytest.mark.parametrize("roll", [-20.0, -10.0, 10.0, 20.0])
def test_head_tilted_up_to_20_degrees_at_the_start(roll):
    pts, truth = neutral_points(7, roll)
    assert_correct(identify(pts, LAYOUT), pts, truth)


def test_the_original_sort_confuses_square_corners_and_lip_midpoints():
    pts, truth = neutral_points(1)
    s = sort_guess(pts, LAYOUT)
    wrong = {LAYOUT.names[i] for i in np.flatnonzero(np.hypot(*(pts[s] - truth).T) > 1)}
    assert {"lip_upper_mid", "lip_lower_mid"} <= wrong
    assert len({n for n in wrong if n.startswith("ref_")}) >= 2
    # ... which the template match gets right from the same points.
    assert_correct(identify(pts, LAYOUT), pts, truth)


def test_extra_blobs_are_left_unexplained_and_missing_markers_reported():
    pts, truth = neutral_points(3)
    rng = np.random.default_rng(1234)
    extra = np.array([[40.0, 40.0], [600.0, 30.0], [620.0, 460.0]])
    drop = LAYOUT.index("lip_lower_mid")
    keep = np.ones(len(pts), bool)
    j = int(np.argmin(np.hypot(*(pts - truth[drop]).T)))
    keep[j] = False
    mixed = np.vstack([pts[keep], extra])
    order = rng.permutation(len(mixed))
    ident = identify(mixed[order], LAYOUT)
    assert not ident.complete and ident.index[drop] == -1 and ident.found == 22
    found = mixed[order][ident.index[ident.index >= 0]]
    assert np.all(np.hypot(*(found - truth[ident.index >= 0]).T) < 0.5)
    text = describe_mismatch(ident, LAYOUT, len(mixed))
    assert "lip 7/8" in text and "reference 4/4" in text and "3 point(s) unexplained" in text


def test_template_is_the_layout_seen_head_on():
    t = template_xy(LAYOUT)
    top = t[LAYOUT.index("ref_l_top")]
    chin = t[LAYOUT.index("chin_l")]
    assert top[1] < chin[1]  # image y grows downward
    assert t[LAYOUT.index("lip_corner_l"), 0] > t[LAYOUT.index("lip_corner_r"), 0]


# --- faces facecap did not design on: each variation the layout's rule allows -------------------

from facecap.layout import parse_layout  # noqa: E402
from facecap.process.identify import identify_by_sort  # noqa: E402
from facecap.synth.face import Face  # noqa: E402
from facecap.synth.subject import Population, draw_subject  # noqa: E402


def stranger(pop=None, n=0, layout=None, distance_mm=460.0, **pose):
    """A neutral frame of a face drawn from `pop` (or wearing `layout`'s geometry): the found
    points, their areas and where each marker truly is."""
    take = SynthTake(
        "still", SynthParams(seconds=2.0, seed=n, distance_mm=distance_mm), layout=layout
    )
    if pop is not None:
        take.face = Face.from_subject(LAYOUT, draw_subject(LAYOUT, n, pop))
    if pose:
        take.motion = Motion(
            **{
                k: (lambda c: lambda t: np.full_like(np.asarray(t, float), c))(v)
                for k, v in pose.items()
            }
        )
    det = find_markers(take.render(0.0, 0))
    return det, take.truth().image_xy_px[0]


VARIATIONS = {
    "face 20 % smaller": Population(scale=(0.8, 0.8)),
    "face 20 % larger": Population(scale=(1.2, 1.2)),
    "sections ±30 %": Population(proportion=0.3, gap=0.3),
    "20 mm plate": Population(plate_side_mm=(20.0, 20.0)),
    "30 × 50 mm plate": Population(plate_side_mm=(30.0, 50.0), plate_aspect_max=1.7),
    "plate sloping 25°": Population(plate_slope_deg=(25.0, 25.0)),
    "markers ±5 mm": Population(placement_mm=5.0),
}


@pytest.mark.parametrize("what", list(VARIATIONS))
@pytest.mark.parametrize("n", [0, 1])
def test_a_stranger_face_is_identified_by_the_rule(what, n):
    det, truth = stranger(VARIATIONS[what], n)
    assert_correct(identify(det.xy, LAYOUT, area_px=det.area_px), det.xy, truth)


@pytest.mark.parametrize("pose", [{"roll": 20.0}, {"roll": -20.0}, {"yaw": 20.0}, {"yaw": -20.0}])
def test_a_stranger_tilted_or_turned_20_degrees_at_the_neutral_frame(pose):
    det, truth = stranger(Population(), 3, **pose)
    assert_correct(identify(det.xy, LAYOUT, area_px=det.area_px), det.xy, truth)


def test_a_130_mm_reference_square():
    # The original design's 5-inch square: far wider than the brows, its corners far from the
    # rest of the face. Its lower edge stays 15 mm above the brows.
    text = (Path(__file__).parents[1] / "facecap/layouts/default.toml").read_text()
    data = tomllib.loads(text)
    for m in data["markers"]:
        if m.get("rigid"):
            x, y, z = m["xyz_mm"]
            m["xyz_mm"] = [65.0 * np.sign(x), 50.0 + (130.0 if y > 60 else 0.0), z]
    big = parse_layout(data, "130 mm square")
    det, truth = stranger(layout=big, distance_mm=800.0)
    assert_correct(identify(det.xy, LAYOUT, area_px=det.area_px), det.xy, truth)


@pytest.mark.parametrize("strays", [1, 2, 3])
def test_a_stranger_with_stray_blobs(strays):
    det, truth = stranger(Population(), 4)
    rng = np.random.default_rng(strays)
    # Where glints fall: beside the eyes, between brows and cheeks (corneal glints big enough
    # to pass the detector, still smaller than a marker), and a marker-sized blob off the face.
    lo, hi = truth.min(axis=0), truth.max(axis=0)
    mid_y = 0.5 * (truth[LAYOUT.index("brow_l_inner"), 1] + truth[LAYOUT.index("cheek_l"), 1])
    spots = np.array(
        [
            [truth[LAYOUT.index("brow_l_middle"), 0], mid_y],
            [truth[LAYOUT.index("brow_r_middle"), 0], mid_y],
            [hi[0] + 40.0, rng.uniform(lo[1], hi[1])],
        ]
    )[:strays]
    areas = np.array([8.0, 8.0, np.median(det.area_px)])[:strays]
    pts = np.vstack([det.xy, spots])
    area = np.concatenate([det.area_px, areas])
    order = rng.permutation(len(pts))
    ident = identify(pts[order], LAYOUT, area_px=area[order])
    assert_correct(ident, pts[order], truth)


def test_a_marker_like_blob_where_a_marker_could_be_is_said_not_guessed():
    # A blob of a marker's size right above a cheek marker, below the eye: either could be the
    # cheek. The frame is not identified, and the message names the marker in doubt.
    det, truth = stranger(Population(), 4)
    cheek = truth[LAYOUT.index("cheek_r")]
    brow = truth[LAYOUT.index("brow_r_middle")]
    pts = np.vstack([det.xy, [[brow[0], 0.5 * (brow[1] + cheek[1])]]])
    area = np.concatenate([det.area_px, [np.median(det.area_px)]])
    ident = identify(pts, LAYOUT, area_px=area)
    assert not ident.complete
    assert "cheek_r" in describe_mismatch(ident, LAYOUT, len(pts))


def test_a_face_that_breaks_the_rule_is_not_identified():
    # Brows raised into the reference square's rows: no order puts each section wholly below
    # the one before, so nothing is identified (rather than a guess).
    det, truth = stranger(Population(), 5)
    pts = det.xy.copy()
    top = truth[LAYOUT.index("ref_l_top"), 1]
    for name in ("brow_l_middle", "brow_r_middle"):
        j = int(np.argmin(np.hypot(*(pts - truth[LAYOUT.index(name)]).T)))
        pts[j, 1] = top + 2.0
    ident = identify(pts, LAYOUT, area_px=det.area_px)
    assert not ident.complete
    assert "wholly below" in describe_mismatch(ident, LAYOUT, len(pts))


def test_seed_method_is_the_original_sort_exactly():
    det, _ = stranger(Population(), 6)
    ident = identify_by_sort(det.xy, LAYOUT)
    assert np.array_equal(ident.index, sort_guess(det.xy, LAYOUT))
    # With a point more than the layout has, the original sort identifies nothing.
    more = identify_by_sort(np.vstack([det.xy, [[5.0, 5.0]]]), LAYOUT)
    assert not more.complete


#: Shipped in the repository (CC BY-SA 4.0: examples/data/animface/LICENSE.md).
ANIMFACE = Path(__file__).resolve().parents[1] / "examples" / "data" / "animface"


@pytest.mark.parametrize("seed", [1, 2])
def test_a_real_persons_marker_geometry_is_identified(seed):
    from facecap.synth.mocap import animface_layout

    real = animface_layout(ANIMFACE / "CheeksMoCap.npz", LAYOUT)
    det, truth = stranger(layout=real, n=seed)
    assert_correct(identify(det.xy, LAYOUT, area_px=det.area_px), det.xy, truth)
