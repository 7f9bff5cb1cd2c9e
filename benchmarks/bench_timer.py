"""Timer periodicity: the recorder's Pacer at 1000, 500, 100, 50, 33 and 25 ms.

The original design's first validation: a software timer checked against a high-performance
clock at these periods, passed within 15 % at 33 ms. Ours must keep the 99th-percentile period
error within 2 ms. The baseline, measured in the same run, is the plain relative timer
(``time.sleep(period)`` after each tick's work), which drifts: each late wake-up moves all the
later ticks.

Each tick does 2 ms of work (as a frame grab would) before the next wait. Period error: the
interval between two wake-ups minus the nominal period. Drift: how far the last tick woke from
its place on the nominal schedule. CPU: the timer thread's CPU time over the wall time. Steal:
time the hypervisor took the virtual CPUs away during the pacer's run (Linux /proc/stat), the
cause of the rare stalls no timer in the guest can avoid.

    python benchmarks/bench_timer.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from facecap.record.clock import Clock, Pacer

PERIODS_MS = (1000, 500, 100, 50, 33, 25)
WORK_S = 0.002


def _work() -> None:
    end = time.perf_counter() + WORK_S
    while time.perf_counter() < end:
        pass


def steal_ms() -> float:
    """CPU time stolen by the hypervisor so far, all CPUs (0 where not reported)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return 0.0
    return int(fields[8]) * 1000 / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def pacer_run(period_ms: float, ticks: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Wake-up times and deadlines (ns) of ``ticks`` Pacer ticks, and its CPU share."""
    clock = Clock()
    pacer = Pacer(clock, period_ms * 1e6, clock.now_ns() + 10_000_000)
    woke, due = [], []
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    for _ in range(ticks):
        tick = pacer.wait()
        woke.append(tick.woke_ns)
        due.append(tick.deadline_ns)
        _work()
    cpu = (time.thread_time() - cpu0 - ticks * WORK_S) / (time.perf_counter() - wall0)
    return np.array(woke), np.array(due), cpu


def sleep_run(period_ms: float, ticks: int) -> np.ndarray:
    """Wake-up times (ns) of a relative timer: sleep one period after each tick's work."""
    woke = []
    for _ in range(ticks):
        time.sleep(period_ms / 1e3)
        woke.append(time.monotonic_ns())
        _work()
    return np.array(woke)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="per period and timer")
    args = ap.parse_args()
    rows = []
    for period_ms in PERIODS_MS:
        ticks = max(20, round(args.seconds * 1000 / period_ms))
        stolen = steal_ms()
        woke, due, cpu = pacer_run(period_ms, ticks)
        stolen = steal_ms() - stolen
        base = sleep_run(period_ms, ticks)
        period_ns = period_ms * 1e6
        err = np.abs(np.diff(woke) - period_ns) / 1e6
        base_err = np.abs(np.diff(base) - period_ns) / 1e6
        late = (woke - due) / 1e6
        base_drift = (base[-1] - base[0] - (ticks - 1) * period_ns) / 1e6
        rows.append(
            (
                period_ms,
                ticks,
                err.mean(),
                np.percentile(err, 99),
                100 * np.percentile(err, 99) / period_ms,
                late.max(),
                (woke[-1] - due[-1]) / 1e6,
                100 * cpu,
                np.percentile(base_err, 99),
                100 * np.percentile(base_err, 99) / period_ms,
                base_drift,
                stolen,
            )
        )
        print(f"  {period_ms} ms done", flush=True)
    print()
    print(
        "| period ms | ticks | mean error ms | p99 error ms | p99 / period | worst late ms "
        "| drift at end ms | timer CPU | sleep-loop p99 ms | sleep-loop p99 / period "
        "| sleep-loop drift ms | VM steal ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r[0]} | {r[1]} | {r[2]:.3f} | {r[3]:.3f} | {r[4]:.2f} % | {r[5]:.2f} "
            f"| {r[6]:+.3f} | {r[7]:.1f} % | {r[8]:.3f} | {r[9]:.1f} % | {r[10]:+.0f} "
            f"| {r[11]:.0f} |"
        )
    r33 = next(r for r in rows if r[0] == 33)
    print()
    print(
        f"At 33 ms: p99 error {r33[3]:.3f} ms = {r33[4]:.2f} % of the period (original bar "
        f"15 %: {15 / max(r33[4], 1e-9):.0f}x inside it; ours: p99 <= 2 ms). The sleep loop "
        f"drifts {r33[10]:+.0f} ms over {r33[1]} ticks; the pacer ends {r33[6]:+.3f} ms from "
        "its schedule."
    )


if __name__ == "__main__":
    main()
