"""How long the synthetic camera takes to render a frame, and `facecap synth` a take.

Renderer (issue 13 part 5): CPU ms a frame at 640×480 on one core, target ≤ 3 ms at the default
pixel floor, so the synthetic camera keeps up at 30, 60 and 120 fps. The baseline in the same
run is the renderer before it (`reference_render`: every pixel formed with NumPy), on the same
scenes, frames and core, interleaved with the new one repeat by repeat. Rows: three scenarios
at the default floor (40) and at floor 0, and the sync-flash frame (the whole frame lifted
above the floor), rendered as often as a take has frames.

Synthesize (issue 2): 10 s of 640×480 at 30 fps in under 10 s on one core; the baseline is the
raw size of the frames (width × height bytes each, what a recorder without a pixel floor and
compression would store) and the take's own duration.

    python benchmarks/bench_synth.py [--seconds 10] [--repeat 3] [--render-only]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
from reference_render import render as reference_render

from facecap.synth import SynthParams, SynthTake, synthesize

RENDER_ROWS = (
    ("speech", 40, False),
    ("turn30", 40, False),
    ("mixed", 40, False),
    ("speech", 0, False),
    ("turn30", 0, False),
    ("mixed", 0, False),
    ("speech", 40, True),
)


def one_core() -> None:
    """Pin to one core so the figure means 'one core' on any machine."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


def cpu_ms_per_frame(render, frames: list[tuple[float, int]]) -> float:
    """CPU time (this thread's, ms) per frame of rendering `frames` (take time, index)."""
    start = time.thread_time()
    for t, k in frames:
        render(t, k)
    return (time.thread_time() - start) / len(frames) * 1e3


def render_table(seconds: float, repeat: int) -> None:
    load = os.getloadavg()[0]
    rows = []
    for scenario, floor, flash in RENDER_ROWS:
        take = SynthTake(scenario, SynthParams(seconds=seconds, pixel_floor=floor))
        times = take.frame_times_s
        if flash:  # the flash frame, as often as the take has frames
            k = take.flash_frame
            frames = [(float(times[k]), k)] * len(times)
        else:
            frames = [(float(t), k) for k, t in enumerate(times)]
        for t, k in frames[:30]:  # kernels loaded, noise bank drawn, allocator and caches warm
            take.render(t, k)
            reference_render(take, t, k)
        before = partial(reference_render, take)
        new, old = [], []
        for _ in range(repeat):
            old.append(cpu_ms_per_frame(before, frames))
            new.append(cpu_ms_per_frame(take.render, frames))
        o, n = statistics.median(old), statistics.median(new)
        lit = np.mean([np.count_nonzero(take.render(t, k)) for t, k in frames[::30]])
        rows.append((scenario + (" (flash frame)" if flash else ""), floor, o, n, n / o, lit))
    load = max(load, os.getloadavg()[0])
    print(
        f"Renderer: 640x480, CPU ms a frame (this thread), one core, median of {repeat} runs of "
        f"{len(frames)} frames; load average up to {load:.1f} on {os.cpu_count()} CPUs"
    )
    print()
    print("| scene | floor | before ms | now ms | now / before | pixels kept |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.2f} | {r[5]:.0f} |")
    print()
    print("before: benchmarks/reference_render.py, the renderer before issue 13 part 5.")
    print("pixels kept: non-zero pixels of a frame (mean of every 30th).")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--render-only", action="store_true", help="skip the synthesize table")
    args = ap.parse_args()
    one_core()
    render_table(args.seconds, args.repeat)
    if args.render_only:
        return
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
