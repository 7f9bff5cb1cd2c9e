"""A take that does not start still and head-on: the frames before its neutral frame are
tracked too, backwards from it."""

import numpy as np

from facecap.layout import load_layout
from facecap.process.pipeline import process_session
from facecap.session import SessionWriter, open_session
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.evaluate import read_track_arrays, score_tracking

LAYOUT = load_layout()


def test_frames_before_a_late_neutral_frame_are_tracked_backwards(tmp_path):
    # A turn30 take played backwards: it turns the head for 4.5 s, then holds still head-on
    # for its last 1.5 s, where the neutral frame is found.
    r = synthesize("turn30", tmp_path / "fwd.mcap", SynthParams(seconds=6, seed=1011, subject="11"))
    truth = GroundTruth.load(r.truth_path)
    late = tmp_path / "late.mcap"
    with open_session(r.session_path) as src:
        frames = list(src.frames())
        end = frames[-1].time_ns + frames[0].time_ns
        with SessionWriter(late, src.meta) as dst:
            for k, frame in enumerate(reversed(frames)):
                dst.write_frame(frame.image, end - frame.time_ns, k)
    rows = np.arange(len(frames))[::-1]
    back = truth.at_frames(rows, np.array([end - f.time_ns for f in reversed(frames)]))
    res = process_session(late, tmp_path / "out")
    assert res.neutral_frame > len(frames) // 2  # where the head comes to rest at the end
    a = read_track_arrays(res.tracks_path, len(frames), len(LAYOUT))
    assert int(a["start"]) == 0  # every frame reported, not only from the neutral one on
    t = score_tracking(a["xy"], back, 0)
    assert t.switches == 0 and t.on_hidden == 0
    assert t.lost_pct <= 0.5
    assert t.rms_px < 0.03
