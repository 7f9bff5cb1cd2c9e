"""``facecap sweep``: tracking quality of one take for each value of one parameter.

To pick a threshold (or any parameter) on archived data: for each value, the take is tracked
from its neutral frame (the expensive stage; rectification and export are left out) and scored
by the share of marker-frames tracked, the frames with a marker lost, the whole-frame rescans
and whether the neutral frame was found at all. A synthetic take's ground truth beside it
(``X.truth.npz`` from ``facecap synth``) adds the centre error against the truth.

Values are written ``start:stop:step`` (inclusive: ``90:160:10`` is 90, 100, ..., 160) or as a
comma list (``90,110,130``, ``seed,default``); each is checked as the parameter's value before
anything runs.
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import ParameterError
from facecap.layout import load_layout
from facecap.process.config import Setting, build_params, parse_set
from facecap.process.identify import IdentifyError
from facecap.process.pipeline import ProcessParams, track_session

__all__ = [
    "MAX_VALUES",
    "SweepPoint",
    "SweepResult",
    "default_jobs",
    "parse_sweep",
    "split_overrides",
    "sweep",
    "sweep_chart",
]

#: Most values one sweep runs (a typo such as 0:1000:0.1 would otherwise run for days).
MAX_VALUES = 200


@dataclass(frozen=True)
class SweepPoint:
    """Tracking quality for one value.

    Attributes
    ----------
    value : the parameter's value (as parsed: int, float, str, bool).
    frames : frames tracked (every frame; those before the neutral one backwards); 0 when it
        was not found.
    neutral_frame : the neutral frame, or None when none was found (`error` says why).
    tracked_pct : marker-frames tracked, %.
    lost_frames_pct : frames with at least one marker lost, %.
    rescans : whole-frame searches the tracker needed to recover markers.
    rms_px : centre error RMS against the truth (px), visible markers reported within
        ``WRONG_PX`` of it; None without truth.
    wrong : visible markers reported ``WRONG_PX`` or more off the truth; None without truth.
    truth_lost_pct : visible markers (per the truth) not reported, %; None without truth.
    seconds : CPU time of this value, s.
    error : why the neutral frame was not found, else None.
    """

    value: Any
    frames: int
    neutral_frame: int | None
    tracked_pct: float
    lost_frames_pct: float
    rescans: int
    rms_px: float | None
    wrong: int | None
    truth_lost_pct: float | None
    seconds: float
    error: str | None = None


@dataclass(frozen=True)
class SweepResult:
    """A sweep: the key, the take and one point per value, in the order given."""

    path: Path
    key: str
    points: tuple[SweepPoint, ...]
    has_truth: bool

    def table(self) -> str:
        """The points as a fixed-width text table (truth columns when there is truth)."""
        head = [self.key, "neutral", "tracked %", "frames lost %", "rescans"]
        if self.has_truth:
            head += ["centre RMS px", "wrong", "truth lost %"]
        rows = [head]
        for p in self.points:
            row = [_text(p.value), "-" if p.neutral_frame is None else str(p.neutral_frame)]
            if p.error is not None:
                row += [f"not found: {p.error}"]
            else:
                row += [f"{p.tracked_pct:.2f}", f"{p.lost_frames_pct:.1f}", str(p.rescans)]
                if self.has_truth:
                    rms = "-" if p.rms_px is None or math.isnan(p.rms_px) else f"{p.rms_px:.3f}"
                    row += [rms, str(p.wrong), f"{p.truth_lost_pct:.2f}"]
            rows.append(row)
        full = [r for r in rows if len(r) == len(head)]
        widths = [max(len(r[i]) for r in full) for i in range(len(head))]
        lines = []
        for r in rows:
            cells = [c.rjust(w) for c, w in zip(r, widths, strict=False)]
            if len(r) < len(head):  # a value whose neutral frame was not found: the reason
                cells[-1] = r[-1]
            lines.append("  ".join(cells))
        return "\n".join(lines)

    def write_csv(self, path: str | Path) -> Path:
        """One row per value: the fields of :class:`SweepPoint`, the key's name as header."""
        from facecap.process.fapfile import atomic_output

        names = [f.name for f in fields(SweepPoint)]
        with atomic_output(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow([self.key if n == "value" else n for n in names])
            for p in self.points:
                w.writerow(["" if getattr(p, n) is None else getattr(p, n) for n in names])
        return Path(path)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _number(raw: str, origin: str) -> int | float:
    value = parse_set(f"v={raw}", origin).value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{origin}: {raw!r} in a range is not a number")
    if not math.isfinite(value):
        raise ParameterError(f"{origin}: {raw!r} in a range must be a finite number")
    return value


def parse_sweep(text: str) -> tuple[str, list[Any]]:
    """Parse ``section.key=start:stop:step`` or ``section.key=a,b,c`` into the key and values.

    Raises
    ------
    ParameterError
        No ``=``, a range with a step of 0 or the wrong sign, more than `MAX_VALUES` values, or
        a single value (nothing to sweep).
    """
    origin = f"--set {text}"
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key:
        raise ParameterError(f"{origin}: write section.key=start:stop:step or section.key=a,b,c")
    if ":" in raw:
        parts = raw.split(":")
        if len(parts) != 3:
            raise ParameterError(f"{origin}: a range is start:stop:step, e.g. 90:160:10")
        start, stop, step = (_number(p, origin) for p in parts)
        if step == 0 or (stop - start) * step < 0:
            raise ParameterError(
                f"{origin}: the step must be non-zero and go from {start} toward {stop}"
            )
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > MAX_VALUES:
            raise ParameterError(f"{origin}: {count} values; a sweep runs {MAX_VALUES} at most")
        exact = all(isinstance(v, int) for v in (start, stop, step))
        values: list[Any] = [
            start + k * step if exact else round(start + k * step, 10) for k in range(count)
        ]
    elif "," in raw:
        values = [parse_set(f"{key}={item.strip()}", origin).value for item in raw.split(",")]
        if len(values) > MAX_VALUES:
            raise ParameterError(
                f"{origin}: {len(values)} values; a sweep runs {MAX_VALUES} at most"
            )
    else:
        raise ParameterError(
            f"{origin}: one value is nothing to sweep; give start:stop:step or a,b,c "
            "(or use facecap process --set for a single value)"
        )
    if len(values) < 2:
        raise ParameterError(f"{origin}: give at least two values to sweep")
    return key, values


def split_overrides(overrides: Sequence[str]) -> tuple[str, list[str]]:
    """Tell the swept ``--set`` (several values: a range or a comma list, which TOML does not
    read as one value) from the fixed ones.

    Raises
    ------
    ParameterError : none of them, or more than one, lists several values.
    """
    import tomllib

    def several(text: str) -> bool:
        raw = text.partition("=")[2].strip()
        if ":" not in raw and "," not in raw:
            return False
        try:
            tomllib.loads(f"v = {raw}")
        except tomllib.TOMLDecodeError:
            return True
        return False

    swept = [s for s in overrides if several(s)]
    if len(swept) != 1:
        raise ParameterError(
            f"--set: give exactly one parameter to sweep, as start:stop:step or a,b,c "
            f"(got {len(swept)}: {', '.join(swept) or 'none'})"
        )
    return swept[0], [s for s in overrides if s != swept[0]]


def _short(error: IdentifyError, path: Path) -> str:
    """The identification failure without the session's name and the PNG's (temporary) path."""
    text = str(error).removeprefix(f"{path}: ")
    return text.split("; see ")[0]


def _run_point(
    path: Path, value: Any, params: ProcessParams, truth_path: Path | None
) -> SweepPoint:
    """Track the take with `params`; score it (and against the truth, if given)."""
    started = time.process_time()
    layout = load_layout(params.layout_path)
    with tempfile.TemporaryDirectory(prefix="facecap-sweep-") as scratch:
        try:
            take = track_session(path, layout, params, Path(scratch))
        except IdentifyError as e:
            return SweepPoint(
                value=value,
                frames=0,
                neutral_frame=None,
                tracked_pct=0.0,
                lost_frames_pct=100.0,
                rescans=0,
                rms_px=None,
                wrong=None,
                truth_lost_pct=None,
                seconds=time.process_time() - started,
                error=_short(e, path),
            )
    tracked = 100.0 * float(take.found.mean())
    lost_frames = 100.0 * float((~take.found).any(axis=1).mean())
    rms = wrong = truth_lost = None
    if truth_path is not None:
        from facecap.synth.evaluate import score_tracking
        from facecap.synth.truth import GroundTruth

        truth = GroundTruth.load(truth_path)
        total = len(truth.time_ns)
        if total > int(take.frame.max()):
            xy = np.full((total, len(layout), 2), np.nan)
            xy[take.frame] = np.where(take.found[..., None], take.xy, np.nan)
            score = score_tracking(xy, truth, start=int(take.frame[0]))
            rms, wrong, truth_lost = score.rms_px, score.wrong, score.lost_pct
    return SweepPoint(
        value=value,
        frames=len(take.frame),
        neutral_frame=int(take.neutral.frame.index),
        tracked_pct=tracked,
        lost_frames_pct=lost_frames,
        rescans=int(take.rescans),
        rms_px=rms,
        wrong=wrong,
        truth_lost_pct=truth_lost,
        seconds=time.process_time() - started,
    )


def sweep(
    path: str | Path,
    key: str,
    values: Sequence[Any],
    *,
    settings: Sequence[Setting] = (),
    jobs: int = 1,
    on_point: Callable[[SweepPoint], None] | None = None,
) -> SweepResult:
    """Track session `path` once per value of parameter `key` and score each run.

    Parameters
    ----------
    path : the session.
    key : ``section.field`` (``detect.threshold``) or a top-level key.
    values : the values to try, in order.
    settings : the other parameters (a config file's and ``--set`` ones), applied first.
    jobs : worker processes (1: here, one value after the other).
    on_point : called with each point as it is done (in order of the values).

    Raises
    ------
    ParameterError : a key or value the parameters refuse (before anything runs).
    SessionError : the session cannot be read.
    """
    path = Path(path)
    origin = f"--set {key}=..."
    params = [build_params([*settings, Setting(key, v, f"{origin} ({_text(v)})")]) for v in values]
    from facecap.synth.truth import truth_path as truth_for

    truth = truth_for(path)
    truth_path = truth if truth.is_file() else None
    points: list[SweepPoint] = []

    def done(point: SweepPoint) -> None:
        points.append(point)
        if on_point is not None:
            on_point(point)

    if jobs <= 1 or len(values) == 1:
        for v, p in zip(values, params, strict=True):
            done(_run_point(path, v, p, truth_path))
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(values))) as pool:
            futures = [
                pool.submit(_run_point, path, v, p, truth_path)
                for v, p in zip(values, params, strict=True)
            ]
            for f in futures:
                done(f.result())
    return SweepResult(path, key, tuple(points), truth_path is not None)


def sweep_chart(result: SweepResult) -> np.ndarray:
    """Quality against the value: tracked % and frames with a loss %, and the centre error
    against the truth when there is one; bars for values that are not numbers."""
    from facecap.plot import PALETTE, Series, bar_chart, line_chart, stack

    pts = result.points
    found = [p.error is None for p in pts]
    tracked = np.array([p.tracked_pct if ok else np.nan for p, ok in zip(pts, found, strict=True)])
    lost = np.array([p.lost_frames_pct if ok else np.nan for p, ok in zip(pts, found, strict=True)])
    title = f"{result.path.name}: tracking quality against {result.key}"
    numeric = all(isinstance(p.value, (int, float)) and not isinstance(p.value, bool) for p in pts)
    if not numeric:
        labels = [
            _text(p.value) + ("" if ok else " (no neutral)")
            for p, ok in zip(pts, found, strict=True)
        ]
        return bar_chart(
            labels,
            np.nan_to_num(tracked) / 100.0,
            title=title,
            xlabel="marker-frames tracked",
            colors=[PALETTE[2]] * len(pts),
        )
    x = np.array([float(p.value) for p in pts])
    pad = 0.04 * max(float(x.max() - x.min()), 1e-9)
    xlim = (float(x.min()) - pad, float(x.max()) + pad)
    failed = np.where(found, np.nan, 0.0)
    charts = [
        line_chart(
            [
                Series(x, tracked, "tracked %", PALETTE[0], dots=True),
                Series(x, lost, "frames lost %", PALETTE[4], dots=True),
                Series(x, failed, "no neutral frame", PALETTE[7], dots=True),
            ],
            title=title,
            xlabel=result.key,
            ylabel="%",
            size=(1000, 300),
            xlim=xlim,
            ylim=(-3.0, 105.0),
        )
    ]
    if result.has_truth:
        rms = np.array([np.nan if p.rms_px is None else p.rms_px for p in pts])
        charts.append(
            line_chart(
                [Series(x, rms, "centre RMS px", dots=True)],
                title=f"{result.path.name}: centre error against the ground truth",
                xlabel=result.key,
                ylabel="px",
                size=(1000, 260),
                xlim=xlim,
                ylim=(
                    0.0,
                    max(float(np.nanmax(rms)) * 1.15, 0.05) if np.isfinite(rms).any() else 1.0,
                ),
            )
        )
    return stack(charts)


def default_jobs() -> int:
    """Worker processes by default: every core."""
    return os.cpu_count() or 1
