"""Synthesize a take, read it back frame by frame, and compare with its ground truth.

    python examples/quickstart.py [OUT_DIR]

Shows the library API behind `facecap synth` and `facecap inspect`: a session is streamed frame
by frame, and the synthetic face's ground truth says where every marker really is.
"""

import sys
from pathlib import Path

import numpy as np

from facecap.session import open_session
from facecap.synth import GroundTruth, SynthParams, synthesize


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    result = synthesize(
        "turn15", out / "turn15.mcap", SynthParams(seconds=4.0, seed=1), overwrite=True
    )
    truth = GroundTruth.load(result.truth_path)
    with open_session(result.session_path) as session:
        print(session.summary().to_text())
        for frame in session.frames():
            if frame.index % 30 == 0:
                # Pixels a marker lights, against the markers the truth says are visible.
                bright = int(np.count_nonzero(frame.image > 125))
                print(
                    f"frame {frame.index:3d}  t={(frame.time_ns - truth.time_ns[0]) / 1e9:5.2f} s"
                    f"  yaw {truth.head_ypr_deg[frame.index, 0]:+6.1f}°"
                    f"  visible markers {int(truth.visible[frame.index].sum()):2d}"
                    f"  bright pixels {bright}"
                )


if __name__ == "__main__":
    main()
