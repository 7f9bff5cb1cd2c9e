"""Dropped frames: the synthetic camera drops them as a busy machine does, and the tracker checks
every identity against the face each frame, so a gap never leaves markers swapped."""

import json

import numpy as np
import pytest

from facecap.errors import FacecapWarning
from facecap.layout import load_layout
from facecap.process.detect import DetectParams
from facecap.process.pipeline import process_session
from facecap.process.track import Tracker, TrackParams
from facecap.session import open_session
from facecap.synth import GroundTruth, SynthParams, SynthTake, synthesize
from facecap.synth.evaluate import read_track_arrays, score_tracking

LAYOUT = load_layout()
IMAGE = np.zeros((480, 640), np.uint8)  # no spots: only the points given are checked


def _bursts(missing: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in `missing`."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], missing.astype(np.int8), [0]])))
    return edges[1::2] - edges[::2]


@pytest.mark.parametrize("share", [0.1, 0.3, 0.5])
def test_the_synthetic_camera_drops_its_share_in_bursts_of_one_to_five(share):
    take = SynthTake("speech", SynthParams(seconds=20, seed=5, drop=share))
    kept = take.kept_frames()
    start = int(np.ceil(1.5 * 30))
    assert kept[:start].all()  # the neutral start is whole
    assert abs((~kept[start:]).mean() - share) < 0.02
    runs = _bursts(~kept)
    assert runs.min() >= 1 and runs.max() <= 5
    assert len(set(runs.tolist())) >= 4  # bursts of every length, not one


@pytest.fixture(scope="module")
def dropped(tmp_path_factory):
    """Half the frames of a ±30° turn of a population subject lost in bursts of 1-5."""
    root = tmp_path_factory.mktemp("dropped")
    r = synthesize("turn30", root / "t.mcap", SynthParams(seconds=8, seed=1003, drop=0.5))
    return r.session_path, GroundTruth.load(r.truth_path), root


def test_the_truth_holds_the_frames_the_session_holds(dropped):
    path, truth, _ = dropped
    with open_session(path) as s:
        frames = list(s.frames())
    assert [f.time_ns for f in frames] == truth.time_ns.tolist()
    sequences = np.array([f.sequence for f in frames])
    assert np.all(np.diff(sequences) >= 1) and sequences[-1] < 8 * 30
    assert truth.meta["dropped_frames"] == 8 * 30 - len(frames)


def test_the_synth_command_says_how_many_frames_it_wrote_and_dropped(tmp_path):
    from click.testing import CliRunner

    from facecap.cli import main

    out = tmp_path / "busy.mcap"
    args = ["synth", "speech", "-o", str(out), "--seconds", "3", "--drop", "0.4"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    with open_session(out) as s:
        written = len(list(s.frames()))
    assert written < 90
    assert f"({written} frames, {90 - written} dropped, " in result.output


def test_half_the_frames_dropped_in_bursts_leave_no_identity_swapped(dropped):
    path, truth, root = dropped
    with pytest.warns(FacecapWarning, match=r"frames \(\d+%\) missing between the frames tracked"):
        res = process_session(path, root / "out")
    report = json.loads(res.report_path.read_text())
    with open_session(path) as s:
        sequences = np.array([f.sequence for f in s.frames()])
    between = np.diff(sequences) - 1  # the camera's counter: frames it took but never sent
    assert (
        report["dropped_frames"] == between.sum() and report["dropped_gaps"] == (between > 0).sum()
    )
    a = read_track_arrays(res.tracks_path, len(truth.time_ns), len(LAYOUT))
    t = score_tracking(a["xy"], truth, int(a["start"]))
    assert t.switches == 0
    assert t.lost_pct <= 4.0  # measured 1-3 %: markers that cannot be told apart are lost


def _tracker() -> tuple[Tracker, np.ndarray]:
    """A tracker whose neutral frame is the layout seen head-on (7 px per mm)."""
    xy = LAYOUT.xyz_mm[:, :2] * np.array([7.0, -7.0]) + np.array([320.0, 400.0])
    n = len(LAYOUT)
    tracker = Tracker(LAYOUT, xy, np.full(n, 150.0), np.full(n, 6.0), DetectParams(), TrackParams())
    return tracker, xy


def _check(tracker: Tracker, xy: np.ndarray, found: np.ndarray, how: np.ndarray, frames=1):
    c = tracker.identity.check(IMAGE, xy, found, how, tracker.found, frames)
    return c.xy, c.found, c.how, c.hint


def test_a_swap_is_caught_by_the_layouts_rule_and_a_marker_on_anothers_spot_is_lost():
    tracker, xy = _tracker()
    names = list(LAYOUT.names)
    a, b, c = (names.index(k) for k in ("lip_lower_mid", "lip_lower_l", "lip_upper_r"))
    mid = names.index("lip_upper_mid")
    found = np.ones(len(xy), dtype=bool)
    how = np.arange(len(xy))
    # The head turned and moved (an affine image of the face); two lip markers exchanged.
    turned = xy @ np.array([[0.95, 0.05], [-0.04, 1.02]]) + np.array([6.0, -3.0])
    swapped = turned.copy()
    swapped[[a, b]] = turned[[b, a]]
    _, ok, _, hint = _check(tracker, swapped, found, how, frames=3)
    # After a gap, every marker found: the layout's rule says which is which. Neither of the two is
    # reported this frame; each is looked for next frame on the spot the other held.
    assert not ok[a] and not ok[b] and ok[np.r_[:a, b + 1 : len(xy)]].all()
    assert np.allclose(hint[[a, b]], turned[[a, b]])
    assert np.isnan(hint[np.r_[:a, b + 1 : len(xy)]]).all()
    assert tracker.identity.corrections == 1
    # One marker on another's spot, that one missing (no whole frame to identify here): it
    # is that one, by where each was last seen on the face; the first is lost.
    onto = turned.copy()
    onto[c] = turned[mid]
    missing = found.copy()
    missing[mid] = False
    out, ok, out_how, _ = _check(tracker, onto, missing, how)
    assert not ok[c] and ok[mid] and np.allclose(out[mid], turned[mid])
    assert out_how[mid] == c  # the centre's measurement goes with it
    assert tracker.identity.corrections == 2


def test_without_a_gap_a_swap_is_exchanged_back_by_where_each_was_on_the_face():
    tracker, xy = _tracker()
    names = list(LAYOUT.names)
    a, b = names.index("lip_upper_r"), names.index("lip_upper_mid")
    found = np.ones(len(xy), dtype=bool)
    swapped = xy.copy()
    swapped[[a, b]] = xy[[b, a]]
    out, ok, out_how, _ = _check(tracker, swapped, found, np.arange(len(xy)))
    assert ok.all() and np.allclose(out, xy) and out_how[a] == b
    assert tracker.identity.corrections == 1


def test_identities_as_tracked_are_kept_when_they_fit():
    tracker, xy = _tracker()
    found = np.ones(len(xy), dtype=bool)
    moved = xy + np.random.default_rng(0).normal(0, 0.5, xy.shape)  # small motion, no swap
    how = np.zeros(len(xy), int)
    out, ok, _, hint = _check(tracker, moved, found, how)
    assert ok.all() and np.array_equal(out, moved) and np.isnan(hint).all()
    assert tracker.identity.corrections == 0
