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

from facecap.fap import FAP_TABLE, FapuProfile
from facecap.layout import load_layout
from facecap.process.audio import find_click
from facecap.process.export import read_tracks
from facecap.process.fapfile import read_fap
from facecap.process.pipeline import ProcessParams, process_session
from facecap.process.rectify import RectifyMethod, RectifyParams
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.render import rotation_matrix

BINS = ((0, 10), (10, 20), (20, 30), (30, 45.5))
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "layouts" / "two-squares.toml"


def angle_deg(ypr: np.ndarray) -> np.ndarray:
    r = rotation_matrix(ypr)
    return np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def limit_xy(g: GroundTruth) -> np.ndarray:
    """Neutral view from the true pose and true neutral depths, markers on their face plane."""
    k, r, t = g.camera_matrix, g.head_R, g.head_t_mm
    rays = np.concatenate([g.image_xy_px, np.ones((*g.image_xy_px.shape[:2], 1))], -1)
    d = np.einsum("fji,fnj->fni", r, rays @ np.linalg.inv(k).T)
    c = -np.einsum("fji,fj->fi", r, t)
    s = (g.neutral_mm[None, :, 2] - c[:, None, 2]) / d[..., 2]
    x = c[:, None] + s[..., None] * d
    p = (x @ r[0].T + t[0]) @ k.T
    out = p[..., :2] / p[..., 2:3]
    out[~g.visible] = np.nan
    return out


def bin_rms(err_mm: np.ndarray, angle: np.ndarray) -> list[float]:
    out = []
    for lo, hi in BINS:
        m = (angle >= lo) & (angle < hi)
        e = err_mm[m]
        out.append(float(np.sqrt(np.nanmean(e**2))) if m.any() and np.isfinite(e).any() else np.nan)
    return out


def tracks_rxy(path: Path, m: int) -> tuple[np.ndarray, np.ndarray]:
    t = read_tracks(path)
    return t["frame"].reshape(-1, m)[:, 0], np.stack([t["rx"], t["ry"]], -1).reshape(-1, m, 2)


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
            mm_per_px = g.xyz_cam_mm[0, :, 2] / g.camera_matrix[0, 0]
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
                frames, rxy = tracks_rxy(res.tracks_path, len(layout))
                err = np.hypot(*(rxy - g.neutral_xy_px[frames]).transpose(2, 0, 1)) * mm_per_px
                name = f"{method.value}{' (8 ref)' if layout_path else ''}"
                rows.setdefault(name, {}).setdefault("all", []).append(
                    [err[:, soft], angle_deg(g.head_ypr_deg[frames])]
                )
            if layout_path is None:
                lim = limit_xy(g)
                err = np.hypot(*(lim - g.neutral_xy_px).transpose(2, 0, 1)) * mm_per_px
                rows.setdefault("one-camera limit", {}).setdefault("all", []).append(
                    [err[:, soft], angle_deg(g.head_ypr_deg)]
                )
    print("### Neutral-view position error RMS, mm, moving markers, by the frame's head angle")
    print(
        f"(takes turn15, turn30, turn45, mixed; {seconds:g} s each, seed {seed}; from the "
        "tracked positions in OUT/X.tracks.csv, not the truth's)"
    )
    print()
    print("| method | " + " | ".join(f"{lo}–{hi:g}°" for lo, hi in BINS) + " |")
    print("|---|" + "---|" * len(BINS))
    table = {}
    for name, d in rows.items():
        err = np.concatenate([e for e, _ in d["all"]])
        ang = np.concatenate([a for _, a in d["all"]])
        table[name] = bin_rms(err, ang)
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
        fap = read_fap(res.fap_path)
        report = json.loads(res.report_path.read_text())
        ours_fapu = FapuProfile.from_dict(report["fapu_mm"])
        true_fapu = FapuProfile.from_dict(g.meta["fapu_mm"])
        n = min(len(fap.values), len(g.time_ns))
        # The .fap is on a uniform grid from the first frame; the truth at the frames' times.
        t_grid = np.arange(n) / fap.fps
        t_true = (g.time_ns - g.time_ns[0]) / 1e9
        moving, still = [], []
        for j, number in enumerate(fap.numbers):
            if number in (48, 49, 50):
                continue
            unit = next(f.unit for f in FAP_TABLE if f.number == number)
            # Express ours in the true FAPU, so a FAPU difference is not counted as error.
            ours = fap.values[:n, j] * ours_fapu.unit_mm(unit) / true_fapu.unit_mm(unit)
            true = np.interp(t_grid, t_true, g.fap(int(number)))
            (moving if np.ptp(true) > 1.0 else still).append((number, ours, true))
        if scenario == "speech":
            print("| FAP | truth range (FAPU) | correlation | RMS error / range |")
            print("|---|---|---|---|")
            for number, ours, true in moving:
                if number in (3, 5, 10, 11, 52, 53, 54, 57, 58, 59, 60):
                    c = np.corrcoef(ours, true)[0, 1]
                    e = np.sqrt(np.mean((ours - true) ** 2)) / np.ptp(true)
                    print(f"| {number} | {np.ptp(true):.0f} | {c:.4f} | {100 * e:.1f} % |")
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
