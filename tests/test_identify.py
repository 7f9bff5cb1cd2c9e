"""Identification against the layout template: sort guess, tilted heads, missing, extra points."""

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
