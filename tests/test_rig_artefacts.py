"""Issue 13: what real rigs and faces do to a take, through `facecap process`, against the truth.

Population subjects the tracker was not tuned on, with the synthetic face's artefacts
(`facecap.synth.artefacts`): real spots (3-5 mm, ±30 % brightness, steep incidence falloff,
saturated centres), MJPEG, and a hand over the mouth while one marker falls off. The truth is
the renderer's, independent of the tracker; FAPs are scored by the truth's own route
(`synth.truefaps`), on the frames the report says were measured.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from facecap.layout import load_layout
from facecap.process.pipeline import process_session
from facecap.synth import SynthParams, synthesize
from facecap.synth.evaluate import evaluate, read_track_arrays
from facecap.synth.truth import GroundTruth


def run(
    tmp_path,
    scenario: str,
    subject: int,
    artefacts: tuple[str, ...],
    seconds: float = 6.0,
    seed_offset: int = 3,
):
    params = SynthParams(
        seconds=seconds,
        seed=7919 * subject + seed_offset,
        subject=str(subject),
        artefacts=artefacts,
    )
    r = synthesize(scenario, tmp_path / "take.mcap", params)
    truth = GroundTruth.load(r.truth_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = process_session(r.session_path, tmp_path / "out")
    return res, truth, evaluate(res, truth, load_layout().rigid)


@pytest.mark.parametrize(
    "scenario,subject,artefacts,rms_px",
    [
        # Spots the renderer's default never draws: saturated, of varied size and brightness,
        # dimming steeply as the head turns (a marker at 30° falls below the detector's
        # threshold, and its bright neighbours' reflections rise above it).
        ("turn30", 1401, ("spots",), 0.035),
        # Under MJPEG the issue allows 0.05 px; with the spots too.
        ("turn30", 1402, ("mjpeg", "spots"), 0.05),
        # Corneal glints and the odd skin glint, one on a marker's edge now and then (a bright
        # point a pixel across that pulled its centre by pixels: 0.040 px over the take).
        ("speech", 1402, ("blinks",), 0.025),
    ],
)
def test_real_spots_and_mjpeg_keep_every_identity(tmp_path, scenario, subject, artefacts, rms_px):
    _, truth, acc = run(tmp_path, scenario, subject, artefacts)
    t = acc.tracking
    assert t.switches == 0
    assert t.on_hidden == 0
    assert t.lost_pct <= 1.0
    assert t.rms_px <= rms_px
    assert truth.meta["artefacts"]["names"] == list(artefacts)


def test_a_hand_over_the_mouth_and_a_marker_falling_off(tmp_path):
    res, truth, acc = run(tmp_path, "speech", 1402, ("hand", "falloff"))
    t = acc.tracking
    art = truth.meta["artefacts"]
    hand0, hand1 = art["hand"]["start_s"], art["hand"]["start_s"] + art["hand"]["seconds"]
    assert t.switches == 0
    # Nothing reported while hidden: under the hand, nor the fallen marker from then on.
    assert t.on_hidden == 0
    assert t.lost_pct <= 1.0
    names = truth.meta["marker_names"]
    gone = names.index(art["falls_off"]["marker"])
    a = read_track_arrays(res.tracks_path, len(truth.time_ns), len(names))
    t_s = (truth.time_ns - truth.time_ns[0]) / 1e9
    after = t_s >= art["falls_off"]["time_s"]
    assert np.isnan(a["xy"][after, gone]).all()
    # The hand hid most of the lower face for a while, and every hidden marker came back.
    under = (t_s > hand0 + 0.4) & (t_s < hand1 - 0.4)
    assert (~truth.visible[under]).sum(axis=1).min() >= 6
    back = t_s > hand1 + 0.5
    seen = truth.visible[back]  # the fallen marker is not
    assert np.isfinite(a["xy"][back][seen][:, 0]).mean() > 0.99
    # The lips' FAPs were not measured under the hand, and the report says so: the .fap file
    # holds a value there, which the score leaves out.
    report = json.loads(res.report_path.read_text())
    fps = report["faps"]["fps"]
    runs = [r for spans in report["faps"]["not_measured"].values() for r in spans]
    assert any(a0 / fps < hand1 and b0 / fps > hand0 for a0, b0 in runs)
    assert all(b0 / fps > 1.5 for _, b0 in runs)  # the neutral start was measured throughout
    corr = np.array([f.correlation for f in acc.faps])
    assert np.nanmedian(corr) >= 0.95


def test_the_first_lip_spot_back_from_under_a_hand_is_not_taken_for_another(tmp_path):
    # A face unlike the layout's: the lip corner comes out from under the hand first, a frame
    # before the lower lip beside it, and must not be taken for the lower lip's spot.
    _, _, acc = run(tmp_path, "speech", 1103, ("hand",))
    t = acc.tracking
    assert t.switches == 0
    assert t.on_hidden == 0
    assert t.lost_pct <= 1.0


def test_lip_markers_back_from_under_a_hand_on_a_turning_head_are_found_again(tmp_path):
    # The artefact benchmark's take (its seed): a lip marker whose first point back was its
    # neighbour's spot, and a lip corner whose spot fit had held on the hand's skin, were lost
    # for the rest of the take (2.1 % of visible markers, 1 switch) while the layout's rule
    # saw every spot; now each is looked for where the rule finds it.
    _, truth, acc = run(tmp_path, "turn30", 1100, ("hand",), seconds=8.0, seed_offset=1)
    t = acc.tracking
    assert truth.meta["artefacts"]["names"] == ["hand"]
    assert t.switches == 0
    assert t.on_hidden == 0
    assert t.lost_pct <= 1.0


def test_real_spots_on_a_head_that_comes_closer(tmp_path):
    # The artefact benchmark's take (its seed): the head comes closer and turns, and the spots
    # defocus and grow. A small outer-brow spot whose share on the coarse grid jumped with its
    # sub-pixel phase was judged two spots run together and stayed lost for 115 frames, though
    # its model fitted it every frame (2.2 % of visible markers lost); saturated spots whose
    # blur was held at the neutral frame's were centred 0.048 px off.
    _, truth, acc = run(tmp_path, "mixed", 1102, ("spots",), seconds=8.0, seed_offset=2)
    t = acc.tracking
    assert truth.meta["artefacts"]["names"] == ["spots"]
    assert t.switches == 0
    assert t.on_hidden == 0
    assert t.lost_pct <= 1.0
    assert t.rms_px <= 0.035
