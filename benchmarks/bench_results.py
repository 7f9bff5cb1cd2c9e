"""What looking at results costs: results.mcap per take, facecap report's plots and video.

    python benchmarks/bench_results.py [--seconds 20] [--seed 3]

On one synthetic `turn30` take, CPU time (time.process_time) of tracking the take (the
expensive stage, the baseline), writing X.tracks.csv, writing X.results.mcap, the whole of
`facecap process` (results.mcap included), the report's three plots and its overlay video; per
frame and as a ratio to tracking, all measured in this run. Also the sizes of results.mcap and
the session.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from facecap.outputs import writers
from facecap.process.pipeline import compute_take, process_session
from facecap.report import (
    fap_figure,
    head_figure,
    load_outputs,
    tracking_figure,
    write_overlay_video,
)
from facecap.synth import SynthParams, synthesize


def cpu(fn: Callable[[], object]) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        session = synthesize(
            "turn30", root / "take.mcap", SynthParams(seconds=args.seconds, seed=args.seed)
        ).session_path
        out = root / "out"
        process_session(session, out)  # loads the compiled kernels; and what the report reads
        t_process = cpu(lambda: process_session(session, out))
        holder: dict[str, object] = {}
        t_track = cpu(lambda: holder.update(result=compute_take(session, out_dir=out)))
        result = holder["result"]
        assert hasattr(result, "frame")
        frames = len(result.frame)

        def one(w: object) -> Callable[[], None]:
            def run() -> None:
                path = root / f"bench{w.suffix}"  # type: ignore[attr-defined]
                w.write(result, path)  # type: ignore[attr-defined]
                # As in `write_outputs`: the C3D reads the WAV written before it.
                result.written[w.name] = path  # type: ignore[attr-defined, union-attr]

            return run

        written = [(f"write X{w.suffix}", cpu(one(w))) for w in writers()]
        outputs = load_outputs(out, "take")
        rows = [
            ("compute the take (baseline)", t_track),
            *written,
            ("facecap process, all of it", t_process),
            ("report: X.faps.png", cpu(lambda: fap_figure(outputs))),
            ("report: X.tracking.png", cpu(lambda: tracking_figure(outputs))),
            ("report: X.head.png", cpu(lambda: head_figure(outputs))),
            ("report: X.overlay.mp4", cpu(lambda: write_overlay_video(outputs, session))),
        ]
        print(f"turn30, {args.seconds:g} s, {frames} frames, 640x480 (CPU time)\n")
        print(f"| {'step':<28} | {'CPU s':>7} | {'µs/frame':>9} | {'× compute':>10} |")
        print(f"|{'-' * 30}|{'-' * 9}|{'-' * 11}|{'-' * 12}|")
        for name, s in rows:
            print(f"| {name:<28} | {s:7.2f} | {1e6 * s / frames:9.0f} | {s / t_track:10.3f} |")
        size = (root / "bench.results.mcap").stat().st_size
        print(
            f"\nX.results.mcap {size / 1e6:.2f} MB ({size / frames:.0f} B/frame), "
            f"session {session.stat().st_size / 1e6:.2f} MB"
        )


if __name__ == "__main__":
    main()
