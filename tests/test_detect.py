"""Marker detection: the original 32×32 binary-array checks and sub-pixel accuracy on synthetic
frames with known positions."""

from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facecap.errors import ParameterError
from facecap.process.detect import (
    DetectParams,
    Method,
    estimate_reflection_offset,
    find_markers,
    find_markers_seed,
    refine,
)
from facecap.synth import SynthParams, SynthTake
from facecap.synth.render import Optics

SEED = DetectParams(method=Method.SEED, min_size=3, min_new_density=1.0, min_density=0.6)


def block(a, x0, y0, size):
    a[y0 : y0 + size, x0 : x0 + size] = True


def test_seed_finds_the_centre_of_a_block_of_ones():
    a = np.zeros((32, 32), dtype=bool)
    block(a, 10, 12, 5)  # pixels 10..14 × 12..16: centre (12, 14)
    pts = find_markers_seed(a, SEED)
    assert_allclose(pts, [[12.0, 14.0]], atol=1e-9)


def test_seed_finds_a_second_separate_block():
    a = np.zeros((32, 32), dtype=bool)
    block(a, 3, 3, 4)
    block(a, 20, 22, 6)
    pts = find_markers_seed(a, SEED)
    assert_allclose(sorted(map(tuple, pts)), [(4.5, 4.5), (22.5, 24.5)], atol=1e-9)


def test_seed_skips_a_block_inside_a_found_points_claimed_square():
    # InPoint(): a candidate within the found point's size + 2·MIN_SIZE square is a conflict.
    a = np.zeros((32, 32), dtype=bool)
    block(a, 10, 10, 5)
    block(a, 16, 10, 3)  # 2 px right of the first block: inside its claimed square
    pts = find_markers_seed(a, SEED)
    assert len(pts) == 1
    assert abs(pts[0, 1] - 12.0) < 1.0


def test_seed_ignores_scattered_noise_ones():
    rng = np.random.default_rng(1234)
    a = np.zeros((32, 32), dtype=bool)
    block(a, 14, 8, 5)
    noise = rng.integers(0, 32, size=(25, 2))
    far = np.hypot(noise[:, 0] - 16, noise[:, 1] - 10) > 6
    a[noise[far, 1], noise[far, 0]] = True
    pts = find_markers_seed(a, SEED)
    assert_allclose(pts, [[16.0, 10.0]], atol=0.3)


def test_seed_on_an_empty_frame_finds_nothing():
    pts = find_markers_seed(np.zeros((32, 32), dtype=bool), SEED)
    assert pts.shape == (0, 2)


def spot_image(centres, radius=3.5, sigma=0.9, peak=200.0, shape=(64, 96)):
    from facecap.synth.render import Spots, add_spots

    img = np.zeros(shape, dtype=np.float32)
    c = np.asarray(centres, dtype=float)[:, None, :]
    n = len(c)
    add_spots(img, Spots(c, np.full(n, radius), np.full(n, sigma), np.full(n, peak)))
    return img


def test_refine_recovers_sub_pixel_centres_without_noise():
    rng = np.random.default_rng(1234)
    true = np.column_stack([rng.uniform(20, 76, 20), rng.uniform(20, 44, 20)])
    errs = []
    for c in true:
        img = spot_image([c])
        xy, peak, _ = refine(img, c[None] + rng.uniform(-1.5, 1.5, (1, 2)))
        errs.append(xy[0] - c)
        assert peak[0] == pytest.approx(200.0, rel=0.05)
    assert np.sqrt(np.mean(np.square(errs))) < 0.02


def test_refine_is_not_pulled_by_a_close_neighbour():
    a, b = np.array([40.3, 30.6]), np.array([51.1, 30.2])  # 11 px apart
    img = spot_image([a, b])
    from facecap.process.detect import nearest_others

    pts = np.array([a, b]) + 0.7
    xy, _, _ = refine(img, pts, others=nearest_others(pts))
    assert_allclose(xy, [a, b], atol=0.05)


def test_overlapping_spots_are_measured_with_the_others_model_subtracted():
    # Two spots 6 px apart (a turned face's lip corner and its neighbour): their skirts
    # overlap. Cutting the window at the bisector pulls both centres apart; subtracting the
    # other's model (its disc: radius, blur, amplitude) does not.
    rng = np.random.default_rng(7)
    cut, model = [], []
    for _ in range(20):
        a = np.array([40.0, 30.0]) + rng.uniform(0, 1, 2)
        b = a + np.array([6.0, rng.uniform(-1.0, 1.0)])
        img = spot_image([a, b]) + spot_image([b], peak=-80.0)  # b dimmer: peak 120
        pts = np.array([a, b])
        others = pts[::-1, None, :]
        models = np.array([[[3.5, 0.9, 120.0]], [[3.5, 0.9, 200.0]]])
        cut.append(refine(img, pts, others=others, iterations=1)[0] - pts)
        model.append(refine(img, pts, others=others, models=models, iterations=1)[0] - pts)
    rms_cut = np.sqrt(np.mean(np.square(cut)))
    rms_model = np.sqrt(np.mean(np.square(model)))
    assert rms_cut > 0.05
    assert rms_model < 0.02
    assert rms_model < 0.25 * rms_cut


def test_default_finder_rejects_the_second_reflection_glints_and_specks():
    optics = replace(Optics(), glints=True)
    take = SynthTake("still", SynthParams(seconds=2.0, seed=1234, optics=optics))
    g = take.truth()
    img = take.render(float(take.frame_times_s[5]), 5)
    # Noise specks: single bright pixels far from the face.
    img = img.copy()
    img[10, 10] = img[470, 600] = img[20, 620] = 255
    det = find_markers(img, DetectParams(threshold=50.0))  # low enough to see reflections
    truth = g.image_xy_px[5]
    d = np.hypot(*(det.xy[:, None] - truth[None]).transpose(2, 0, 1))
    assert len(det) == len(truth)  # every marker once, nothing else
    assert np.all(d.min(axis=1) < 0.15)
    assert len(det.rejected_xy) >= 3


def test_reflection_offset_is_measured_from_the_frame():
    take = SynthTake("still", SynthParams(seconds=2.0, seed=1234))
    g = take.truth()
    img = take.render(0.0, 0)
    dx, dy = estimate_reflection_offset(img, g.image_xy_px[0])
    assert abs(dx) < 0.3 and abs(dy - 9.0) < 0.6  # the synthetic rig's: 9 px straight down
    quiet = SynthTake(
        "still", SynthParams(seconds=2.0, seed=1234, optics=replace(Optics(), reflection=False))
    )
    assert estimate_reflection_offset(quiet.render(0.0, 0), g.image_xy_px[0]) is None


@pytest.mark.parametrize("bits", [8, 16])
def test_default_finder_on_synthetic_frames_is_sub_pixel(bits):
    take = SynthTake("speech", SynthParams(seconds=3.0, seed=7, bits=bits))
    g = take.truth()
    errs = []
    for k in (0, 40, 80):
        det = find_markers(take.render(float(take.frame_times_s[k]), k))
        truth = g.image_xy_px[k]
        d = np.hypot(*(det.xy[:, None] - truth[None]).transpose(2, 0, 1))
        assert len(det) == 23
        errs.append(d.min(axis=1))
    assert np.sqrt(np.mean(np.square(errs))) < 0.06


def test_bad_detect_parameters_name_the_key():
    with pytest.raises(ParameterError, match=r"detect\.threshold"):
        DetectParams(threshold=0)
    with pytest.raises(ParameterError, match=r"detect\.min_density"):
        DetectParams(min_density=0.9, min_new_density=0.8)
