"""Head-motion removal and FAP accuracy against the synthetic truth (issue 5's tables).

    python benchmarks/bench_rectify.py [--seconds 12] [--seed 3]

1. Neutral-view position error RMS (mm) of the moving markers by the largest head angle in the
   frame, for `square`, `multi` (on the 8-reference-marker example layout) and `pose3d`, plus the
   one-camera limit: the error left with the true head pose and true marker depths when each
   marker is taken to move on its face plane (one camera cannot see motion toward it).
2. FAPs against the truth on `speech`: correlation and RMS error as a share of the truth's range.
3. The original FAP checks: only the left brow, only the lips, only the jaw move — the largest
   value of a FAP that should stay still.
4. A/V sync: the click in the exported WAV against the flash frame's time.
Everything runs end to end: synth → facecap process (outputs read back from OUT/).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from facecap.layout import load_layout
from facecap.process.audio import find_click
from facecap.process.pipeline import ProcessParams, process_session
from facecap.process.rectify import RectifyMethod, RectifyParams
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.evaluate import (
    ANGLE_BINS_DEG,
    binned_rms,
    fap_series,
    head_angle_deg,
    limit_xy,
    neutral_error_mm,
    read_track_arrays,
    score_faps,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "layouts" / "two-squares.toml"


def rectification_table(root: Path, seconds: float, seed: int) -> None:
    rows: dict[str, dict[str, list[list[float]]]] = {}
    for scenario in ("turn15", "turn30", "turn45", "mixed"):
        for layout_path in (None, EXAMPLE):
            layout = load_layout(layout_path)
            tag = f"{scenario}{'-8ref' if layout_path else ''}"
            r = synthesize(
                tag.split("-8ref")[0],
                root / f"{tag}.mcap",
                SynthParams(seconds=seconds, seed=seed),
                layout=layout,
                overwrite=True,
            )
            g = GroundTruth.load(r.truth_path)
            soft = ~layout.rigid
            methods = (
                [RectifyMethod.MULTI, RectifyMethod.POSE3D]
                if layout_path
                else [RectifyMethod.SQUARE, RectifyMethod.POSE3D]
            )
            for method in methods:
                p = ProcessParams(
                    rectify=RectifyParams(method=method),
                    layout_path=None if layout_path is None else str(layout_path),
                )
                res = process_session(r.session_path, root / f"out-{tag}-{method.value}", p)
                tracks = read_track_arrays(res.tracks_path, len(g.time_ns), len(layout))
                start = int(tracks["start"])
                err = neutral_error_mm(tracks["rxy"], g)[start:]
                name = f"{method.value}{' (8 ref)' if layout_path else ''}"
                rows.setdefault(name, {}).setdefault("all", []).append(
                    [err[:, soft], head_angle_deg(g.head_ypr_deg[start:])]
                )
            if layout_path is None:
                err = neutral_error_mm(limit_xy(g), g)
                rows.setdefault("one-camera limit", {}).setdefault("all", []).append(
                    [err[:, soft], head_angle_deg(g.head_ypr_deg)]
                )
    print("### Neutral-view position error RMS, mm, moving markers, by the frame's head angle")
    print(
        f"(takes turn15, turn30, turn45, mixed; {seconds:g} s each, seed {seed}; from the "
        "tracked positions in OUT/X.tracks.csv, not the truth's)"
    )
    print()
    print(
        "| method | " + " | ".join(f"{lo:g}–{min(hi, 45):g}°" for lo, hi in ANGLE_BINS_DEG) + " |"
    )
    print("|---|" + "---|" * len(ANGLE_BINS_DEG))
    table = {}
    for name, d in rows.items():
        err = np.concatenate([e for e, _ in d["all"]])
        ang = np.concatenate([a for _, a in d["all"]])
        table[name] = binned_rms(err, ang)
        print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in table[name]) + " |")
    lim = table["one-camera limit"]
    bar = [1.25 * v + 0.1 for v in lim]
    print("| pose3d target: 1.25 × limit + 0.1 | " + " | ".join(f"{v:.3f}" for v in bar) + " |")
    ok = (
        all(p <= b for p, b in zip(table["pose3d"], bar, strict=True)) and table["pose3d"][0] <= 0.3
    )
    print()
    print(f"pose3d within target in every bin and ≤ 0.3 mm within 10°: {'yes' if ok else 'NO'}")
    print()


def fap_tables(root: Path, seconds: float, seed: int) -> None:
    print("### FAPs against the truth (pose3d, default layout)")
    print()
    checks = {"speech": None, "brow-left": {31, 33, 35}, "lips": None, "jaw": None}
    for scenario in checks:
        r = synthesize(
            scenario,
            root / f"fap-{scenario}.mcap",
            SynthParams(seconds=seconds, seed=seed),
            overwrite=True,
        )
        g = GroundTruth.load(r.truth_path)
        res = process_session(r.session_path, root / f"fap-out-{scenario}")
        report = json.loads(res.report_path.read_text())
        assert res.fap_path is not None
        series = fap_series(res.fap_path, report["fapu_mm"], g, report["faps"].get("not_measured"))
        scores = {f.number: f for f in score_faps(series)}
        moving = [s for s in series if s[0] in scores]
        still = [s for s in series if s[0] not in scores]
        if scenario == "speech":
            print("| FAP | truth range (FAPU) | correlation | RMS error / range |")
            print("|---|---|---|---|")
            for number in (3, 5, 10, 11, 52, 53, 54, 57, 58, 59, 60):
                f = scores[number]
                print(
                    f"| {number} | {f.range_fapu:.0f} | {f.correlation:.4f} "
                    f"| {100 * f.rms_share:.1f} % |"
                )
            print()
            print("Targets: correlation ≥ 0.98 and RMS error within 5 % of the range.")
            print()
            print(
                "| check | FAPs that move (truth) | largest still FAP, ours (FAPU) | "
                "smallest moving range |"
            )
            print("|---|---|---|---|")
        else:
            big = max(still, key=lambda s: np.max(np.abs(s[1])))
            print(
                f"| only {scenario} | {', '.join(str(m[0]) for m in moving)} | FAP {big[0]}: "
                f"{np.max(np.abs(big[1])):.0f} | {min(np.ptp(m[2]) for m in moving):.0f} |"
            )
        if scenario == "speech":
            click = find_click(res.wav_path)
            flash = (g.meta["flash_time_ns"] - g.time_ns[0]) / 1e9
            sync = (click - flash) * 1000
    print()
    print(
        f"A/V sync: the click in the exported WAV lies {sync:+.3f} ms from the flash frame "
        "(target: within 1 ms)."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rectification_table(Path(tmp), args.seconds, args.seed)
        fap_tables(Path(tmp), args.seconds, args.seed)


if __name__ == "__main__":
    main()
