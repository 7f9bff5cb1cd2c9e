"""Batch processing: the same takes in one process, on 2 local workers and on a local Dask cluster.

    python benchmarks/bench_batch.py [--takes 20] [--seconds 10] [--workers 2]

Synthesizes the takes (``speech``, a seed each) into a temporary folder, then runs
``process_batch`` on them three ways — ``jobs=1`` (in this process, the baseline), ``jobs=N``
(local worker processes) and a Dask ``LocalCluster`` of N single-threaded worker processes that
the benchmark starts (its start-up is timed apart) — and prints, for each: wall seconds, the
speed-up against the baseline measured in the same run, the seconds each take's processing
took by its own clock (``timings_s.total``, summed: more than the wall time when takes run side
by side, and more than the baseline's when they slow each other down), and whether every
output is byte-identical to the baseline's (``.fap``, ``.tracks.csv``, ``.head.csv``, ``.wav``,
``.results.mcap``, and the reports without their ``timings_s``). "First take started at" is
the workers' start-up (a fork server that imports numpy, OpenCV and scipy once). The machine's
load average is printed with each row: on a shared machine a speed-up below the core count may
be other work. The Dask workers run without the nanny's ``MALLOC_TRIM_THRESHOLD_=65536``, which
slows facecap's many small allocations (see the README).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from facecap.process.batch import (
    BatchEvent,
    BatchResult,
    EventKind,
    output_digests,
    process_batch,
)
from facecap.synth import SynthParams, synthesize


def _synth(args: tuple[Path, float, int]) -> Path:
    folder, seconds, seed = args
    path = folder / f"take{seed:02d}.mcap"
    return synthesize("speech", path, SynthParams(seconds=seconds, seed=seed)).session_path


def take_seconds(folder: Path) -> float:
    return sum(
        json.loads(f.read_text())["timings_s"]["total"] for f in folder.glob("*.report.json")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--takes", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        sessions = root / "sessions"
        sessions.mkdir()
        t = time.perf_counter()
        with ProcessPoolExecutor(a.workers) as pool:
            takes = list(pool.map(_synth, [(sessions, a.seconds, s) for s in range(a.takes)]))
        print(
            f"{a.takes} synthetic takes of {a.seconds:g} s (speech, 30 fps, 640×480) made in "
            f"{time.perf_counter() - t:.0f} s; {os.cpu_count()} cores\n"
        )
        rows: list[tuple[str, float, str, float, bool, str]] = []
        baseline: dict[str, str] = {}

        def run(name: str, **how: object) -> BatchResult:
            out = root / name.split()[0]
            load = os.getloadavg()[0]
            first: list[float] = []

            def note(event: BatchEvent) -> None:
                if event.kind is EventKind.START and not first:
                    first.append(time.perf_counter() - started)

            started = time.perf_counter()
            result = process_batch(takes, out, progress=note, **how)  # type: ignore[arg-type]
            wall = time.perf_counter() - started
            assert not result.failed, result.failed
            same = output_digests(out)
            if not baseline:
                baseline.update(same)
            differ = sorted(
                k for k in baseline.keys() | same.keys() if baseline.get(k) != same.get(k)
            )
            if differ:
                print(f"{name}: outputs differ from the baseline's: {', '.join(differ)}")
            start = f"{first[0]:.1f}" if first else "–"  # Dask reports no start
            rows.append((name, wall, start, take_seconds(out), same == baseline, f"{load:.2f}"))
            return result

        run("1 process (jobs=1)", jobs=1)
        run(f"{a.workers} local workers (jobs={a.workers})", jobs=a.workers)
        import dask
        from distributed import LocalCluster

        # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers, which makes facecap's
        # many small array allocations ~1.6x slower here; None leaves glibc's default.
        dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None})
        t = time.perf_counter()
        with LocalCluster(
            n_workers=a.workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster:
            up = time.perf_counter() - t
            run(f"Dask LocalCluster, {a.workers} workers", scheduler=cluster.scheduler_address)
        base = rows[0][1]
        print(
            "| run | wall s | speed-up | first take started at s | take s (sum) "
            "| outputs identical | load before |"
        )
        print("|---|---:|---:|---:|---:|---|---:|")
        for name, wall, start, busy, same, load in rows:
            print(
                f"| {name} | {wall:.1f} | {base / wall:.2f}× | {start} | {busy:.1f} | "
                f"{'yes' if same else 'NO'} | {load} |"
            )
        print(f"\nDask cluster start-up (not in its row): {up:.1f} s")


if __name__ == "__main__":
    main()
