"""What the integrity checks cost: reading every frame of a session with and without the chunk
CRC, and `inspect` decoding every frame against counting messages only.

A synthetic take (640 x 480 mono8 at 30 fps, zstd chunks as `facecap record` writes them) is
read in full several times, alternating the variants, in one run; the baseline for the CRC is
the same reader with the CRC comparison skipped (benchmarks only), for `inspect` the summary
without frame decoding (``summary(verify=False)``). The decode hot path of `process` is the
frames pass.

    python benchmarks/bench_integrity.py [--seconds 20] [--repeats 5]

Prints one table: median time per pass, ns per frame, and the ratio to the baseline.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import facecap.session.chunks as chunks
from facecap.session import open_session
from facecap.synth import SynthParams, synthesize


def frames_pass(path: Path) -> int:
    with open_session(path) as session:
        return sum(1 for _ in session.frames())


def summary_pass(path: Path, verify: bool) -> int:
    with open_session(path) as session:
        return session.summary(verify=verify).frames


def without_crc(run: Callable[[], int]) -> Callable[[], int]:
    def unchecked() -> int:
        checked = chunks._crc_ok
        chunks._crc_ok = lambda data, crc: True
        try:
            return run()
        finally:
            chunks._crc_ok = checked

    return unchecked


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = synthesize("speech", Path(tmp) / "take.mcap", SynthParams(seconds=args.seconds))
        path = path.session_path
        variants: dict[str, Callable[[], int]] = {
            "frames, no CRC (baseline)": without_crc(lambda: frames_pass(path)),
            "frames, CRC checked": lambda: frames_pass(path),
            "inspect, count only (baseline)": lambda: summary_pass(path, False),
            "inspect, every frame decoded": lambda: summary_pass(path, True),
        }
        times: dict[str, list[float]] = {name: [] for name in variants}
        n = 0
        frames_pass(path)  # warm the page cache
        for _ in range(args.repeats):
            for name, run in variants.items():
                start = time.perf_counter()
                n = run()
                times[name].append(time.perf_counter() - start)
        size_mb = path.stat().st_size / 1e6
    median = {name: statistics.median(t) for name, t in times.items()}
    print(f"{n} frames, {size_mb:.1f} MB, median of {args.repeats} passes each")
    print(f"{'pass':34s} {'s':>8s} {'us/frame':>9s} {'ratio':>6s}")
    baselines = ["frames, no CRC (baseline)"] * 2 + ["inspect, count only (baseline)"] * 2
    for (name, t), base in zip(median.items(), baselines, strict=True):
        print(f"{name:34s} {t:8.3f} {1e6 * t / n:9.1f} {t / median[base]:6.2f}")


if __name__ == "__main__":
    main()
