"""Every face, not only ours: random population subjects through `facecap process`.

For each of N subjects (drawn by `facecap synth --subject K`, seeds not tuned on) and each of
`still`, `speech`, `turn30` and `brow-left` (10 s), a take is synthesized, processed with the
default layout and parameters (nothing about the subject given), and scored against its truth:

- identification: the take processed, and every marker at the neutral frame within 1 px of its
  own truth (a marker assigned wrongly counts);
- tracking: centre error RMS (px), lost (% of visible), identity switches;
- head pose on `still` (the head does not move): the largest excursion of the reported pose
  from the truth in any frame (degrees; mm of translation);
- head-motion removal: `still` RMS (mm) above the tracking noise (the centre error of the
  moving markers, in mm at their depth); `turn30` RMS by 10° bin of head angle against the
  one-camera limit (true pose and depths; target 1.25 × limit + 0.1 mm, ≤ 0.3 mm within 10°);
- FAPs: median correlation of the moving FAPs (`speech`, `turn30`); on `brow-left` (only the
  subject's left brow moves) the largest FAP that should be still, as a share of the smallest
  moving FAP's range (≤ 10 %; the default face 4 %).

    python benchmarks/bench_subjects.py [--subjects 50] [--first 1000] [--workers 2]

Prints per-take rows for every take that misses a target, then one summary table. Wall time is
dominated by rendering (~30 ms a frame); two workers on two cores take ~15 minutes for 50.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from facecap.errors import FacecapError
from facecap.layout import load_layout
from facecap.process.pipeline import ProcessParams, process_session
from facecap.synth import SynthParams, synthesize
from facecap.synth.evaluate import (
    ANGLE_BINS_DEG,
    binned_rms,
    fap_series,
    head_angle_deg,
    limit_xy,
    neutral_error_mm,
    read_track_arrays,
    score_faps,
    score_tracking,
)
from facecap.synth.mocap import animface_layout
from facecap.synth.truth import GroundTruth

SCENARIOS = ("still", "speech", "turn30", "brow-left")
#: brow-left: the largest FAP that should be still, as a share of the smallest moving FAP's
#: range (the default face: 7 of 163 FAPU, 4 %).
ISOLATION = 0.10
ANIMFACE = Path(__file__).resolve().parents[1] / "examples/data/animface/CheeksMoCap.npz"


def one_take(job: tuple[int | str, str, float, str]) -> dict:
    """Synthesize, process and score one take; `subject` a population number or a path to an
    AnimFace capture (the real performer's geometry, `facecap.synth.mocap.animface_layout`)."""
    subject, scenario, seconds, root = job
    layout = load_layout()
    soft = ~layout.rigid
    out: dict = {"subject": subject, "scenario": scenario}
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        d = Path(tmp)
        if isinstance(subject, int):
            seed = 7919 * subject + SCENARIOS.index(scenario)
            params = SynthParams(seconds=seconds, seed=seed, subject=str(subject))
            wears = None
        else:
            params = SynthParams(seconds=seconds, seed=11 + SCENARIOS.index(scenario))
            wears = animface_layout(subject, layout)
            out["subject"] = "animface"
        r = synthesize(scenario, d / "take.mcap", params, layout=wears)
        g = GroundTruth.load(r.truth_path)
        try:
            res = process_session(r.session_path, d / "out", ProcessParams())
        except FacecapError as e:
            out["error"] = str(e).splitlines()[0][-160:]
            return out
        arrays = read_track_arrays(res.tracks_path, len(g.time_ns), len(layout))
        start = int(arrays["start"])
        xy, rxy = arrays["xy"], arrays["rxy"]
        neutral = int(res.neutral_frame)
        off = np.hypot(*(xy[neutral] - g.image_xy_px[neutral]).T)
        out["wrong_ids"] = int(np.sum(~(off < 1.0)))
        t = score_tracking(xy, g, start)
        out |= {"rms_px": t.rms_px, "lost_pct": t.lost_pct, "switches": t.switches}
        err = neutral_error_mm(rxy, g)[start:, soft]
        angle = head_angle_deg(g.head_ypr_deg[start:])
        if scenario == "still":
            mm_per_px = g.xyz_cam_mm[start:, :, 2] / g.camera_matrix[0, 0]
            noise = (np.hypot(*(xy - g.image_xy_px).transpose(2, 0, 1)) * 1.0)[start:]
            noise_mm = (noise * mm_per_px)[:, soft]
            ok = np.isfinite(err) & np.isfinite(noise_mm)
            out["rect_mm"] = float(np.sqrt(np.mean(err[ok] ** 2)))
            out["noise_mm"] = float(np.sqrt(np.mean(noise_mm[ok] ** 2)))
            head = np.genfromtxt(
                res.tracks_path.with_name(res.tracks_path.name.replace(".tracks", ".head")),
                delimiter=",",
                names=True,
            )
            frames = head["frame"].astype(np.intp)
            ypr = np.stack([head["yaw"], head["pitch"], head["roll"]], 1)
            e_deg = np.abs(ypr - g.head_ypr_deg[frames])
            shift = np.stack([head["tx"], head["ty"], head["tz"]], 1)
            true_shift = g.head_t_mm[frames] - g.head_t_mm[neutral]
            e_mm = np.linalg.norm(shift - true_shift, axis=1)
            out["pose_deg"] = float(np.nanmax(e_deg))
            out["pose_mm"] = float(np.nanmax(e_mm))
        if scenario == "turn30":
            out["bins"] = binned_rms(err, angle)
            lim = neutral_error_mm(limit_xy(g), g)[start:, soft]
            out["limit"] = binned_rms(lim, angle)
        if scenario != "still" and res.fap_path is not None:
            report = json.loads(res.report_path.read_text())
            series = fap_series(
                res.fap_path, report["fapu_mm"], g, report["faps"].get("not_measured")
            )
            scores = score_faps(series)
            if scenario == "brow-left":
                # Only the left brow moves: our largest still FAP against the smallest range
                # of a moving one (FAPU).
                moving = {f.number for f in scores}
                still = max(np.nanmax(np.abs(s[1])) for s in series if s[0] not in moving)
                out["isolation"] = float(still / min(f.range_fapu for f in scores))
            else:
                corr = [f.correlation for f in scores]
                out["fap_corr"] = float(np.nanmedian(corr)) if corr else float("nan")
    return out


def misses(row: dict) -> list[str]:
    if "error" in row:
        return ["not identified: " + row["error"]]
    why = []
    if row["wrong_ids"]:
        why.append(f"{row['wrong_ids']} marker(s) identified wrongly")
    if not row["rms_px"] <= 0.025:
        why.append(f"centre {row['rms_px']:.4f} px")
    if not row["lost_pct"] <= 0.5:
        why.append(f"lost {row['lost_pct']:.2f} %")
    if row["switches"]:
        why.append(f"{row['switches']} switches")
    if "pose_deg" in row:
        if not (row["pose_deg"] <= 0.3 and row["pose_mm"] <= 1.0):
            why.append(f"still pose excursion {row['pose_deg']:.2f}° / {row['pose_mm']:.2f} mm")
        if not row["rect_mm"] - row["noise_mm"] <= 0.05:
            why.append(f"still rectify {row['rect_mm']:.3f} mm vs noise {row['noise_mm']:.3f}")
    if "bins" in row:
        for (lo, hi), v, lim in zip(ANGLE_BINS_DEG, row["bins"], row["limit"], strict=True):
            if np.isfinite(v) and hi <= 31 and not v <= 1.25 * lim + 0.1:
                why.append(f"turn30 {lo:g}-{hi:g}° {v:.3f} mm > 1.25 × {lim:.3f} + 0.1")
        if not row["bins"][0] <= 0.3:
            why.append(f"turn30 0-10° {row['bins'][0]:.3f} mm > 0.3")
    if "isolation" in row and not row["isolation"] <= ISOLATION:
        why.append(f"brow-left: a still FAP reached {100 * row['isolation']:.1f} % of the moving")
    if "fap_corr" in row and not row["fap_corr"] >= 0.98:
        why.append(f"FAP median correlation {row['fap_corr']:.3f}")
    return why


def summary(rows: list[dict]) -> None:
    print(
        "| scenario | takes | identified | wrong ids | centre RMS px (worst) | lost % (worst) "
        "| switches | other figure (worst) | takes missing a target |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for sc in SCENARIOS:
        rs = [r for r in rows if r["scenario"] == sc]
        okr = [r for r in rs if "error" not in r]
        if not okr:
            print(f"| {sc} | {len(rs)} | 0 | | | | | | {len(rs)} |")
            continue
        rms = np.array([r["rms_px"] for r in okr])
        lost = np.array([r["lost_pct"] for r in okr])
        if sc == "brow-left":
            iso = np.array([r["isolation"] for r in okr])
            other = f"largest still FAP / smallest moving range {100 * np.median(iso):.1f} % "
            other += f"({100 * iso.max():.1f} %)"
        elif sc == "still":
            pd = max(r["pose_deg"] for r in okr)
            pm = max(r["pose_mm"] for r in okr)
            above = max(r["rect_mm"] - r["noise_mm"] for r in okr)
            other = f"pose excursion {pd:.2f}° / {pm:.2f} mm; rectify above noise {above:+.3f} mm"
        else:
            fc = np.array([r.get("fap_corr", np.nan) for r in okr])
            other = f"FAP median corr {np.nanmedian(fc):.3f} ({np.nanmin(fc):.3f})"
            if sc == "turn30":
                worst = [
                    max(
                        r["bins"][k] - (1.25 * r["limit"][k] + 0.1)
                        for r in okr
                        if np.isfinite(r["bins"][k])
                    )
                    for k in range(3)
                ]
                other += "; bins − target (worst) " + " / ".join(f"{w:+.3f}" for w in worst)
        print(
            f"| {sc} | {len(rs)} | {len(okr)} | {sum(r['wrong_ids'] for r in okr)} "
            f"| {np.median(rms):.4f} ({rms.max():.4f}) | {np.median(lost):.2f} ({lost.max():.2f}) "
            f"| {sum(r['switches'] for r in okr)} | {other} "
            f"| {sum(1 for r in rs if misses(r))} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=50)
    ap.add_argument("--first", type=int, default=1000, help="first subject number")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write every row here")
    ap.add_argument(
        "--animface",
        type=Path,
        default=ANIMFACE,
        help="an AnimFace capture whose performer is one more subject (skipped if missing)",
    )
    a = ap.parse_args()
    subjects: list[int | str] = list(range(a.first, a.first + a.subjects))
    if a.animface.exists():
        subjects.append(str(a.animface))
    jobs = [(s, sc, a.seconds, tempfile.gettempdir()) for s in subjects for sc in SCENARIOS]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(one_take, jobs))
    for r in rows:
        why = misses(r)
        if why:
            print(f"subject {r['subject']} {r['scenario']}: " + "; ".join(why))
    print()
    print(
        f"### {a.subjects} population subjects (from {a.first}) × {', '.join(SCENARIOS)}, "
        f"{a.seconds:g} s each, default layout and parameters"
    )
    print()
    summary([r for r in rows if r["subject"] != "animface"])
    real = [r for r in rows if r["subject"] == "animface"]
    if real:
        print()
        print("AnimFace performer (a real person's marker geometry), default layout:")
        print()
        summary(real)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
