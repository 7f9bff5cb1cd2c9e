"""Real rigs' artefacts: tracking, head-motion removal and FAPs, each artefact alone and together.

Issue 13's table (part 6). Population subjects the processing was not tuned on (``--first``
1100 on; take seed 7919·subject + scenario index, as `bench_dropped.py`) × `speech`, `turn30`
and `mixed`, ``--seconds`` 8 each, under each condition: ``none`` (the baseline), every
artefact of `facecap.synth.artefacts.ARTEFACTS` alone, and ``all`` of them together. Each take
is tracked by three methods on the same frames and scored against its exact truth
(`facecap.synth.evaluate`):

- ``facecap``: `process_session` with the defaults; on a take with lens ``distortion``, with the
  camera that `facecap.process.calibrate.calibrate` measures from a checkerboard take through
  the same lens (`synthesize_board`, 8 s at 10 fps; one calibration per take seed, as
  ``facecap process --camera camera.json`` uses it). Head-motion removal (neutral-view error
  RMS of the moving markers, mm) and the median FAP correlation are its figures. With the
  camera, facecap's neutral view (``rx,ry``) is a pinhole's, the truth's is through the lens:
  the note gives the error against the truth's neutral view with the lens undone as well;
- ``facecap, no camera``: the distorted takes again, processed without the camera (contrast);
- ``facecap seed``: the original design's detector (`bench_tracking.SEED_PARAMS`), from its own
  neutral frame (facecap's, given, where it finds none);
- ``trackpy``: locate + link with `bench_tracking`'s settings, tuned there on the default spot
  and kept as they are (the comparison the issue asks for), from facecap's neutral frame on;
  each trajectory takes the identity of the nearest visible true marker where it starts (a
  trajectory born after a hand or a blink is identified by the truth too: generous to it).

Targets (issue 13): each artefact alone, 0 identity switches, 0 points on hidden markers, lost
≤ 1 % of visible, centre error ≤ 0.035 px (≤ 0.05 px under ``mjpeg``), and better than trackpy
on the same frames (lower centre error, and no more lost, switches or points on hidden markers);
all together on `turn30`: 0 switches, lost ≤ 2 %, head-motion removal within 1.5 × the same
take's ``none`` figure (with the camera, against the pinhole's neutral view), FAP median
correlation ≥ 0.95. The takes that miss one are listed; no assertion is made. trackpy is
optional (``pip install -e '.[bench]'``): its rows are skipped.

A default run (3 subjects, 10 conditions, 3 scenarios: 90 takes, 9 calibrations) takes about
31 min of CPU time: 18 min of wall time with 2 workers on a 2-core machine doing other work
(load 2-4), 31 min at load up to 24. trackpy is most of it (~12 s a take of 240 frames;
facecap ~2.5 s, the seed method ~1.3 s, the synthesis ~2 s).

    python benchmarks/bench_artefacts.py [--subjects 3] [--first 1100] [--workers 2]
        [--only hand,mjpeg,all] [--json rows.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from facecap.errors import FacecapError
from facecap.layout import load_layout
from facecap.process.calibrate import CameraModel, calibrate
from facecap.process.pipeline import NeutralParams, ProcessParams, process_session
from facecap.synth import SynthParams, synthesize
from facecap.synth.artefacts import ARTEFACTS, lens
from facecap.synth.board import synthesize_board
from facecap.synth.evaluate import evaluate, read_track_arrays, score_rectify, score_tracking
from facecap.synth.render import Camera
from facecap.synth.truth import GroundTruth

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_tracking as bt  # trackpy and the seed method, as issue 4 ran them

SCENARIOS = ("speech", "turn30", "mixed")
CONDITIONS = ("none", *ARTEFACTS, "all")
METHODS = ("facecap", "facecap, no camera", "facecap seed", "trackpy")
BOARD, SQUARE_MM, BOARD_SECONDS, BOARD_FPS = (9, 6), 25.0, 8.0, 10.0
# Targets (issue 13).
ALONE_RMS_PX, MJPEG_RMS_PX, ALONE_LOST_PCT = 0.035, 0.05, 1.0
ALL_LOST_PCT, ALL_RECTIFY_RATIO, ALL_FAP_CORR = 2.0, 1.5, 0.95


def artefacts_of(condition: str) -> tuple[str, ...]:
    if condition == "none":
        return ()
    return ARTEFACTS if condition == "all" else (condition,)


def take_seed(subject: int, scenario: str) -> int:
    return 7919 * subject + SCENARIOS.index(scenario)


def camera_path(root: Path, seed: int) -> Path:
    return root / f"camera-{seed}.json"


def calibrate_lens(job: tuple[int, str]) -> dict:
    """Calibrate the ``distortion`` lens of take seed `seed` from a checkerboard take."""
    seed, root = job
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        board = synthesize_board(
            Path(tmp) / "board.mcap",
            Camera(dist=lens(seed)),
            seconds=BOARD_SECONDS,
            fps=BOARD_FPS,
            seed=seed,
            board=BOARD,
            square_mm=SQUARE_MM,
        )
        camera = calibrate(board, board=BOARD, square_mm=SQUARE_MM)
    camera.save(camera_path(Path(root), seed))
    true = Camera(dist=lens(seed))
    return {
        "seed": seed,
        "rms_px": camera.rms_px,
        "frames": camera.frames_used,
        "fx_err_px": camera.fx - true.focal_px,
        "k1": float(camera.dist_coeffs[0]),
        "k1_true": lens(seed)[0],
    }


def _row(job: tuple, method: str, score, note: str = "", **extra: object) -> dict:
    subject, scenario, condition = job[:3]
    row = {"subject": subject, "scenario": scenario, "condition": condition, "method": method}
    if score is None:
        return row | {"note": note}
    return row | {
        "rms_px": score.rms_px,
        "wrong": score.wrong,
        "lost_pct": score.lost_pct,
        "switches": score.switches,
        "on_hidden": score.on_hidden,
        "visible": score.visible,
        "note": note,
        **extra,
    }


def _facecap(job: tuple, method: str, path: Path, out: Path, params: ProcessParams, truth):
    """facecap's row and its first processed frame (None if it did not start)."""
    rigid = load_layout(params.layout_path).rigid
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = process_session(path, out, params)
        except FacecapError as e:
            return _row(job, method, None, str(e).split("; see ")[0].replace("|", "/")), None
        acc = evaluate(res, truth, rigid)
    corr = [f.correlation for f in acc.faps]
    said = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
    extra = {}
    if params.rectify.dist_coeffs is not None and truth.meta.get("dist_coeffs"):
        # With the camera, rx,ry come out undistorted (a pinhole's neutral view), while the
        # truth's neutral view is through the lens: score them against the pinhole's as well.
        rxy = read_track_arrays(res.tracks_path, *truth.visible.shape)["rxy"]
        pinhole = replace(truth, neutral_xy_px=pinhole_view(truth))
        extra["rectify_pinhole_mm"] = score_rectify(rxy, pinhole, rigid, acc.start).rms_mm
    row = _row(
        job,
        method,
        acc.tracking,
        rectify_mm=acc.rectify.rms_mm,
        fap_corr=float(np.nanmedian(corr)) if corr else float("nan"),
        warnings=said,
        **extra,
    )
    return row, acc.start


def pinhole_view(truth: GroundTruth) -> np.ndarray:
    """(F, n, 2) the truth's neutral view without its lens: the pixel each point would be at
    through a pinhole (the lens's `Camera.project` inverted by fixed-point steps)."""
    k = truth.camera_matrix
    lens_ = Camera(
        int(truth.meta["width"]),
        int(truth.meta["height"]),
        float(k[0, 0]),
        dist=tuple(truth.meta["dist_coeffs"]),
    )
    if not np.allclose(lens_.matrix, k):
        raise RuntimeError("the truth's camera matrix is not a synthetic Camera's")
    seen = truth.neutral_xy_px
    xy = seen.copy()
    for _ in range(100):  # the lens moves a point by < 10 % of its distance from the centre
        ray = np.concatenate([(xy - k[:2, 2]) / k[0, 0], np.ones((*xy.shape[:-1], 1))], -1)
        xy = xy + (seen - lens_.project(ray))
    return xy


def one_take(job: tuple[int, str, str, float, str]) -> list[dict]:
    """Every method's row on one take (subject, scenario, condition)."""
    subject, scenario, condition, seconds, root = job
    warnings.filterwarnings("ignore", module="trackpy")
    if bt.tp is not None:
        bt.tp.quiet()
    seed = take_seed(subject, scenario)
    arts = artefacts_of(condition)
    rows = []
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        d = Path(tmp)
        params = SynthParams(seconds=seconds, seed=seed, subject=str(subject), artefacts=arts)
        r = synthesize(scenario, d / "take.mcap", params)
        truth = GroundTruth.load(r.truth_path)
        take = bt.Take(scenario, r.session_path, truth)
        default = ProcessParams()
        if "distortion" in arts:
            camera = CameraModel.load(camera_path(Path(root), seed))
            with_camera = replace(default, rectify=camera.rectify_params())
            row, start = _facecap(job, "facecap", r.session_path, d / "fc", with_camera, truth)
            rows.append(row)
            row, _ = _facecap(job, METHODS[1], r.session_path, d / "nocam", default, truth)
            rows.append(row)
        else:
            row, start = _facecap(job, "facecap", r.session_path, d / "fc", default, truth)
            rows.append(row)
        seed_tracks = bt.facecap_tracks(take, d / "seed", bt.SEED_PARAMS)
        note = ""
        if seed_tracks.xy is None and start is not None:
            note = f"no neutral frame found ({seed_tracks.note}); facecap's ({start}) given"
            given = replace(bt.SEED_PARAMS, neutral=NeutralParams(frame=start))
            seed_tracks = bt.facecap_tracks(take, d / "seed-given", given)
        if seed_tracks.xy is None:
            rows.append(_row(job, "facecap seed", None, seed_tracks.note))
        else:
            s = score_tracking(seed_tracks.xy, truth, seed_tracks.start)
            rows.append(_row(job, "facecap seed", s, note))
        if bt.tp is not None:
            # On facecap's frames (from its neutral frame; the neutral start's end without it).
            first = start if start is not None else round(1.5 * params.fps)
            tracks = bt.trackpy_tracks(bt.load_frames(r.session_path), truth, first)
            rows.append(_row(job, "trackpy", score_tracking(tracks.xy, truth, first)))
    return rows


# --- tables -----------------------------------------------------------------------------------


def _cell(values: list[float], fmt: str, worst=max) -> str:
    v = [x for x in values if x is not None and np.isfinite(x)]
    if not v:
        return ""
    return f"{statistics.median(v):{fmt}} ({worst(v):{fmt}})"


def print_tables(rows: list[dict], scenarios: tuple[str, ...], conditions: tuple[str, ...]):
    for sc in scenarios:
        print(f"\n### {sc}\n")
        print(
            "| condition | method | takes | centre RMS px | lost % | switches | on hidden "
            "| head motion removed mm | FAP median corr | note |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        print(
            f"| *target, alone* | facecap | | ≤ {ALONE_RMS_PX} (mjpeg ≤ {MJPEG_RMS_PX}) "
            f"| ≤ {ALONE_LOST_PCT:g} | 0 | 0 | | | and better than trackpy |"
        )
        if sc == "turn30":
            print(
                f"| *target, all* | facecap | | | ≤ {ALL_LOST_PCT:g} | 0 | | "
                f"≤ {ALL_RECTIFY_RATIO} × none | ≥ {ALL_FAP_CORR} | |"
            )
        for cond in conditions:
            first = True
            for method in METHODS:
                rs = [
                    r
                    for r in rows
                    if r["scenario"] == sc and r["condition"] == cond and r["method"] == method
                ]
                if not rs:
                    continue
                ok = [r for r in rs if "rms_px" in r]
                notes = sorted({r["note"] for r in rs if r.get("note")})
                if len(ok) < len(rs):
                    notes.insert(0, f"{len(rs) - len(ok)} did not start")
                pin = [r["rectify_pinhole_mm"] for r in ok if "rectify_pinhole_mm" in r]
                if pin:
                    notes.insert(0, f"against the pinhole's neutral view: {_cell(pin, '.3f')} mm")
                fc = method.startswith("facecap") and method != "facecap seed"
                print(
                    f"| {cond if first else ''} | {method} | {len(ok)}/{len(rs)} "
                    f"| {_cell([r['rms_px'] for r in ok], '.4f')} "
                    f"| {_cell([r['lost_pct'] for r in ok], '.2f')} "
                    f"| {_cell([r['switches'] for r in ok], '.0f')} "
                    f"| {_cell([r['on_hidden'] for r in ok], '.0f')} "
                    f"| {_cell([r['rectify_mm'] for r in ok], '.3f') if fc else ''} "
                    f"| {_cell([r['fap_corr'] for r in ok], '.3f', min) if fc else ''} "
                    f"| {'; '.join(notes)[:200]} |"
                )
                first = False


def misses(rows: list[dict]) -> list[str]:
    """One line per take and figure that misses issue 13's target (the baseline is held to
    the targets of an artefact alone)."""
    by = {(r["subject"], r["scenario"], r["condition"], r["method"]): r for r in rows}
    out = []
    for (subject, sc, cond, method), r in sorted(by.items(), key=lambda kv: str(kv[0])):
        if method != "facecap" or (cond == "all" and sc != "turn30"):
            continue
        where = f"subject {subject} {sc} {cond}" + (" (baseline)" if cond == "none" else "")
        if "rms_px" not in r:
            out.append(f"{where}: facecap did not start ({r['note']})")
            continue
        bad = []
        if cond == "all":
            base = by.get((subject, sc, "none", "facecap"), {}).get("rectify_mm")
            if r["switches"]:
                bad.append(f"{r['switches']} switches")
            if r["lost_pct"] > ALL_LOST_PCT:
                bad.append(f"lost {r['lost_pct']:.2f} %")
            # With the camera, against the pinhole's neutral view (what the camera gives).
            got = r.get("rectify_pinhole_mm", r["rectify_mm"])
            if base and not got <= ALL_RECTIFY_RATIO * base:
                bad.append(f"head motion removed {got:.3f} mm vs {base:.3f} none")
            if not r["fap_corr"] >= ALL_FAP_CORR:
                bad.append(f"FAP median corr {r['fap_corr']:.3f}")
        else:
            limit = MJPEG_RMS_PX if cond == "mjpeg" else ALONE_RMS_PX
            if r["switches"]:
                bad.append(f"{r['switches']} switches")
            if r["on_hidden"]:
                bad.append(f"{r['on_hidden']} on hidden")
            if r["lost_pct"] > ALONE_LOST_PCT:
                bad.append(f"lost {r['lost_pct']:.2f} %")
            if not r["rms_px"] <= limit:
                bad.append(f"centre RMS {r['rms_px']:.4f} px")
            tp = by.get((subject, sc, cond, "trackpy"))
            if tp is not None and "rms_px" in tp:
                worse = [
                    f"{k} {r[k]:{f}} vs {tp[k]:{f}}"
                    for k, f in (("lost_pct", ".2f"), ("switches", "d"), ("on_hidden", "d"))
                    if r[k] > tp[k]
                ]
                if not r["rms_px"] < tp["rms_px"]:
                    worse.insert(0, f"rms_px {r['rms_px']:.4f} vs {tp['rms_px']:.4f}")
                if worse:
                    bad.append("not better than trackpy: " + ", ".join(worse))
        if bad:
            out.append(f"{where}: " + "; ".join(bad))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--first", type=int, default=1100, help="first population subject")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write every row here")
    ap.add_argument(
        "--only",
        help="comma list of conditions besides the baseline: artefact names and/or all "
        "(default: every artefact alone and all)",
    )
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma list")
    args = ap.parse_args()
    conditions = CONDITIONS
    if args.only:
        chosen = {c.strip() for c in args.only.split(",") if c.strip()}
        unknown = sorted(chosen - set(CONDITIONS))
        if unknown:
            ap.error(f"--only: unknown {', '.join(unknown)}; choose from {', '.join(CONDITIONS)}")
        conditions = tuple(c for c in CONDITIONS if c == "none" or c in chosen)
    scenarios = tuple(s.strip() for s in args.scenarios.split(",") if s.strip())
    if not set(scenarios) <= set(SCENARIOS):
        ap.error(f"--scenarios: choose from {', '.join(SCENARIOS)}")
    subjects = range(args.first, args.first + args.subjects)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as root, ProcessPoolExecutor(args.workers) as pool:
        lenses = []
        if any("distortion" in artefacts_of(c) for c in conditions):
            seeds = sorted({take_seed(s, sc) for s in subjects for sc in scenarios})
            lenses = list(pool.map(calibrate_lens, [(seed, root) for seed in seeds]))
        jobs = [
            (s, sc, cond, args.seconds, root)
            for cond in conditions
            for sc in scenarios
            for s in subjects
        ]
        rows = [r for take in pool.map(one_take, jobs) for r in take]
    wall = time.perf_counter() - started
    if args.json:
        args.json.write_text(json.dumps({"lenses": lenses, "rows": rows}, indent=1))
    print(
        f"\n## Artefacts: {args.subjects} population subjects (from {args.first}) × "
        f"{', '.join(scenarios)}, {args.seconds:g} s, 640×480 at 30 fps\n"
    )
    print("Median over subjects (worst in brackets). centre RMS: visible markers within 3 px;")
    print("lost: % of visible marker-frames not reported; switches: points nearer another")
    print("visible marker's truth; on hidden: points on markers the truth says are hidden.")
    print("head motion removed: neutral-view error RMS of the moving markers (mm).")
    if bt.tp is None:
        print("trackpy is not installed: its rows are skipped (pip install -e '.[bench]').")
    else:
        print(
            f"trackpy: locate(diameter={bt.TP_DIAMETER}, separation={bt.TP_SEPARATION}, "
            f"minmass={bt.TP_MINMASS:g}), link(search_range={bt.TP_SEARCH_PX:g}, "
            f"memory={bt.TP_MEMORY}), tuned on the default spot (bench_tracking), from facecap's "
            "neutral frame; identities from the truth where each trajectory starts."
        )
    if lenses:
        fit = ", ".join(
            f"k1 {c['k1']:+.3f} (true {c['k1_true']:+.3f}) rms {c['rms_px']:.3f} px" for c in lenses
        )
        print(f"distortion: calibrated from a {BOARD_SECONDS:g} s checkerboard take each: {fit}.")
    print_tables(rows, scenarios, conditions)
    print("\n### Missing a target\n")
    missed = misses(rows)
    print("\n".join(f"- {m}" for m in missed) if missed else "none")
    said = sorted(
        {f"{w} ({r['condition']}, {r['method']})" for r in rows for w in r.get("warnings", [])}
    )
    if said:
        print("\n### Warnings facecap raised\n")
        print("\n".join(f"- {w}" for w in said[:20]))
    print(f"\nWall time {wall:.0f} s with {args.workers} workers.")


if __name__ == "__main__":
    main()
