"""`facecap process` against OpenCV's SimpleBlobDetector detecting alone: issue 14's speed target.

Wall time, as a user waits for it: `facecap process` with all default outputs must finish a
take at least as fast as SimpleBlobDetector only detects its frames (decoded beforehand, in
memory). Two takes: one not rendered by facecap (`reference_render`: another renderer's
frames, noise in every pixel before the floor; 120 s by default) and one of facecap's own
`synthesize` (60 s), both the `speech` scenario at 640×480, 30 fps.

Every measurement runs in a fresh Python process (as ``facecap process`` does), rows
interleaved repeat by repeat; with ``--before DIR`` (another checkout of facecap, e.g.
``git worktree add /tmp/before main``) the same rows are measured on that code as well,
alternately with this one, in the same run. Rows:

- read and decode the session alone;
- SimpleBlobDetector ``detect()`` alone on the decoded frames (the baseline);
- facecap tracking alone: session file → ``X.tracks.csv`` (no head-motion removal or FAPs);
- ``process_session`` with all default outputs, wall and CPU time, and its stages from
  ``X.report.json``; the same call again in the same process (``warm``: the difference is the
  per-process start, mostly loading the compiled kernels);
- the imports ``facecap process`` pays before it starts (``facecap.process.pipeline``).

Ratios are "× SimpleBlobDetector": its wall time over the row's, both medians of this run (> 1:
faster than it). The machine's load average is printed; on a shared machine quote ratios
within one run.

    python benchmarks/bench_process_speed.py [--ref-seconds 120] [--own-seconds 60]
        [--repeat 3] [--takes DIR] [--before DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
STAGES = ("track", "rectify_and_faps", "export")
#: Rows in measuring order, and those measured on this code only (not on ``--before``).
KINDS = ("decode", "sbd", "track", "process")
KINDS_HERE = ("decode", "sbd", "track")


def _cpu_s() -> float:
    """CPU seconds of this process (every thread) and of its waited-for children."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


# --- takes --------------------------------------------------------------------------------------


def reference_take(path: Path, seconds: float, seed: int) -> None:
    """A `speech` take whose frames `reference_render` forms (another renderer than facecap's),
    audio and timestamps as `facecap.synth.synthesize` writes them."""
    sys.path.insert(0, str(HERE))
    from reference_render import render

    from facecap.session import SessionMeta, SessionWriter
    from facecap.synth import AUDIO_BLOCK, EPOCH_NS, SynthParams, SynthTake

    take = SynthTake("speech", SynthParams(seconds=seconds, seed=seed))
    p = take.params
    meta = SessionMeta(
        width=p.width,
        height=p.height,
        fps=p.fps,
        video_source="benchmarks/reference_render.py",
        audio_source="synthetic",
        pixel_floor=p.pixel_floor,
        audio_sample_rate_hz=p.audio_rate_hz,
        audio_channels=p.audio_channels,
        clock_origin_ns=EPOCH_NS,
    )
    times_ns = take.time_ns(take.frame_times_s)
    audio_t0, rate = int(take.time_ns(take.audio.start_s)), p.audio_rate_hz
    end = round((p.seconds - take.audio.start_s) * rate)
    sample = 0
    with SessionWriter(path, meta, overwrite=True) as writer:

        def audio_until(t_ns: float) -> None:
            nonlocal sample
            while sample < end and audio_t0 + sample * 1_000_000_000 // rate <= t_ns:
                n = min(AUDIO_BLOCK, end - sample)
                block = take.audio.samples(sample, n)[:, : p.audio_channels]
                writer.write_audio(block, audio_t0 + sample * 1_000_000_000 // rate)
                sample += n

        for k, t in enumerate(take.frame_times_s):
            audio_until(int(times_ns[k]))
            writer.write_frame(render(take, float(t), k), int(times_ns[k]), k)
        audio_until(float("inf"))


def make_takes(folder: Path, ref_seconds: float, own_seconds: float, seed: int) -> list[Path]:
    """The two takes in `folder`, made unless there already."""
    from facecap.synth import SynthParams, synthesize

    ref = folder / f"reference_speech_{ref_seconds:g}s.mcap"
    own = folder / f"facecap_speech_{own_seconds:g}s.mcap"
    if not ref.exists():
        reference_take(ref, ref_seconds, seed)
    if not own.exists():
        synthesize("speech", own, SynthParams(seconds=own_seconds, seed=seed))
    return [ref, own]


# --- one measurement, in a fresh process ------------------------------------------------------


def _sbd_detector() -> Any:
    sys.path.insert(0, str(HERE))
    from bench_tracking import sbd_detector

    return sbd_detector()


def worker(kind: str, session: Path, out: Path) -> dict[str, Any]:
    """Measure `kind` on `session` in this (fresh) process."""
    t0, c0 = time.perf_counter(), _cpu_s()
    if kind == "imports":
        import facecap.process.pipeline  # noqa: F401

        return {"wall": time.perf_counter() - t0, "cpu": _cpu_s() - c0}
    from facecap.session import open_session

    if kind == "decode":
        with open_session(session) as s:
            for _ in s.frames():
                pass
        return {"wall": time.perf_counter() - t0, "cpu": _cpu_s() - c0}
    if kind == "sbd":
        with open_session(session) as s:
            frames = [f.image for f in s.frames()]
        detector = _sbd_detector()
        detector.detect(frames[0])
        t0, c0 = time.perf_counter(), _cpu_s()
        for f in frames:
            detector.detect(f)
        return {"wall": time.perf_counter() - t0, "cpu": _cpu_s() - c0, "frames": len(frames)}
    from facecap.process.pipeline import ProcessParams, process_session

    if kind == "track":
        from facecap.layout import load_layout
        from facecap.process.export import write_tracks
        from facecap.process.tracking import track_session

        t0, c0 = time.perf_counter(), _cpu_s()
        p, layout = ProcessParams(), load_layout(None)
        out.mkdir(parents=True, exist_ok=True)
        take = track_session(session, layout, p, out)
        csv = out / f"{session.stem}.tracks.csv"
        write_tracks(csv, layout.names, take.frame, take.time_s, take.xy, None, take.found)
        return {"wall": time.perf_counter() - t0, "cpu": _cpu_s() - c0}
    runs = []
    for _ in range(2):  # cold (as `facecap process` runs), then warm in the same process
        t0, c0 = time.perf_counter(), _cpu_s()
        res = process_session(session, out)
        runs.append(
            {
                "wall": time.perf_counter() - t0,
                "cpu": _cpu_s() - c0,
                "stages": {k: res.report["timings_s"][k] for k in STAGES},
            }
        )
    return {**runs[0], "warm_wall": runs[1]["wall"], "warm_cpu": runs[1]["cpu"]}


def measure(code: Path, kind: str, session: Path, out: Path) -> dict[str, Any]:
    """`worker(kind, …)` in a fresh interpreter running the facecap at `code`."""
    env = dict(os.environ, PYTHONPATH=str(code))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, str(session), str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{kind} on {session.name} with {code} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# --- the table --------------------------------------------------------------------------------


def _median(runs: list[dict[str, Any]], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref-seconds", type=float, default=120.0)
    ap.add_argument("--own-seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3, help="runs of each row (median)")
    ap.add_argument("--takes", type=Path, help="keep the takes here (made if missing)")
    ap.add_argument("--before", type=Path, help="another facecap checkout to measure alike")
    ap.add_argument("--worker", nargs=3, metavar=("KIND", "SESSION", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        kind, session, out = args.worker
        print(json.dumps(worker(kind, Path(session), Path(out))))
        return
    codes = [("this code", ROOT)] + ([("before", args.before.resolve())] if args.before else [])
    loads = [os.getloadavg()]
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        folder = args.takes or tmp
        folder.mkdir(parents=True, exist_ok=True)
        takes = make_takes(folder, args.ref_seconds, args.own_seconds, args.seed)
        loads.append(os.getloadavg())
        runs: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
        imports: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in codes}
        for _ in range(args.repeat):
            for take in takes:
                for kind in KINDS:
                    for name, code in codes:
                        if name != "this code" and kind in KINDS_HERE:
                            continue
                        out = tmp / "out" / name.replace(" ", "_") / take.stem
                        r = measure(code, kind, take, out)
                        runs.setdefault((take.name, kind, name), []).append(r)
            for name, code in codes:
                imports[name].append(measure(code, "imports", takes[0], tmp))
            loads.append(os.getloadavg())
    print_table(takes, codes, runs, imports, loads, args.repeat, time.perf_counter() - started)


@dataclass(frozen=True)
class Row:
    """What every row of one take's table shares: the take, its frames, SBD's wall time."""

    take: str
    frames: int
    sbd_wall: float


def _row(base: Row, label: str, code: str, wall: float, cpu: float | None) -> None:
    c = "" if cpu is None else f"{cpu:.2f}"
    print(
        f"| {base.take} | {code} | {label} | {wall:.2f} | {c} | {base.frames / wall:.0f} "
        f"| {base.sbd_wall / wall:.2f} |"
    )


def print_table(
    takes: list[Path],
    codes: list[tuple[str, Path]],
    runs: dict[tuple[str, str, str], list[dict[str, Any]]],
    imports: dict[str, list[dict[str, Any]]],
    loads: list[tuple[float, float, float]],
    repeat: int,
    seconds: float,
) -> None:
    one = [x[0] for x in loads]
    print(
        f"Wall and CPU seconds, median of {repeat} fresh processes per row, rows interleaved; "
        f"{os.cpu_count()} CPUs, load average (1 min) {min(one):.1f}-{max(one):.1f} during the "
        f"run. × SBD: SimpleBlobDetector's detect() wall time over the row's (> 1: faster)."
    )
    print()
    print("| take | code | what | wall s | CPU s | fps (wall) | × SBD |")
    print("|---|---|---|---|---|---|---|")
    for take in takes:
        sbd = runs[(take.name, "sbd", "this code")]
        sbd_wall = _median(sbd, "wall")
        base = Row(take.stem, sbd[0]["frames"], sbd_wall)

        def row(label: str, code: str, wall: float, cpu: float | None, base: Row = base) -> None:
            _row(base, label, code, wall, cpu)

        dec = runs[(take.name, "decode", "this code")]
        row("read + decode the session alone", "", _median(dec, "wall"), _median(dec, "cpu"))
        row("**SimpleBlobDetector detect() alone** (baseline)", "", sbd_wall, _median(sbd, "cpu"))
        tr = runs[(take.name, "track", "this code")]
        row("facecap tracking alone → tracks.csv", "", _median(tr, "wall"), _median(tr, "cpu"))
        for name, _ in codes:
            pr = runs[(take.name, "process", name)]
            label = "**facecap process, default outputs**"
            wall = _median(pr, "wall")
            row(label, name, wall, _median(pr, "cpu"))
            for stage in STAGES:
                s = statistics.median(r["stages"][stage] for r in pr)
                row(f"  stage: {stage}", name, s, None)
            warm = _median(pr, "warm_wall")
            row("  process again, same process (warm)", name, warm, _median(pr, "warm_cpu"))
            print(
                f"| {take.stem} | {name} | per-process start (cold − warm) | {wall - warm:.2f} "
                "| | | |"
            )
    print()
    for name, _ in codes:
        w = _median(imports[name], "wall")
        print(f"Imports before `facecap process` starts ({name}): {w:.2f} s wall.")
    print(f"Frames: {', '.join(f'{t.stem}' for t in takes)}; benchmark {seconds:.0f} s.")


if __name__ == "__main__":
    main()
