"""Marker tracking accuracy, speed and memory: facecap against trackpy and SimpleBlobDetector.

Issue 4's benchmark. Synthesizes the `still`, `speech`, `turn15`, `turn30` and `turn45` takes
(second reflection and noise on, 640×480, 30 fps) and `speech` at 60 and 120 fps, tracks every
take with four methods on the same frames, and scores them against the exact ground truth:

- ``facecap``: `process_session` (the default detector), tracks read back from tracks.csv;
- ``facecap seed``: the same with the original design's detector (threshold 125);
- ``trackpy``: trackpy.locate + trackpy.link; each trajectory takes the identity of the nearest
  true marker where it starts and keeps it (trackpy itself has no notion of identity);
- ``SimpleBlobDetector + NN``: OpenCV's blob detector, linked frame to frame by the original
  half-distance rule from the first frame's identities (given by the truth).

Prints markdown tables; no assertions. trackpy is optional (``pip install -e '.[bench]'``).

    python benchmarks/bench_tracking.py [--seconds 10] [--seed 1]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from facecap.errors import FacecapError
from facecap.layout import load_layout
from facecap.process.detect import DetectParams, Method, find_markers
from facecap.process.export import write_tracks
from facecap.process.pipeline import (
    NeutralParams,
    ProcessParams,
    process_session,
    track_session,
)
from facecap.session import open_session
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.evaluate import TrackingScore, read_track_arrays, score_tracking

try:
    import pandas as pd
    import trackpy as tp
except ImportError:  # optional: the trackpy rows are skipped
    tp = None

TAKES = ("still", "speech", "turn15", "turn30", "turn45")
FAST_FPS = (60.0, 120.0)  # `speech` again: does tracking gain margin at higher frame rates?
SEED_PARAMS = ProcessParams(detect=DetectParams(method=Method.SEED, threshold=125))

# trackpy, tuned once on the `still` take (spot ~7 px across). locate's band-pass background is
# `diameter` wide: diameter 9 / 11 / 13 / 15 gave 0.12 / 0.058 / 0.037 / 0.23 px RMS (too small,
# it eats the spot's own skirt; too large, the second reflection 9 px below gets in). separation
# 8 (not diameter + 1) keeps a turned head's close markers apart; minmass 1700 is above every
# second reflection (≤ ~1500) and below the dimmest visible marker (~1900).
TP_DIAMETER, TP_SEPARATION, TP_MINMASS = 13, 8, 1700.0
TP_SEARCH_PX, TP_MEMORY = 10.0, 3
TP_SPEED_FRAMES = 20


@dataclass(frozen=True)
class Take:
    name: str
    path: Path
    truth: GroundTruth


@dataclass(frozen=True)
class Tracks:
    """One method's result on a take: xy (F, n, 2), NaN where not reported; or why not."""

    xy: np.ndarray | None
    start: int = 0
    note: str = ""


def one_core() -> None:
    """Pin every thread of this process (BLAS's too) to one CPU, and OpenCV to one thread."""
    cv2.setNumThreads(1)
    if not hasattr(os, "sched_setaffinity"):
        return
    cpu = {sorted(os.sched_getaffinity(0))[0]}
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]:
        os.sched_setaffinity(int(tid), cpu)


def synth_takes(tmp: Path, seconds: float, seed: int) -> list[Take]:
    specs = [(name, 30.0) for name in TAKES] + [("speech", fps) for fps in FAST_FPS]
    takes = []
    for scenario, fps in specs:
        name = scenario if fps == 30.0 else f"{scenario}@{fps:g}"
        path = tmp / f"{name.replace('@', '_')}.mcap"
        res = synthesize(scenario, path, SynthParams(seconds=seconds, seed=seed, fps=fps))
        takes.append(Take(name, path, GroundTruth.load(res.truth_path)))
    return takes


def load_frames(path: Path) -> list[np.ndarray]:
    with open_session(path) as session:
        return [f.image for f in session.frames()]


# --- methods ----------------------------------------------------------------------------------


def facecap_tracks(take: Take, out: Path, params: ProcessParams | None = None) -> Tracks:
    frames, n = len(take.truth.time_ns), take.truth.visible.shape[1]
    try:
        res = process_session(take.path, out, params)
    except FacecapError as e:
        return Tracks(None, note=str(e).split("; see ")[0].replace("|", "/"))
    return Tracks(read_track_arrays(res.tracks_path, frames, n)["xy"], res.neutral_frame)


def nearest_visible(points: np.ndarray, truth: GroundTruth, frames: np.ndarray) -> np.ndarray:
    """For points (m, 2) seen in `frames` (m,), the nearest visible true marker (m,)."""
    d = np.hypot(*(truth.image_xy_px[frames] - points[:, None]).transpose(2, 0, 1))
    return np.argmin(np.where(truth.visible[frames], d, np.inf), axis=1)


def trackpy_tracks(frames: list[np.ndarray], truth: GroundTruth, start: int) -> Tracks:
    found = []
    for k in range(start, len(frames)):
        f = tp.locate(frames[k], TP_DIAMETER, minmass=TP_MINMASS, separation=TP_SEPARATION)
        found.append(f.assign(frame=k))
    linked = tp.link(pd.concat(found, ignore_index=True), TP_SEARCH_PX, memory=TP_MEMORY)
    # A trajectory is the marker nearest to where it starts, from then on (no re-identification
    # by trackpy; a trajectory born later is identified the same way: generous to trackpy).
    first = linked.sort_values("frame").groupby("particle").head(1)
    marker = nearest_visible(first[["x", "y"]].to_numpy(), truth, first["frame"].to_numpy())
    linked = linked.assign(
        marker=linked["particle"].map(dict(zip(first["particle"], marker, strict=True))),
        born=linked["particle"].map(dict(zip(first["particle"], first["frame"], strict=True))),
    )
    # Two trajectories on one marker in a frame: the older one reports it.
    linked = linked.sort_values(["born", "particle"]).drop_duplicates(["frame", "marker"])
    xy = np.full((len(frames), truth.visible.shape[1], 2), np.nan)
    xy[linked["frame"].to_numpy(), linked["marker"].to_numpy()] = linked[["x", "y"]].to_numpy()
    return Tracks(xy, start)


def sbd_detector() -> cv2.SimpleBlobDetector:
    """Bright blobs on an IR frame (background ≈ 0, markers peak 100-230, reflections ≤ 60)."""
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 255
    # From above the second reflection's peak, so it never merges with its marker.
    p.minThreshold, p.maxThreshold, p.thresholdStep, p.minRepeatability = 70, 230, 10, 2
    p.filterByArea, p.minArea, p.maxArea = True, 10, 500
    # Shape filters off: motion-blurred and turned markers are not round; they cost 1-2 % lost.
    p.filterByCircularity = p.filterByConvexity = p.filterByInertia = False
    p.minDistBetweenBlobs = 6  # markers of a turned head come this close
    return cv2.SimpleBlobDetector_create(p)


def sbd_points(detector: cv2.SimpleBlobDetector, image: np.ndarray) -> np.ndarray:
    return np.array([k.pt for k in detector.detect(image)], dtype=np.float64).reshape(-1, 2)


def nn_tracks(frames: list[np.ndarray], truth: GroundTruth, start: int) -> Tracks:
    """The original design's tracker: each marker takes the nearest blob within half the
    distance from its last position to the nearest other marker's; otherwise it is lost."""
    detector = sbd_detector()
    last = truth.image_xy_px[start].copy()  # identities given on the first frame
    xy = np.full((len(frames), len(last), 2), np.nan)
    for k in range(start, len(frames)):
        pts = sbd_points(detector, frames[k])
        if len(pts) == 0:
            continue
        gap = np.hypot(*(last[:, None] - last[None]).transpose(2, 0, 1))
        np.fill_diagonal(gap, np.inf)
        d = np.hypot(*(last[:, None] - pts[None]).transpose(2, 0, 1))
        j = d.argmin(axis=1)
        ok = d[np.arange(len(last)), j] < 0.5 * gap.min(axis=1)
        xy[k, ok] = last[ok] = pts[j[ok]]
    return Tracks(xy, start)


# --- scoring (facecap.synth.evaluate) ------------------------------------------------------


def accuracy(takes: list[Take], tmp: Path) -> list[tuple[str, str, str, TrackingScore | None, str]]:
    rows = []
    for take in takes:
        frames = load_frames(take.path)
        fc = facecap_tracks(take, tmp / "out" / take.path.stem)
        seed = facecap_tracks(take, tmp / "seed" / take.path.stem, SEED_PARAMS)
        # The others start where facecap does (its neutral frame), on the same frames; the seed
        # method from its own neutral frame (the frames column says which).
        start = fc.start
        results = {"facecap": fc, "facecap seed": seed}
        if seed.xy is None:  # its neutral-frame search failed: give it facecap's
            given = replace(SEED_PARAMS, neutral=NeutralParams(frame=start))
            results[f"facecap seed, neutral frame {start} given"] = facecap_tracks(
                take, tmp / "seed-given" / take.path.stem, given
            )
        if tp is not None:
            results["trackpy"] = trackpy_tracks(frames, take.truth, start)
        results["SimpleBlobDetector + NN"] = nn_tracks(frames, take.truth, start)
        for method, r in results.items():
            s = None if r.xy is None else score_tracking(r.xy, take.truth, r.start)
            span = f"{r.start}-{len(frames) - 1}" if r.xy is not None else ""
            rows.append((take.name, method, span, s, r.note.replace(f"{tmp}/", "")))
    return rows


def print_accuracy(rows: list[tuple[str, str, str, TrackingScore | None, str]]) -> None:
    print("| take | method | frames | RMS px | wrong ≥ 3 px | lost % | switches | on hidden |")
    print("|---|---|---|---|---|---|---|---|")
    print("| *target (issue 4)* | | | ≤ 0.025 | | ≤ 0.5 | 0 | 0 |")
    for take, method, span, s, note in rows:
        if s is None:
            print(f"| {take} | {method} | | did not initialize: {note} | | | | |")
            continue
        print(
            f"| {take} | {method} | {span} | {s.rms_px:.4f} | {s.wrong} | {s.lost_pct:.2f} "
            f"| {s.switches} | {s.on_hidden} |"
        )


# --- speed and memory -------------------------------------------------------------------------


def median_s(fn: Callable[[], object], repeat: int) -> float:
    """Median CPU seconds of `fn` (this process, pinned to one core): other work on a shared
    machine slows wall time far more than it does CPU time."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def tracks_only(path: Path, out: Path, params: ProcessParams | None = None) -> Path:
    """Session file → OUT/X.tracks.csv (issue 4's stage: no head-motion removal, FAPs, audio
    or results), through the library's own tracking and tracks writer."""
    p = params or ProcessParams()
    layout = load_layout(p.layout_path)
    out.mkdir(parents=True, exist_ok=True)
    take = track_session(path, layout, p, out)
    csv = out / f"{path.stem}.tracks.csv"
    write_tracks(csv, layout.names, take.frame, take.time_s, take.xy, None, take.found)
    return csv


def speed(take: Take, long: Path, tmp: Path, repeat: int) -> list[tuple[str, float, str]]:
    """(what, frames per second, how measured) on one core; `long` is a longer take of the
    same scenario, over which the per-take start (neutral frame, spot model) amortizes."""
    frames = load_frames(take.path)
    n = len(frames)
    rows = []

    def read() -> None:
        for _ in open_session(take.path).frames():
            pass

    rows.append(("read the session alone (baseline)", n / median_s(read, repeat), "file"))
    fast = median_s(lambda: tracks_only(take.path, tmp / "speed"), repeat)
    rows.append(("facecap: session file → tracks.csv", n / fast, "file"))
    with open_session(long) as session:
        n_long = sum(1 for _ in session.frames())
    slow = median_s(lambda: tracks_only(long, tmp / "speed-long"), repeat)
    what = f"facecap, {n_long / 30:g} s take: session file → tracks.csv"
    rows.append((what, n_long / slow, "file"))
    seed, what = SEED_PARAMS, "facecap seed: session file → tracks.csv"
    try:
        tracks_only(take.path, tmp / "speed-seed", seed)
    except FacecapError:
        seed = replace(SEED_PARAMS, neutral=NeutralParams(frame=0))
        what += " (neutral frame 0 given)"
    rows.append(
        (what, n / median_s(lambda: tracks_only(take.path, tmp / "s", seed), repeat), "file")
    )
    full = median_s(lambda: process_session(take.path, tmp / "full", None), repeat)
    what = "facecap process, all outputs (tracks, rectify, FAPs, WAV, results)"
    rows.append((what, n / full, "file"))

    def whole_frame() -> None:
        for f in frames:
            find_markers(f)

    rows.append(("facecap find_markers, whole frame", n / median_s(whole_frame, repeat), "memory"))
    detector = sbd_detector()

    def sbd() -> None:
        for f in frames:
            detector.detect(f)

    rows.append(("SimpleBlobDetector detect()", n / median_s(sbd, repeat), "memory"))
    if tp is not None:
        sub = frames[:: max(n // TP_SPEED_FRAMES, 1)][:TP_SPEED_FRAMES]

        def locate() -> None:
            for f in sub:
                tp.locate(f, TP_DIAMETER, minmass=TP_MINMASS, separation=TP_SEPARATION)

        rows.append(
            (f"trackpy.locate ({len(sub)} frames)", len(sub) / median_s(locate, repeat), "memory")
        )
    return rows


def _pinned_speed(take: Take, long: Path, tmp: Path, repeat: int) -> list[tuple[str, float, str]]:
    one_core()
    warnings.filterwarnings("ignore", module="trackpy")
    if tp is not None:
        tp.quiet()
    return speed(take, long, tmp, repeat)


def fresh_speed(take: Take, long: Path, tmp: Path, repeat: int) -> list[tuple[str, float, str]]:
    """`speed` in a fresh process, as `facecap process` runs: after the accuracy section this
    process holds trackpy's and pandas' objects, whose garbage collection slowed every row
    (reading the session alone by 2×) in a measured run."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_pinned_speed, (take, long, tmp, repeat))


def print_speed(rows: list[tuple[str, float, str]], take: Take, repeat: int) -> None:
    base = rows[0][1]
    fps = dict((r[0].split(":")[0], r[1]) for r in rows)
    print(
        f"{take.name}, {len(take.truth.time_ns)} frames of 640×480, CPU time on one core, median "
        f"of {repeat}; load average {os.getloadavg()[0]:.1f} (other work slows every row a little)"
    )
    print("(input 'file': read and decoded from the session file in the run; 'memory': frames")
    print("decoded beforehand, reading not counted. × read time: time per frame / reading's.)")
    print()
    print("| stage | input | fps | ms/frame | × read time | × real time |")
    print("|---|---|---|---|---|---|")
    print("| *target (issue 4): facecap* | file | ≥ 1500 | | | ≥ 50 |")
    for what, f, src in rows:
        print(f"| {what} | {src} | {f:.0f} | {1e3 / f:.2f} | {base / f:.1f} | {f / 30.0:.1f} |")
    sbd = fps["SimpleBlobDetector detect()"]
    fc = fps["facecap"]
    fc_long = next(r[1] for r in rows if r[0].startswith("facecap, "))
    print()
    print(
        f"facecap (file → tracks.csv) / SimpleBlobDetector detection alone: {fc / sbd:.2f}× "
        f"on this take, {fc_long / sbd:.2f}× on the longer one (target > 1); facecap: {fc:.0f} "
        f"and {fc_long:.0f} fps (target ≥ 1500). Both include the per-take start."
    )


def _peak_rss_mb() -> float:
    """This process's peak RSS (MB) since it started.

    Linux: VmHWM. Not getrusage's ru_maxrss there: it carries over from the parent through fork
    and exec, so a big parent would hide the child's peak. Elsewhere: ru_maxrss (KB on Linux,
    bytes on macOS).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            return next(int(x.split()[1]) for x in fh if x.startswith("VmHWM:")) / 1024.0
    except (OSError, StopIteration):
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return rss / (1 << 20 if sys.platform == "darwin" else 1 << 10)


def _process_peak_rss_mb(path: str, out: str) -> tuple[float, float]:
    """In a fresh process: peak RSS (MB) after the imports, and after processing a take."""
    before = _peak_rss_mb()
    process_session(path, out)
    return before, _peak_rss_mb()


def memory(takes: list[tuple[str, Path]], tmp: Path) -> list[tuple[str, int, float, float]]:
    rows = []
    ctx = multiprocessing.get_context("spawn")
    for name, path in takes:
        frames = len(GroundTruth.load(path.with_name(path.stem + ".truth.npz")).time_ns)
        with ctx.Pool(1) as pool:
            before, after = pool.apply(_process_peak_rss_mb, (str(path), str(tmp / "mem")))
        rows.append((name, frames, before, after))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each take (s)")
    ap.add_argument("--seed", type=int, default=1, help="synthetic face seed")
    ap.add_argument("--long-seconds", type=float, default=60.0, help="the memory test's long take")
    ap.add_argument("--repeat", type=int, default=3, help="speed runs to take the median of")
    ap.add_argument("--speed-only", action="store_true", help="skip the accuracy tables")
    args = ap.parse_args()
    one_core()
    warnings.filterwarnings("ignore", module="trackpy")
    if tp is None:
        print("trackpy is not installed: its rows are skipped (pip install -e '.[bench]').\n")
    else:
        tp.quiet()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if args.speed_only:
            path = tmp / "speech.mcap"
            res = synthesize("speech", path, SynthParams(seconds=args.seconds, seed=args.seed))
            takes = [Take("speech", path, GroundTruth.load(res.truth_path))]
        else:
            takes = synth_takes(tmp, args.seconds, args.seed)
        speech = next(t for t in takes if t.name == "speech")
        long_path = tmp / "speech_long.mcap"
        synthesize("speech", long_path, SynthParams(seconds=args.long_seconds, seed=args.seed))
        mem = memory(
            [(f"{args.seconds:g} s", speech.path), (f"{args.long_seconds:g} s", long_path)], tmp
        )
        if args.speed_only:
            print("## Speed")
            print()
            print_speed(fresh_speed(speech, long_path, tmp, args.repeat), speech, args.repeat)
            return
        print(f"## Accuracy: {args.seconds:g} s takes, 640×480, seed {args.seed}, ", end="")
        print("second reflection and noise on (30 fps unless @fps)")
        print()
        print_accuracy(accuracy(takes, tmp))
        print()
        print("RMS: visible markers reported within 3 px of the truth; farther ones are 'wrong'.")
        print("lost: visible markers not reported. switches: a point nearer another visible")
        print("marker's truth than its own. on hidden: reported while the truth says hidden.")
        print("trackpy and SimpleBlobDetector + NN get their identities from the truth (trackpy:")
        print("where each trajectory starts); facecap identifies the layout itself.")
        print(f"trackpy: locate(diameter={TP_DIAMETER}, separation={TP_SEPARATION}, ", end="")
        print(f"minmass={TP_MINMASS:g}), link(search_range={TP_SEARCH_PX:g}, memory={TP_MEMORY}).")
        print("SimpleBlobDetector: thresholds 70-230 step 10, area 10-500 px, shape filters off.")
        print()
        print("## Speed")
        print()
        print_speed(fresh_speed(speech, long_path, tmp, args.repeat), speech, args.repeat)
    print()
    print("## Memory: peak RSS of a fresh process running process_session on speech")
    print()
    print("| take | frames | after imports MB | after processing MB | growth MB |")
    print("|---|---|---|---|---|")
    for name, frames, before, after in mem:
        print(f"| {name} | {frames} | {before:.0f} | {after:.0f} | {after - before:.0f} |")
    print()
    print(f"Total benchmark time: {time.perf_counter() - started:.0f} s.")


if __name__ == "__main__":
    main()
