"""The second reflection's pull on marker centres: fitted on the neutral frame, taken off."""

import numpy as np
import pytest

from facecap.layout import load_layout
from facecap.process.detect import DetectParams, find_markers, nearest_others, refine
from facecap.process.identify import identify
from facecap.process.spotmodel import bias_at, centre_bias
from facecap.session import open_session
from facecap.synth import GroundTruth, SynthParams, synthesize

LAYOUT = load_layout(None)


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """A still face with the rig's reflection (gain 0.3, extra blur 0.6 px, 1.1× the radius)
    stored with the default pixel floor (40)."""
    path = tmp_path_factory.mktemp("spot") / "still.mcap"
    r = synthesize("still", path, SynthParams(seconds=2.0))
    with open_session(r.session_path) as session:
        frames = [f.image for f in session.frames()]
    return frames, GroundTruth.load(r.truth_path)


def _measured(frames, truth, p, table=None):
    """refine's centres at the truth, as tracking measures them (own reflection masked), less
    the bias `table` when given."""
    errors = []
    for k, image in enumerate(frames):
        t = truth.image_xy_px[k]
        others = nearest_others(np.vstack([t, t + np.array([0.0, 9.0])]), 3)[: len(t)]
        xy = refine(
            image,
            t + 0.2,
            half=p.window_half_px,
            peak_fraction=p.peak_fraction,
            others=others,
            iterations=1,
        )[0]
        errors.append(xy - t - (0.0 if table is None else bias_at(table, xy)))
    return np.stack(errors)


def test_the_reflection_is_fitted_and_its_pull_taken_off(still):
    frames, truth = still
    p = DetectParams()
    det = find_markers(frames[0], p)
    xy = det.xy[identify(det.xy, LAYOUT).index]
    bias, refl, _ = centre_bias(
        frames[0],
        xy,
        (0.0, 9.0),
        floor=40.0,
        half=p.window_half_px,
        peak_fraction=p.peak_fraction,
        anchors=np.flatnonzero(LAYOUT.rigid),
    )
    assert refl is not None
    assert refl.gain == pytest.approx(0.3, abs=0.05)
    assert refl.extra_blur_px == pytest.approx(0.6, abs=0.2)
    assert refl.radius_ratio == pytest.approx(1.1, abs=0.1)
    raw = _measured(frames, truth, p)
    # The pull is downward, toward the reflection, a few hundredths of a pixel ...
    assert raw[..., 1].mean() > 0.015
    assert 0.01 < np.median(bias[..., 1]) < 0.05
    # ... and taken off at each marker's sub-pixel phase, what is left is noise: each marker's
    # mean error over the frames (its bias: the face is still) is gone too.
    corrected = _measured(frames, truth, p, bias)
    assert abs(corrected[..., 1].mean()) < 0.006

    def bias_rms(e):
        return float(np.sqrt((e.mean(axis=0) ** 2).sum(axis=1).mean()))

    assert bias_rms(corrected) < 0.4 * bias_rms(raw)
    # One bias per marker (the phases' mean) leaves the pull toward the pixel centre.
    flat = np.broadcast_to(bias.mean(axis=(2, 3), keepdims=True), bias.shape)
    assert bias_rms(_measured(frames, truth, p, flat)) > 1.5 * bias_rms(corrected)
    assert np.sqrt((corrected**2).sum(axis=-1).mean()) < 0.022


def test_without_a_reflection_nothing_is_taken_off(still):
    frames, _ = still
    bias, refl, _ = centre_bias(
        frames[0],
        np.array([[100.0, 100.0]]),
        None,
        floor=40.0,
        half=5,
        peak_fraction=0.35,
        anchors=np.arange(1),
    )
    assert refl is None
    assert not bias.any()


def _spots_frame(xy, radius, sigma, peak, floor=40):
    """A noise-free 8-bit frame of markers at `xy` (n, 2) with the rig's reflection 9 px below
    (gain 0.3, extra blur 0.6 px, 1.1× the radius), cut at the pixel `floor`."""
    from facecap.synth.render import Spots, add_spots

    n = len(xy)
    signal = np.zeros((120, 200), np.float32)
    add_spots(signal, Spots(xy[:, None], np.full(n, radius), np.full(n, sigma), np.full(n, peak)))
    below = xy[:, None] + np.array([0.0, 9.0])
    add_spots(
        signal,
        Spots(below, np.full(n, 1.1 * radius), np.full(n, sigma + 0.6), np.full(n, 0.3 * peak)),
    )
    image = np.clip(np.rint(signal), 0, 255).astype(np.uint8)
    image[image < floor] = 0
    return image


def test_a_spot_blurred_since_the_neutral_frame_is_fitted_without_the_pull():
    """A head turned 45° moves markers off the focal plane: blurrier (0.8 → 1.1 px), smaller
    and dimmer than on the neutral frame. The centroid's pull toward the reflection grows with
    the blur, so the bias measured on the neutral frame no longer fits; the spot model fitted
    each frame (`spotkernels.fit_markers`, as tracking does) follows the new shape and has no
    pull."""
    from facecap.process.spotkernels import fit_markers
    from facecap.process.spotmodel import FIT_HALF_PX, SHAPE_RANGE
    from facecap.process.track import FIT_STEPS, OVERLAPPED_FIT_STEPS

    rng = np.random.default_rng(7)
    grid = np.array([[40.0, 40.0], [90.0, 40.0], [140.0, 40.0], [65.0, 80.0]])
    neutral_xy = grid + rng.random((4, 2))
    bias, refl, spots = centre_bias(
        _spots_frame(neutral_xy, 3.48, 0.8, 190.0),
        neutral_xy,
        (0.0, 8.3),  # the rough estimate, off by 0.7 px as the detector's can be
        floor=40.0,
        half=6,
        peak_fraction=(0.35, 0.25),
        anchors=np.arange(4),
    )
    assert refl is not None
    assert refl.offset_px == pytest.approx((0.0, 9.0), abs=0.05)
    shape = spots.copy()
    reflection = np.array([refl.gain, refl.extra_blur_px, refl.radius_ratio])
    centroid_err, fit_err = [], []
    for k in range(8):
        truth = grid + rng.random((4, 2))
        image = _spots_frame(truth, 3.3, 1.1, 140.0)
        others = np.full((4, 3, 2), np.nan)
        others[:, 0] = truth + np.array(refl.offset_px)
        xy = refine(image, truth + 0.1, half=6, peak_fraction=0.25, others=others, iterations=1)[0]
        which = np.ones(4, np.int64)  # isolated spots: the table's second peak fraction
        centroid_err.append(xy - bias_at(bias, xy, which) - truth)
        ok = np.ones(4, dtype=bool)
        held, _ = fit_markers(
            image.ravel(), 200, 120, xy, ok, ok, shape, spots, np.array(refl.offset_px),
            reflection, 40.0, 1.0, FIT_HALF_PX, FIT_STEPS, OVERLAPPED_FIT_STEPS, SHAPE_RANGE,
        )  # fmt: skip
        assert held.all()
        if k >= 2:  # the shape, carried from frame to frame, has caught up
            fit_err.append(xy - truth)
    centroid_err, fit_err = np.array(centroid_err), np.array(fit_err)
    assert centroid_err[..., 1].mean() > 0.01  # pulled down, toward the reflection
    fit_rms = float(np.sqrt((fit_err**2).sum(axis=-1).mean()))
    assert fit_rms < 0.003  # what is left: the 8-bit rounding of the frame
    assert centroid_err[..., 1].mean() > 4 * fit_rms
    assert shape[:, 1] == pytest.approx(1.1, abs=0.03)  # the fitted blur followed
    assert shape[:, 0] == pytest.approx(3.3, abs=0.05)


def test_a_saturated_spot_takes_the_defocus_the_others_show():
    """A head coming closer than the focus distance defocuses its spots and makes them larger,
    the nearer ones more: here the saturated ones (the near side, facing the camera) grow by
    14 % and blur 0.8 → 1.36 px over 40 frames (1.3 s), the dim ones (turned away) by 5 % and
    0.8 → 1.0 px. A saturated spot's flat top hides its own blur, so its fit holds it; held at the
    neutral frame's, the model's edge is too sharp, and with the reflection below its centre
    is pulled by some hundredths of a pixel. Moved by the blur per change of image scale that
    the unsaturated spots show, times its own (`spotkernels.follow_blur`, as tracking does
    each frame), it fits to the truth within the 8-bit rounding."""
    from facecap.process.spotkernels import MIN_GROWTH_SPREAD, fit_markers, follow_blur
    from facecap.process.spotmodel import FIT_HALF_PX, SHAPE_RANGE
    from facecap.process.track import FIT_STEPS, OVERLAPPED_FIT_STEPS

    def frame(xy, radius, peaks):
        signal = np.zeros((120, 200))
        for c, r, peak in zip(xy, radius, peaks, strict=True):
            sigma = 0.8 + 4.0 * (r / 3.5 - 1.0)  # the defocus, as the spot grows
            signal += _spots_frame(c[None], r, sigma, peak, floor=0)
        image = np.clip(signal, 0, 255).astype(np.uint8)  # the bright ones' flat tops
        image[image < 40] = 0
        return image

    rng = np.random.default_rng(3)
    grid = np.array([[30, 30], [70, 30], [110, 30], [150, 30], [50, 75], [90, 75], [130, 75.0]])
    peaks = np.array([150.0, 160.0, 140.0, 450.0, 500.0, 420.0, 480.0])  # the last 4 saturate
    growth = np.array([0.05] * 3 + [0.14] * 4)
    n = len(grid)
    neutral_xy = grid + rng.random((n, 2))
    _, refl, spots = centre_bias(
        frame(neutral_xy, np.full(n, 3.5), peaks),
        neutral_xy,
        (0.0, 9.0),
        floor=40.0,
        half=6,
        peak_fraction=(0.35, 0.25),
        anchors=np.arange(3),
    )
    assert refl is not None
    reflection = np.array([refl.gain, refl.extra_blur_px, refl.radius_ratio])
    errors = {}
    for follow in (False, True):
        shape = spots.copy()
        err = []
        for k in range(50):
            truth = grid + rng.random((n, 2))
            closer = min(k + 1, 40) / 40
            image = frame(truth, 3.5 * (1.0 + closer * growth), peaks * (1.0 + closer * 0.2))
            xy = truth + rng.normal(0.0, 0.1, (n, 2))  # as the centroid starts it
            ok = np.ones(n, dtype=bool)
            held, fixed = fit_markers(
                image.ravel(), 200, 120, xy, ok, ok, shape, spots, np.array(refl.offset_px),
                reflection, 40.0, 1.0, FIT_HALF_PX, FIT_STEPS, OVERLAPPED_FIT_STEPS, SHAPE_RANGE,
            )  # fmt: skip
            assert held.all()
            assert list(fixed) == [False] * 3 + [True] * 4
            if follow:
                scale = 1.0 + closer * growth  # the image scale (`track.image_scale`)
                moved = follow_blur(shape, spots, held & ~fixed, fixed, scale, SHAPE_RANGE)
                # Only once the free spots' scales have changed enough to measure the defocus.
                assert moved == (closer * growth[0] >= MIN_GROWTH_SPREAD)
            if k >= 45:  # the held blur, followed a share of the way each frame, has caught up
                err.append(xy[3:] - truth[3:])
        errors[follow] = float(np.sqrt((np.array(err) ** 2).sum(axis=-1).mean()))
        if follow:
            assert shape[:3, 1] == pytest.approx(1.0, abs=0.03)  # fitted
            assert shape[3:, 1] == pytest.approx(1.36, abs=0.04)  # followed
    assert errors[False] > 0.03
    assert errors[True] < 0.015
    assert errors[True] < 0.3 * errors[False]


def test_the_reflections_shape_comes_from_every_clear_spot_not_four(tmp_path):
    # Population subject 1028: its four reference markers alone put the reflection's extra
    # blur at 0.87 px (truth 0.6), which moved every fitted centre 0.02 px up; the median over
    # all spots that stand clear of the others' is nearer the truth.
    from facecap.process.tracking import _clear_spots

    r = synthesize(
        "still", tmp_path / "s.mcap", SynthParams(seconds=2.0, seed=8140733, subject="1028")
    )
    with open_session(r.session_path) as session:
        image = next(iter(session.frames())).image
    p = DetectParams()
    det = find_markers(image, p)
    xy = det.xy[identify(det.xy, LAYOUT).index]
    clear = _clear_spots(xy, (0.0, 9.0), p.window_half_px, LAYOUT.rigid)
    assert len(clear) >= 10
    fits = {}
    for name, anchors in (("four", np.flatnonzero(LAYOUT.rigid)), ("clear", clear)):
        _, refl, _ = centre_bias(
            image,
            xy,
            (0.0, 9.0),
            floor=40.0,
            half=p.window_half_px,
            peak_fraction=p.peak_fraction,
            anchors=anchors,
        )
        assert refl is not None
        fits[name] = refl
    truth = {"gain": 0.3, "extra_blur_px": 0.6, "radius_ratio": 1.1}
    off = {n: sum(abs(getattr(f, k) - v) / v for k, v in truth.items()) for n, f in fits.items()}
    assert off["clear"] < off["four"]
    assert fits["clear"].extra_blur_px == pytest.approx(0.6, abs=0.2)
    # A crowded face (every spot near another's): the reference markers, as before.
    crowded = LAYOUT.xyz_mm[:, :2] * np.array([0.4, -0.4])  # a face 0.4 px per mm
    assert np.array_equal(
        _clear_spots(crowded, (0.0, 9.0), 5, LAYOUT.rigid), np.flatnonzero(LAYOUT.rigid)
    )


def test_a_spot_fit_does_not_hold_on_skin_without_a_spot():
    """A marker followed onto a hand's skin (its spot hidden): the model fitted there comes out
    as a spot hardly brighter than the skin, and such a fit has no centre: it does not hold,
    and the marker keeps its last fitted spot (a spot of no amplitude carried on makes every
    later fit of the marker fail)."""
    from facecap.process.spotkernels import fit_markers
    from facecap.process.spotmodel import FIT_HALF_PX, SHAPE_RANGE
    from facecap.process.track import FIT_STEPS, OVERLAPPED_FIT_STEPS

    rng = np.random.default_rng(11)
    grid = np.array([[40.0, 40.0], [90.0, 40.0], [140.0, 40.0], [65.0, 80.0]])
    spots = np.tile([3.4, 0.8, 190.0, 0.0], (4, 1))
    held_on_skin = 0
    for _ in range(12):
        truth = grid + rng.random((4, 2))
        image = _spots_frame(truth[:3], 3.4, 0.8, 190.0).astype(np.float64)
        # The hand over the fourth marker: skin above the pixel floor, with the sensor's noise.
        image[60:100, 45:85] = 55.0 + rng.normal(0.0, 2.0, (40, 40))
        image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
        xy = truth + rng.normal(0.0, 0.3, (4, 2))
        shape = spots.copy()
        ok = np.ones(4, dtype=bool)
        held, _ = fit_markers(
            image.ravel(), 200, 120, xy, ok, ok, shape, spots, np.array([np.nan, np.nan]),
            np.zeros(3), 40.0, 1.0, FIT_HALF_PX, FIT_STEPS, OVERLAPPED_FIT_STEPS, SHAPE_RANGE,
        )  # fmt: skip
        assert held[:3].all()  # the spots themselves
        held_on_skin += int(held[3])
        if not held[3]:
            assert shape[3] == pytest.approx(spots[3])
    assert held_on_skin == 0


def test_a_fit_that_fails_starts_again_from_the_neutral_spot():
    """A spot fitted once with a neighbour's light taken in (a plateau for background, a third
    of the amplitude) is a start no later fit recovers from; a fit that fails starts the next
    one from the marker's neutral spot, and the marker is fitted again one frame later."""
    from facecap.process.spotkernels import fit_markers
    from facecap.process.spotmodel import FIT_HALF_PX, SHAPE_RANGE
    from facecap.process.track import FIT_STEPS, OVERLAPPED_FIT_STEPS

    rng = np.random.default_rng(3)
    grid = np.array([[40.0, 40.0], [90.0, 40.0], [140.0, 40.0], [65.0, 80.0]])
    truth = grid + rng.random((4, 2))
    image = _spots_frame(truth, 3.5, 0.9, 195.0)
    spots = np.tile([3.5, 0.9, 195.0, 0.0], (4, 1))
    shape = spots.copy()
    shape[3] = [3.33, 1.17, 72.4, 78.3]
    held_each = []
    for _ in range(2):
        xy = truth + 0.2
        ok = np.ones(4, dtype=bool)
        held, _ = fit_markers(
            image.ravel(), 200, 120, xy, ok, ok, shape, spots, np.array([np.nan, np.nan]),
            np.zeros(3), 40.0, 1.0, FIT_HALF_PX, FIT_STEPS, OVERLAPPED_FIT_STEPS, SHAPE_RANGE,
        )  # fmt: skip
        held_each.append(held.copy())
    assert not held_each[0][3]
    assert held_each[1].all()
    assert np.hypot(*(xy[3] - truth[3])) < 0.1
    assert shape[3, 2] == pytest.approx(195.0, rel=0.1)
