"""The synthetic face: determinism, ground-truth consistency, realism of geometry and motion."""

import itertools
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facecap.errors import ParameterError
from facecap.synth import SCENARIOS, SynthParams, SynthTake
from facecap.synth.render import Optics, rotation_matrix
from facecap.synth.scenarios import NEUTRAL_S

SHORT = SynthParams(seconds=4.0, seed=1234)


@pytest.fixture(scope="module")
def truths():
    return {name: SynthTake(name, SHORT).truth() for name in SCENARIOS}


def test_same_seed_same_frames_other_seed_other_frames():
    a, b = SynthTake("speech", SHORT), SynthTake("speech", SHORT)
    c = SynthTake("speech", replace(SHORT, seed=99))
    for k in (0, 15, 77):
        t = float(a.frame_times_s[k])
        assert np.array_equal(a.render(t, k), b.render(t, k))
    assert np.array_equal(a.frame_times_s, b.frame_times_s)
    k = 80
    assert not np.array_equal(
        a.render(float(a.frame_times_s[k]), k), c.render(float(c.frame_times_s[k]), k)
    )


def test_reprojecting_3d_truth_gives_2d_truth(truths):
    for name, g in truths.items():
        k = g.camera_matrix
        p = g.xyz_cam_mm
        proj = np.stack(
            [k[0, 0] * p[..., 0] / p[..., 2] + k[0, 2], k[1, 1] * p[..., 1] / p[..., 2] + k[1, 2]],
            axis=-1,
        )
        assert_allclose(proj, g.image_xy_px, atol=1e-9, err_msg=name)
        cam = np.einsum("tij,tnj->tni", g.head_R, g.xyz_head_mm) + g.head_t_mm[:, None]
        assert_allclose(cam, g.xyz_cam_mm, atol=1e-9, err_msg=name)
        assert_allclose(g.xyz_head_mm - g.neutral_mm, g.disp_mm, atol=1e-12)


def test_neutral_view_equals_image_while_still_and_neutral(truths):
    for name, g in truths.items():
        t = (g.time_ns - g.time_ns[0]) / 1e9
        still = t < NEUTRAL_S
        assert still.sum() >= 40, name
        assert_allclose(g.neutral_xy_px[still], g.image_xy_px[still], atol=1e-9, err_msg=name)
        assert_allclose(g.disp_mm[still], 0.0, atol=1e-12, err_msg=name)
        assert_allclose(g.head_ypr_deg[still], 0.0, atol=1e-12, err_msg=name)
        assert g.visible[still].all(), name
        assert not np.allclose(g.image_xy_px[~still], g.image_xy_px[0]) or name == "still"


def test_neutral_view_is_head_motion_removed(truths):
    g = truths["turn30"]
    # Rigid markers never move in the neutral view, however the head turns.
    rigid = np.array(g.meta["rigid"])
    fixed = np.broadcast_to(g.neutral_xy_px[:1, rigid], g.neutral_xy_px[:, rigid].shape)
    assert_allclose(g.neutral_xy_px[:, rigid], fixed, atol=1e-9)
    assert np.ptp(g.image_xy_px[:, rigid, 0], axis=0).min() > 40  # while the image moves a lot
    assert np.abs(g.head_ypr_deg[:, 0]).max() == pytest.approx(30.0, abs=0.5)


def test_face_has_real_depth():
    take = SynthTake("still", SHORT)
    names, xyz = take.layout.names, take.face.neutral_mm
    z = dict(zip(names, xyz[:, 2], strict=True))
    ref = np.mean([z[n] for n in names if n.startswith("ref_")])
    assert 15 <= z["nose_tip"] - ref <= 25
    for n in ("cheek_l", "cheek_r", "brow_l_outer", "brow_r_outer"):
        assert -22 <= z[n] - ref <= -9, n
    for n in names:
        if n.startswith("lip_"):
            assert z["cheek_l"] < z[n] < z["nose_tip"], n


def test_sections_lie_below_each_other_in_the_neutral_image(truths):
    g = truths["still"]
    y = g.image_xy_px[0, :, 1]
    sections = g.meta["sections"]
    order = list(dict.fromkeys(sections))
    for upper, lower in itertools.pairwise(order):
        ys_u = [y[i] for i, s in enumerate(sections) if s == upper]
        ys_l = [y[i] for i, s in enumerate(sections) if s == lower]
        assert max(ys_u) < min(ys_l), (upper, lower)


def _disp_range(g, name):
    i = g.meta["marker_names"].index(name)
    return np.ptp(g.disp_mm[:, i], axis=0)


def test_only_the_left_brow_moves_in_brow_left(truths):
    g = truths["brow-left"]
    names = g.meta["marker_names"]
    moving = {n for n in names if np.linalg.norm(_disp_range(g, n)) > 1e-9}
    assert moving == {"brow_l_inner", "brow_l_middle", "brow_l_outer"}
    assert _disp_range(g, "brow_l_inner")[1] == pytest.approx(12.0, abs=3.0)
    moved = [f for f in g.fap_numbers if np.ptp(g.fap(int(f))) > 1e-6]
    assert moved == [31, 33, 35]


def test_expression_magnitudes():
    take = SynthTake("still", SHORT)
    face, layout = take.face, take.layout
    one = np.ones(1)
    n = face.neutral_mm
    li = layout.index
    jaw = face.positions({"jaw": one})[0] - n
    assert np.linalg.norm(jaw[li("lip_lower_mid")]) == pytest.approx(40.0, abs=2.0)
    assert jaw[li("lip_lower_mid"), 2] < -10  # the jaw swings back as it opens
    width = lambda p: p[li("lip_corner_l"), 0] - p[li("lip_corner_r"), 0]  # noqa: E731
    assert 50 <= width(n) <= 60  # 55 mm on the average face, varied per subject
    assert width(face.positions({"smile": one})[0]) - width(n) == pytest.approx(30.0, abs=1.0)
    pucker = face.positions({"pucker": one})[0] - n
    assert pucker[li("lip_upper_mid"), 2] >= 8 and pucker[li("lip_lower_mid"), 2] >= 8
    assert (face.positions({"cheek": one})[0] - n)[li("cheek_l"), 1] >= 5


def test_speech_moves_as_fast_as_real_speech():
    g = SynthTake("speech", replace(SHORT, seconds=20.0)).truth()
    names = g.meta["marker_names"]
    step = np.linalg.norm(np.diff(g.xyz_head_mm, axis=0), axis=-1).max(axis=0)
    fast = step[names.index("lip_lower_mid")]
    assert 6.0 <= fast <= 9.0  # articulograph: up to 8 mm between frames at 30 fps
    assert step[names.index("lip_corner_l")] >= 4.0
    # The jaw follows the audio envelope: loud where the jaw is open.
    take = SynthTake("speech", replace(SHORT, seconds=20.0))
    t = take.frame_times_s
    jaw = take.motion.actions["jaw"](t)
    pcm = take.audio.samples(0, int((t[-1] + 0.05) * 48000)).astype(float)[:, 0]
    idx = ((t - take.audio.start_s) * 48000).astype(int)
    rms = np.array([np.sqrt(np.mean(pcm[max(i - 400, 0) : i + 400] ** 2)) for i in idx])
    assert np.corrcoef(jaw, rms)[0, 1] > 0.7


@pytest.mark.parametrize(
    "name,axis,deg", [("turn45", 0, 45), ("nod", 1, 45), ("tilt", 2, 45), ("turn15", 0, 15)]
)
def test_head_rotation_reaches_the_scenario_angle(name, axis, deg):
    g = SynthTake(name, replace(SHORT, seconds=8.0)).truth()
    assert np.abs(g.head_ypr_deg[:, axis]).max() == pytest.approx(deg, abs=1.0)


def test_mixed_combines_rotations_up_to_45_degrees():
    g = SynthTake("mixed", replace(SHORT, seconds=30.0)).truth()
    r = rotation_matrix(g.head_ypr_deg)
    angle = np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert 38 <= angle.max() <= 50
    assert np.ptp(g.head_shift_mm, axis=0).min() > 20


def test_rotation_signs_follow_mpeg4():
    # yaw + turns the face toward the subject's left (+x), pitch + down, roll + top to the right.
    front, up = np.array([0, 0, 1.0]), np.array([0, 1.0, 0])
    assert (rotation_matrix(np.array([30.0, 0, 0])) @ front)[0] > 0.4
    assert (rotation_matrix(np.array([0, 30.0, 0])) @ front)[1] < -0.4
    assert (rotation_matrix(np.array([0, 0, 30.0])) @ up)[0] < -0.4


def test_markers_facing_away_are_hidden():
    g = SynthTake("turn45", replace(SHORT, seconds=8.0)).truth()
    names = g.meta["marker_names"]
    yaw = g.head_ypr_deg[:, 0]
    right_brow = g.visible[:, names.index("brow_r_outer")]
    assert right_brow[yaw > -5].all()
    # Turned to the subject's right, the right side of the face goes away from the camera.
    assert not right_brow[yaw < -44].any()
    assert g.visible[:, names.index("nose_tip")].all()


def test_rendered_spot_centroid_is_the_truth_position():
    quiet = replace(Optics(), reflection=False, read_noise=0.0, shot_noise_gain=0.0, skin_level=0.0)
    p = replace(SHORT, optics=quiet, pixel_floor=0, jitter_ms=0.0)
    take = SynthTake("speech", p)
    g = take.truth()
    errors = []
    for k in (10, 70, 100):
        img = take.render(float(take.frame_times_s[k]), k).astype(float)
        for x, y in g.image_xy_px[k]:
            xi, yi = round(x), round(y)
            win = img[yi - 7 : yi + 8, xi - 7 : xi + 8]
            yy, xx = np.mgrid[yi - 7 : yi + 8, xi - 7 : xi + 8]
            errors.append(
                np.hypot((win * xx).sum() / win.sum() - x, (win * yy).sum() / win.sum() - y)
            )
    assert np.sqrt(np.mean(np.square(errors))) < 0.02


def test_flash_frame_and_click_are_simultaneous():
    take = SynthTake("still", SHORT)
    g = take.truth()
    f = g.meta["flash_frame"]
    means = [take.render(float(take.frame_times_s[k]), k).mean() for k in (f - 1, f, f + 1)]
    assert means[1] > means[0] + 30 and means[1] > means[2] + 30
    click = g.meta["click_sample"]
    pcm = take.audio.samples(0, click + 100)[:, 0].astype(float)
    onset = int(np.argmax(np.abs(pcm) > 0.5 * 32767))
    assert onset == click
    t_click = g.meta["audio_start_ns"] + click * 1e9 / g.meta["audio_rate_hz"]
    assert abs(t_click - g.meta["flash_time_ns"]) < 1e6 / 48  # within a sample


def test_audio_blocks_are_independent_of_how_they_are_cut():
    take = SynthTake("speech", SHORT)
    whole = take.audio.samples(0, 60000)
    parts = np.concatenate(
        [
            take.audio.samples(0, 1000),
            take.audio.samples(1000, 4500),
            take.audio.samples(5500, 54500),
        ]
    )
    assert np.array_equal(whole, parts)


def test_sixteen_bit_and_high_frame_rates():
    for fps in (60.0, 120.0):
        take = SynthTake("speech", replace(SHORT, fps=fps, bits=16))
        assert len(take.frame_times_s) == int(4 * fps)
        img = take.render(1.0, 10)
        assert img.dtype == np.uint16 and img.max() > 255 * 100


@pytest.mark.parametrize(
    "field,value",
    [("fps", 0.0), ("bits", 12), ("seconds", 0.2), ("pixel_floor", 300), ("audio_channels", 3)],
)
def test_bad_options_name_the_field(field, value):
    with pytest.raises(ParameterError, match=field):
        replace(SHORT, **{field: value})


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ParameterError, match="turn30"):
        SynthTake("cartwheel", SHORT)


#: Shipped in the repository (CC BY-SA 4.0: examples/data/animface/LICENSE.md).
SHARED = __import__("pathlib").Path(__file__).resolve().parents[1] / "examples/data/animface"


def test_real_mocap_drives_the_face_after_the_neutral_start():
    p = replace(SHORT, seconds=12.0, motion_file=str(SHARED / "CheeksMoCap.npz"))
    g = SynthTake("still", p).truth()
    names = g.meta["marker_names"]
    t = (g.time_ns - g.time_ns[0]) / 1e9
    assert_allclose(g.disp_mm[t < NEUTRAL_S], 0.0, atol=1e-12)
    corner = g.disp_mm[:, names.index("lip_corner_l")]
    assert np.ptp(corner[:, 0]) > 8  # the smile in the capture widens the mouth
    rigid = np.array(g.meta["rigid"])
    assert_allclose(g.disp_mm[:, rigid], 0.0, atol=1e-12)


def test_a_missing_motion_file_is_named():
    with pytest.raises(ParameterError, match=r"nowhere\.npz"):
        SynthTake("still", replace(SHORT, motion_file="nowhere.npz"))


def _erfc_discs(shape, centres, radius, sigma, peak):
    """Light of blurred discs on every pixel of a frame, by the formula itself (SciPy's erfc)."""
    from scipy.special import erfc

    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    light = np.zeros(shape)
    for c, rad, sig, pk in zip(centres, radius, sigma, peak, strict=True):
        r = np.hypot(xx[None] - c[:, 0, None, None], yy[None] - c[:, 1, None, None])
        light += 0.5 * pk * erfc((r - rad) / (np.sqrt(2.0) * sig)).mean(axis=0)
    return light


def test_rendered_discs_are_the_erfc_profile_averaged_over_the_exposure():
    from facecap.synth.render import Spots, add_spots

    rng = np.random.default_rng(1234)
    n, s, shape = 12, 5, (90, 120)
    start = rng.uniform([-2.0, -2.0], [shape[1] + 1.0, shape[0] + 1.0], (n, 2))  # some cut off
    path = np.linspace(0.0, 1.0, s)[None, :, None] * rng.normal(0.0, 2.0, (n, 1, 2))
    spots = Spots(
        start[:, None] + path,
        rng.uniform(0.7, 5.0, n),
        rng.uniform(0.5, 2.2, n),
        rng.uniform(40.0, 255.0, n),
    )
    image = np.zeros(shape, np.float32)
    add_spots(image, spots)
    expected = _erfc_discs(shape, spots.centres_px, spots.radius_px, spots.sigma_px, spots.peak)
    assert expected.max() > 200
    assert_allclose(image, expected, atol=1e-3)


def test_sensor_noise_has_the_model_variance_everywhere_and_is_new_each_frame():
    from facecap.synth.render import NoiseBank, Spots, expose

    o, shape, frames, glow = Optics(), (64, 80), 400, 18.0
    disc = Spots(np.array([[[40.3, 30.6]]]), np.array([6.0]), np.array([0.5]), np.array([150.0]))
    bank = NoiseBank.draw(np.random.default_rng(99))
    stack = (
        np.stack(
            [
                expose(
                    disc,
                    np.full((8, 10), glow, np.float32),
                    optics=o,
                    shape=shape,
                    bits=16,
                    pixel_floor=0,
                    lift=0.0,
                    rng=np.random.default_rng([7, k]),
                    bank=bank,
                )
                for k in range(frames)
            ]
        )
        / 257.0
    )
    signal = glow + _erfc_discs(shape, disc.centres_px, disc.radius_px, disc.sigma_px, disc.peak)
    variance = o.read_noise**2 + o.shot_noise_gain * signal
    inner = signal > glow + 149.0  # the disc's flat top (pixels the discs light)
    outer = signal < glow + 1e-6  # the background (noise from the bank)
    assert inner.sum() >= 50 and outer.sum() >= 3000
    for where in (inner, outer):
        z = (stack[:, where] - signal[where]) / np.sqrt(variance[where])
        assert abs(z.mean()) < 0.03
        assert z.var() == pytest.approx(1.0, abs=0.04)
    z = (stack - signal) / np.sqrt(variance)
    # No correlation between a frame and the next, nor between neighbouring pixels.
    assert abs(np.mean(z[1:] * z[:-1])) < 0.01
    assert abs(np.mean(z[:, :, 1:] * z[:, :, :-1])) < 0.01
    assert abs(np.mean(z[:, 1:] * z[:, :-1])) < 0.01


def test_a_frame_without_markers_is_empty_above_the_floor_and_noise_below_it():
    from facecap.synth.render import NoiseBank, Spots, expose

    none = Spots(np.empty((0, 5, 2)), np.empty(0), np.empty(0), np.empty(0))
    bank = NoiseBank.draw(np.random.default_rng(99))
    for floor in (40, 0):
        image = expose(
            none,
            np.full((9, 12), 18.0, np.float32),
            optics=Optics(),
            shape=(72, 96),
            bits=8,
            pixel_floor=floor,
            lift=0.0,
            rng=np.random.default_rng(5),
            bank=bank,
        )
        kept = np.count_nonzero(image)
        assert kept == 0 if floor else kept > 0.9 * image.size


def test_the_pixel_floor_cuts_the_same_frame_the_full_one_is():
    # With the default floor the background is not formed at all; that must be what cutting
    # the frame formed in full (floor 0) at the floor gives, flash frame included.
    glinting = replace(Optics(), glints=True)
    cut = SynthTake("speech", replace(SHORT, optics=glinting))
    full = SynthTake("speech", replace(SHORT, optics=glinting, pixel_floor=0))
    for k in (3, cut.flash_frame, 70, 110):
        t = float(cut.frame_times_s[k])
        a, b = cut.render(t, k), full.render(t, k)
        assert np.count_nonzero(a) > 1000 and np.count_nonzero(b) > 150_000
        b[b < SHORT.pixel_floor] = 0
        assert np.array_equal(a, b), k
