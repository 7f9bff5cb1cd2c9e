"""The synthetic take's real-rig artefacts (`facecap.synth.artefacts`), each against a truth
computed here by a plain route: OpenCV's projection, finite differences of the scene, numpy
centroids of the rendered frames (not facecap's detector)."""

from dataclasses import replace
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from numpy.testing import assert_allclose

from facecap.cli import main
from facecap.errors import ParameterError
from facecap.session import open_session
from facecap.synth import GroundTruth, SynthParams, SynthTake
from facecap.synth.artefacts import ARTEFACTS, parse_artefacts
from facecap.synth.render import Optics
from facecap.synth.scenarios import NEUTRAL_S

SEED = 1234
#: No noise, skin, reflection or floor: a rendered frame is the markers' light alone, so a
#: window's intensity centroid is the spot's centre.
QUIET = replace(Optics(), reflection=False, read_noise=0.0, shot_noise_gain=0.0, skin_level=0.0)


def take(scenario: str, *artefacts: str, quiet: bool = True, **options: Any) -> SynthTake:
    settings: dict[str, Any] = {
        "seconds": 5.0,
        "seed": SEED,
        "jitter_ms": 0.0,
        "artefacts": artefacts,
    }
    if quiet:
        settings |= {"optics": QUIET, "pixel_floor": 0}
    return SynthTake(scenario, SynthParams(**(settings | options)))


def pinhole(k: np.ndarray, xyz_cam_mm: np.ndarray) -> np.ndarray:
    """(..., 2) pixel positions of (..., 3) camera points through K alone."""
    p = np.asarray(xyz_cam_mm)
    return p[..., :2] / p[..., 2:] * np.diag(k)[:2] + k[:2, 2]


def opencv(k: np.ndarray, dist: list[float], xyz_cam_mm: np.ndarray) -> np.ndarray:
    """(n, 2) ``cv2.projectPoints`` of (n, 3) camera points (no rotation or translation)."""
    pts = np.ascontiguousarray(xyz_cam_mm, dtype=np.float64).reshape(-1, 1, 3)
    xy, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k, np.array(dist, dtype=np.float64))
    return xy.reshape(-1, 2)


def centroid(image: np.ndarray, xy: np.ndarray, half: int = 7) -> np.ndarray:
    """(2,) intensity centroid of the (2·half + 1)² window around `xy`."""
    xi, yi = round(float(xy[0])), round(float(xy[1]))
    win = image[yi - half : yi + half + 1, xi - half : xi + half + 1].astype(np.float64)
    yy, xx = np.mgrid[yi - half : yi + half + 1, xi - half : xi + half + 1]
    return np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()


def window_max(image: np.ndarray, xy: np.ndarray, half: int = 3) -> int:
    xi, yi = round(float(xy[0])), round(float(xy[1]))
    return int(image[yi - half : yi + half + 1, xi - half : xi + half + 1].max())


def isolated(xy: np.ndarray, visible: np.ndarray, min_px: float = 18.0) -> np.ndarray:
    """(n,) bool: visible markers with no other visible marker within `min_px` (their windows
    hold their own light alone)."""
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d[~visible[:, None] | ~visible[None]] = np.inf
    np.fill_diagonal(d, np.inf)
    return visible & (d.min(axis=1) > min_px)


def frame_at(tk: SynthTake, t_s: float) -> int:
    return int(np.argmin(np.abs(tk.frame_times_s - t_s)))


# -- distortion ----------------------------------------------------------------------------------


def test_distortion_truth_is_opencvs_projection_and_the_spots_are_drawn_there():
    tk = take("turn30", "distortion")
    g = tk.truth()
    dist = g.meta["dist_coeffs"]
    assert dist == g.meta["artefacts"]["dist"] and -0.3 <= dist[0] <= -0.1
    f, n = g.xyz_cam_mm.shape[:2]
    expected = opencv(g.camera_matrix, dist, g.xyz_cam_mm.reshape(-1, 3)).reshape(f, n, 2)
    assert_allclose(g.image_xy_px, expected, atol=1e-6)

    k = 5  # neutral and still: no motion blur
    img = tk.render(float(tk.frame_times_s[k]), k)
    xy, pin = g.image_xy_px[k], pinhole(g.camera_matrix, g.xyz_cam_mm[k])
    bent = np.linalg.norm(xy - pin, axis=1)
    far = isolated(xy, g.visible[k]) & (bent > 0.5)  # the lens moves these markers > 0.5 px
    assert far.sum() >= 3
    found = np.array([centroid(img, xy[j]) for j in np.flatnonzero(far)])
    assert_allclose(found, xy[far], atol=0.03)
    assert (np.linalg.norm(found - pin[far], axis=1) > 0.45).all()


def test_without_distortion_the_truth_is_the_pinhole():
    g = take("turn30").truth()
    assert g.meta["dist_coeffs"] == [] and "dist" not in g.meta["artefacts"]
    assert_allclose(g.image_xy_px, pinhole(g.camera_matrix, g.xyz_cam_mm), atol=1e-9)


# -- rolling shutter -----------------------------------------------------------------------------


def test_rolling_shutter_shows_each_marker_at_its_rows_time():
    tk = take("turn30", "shutter")
    g = tk.truth()
    readout_s = g.meta["artefacts"]["readout_ms"] / 1000.0
    assert 0.020 <= readout_s <= 0.030
    k = frame_at(tk, NEUTRAL_S + 2.5)  # yaw crosses 0 at full speed (37.7 °/s)
    t = float(tk.frame_times_s[k])
    h, dt = tk.params.height, 1e-3
    before, now, after = pinhole(
        g.camera_matrix, tk.state(np.array([t - dt, t, t + dt])).xyz_cam_mm
    )
    assert_allclose(now, pinhole(g.camera_matrix, g.xyz_cam_mm[k]), atol=1e-9)
    velocity_px_s = (after - before) / (2 * dt)
    # Rows are read top to bottom over the readout; the frame time is the middle row's.
    delay_s = (now[:, 1] - (h - 1) / 2) / h * readout_s
    expected = velocity_px_s * delay_s[:, None]
    skew = g.image_xy_px[k] - now
    assert (np.linalg.norm(expected, axis=1) > 0.5).sum() >= 8  # a shift worth measuring
    assert_allclose(skew, expected, atol=0.05)  # to first order (lips accelerate)

    img = tk.render(t, k)
    alone = isolated(g.image_xy_px[k], g.visible[k]) & (np.linalg.norm(skew, axis=1) > 0.3)
    assert alone.sum() >= 4
    found = np.array([centroid(img, g.image_xy_px[k, j]) for j in np.flatnonzero(alone)])
    to_truth = np.linalg.norm(found - g.image_xy_px[k, alone], axis=1)
    to_frame_time = np.linalg.norm(found - now[alone], axis=1)
    assert to_truth.max() < 0.03
    assert (to_frame_time > 0.25).all()


def test_shutter_and_lens_together_the_rows_time_through_the_lens():
    tk = take("turn30", "shutter", "distortion")
    g = tk.truth()
    readout_s, dist, k = g.meta["artefacts"]["readout_ms"] / 1000.0, g.meta["dist_coeffs"], 100
    t, h, n = float(tk.frame_times_s[k]), tk.params.height, g.xyz_cam_mm.shape[1]
    # The row a marker is read on is where the lens images it at the frame time.
    rows = opencv(g.camera_matrix, dist, g.xyz_cam_mm[k])[:, 1]
    row_t = t + (rows - (h - 1) / 2) / h * readout_s
    at_row = tk.state(row_t).xyz_cam_mm[np.arange(n), np.arange(n)]
    assert_allclose(g.image_xy_px[k], opencv(g.camera_matrix, dist, at_row), atol=1e-6)
    img = tk.render(t, k)
    alone = np.flatnonzero(isolated(g.image_xy_px[k], g.visible[k]))
    found = np.array([centroid(img, g.image_xy_px[k, j]) for j in alone])
    assert_allclose(found, g.image_xy_px[k, alone], atol=0.03)


# -- hand ----------------------------------------------------------------------------------------


def test_a_hand_hides_the_mouth_for_its_time_and_no_spot_is_drawn_there():
    tk, bare = take("speech", "hand"), take("speech")
    g, g0 = tk.truth(), bare.truth()
    names = g.meta["marker_names"]
    hand = g.meta["artefacts"]["hand"]
    start, seconds = hand["start_s"], hand["seconds"]
    assert seconds == 1.5 and NEUTRAL_S < start and start + seconds <= tk.params.seconds
    t = tk.frame_times_s
    during = (t >= start) & (t <= start + seconds)
    assert_allclose(g.image_xy_px, g0.image_xy_px, atol=0)  # a hand hides, it moves nothing
    assert np.array_equal(g.visible[~during], g0.visible[~during])
    assert not g.visible[during].all() and not (g.visible & ~g0.visible).any()

    # The palm (96 × 76 mm) over the mouth covers every lip marker, never the brows or plate.
    lips = np.array([n.startswith("lip_") for n in names])
    upper = np.array([n.startswith(("ref_", "brow_")) for n in names])
    over = (t >= start + 0.3) & (t <= start + seconds - 0.3)  # over the mouth, not moving
    assert over.sum() >= 20
    assert not g.visible[over][:, lips].any()
    assert g.visible[over][:, upper].all()
    # It comes in from one side: the first markers it hides are all on one side of the face.
    first = np.flatnonzero((~g.visible & g0.visible).any(axis=1))[0]
    x = g.neutral_mm[~g.visible[first] & g0.visible[first], 0]
    assert (x > 0).all() or (x < 0).all()

    k = int(np.flatnonzero(over)[len(np.flatnonzero(over)) // 2])
    img = tk.render(float(t[k]), k)
    for j in np.flatnonzero(lips):
        assert window_max(img, g.image_xy_px[k, j]) == 0, names[j]  # dark: no spot drawn
    for j in np.flatnonzero(upper):
        assert window_max(img, g.image_xy_px[k, j]) > 100, names[j]


# -- falloff -------------------------------------------------------------------------------------


def test_a_fallen_marker_is_gone_from_then_on():
    tk = take("still", "falloff")
    g = tk.truth()
    names = g.meta["marker_names"]
    off = g.meta["artefacts"]["falls_off"]
    j, when = names.index(off["marker"]), off["time_s"]
    assert not g.meta["rigid"][j] and NEUTRAL_S < when < tk.params.seconds
    t = tk.frame_times_s
    assert g.visible[t < when, j].all() and not g.visible[t >= when, j].any()
    assert g.visible[:, np.arange(len(names)) != j].all()  # the still face hides no other
    last_on, first_off = np.flatnonzero(t < when)[-1], np.flatnonzero(t >= when)[0]
    for k, lit in ((last_on, True), (first_off, False), (len(t) - 1, False)):
        img = tk.render(float(t[k]), k)
        assert (window_max(img, g.image_xy_px[k, j]) > 100) == lit, k


# -- mjpeg ---------------------------------------------------------------------------------------


def test_mjpeg_frames_are_the_jpeg_of_the_frame_then_the_floor():
    floor = 40
    # Without the floor, the frame without mjpeg is what the webcam compresses.
    raw_take = take("speech", quiet=False, pixel_floor=0)
    jpeg_take = take("speech", "mjpeg", quiet=False, pixel_floor=floor)
    plain_take = take("speech", quiet=False, pixel_floor=floor)
    quality = jpeg_take.truth().meta["artefacts"]["jpeg_quality"]
    assert 70 <= quality <= 95
    for k in (5, 80):
        t = float(jpeg_take.frame_times_s[k])
        frame, raw, plain = (x.render(t, k) for x in (jpeg_take, raw_take, plain_take))
        assert frame.dtype == np.uint8 and frame.shape == raw.shape
        ok, buf = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, quality])
        expected = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        assert ok and expected is not None
        expected[expected < floor] = 0
        assert np.array_equal(frame, expected)
        assert not np.array_equal(frame, plain)  # the JPEG error is there
        assert not ((frame > 0) & (frame < floor)).any()


def test_mjpeg_with_sixteen_bits_is_refused():
    with pytest.raises(
        ParameterError, match=r"^synth option bits = 16 must be 8 with the mjpeg artefact"
    ):
        SynthParams(bits=16, artefacts=("mjpeg",))
    assert SynthParams(bits=16, artefacts=("spots",)).bits == 16


# -- spots ---------------------------------------------------------------------------------------


def test_spots_have_their_own_sizes_and_brightness_and_saturate_head_on():
    tk = take("still", "spots", quiet=False)
    info = tk.truth().meta["artefacts"]
    diam, bright = np.array(info["diameter_mm"]), np.array(info["brightness"])
    n = len(tk.layout.names)
    assert diam.shape == bright.shape == (n,)
    assert ((diam >= 3.0) & (diam <= 5.0)).all() and diam.std() > 0.3
    assert ((bright >= 0.7) & (bright <= 1.3)).all() and bright.std() > 0.1
    k = 5
    t = float(tk.frame_times_s[k])
    assert (tk.render(t, k) == 255).sum() >= 10  # flat tops at full scale
    assert (take("still", quiet=False).render(t, k) == 255).sum() == 0  # not without the artefact


def test_a_larger_marker_images_a_larger_spot():
    tk = take("still", "spots")
    g = tk.truth()
    k = 5
    img = tk.render(float(tk.frame_times_s[k]), k)
    diam = np.array(g.meta["artefacts"]["diameter_mm"])
    radius_px = diam / 2 * tk.camera.focal_px / g.xyz_cam_mm[k, :, 2]
    # A disc with a blurred edge is at half its peak at its radius: the pixels above half the
    # peak fill π r². Unsaturated spots only (a flat top at 255 hides the peak).
    areas, disc = [], []
    for j in np.flatnonzero(isolated(g.image_xy_px[k], g.visible[k])):
        xi, yi = (round(float(v)) for v in g.image_xy_px[k, j])
        win = img[yi - 7 : yi + 8, xi - 7 : xi + 8]
        if win.max() < 255:
            areas.append(int((win > win.max() / 2).sum()))
            disc.append(np.pi * radius_px[j] ** 2)
    areas_px, disc_px = np.array(areas), np.array(disc)
    assert len(areas_px) >= 4 and disc_px.max() > 1.6 * disc_px.min()  # sizes worth comparing
    assert_allclose(areas_px, disc_px, rtol=0.12)
    assert areas_px[np.argmax(disc_px)] > 1.6 * areas_px[np.argmin(disc_px)]


# -- flicker -------------------------------------------------------------------------------------


def test_flicker_changes_the_light_not_the_positions():
    lit, steady = take("still", "flicker", seconds=8.0), take("still", seconds=8.0)
    g, g0 = lit.truth(), steady.truth()
    assert np.array_equal(g.image_xy_px, g0.image_xy_px)
    assert np.array_equal(g.visible, g0.visible)
    drift = g.meta["artefacts"]["flicker"]["drift"]
    assert 0.12 <= drift <= 0.2 and g.meta["artefacts"]["flicker"]["mains_hz"] in (100.0, 120.0)
    light = []
    for k in range(20, 240, 11):
        t = float(lit.frame_times_s[k])
        a, b = lit.render(t, k), steady.render(t, k)
        light.append(a.sum(dtype=np.int64) / b.sum(dtype=np.int64))
        alone = np.flatnonzero(isolated(g.image_xy_px[k], g.visible[k]))
        for j in alone:
            xy = g.image_xy_px[k, j]
            assert_allclose(centroid(a, xy), centroid(b, xy), atol=0.02)
    ratios = np.array(light)  # the frame's light against the steady frame's
    assert ratios.max() - ratios.min() > 0.1  # it does vary over the take
    assert (np.abs(ratios - 1) < drift * 1.05 + 0.06).all()  # drift ±, mains ±5 %


# -- blinks --------------------------------------------------------------------------------------


def test_corneal_glints_shine_with_the_eyes_open_and_go_in_a_blink():
    tk = take("still", "blinks", seconds=8.0)
    blinks = tk.truth().meta["artefacts"]["blinks_s"]
    assert len(blinks) >= 1 and blinks[0] > NEUTRAL_S
    assert np.all(np.diff(blinks) >= 2.0)
    k_matrix = tk.camera.matrix
    eyes_mm = np.array(tk.face.anatomy.eyes_mm)

    def glints(t: float) -> list[int]:
        s = tk.state(np.array([t]))
        eyes = pinhole(k_matrix, eyes_mm @ s.r_cam[0].T + s.t_cam_mm[0])
        img = tk.render(t, round(t * tk.params.fps))
        return [window_max(img, xy, half=2) for xy in eyes]

    for b in blinks:
        assert min(glints(b - 0.4)) > 150, b  # open: small bright dots at the eyes
        assert max(glints(b + 0.07)) == 0, b  # shut
    # Without the artefact (nor --glints) no glints at all.
    plain = take("still", seconds=8.0)
    s = plain.state(np.array([blinks[0] - 0.4]))
    eyes = pinhole(k_matrix, eyes_mm @ s.r_cam[0].T + s.t_cam_mm[0])
    img = plain.render(blinks[0] - 0.4, 50)
    assert max(window_max(img, xy, half=2) for xy in eyes) == 0


# -- each from its own stream; names ---------------------------------------------------------------

#: Each artefact's entries in the truth's ``meta["artefacts"]``.
KEYS = {
    "spots": ("diameter_mm", "brightness"),
    "mjpeg": ("jpeg_quality",),
    "shutter": ("readout_ms",),
    "flicker": ("flicker",),
    "distortion": ("dist",),
    "hand": ("hand",),
    "falloff": ("falls_off",),
    "blinks": ("blinks_s",),
}


def test_each_artefact_keeps_its_setting_alone_and_with_the_others():
    assert set(KEYS) == set(ARTEFACTS)
    every = take("speech", *ARTEFACTS).truth().meta["artefacts"]
    others = [take("speech", *ARTEFACTS, seed=s).truth().meta["artefacts"] for s in (1, 2, 3)]
    assert every["names"] == list(ARTEFACTS)
    for name, keys in KEYS.items():
        alone = take("speech", name).truth().meta["artefacts"]
        assert set(alone) == {"names", *keys}, name
        for key in keys:
            assert alone[key] == every[key], (name, key)
            # Drawn from the seed (three others: a quality of 70-95 may repeat once).
            assert any(other[key] != every[key] for other in others), (name, key)


def test_parse_artefacts():
    assert parse_artefacts("all") == ARTEFACTS
    assert parse_artefacts("spots,all") == ARTEFACTS
    assert parse_artefacts(None) == parse_artefacts("") == ()
    assert parse_artefacts(" Hand ,spots,hand") == ("spots", "hand")  # ARTEFACTS order
    with pytest.raises(ValueError, match="unknown artefact bogus, zzz; choose from spots"):
        parse_artefacts("zzz,spots,bogus")
    with pytest.raises(ParameterError, match="artefacts"):
        SynthParams(artefacts=("bogus",))


def test_all_does_not_hide_a_misspelt_name():
    with pytest.raises(ValueError, match="hnad"):
        parse_artefacts("all,hnad")


def test_cli_refuses_an_unknown_artefact_in_one_line(tmp_path):
    out = tmp_path / "take.mcap"
    run = CliRunner().invoke(main, ["synth", "still", "-o", str(out), "--artefacts", "bogus"])
    assert run.exit_code == 2, run.output
    errors = [line for line in run.output.splitlines() if "bogus" in line]
    assert len(errors) == 1 and "--artefacts" in errors[0] and "choose from" in errors[0]
    assert "Traceback" not in run.output and not out.exists()


def test_cli_writes_a_take_with_its_artefacts_named(tmp_path):
    out = tmp_path / "take.mcap"
    run = CliRunner().invoke(
        main,
        ["synth", "still", "-o", str(out), "--seconds", "1", "--artefacts", "blinks, spots"],
    )
    assert run.exit_code == 0, run.output
    with open_session(out) as session:
        assert session.meta is not None
        assert session.meta.extra["synth.artefacts"] == "spots,blinks"
    truth = GroundTruth.load(tmp_path / "take.truth.npz")
    assert truth.meta["artefacts"]["names"] == ["spots", "blinks"]
    # A take too short to show the hand is refused (a bad option: a usage error, exit 2, with
    # one line saying why) rather than shown without it.
    short = tmp_path / "short.mcap"
    run = CliRunner().invoke(
        main, ["synth", "still", "-o", str(short), "--seconds", "2", "--artefacts", "hand"]
    )
    assert run.exit_code == 2
    reason = [line for line in run.output.splitlines() if line.startswith("Error:")]
    assert len(reason) == 1 and "hand ≥ 4.5 s" in reason[0]
    assert not short.exists()
