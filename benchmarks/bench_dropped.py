"""Dropped frames: identity switches, lost markers and FAPs with frames dropped in bursts.

Population subjects (never tuned on) × `turn30` and `speech`, 10 s each, with 0, 25 % and 50 %
of the frames after the neutral start dropped in bursts of 1-5 (`facecap synth --drop`), as a
busy machine or a USB webcam drops them. The baseline in the same run is the same takes with
no frame dropped. Targets (issue 13): 0 switches and ≤ 1 % of visible markers lost with up to
half the frames dropped.

    python benchmarks/bench_dropped.py [--subjects 10] [--first 1000] [--workers 2]

Prints one table (medians over subjects, worst in brackets) and the takes missing a target.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from facecap.process.pipeline import process_session
from facecap.synth import SynthParams, synthesize
from facecap.synth.evaluate import fap_series, read_track_arrays, score_faps, score_tracking
from facecap.synth.truth import GroundTruth

SCENARIOS = ("turn30", "speech")
SHARES = (0.0, 0.25, 0.5)


def one_take(job: tuple[int, str, float, float, str]) -> dict:
    subject, scenario, share, seconds, root = job
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        d = Path(tmp)
        seed = 7919 * subject + SCENARIOS.index(scenario)
        params = SynthParams(seconds=seconds, seed=seed, subject=str(subject), drop=share)
        r = synthesize(scenario, d / "take.mcap", params)
        g = GroundTruth.load(r.truth_path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the dropped-frames warning: the point here
            res = process_session(r.session_path, d / "out")
        a = read_track_arrays(res.tracks_path, len(g.time_ns), len(g.meta["marker_names"]))
        t = score_tracking(a["xy"], g, int(a["start"]))
        report = json.loads(res.report_path.read_text())
        corr = [
            f.correlation
            for f in score_faps(
                fap_series(res.fap_path, report["fapu_mm"], g, report["faps"].get("not_measured"))
            )
        ]
        return {
            "subject": subject,
            "scenario": scenario,
            "share": share,
            "dropped": report["dropped_frames"],
            "switches": t.switches,
            "lost_pct": t.lost_pct,
            "on_hidden": t.on_hidden,
            "rms_px": t.rms_px,
            "fap_corr": float(np.nanmedian(corr)) if corr else float("nan"),
            "corrections": report["identity_corrections"],
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=10)
    ap.add_argument("--first", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write every row here")
    args = ap.parse_args()
    subjects = range(args.first, args.first + args.subjects)
    with tempfile.TemporaryDirectory() as root:
        jobs = [
            (s, sc, share, args.seconds, root)
            for sc in SCENARIOS
            for share in SHARES
            for s in subjects
        ]
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(one_take, jobs))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    print(
        f"\n### {args.subjects} population subjects (from {args.first}) × turn30, speech, "
        f"{args.seconds:g} s, frames dropped in bursts of 1-5\n"
    )
    print(
        "| scenario | dropped | takes | switches (worst) | lost % median (worst) "
        "| centre RMS px (worst) | FAP median corr (worst) | frames put right | missing a target |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    misses = []
    for sc in SCENARIOS:
        for share in SHARES:
            rs = [r for r in rows if r["scenario"] == sc and r["share"] == share]
            lost = [r["lost_pct"] for r in rs]
            rms = [r["rms_px"] for r in rs]
            fap = [r["fap_corr"] for r in rs]
            bad = [r for r in rs if r["switches"] or r["lost_pct"] > 1.0 or r["on_hidden"]]
            misses += bad
            print(
                f"| {sc} | {share:.0%} | {len(rs)} | {sum(r['switches'] for r in rs)} "
                f"({max(r['switches'] for r in rs)}) | {np.median(lost):.2f} ({max(lost):.2f}) "
                f"| {np.median(rms):.4f} ({max(rms):.4f}) | {np.median(fap):.3f} ({min(fap):.3f}) "
                f"| {int(np.median([r['corrections'] for r in rs]))} | {len(bad)} |"
            )
    for r in misses:
        print(
            f"subject {r['subject']} {r['scenario']} {r['share']:.0%}: {r['switches']} switches, "
            f"{r['lost_pct']:.2f} % lost, {r['on_hidden']} on hidden markers"
        )


if __name__ == "__main__":
    main()
