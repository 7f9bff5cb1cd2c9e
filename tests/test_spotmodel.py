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
