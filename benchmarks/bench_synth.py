"""How long `facecap synth` takes and how big its files are.

Target (issue 2): 10 s of 640×480 at 30 fps in under 10 s on one core. Prints a table; the
baseline in the same run is the raw size of the frames (width × height bytes each, what a
recorder without a pixel floor and compression would store) and the take's own duration.

    python benchmarks/bench_synth.py [--seconds 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from facecap.synth import SynthParams, SynthTake, synthesize


def one_core() -> None:
    """Pin to one core so the figure means 'one core' on any machine."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    one_core()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, floor in (("speech", 40), ("mixed", 40), ("speech", 0)):
            params = SynthParams(seconds=args.seconds, pixel_floor=floor)
            times, render_times, size = [], [], 0
            for r in range(args.repeat):
                out = Path(tmp) / f"{scenario}-{floor}-{r}.mcap"
                res = synthesize(scenario, out, params)
                times.append(res.seconds_taken)
                size = res.bytes_written
                take = SynthTake(scenario, replace(params))
                t0 = time.perf_counter()
                for k, t in enumerate(take.frame_times_s):
                    take.render(float(t), k)
                render_times.append(time.perf_counter() - t0)
            raw = params.n_frames * params.width * params.height
            med = statistics.median(times)
            rows.append(
                (
                    scenario,
                    floor,
                    params.n_frames,
                    med,
                    statistics.median(render_times),
                    med / args.seconds,
                    size / 1e6,
                    size / 1e6 * 60 / args.seconds,
                    raw / size,
                )
            )
    print(
        f"facecap synth, {args.seconds:g} s of 640x480 at 30 fps, one core, median of {args.repeat}"
    )
    print()
    print(
        "| scenario | floor | frames | synth s | render alone s | × real time | MB | MB/min "
        "| raw / file |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.2f} | {r[4]:.2f} | {r[5]:.2f} | {r[6]:.1f} "
            f"| {r[7]:.1f} | {r[8]:.0f}× |"
        )
    print()
    print("× real time: synth time / take length (target: < 1.0, i.e. under 10 s for 10 s).")
    print("raw / file: 640×480 bytes per frame, uncompressed (553 MB/min), over the file size.")


if __name__ == "__main__":
    main()
