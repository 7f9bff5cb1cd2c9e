"""Processing outputs scored against a synthetic take's ground truth, stage by stage.

What ``facecap demo`` prints and the benchmarks tabulate, from the files `process_session`
writes (``OUT/X.tracks.csv``, ``X.head.csv``, ``X.fap``, ``X.wav``, ``X.report.json``) and the
take's :class:`~facecap.synth.GroundTruth` (row i of the truth is the session's frame i):

- **tracking**: centre error RMS (px) of visible markers reported within `WRONG_PX` of their
  truth; points reported farther off ("wrong"); visible markers reported lost (%); identity
  switches (a point nearer another visible marker's truth than its own); points reported on
  hidden markers;
- **rectify**: neutral-view position error (mm) of the moving (non-rigid) markers: where head
  motion removal put each tracked point against where the marker is in the neutral view, in mm
  at its neutral depth; overall and by the frame's head angle;
- **head pose**: yaw, pitch, roll error RMS (degrees) against the true pose;
- **FAPs**: per FAP that moves in the truth, correlation and RMS error as a share of the truth's
  range, with ours expressed in the true FAPU (a FAPU difference is not counted as error);
- **A/V sync**: the sync click in the exported WAV against the flash frame's time (ms).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facecap.fap import FAP_TABLE, FapuProfile
from facecap.synth.render import rotation_matrix
from facecap.synth.truth import GroundTruth

if TYPE_CHECKING:
    from facecap.process.pipeline import ProcessResult

__all__ = [
    "ANGLE_BINS_DEG",
    "WRONG_PX",
    "Accuracy",
    "FapScore",
    "HeadScore",
    "RectifyScore",
    "TrackingScore",
    "binned_rms",
    "evaluate",
    "fap_series",
    "head_angle_deg",
    "limit_xy",
    "neutral_error_mm",
    "read_track_arrays",
    "score_faps",
    "score_head",
    "score_rectify",
    "score_tracking",
]

#: A reported point this far from its marker is wrong, not imprecise.
WRONG_PX = 3.0
#: Head-angle bins (degrees, [lo, hi)) of the rectification error.
ANGLE_BINS_DEG = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 45.5))
#: FAPs of the head pose (48-50), scored as the head pose, not as FAPs.
HEAD_FAPS = (48, 49, 50)
#: A FAP whose true range is below this (FAPU) is taken not to move.
MOVING_FAPU = 1.0


# --- reading the outputs ---------------------------------------------------------------------


def read_track_arrays(tracks_path: str | Path, frames: int, markers: int) -> dict[str, np.ndarray]:
    """A tracks.csv as arrays over all `frames` of the session.

    Returns
    -------
    dict
        ``xy`` and ``rxy``: (frames, markers, 2) image and neutral-view positions (px), NaN
        where not reported (lost, or before the first processed frame); ``start``: the first
        processed frame (0-d int array).
    """
    from facecap.process.export import read_tracks

    t = read_tracks(tracks_path)
    xy = np.full((frames, markers, 2), np.nan)
    rxy = np.full((frames, markers, 2), np.nan)
    rows = t["frame"][::markers]
    xy[rows] = np.stack([t["x"], t["y"]], axis=1).reshape(-1, markers, 2)
    rxy[rows] = np.stack([t["rx"], t["ry"]], axis=1).reshape(-1, markers, 2)
    return {"xy": xy, "rxy": rxy, "start": np.array(int(rows[0]) if len(rows) else frames)}


# --- tracking ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackingScore:
    """Marker centres against the truth (see the module notes).

    Attributes
    ----------
    rms_px : float
        Centre error RMS of visible markers reported within `WRONG_PX` (NaN if none).
    wrong : int
        Visible markers reported `WRONG_PX` or more off.
    lost_pct : float
        Visible markers not reported, % of visible marker-frames.
    switches : int
        Points nearer another visible marker's true position than their own.
    on_hidden : int
        Points reported on markers the truth says are hidden.
    visible : int
        Visible marker-frames scored.
    """

    rms_px: float
    wrong: int
    lost_pct: float
    switches: int
    on_hidden: int
    visible: int


def score_tracking(xy: np.ndarray, truth: GroundTruth, start: int = 0) -> TrackingScore:
    """Score (F, n, 2) image positions (NaN: not reported) from frame `start` on."""
    xy, gt, vis = xy[start:], truth.image_xy_px[start:], truth.visible[start:]
    reported = ~np.isnan(xy[..., 0])
    err = np.hypot(*(xy - gt).transpose(2, 0, 1))
    other = np.hypot(*(xy[:, :, None] - gt[:, None, :]).transpose(3, 0, 1, 2))  # (F, i, j)
    other = np.where(vis[:, None, :] & ~np.eye(vis.shape[1], dtype=bool), other, np.inf)
    on = reported & vis
    good = on & (err < WRONG_PX)
    return TrackingScore(
        rms_px=float(np.sqrt(np.mean(err[good] ** 2))) if good.any() else float("nan"),
        wrong=int(np.sum(on & (err >= WRONG_PX))),
        lost_pct=100.0 * float(np.sum(vis & ~reported)) / max(int(vis.sum()), 1),
        switches=int(np.sum(on & (other.min(axis=2, initial=np.inf) < err))),
        on_hidden=int(np.sum(reported & ~vis)),
        visible=int(vis.sum()),
    )


# --- head-motion removal ----------------------------------------------------------------------


def head_angle_deg(ypr_deg: np.ndarray) -> np.ndarray:
    """(F,) total head rotation (degrees) of (F, 3) yaw, pitch, roll."""
    r = rotation_matrix(ypr_deg)
    return np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def neutral_error_mm(rxy: np.ndarray, truth: GroundTruth) -> np.ndarray:
    """(F, n) distance (mm) of (F, n, 2) neutral-view positions from the truth's, at each
    marker's depth in the neutral start (NaN where not reported)."""
    mm_per_px = truth.xyz_cam_mm[0, :, 2] / truth.camera_matrix[0, 0]
    return np.hypot(*(rxy - truth.neutral_xy_px).transpose(2, 0, 1)) * mm_per_px


def limit_xy(truth: GroundTruth) -> np.ndarray:
    """(F, n, 2) the neutral view one camera can give at best: the true head pose and true
    neutral depths, each marker taken to move on its face plane (NaN where hidden)."""
    k, r, t = truth.camera_matrix, truth.head_R, truth.head_t_mm
    image = truth.image_xy_px
    rays = np.concatenate([image, np.ones((*image.shape[:2], 1))], -1)
    d = np.einsum("fji,fnj->fni", r, rays @ np.linalg.inv(k).T)
    c = -np.einsum("fji,fj->fi", r, t)
    s = (truth.neutral_mm[None, :, 2] - c[:, None, 2]) / d[..., 2]
    x = c[:, None] + s[..., None] * d
    p = (x @ r[0].T + t[0]) @ k.T
    out = p[..., :2] / p[..., 2:3]
    out[~truth.visible] = np.nan
    return out


def binned_rms(
    err: np.ndarray, angle_deg: np.ndarray, bins: tuple[tuple[float, float], ...] = ANGLE_BINS_DEG
) -> list[float]:
    """RMS of `err` (F, ...) over the frames whose `angle_deg` (F,) falls in each bin (NaN
    values left out; NaN for a bin without any)."""
    out = []
    for lo, hi in bins:
        e = err[(angle_deg >= lo) & (angle_deg < hi)]
        out.append(float(np.sqrt(np.nanmean(e**2))) if np.isfinite(e).any() else float("nan"))
    return out


@dataclass(frozen=True)
class RectifyScore:
    """Neutral-view position error of the moving markers (mm).

    Attributes
    ----------
    rms_mm, p95_mm : float
        RMS and 95th percentile over every tracked point of a moving marker.
    by_angle_mm : list of float
        RMS in each of `ANGLE_BINS_DEG` (NaN: no frame at that angle).
    max_angle_deg : float
        The largest head rotation in the scored frames.
    """

    rms_mm: float
    p95_mm: float
    by_angle_mm: list[float]
    max_angle_deg: float


def score_rectify(
    rxy: np.ndarray, truth: GroundTruth, rigid: np.ndarray, start: int = 0
) -> RectifyScore:
    """Score (F, n, 2) neutral-view positions of the markers not `rigid` (n,) from `start`."""
    err = neutral_error_mm(rxy, truth)[start:, ~np.asarray(rigid, dtype=bool)]
    angle = head_angle_deg(truth.head_ypr_deg[start:])
    ok = err[np.isfinite(err)]
    return RectifyScore(
        rms_mm=float(np.sqrt(np.mean(ok**2))) if len(ok) else float("nan"),
        p95_mm=float(np.percentile(ok, 95)) if len(ok) else float("nan"),
        by_angle_mm=binned_rms(err, angle),
        max_angle_deg=float(angle.max(initial=0.0)),
    )


@dataclass(frozen=True)
class HeadScore:
    """Head pose from ``X.head.csv`` against the truth: error RMS (degrees) and the true
    range (largest |angle|) of yaw, pitch and roll, and the share of frames with a pose."""

    rms_deg: tuple[float, float, float]
    range_deg: tuple[float, float, float]
    posed_share: float


def score_head(head_path: str | Path, truth: GroundTruth) -> HeadScore:
    """Score ``X.head.csv`` (frame,time,yaw,pitch,roll,...)."""
    data = np.genfromtxt(head_path, delimiter=",", skip_header=1, ndmin=2)
    frames = data[:, 0].astype(np.intp)
    err = data[:, 2:5] - truth.head_ypr_deg[frames]
    posed = np.isfinite(err).all(axis=1)
    rms = np.sqrt(np.mean(err[posed] ** 2, axis=0)) if posed.any() else np.full(3, np.nan)
    rng = np.abs(truth.head_ypr_deg[frames]).max(axis=0)
    return HeadScore(
        tuple(float(v) for v in rms),  # type: ignore[arg-type]
        tuple(float(v) for v in rng),  # type: ignore[arg-type]
        float(posed.mean()) if len(posed) else 0.0,
    )


# --- FAPs -------------------------------------------------------------------------------------


def fap_series(
    fap_path: str | Path,
    fapu_mm: dict[str, float],
    truth: GroundTruth,
    not_measured: dict[str, list[list[int]]] | None = None,
) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Every FAP of a ``.fap`` file but the head's, as (number, ours, truth) on its frames.

    The ``.fap`` is on a uniform grid from the first video frame; the truth is interpolated
    there from its frames' times. Grid frames that fall in a gap of the session (a dropped
    video frame: nothing was measured there, and the truth is not known) are left out, and so,
    as NaN, are a FAP's frames the report says were not measured (`not_measured`, the report's
    ``faps.not_measured``: the file holds the last value there). Ours is expressed in the true
    FAPU (`fapu_mm` is the FAPU the file was written with, from ``X.report.json``).
    """
    from facecap.process.fapfile import read_fap

    fap = read_fap(fap_path)
    ours_fapu = FapuProfile.from_dict(fapu_mm)
    true_fapu = FapuProfile.from_dict(truth.meta["fapu_mm"])
    t_true = (truth.time_ns - truth.time_ns[0]) / 1e9
    n = min(len(fap.values), int(np.floor(t_true[-1] * fap.fps)) + 1)
    t_grid = np.arange(n) / fap.fps
    after = np.clip(np.searchsorted(t_true, t_grid, side="right"), 1, len(t_true) - 1)
    before = after - 1
    on_frame = np.abs(t_grid - t_true[before]) < 1e-6
    # Frames up to 1.5 nominal periods apart are consecutive; farther apart, frames were lost.
    keep = on_frame | (t_true[after] - t_true[before] <= 1.5 / float(truth.meta["fps"]))
    units = {f.number: f.unit for f in FAP_TABLE}
    out = []
    for j, number in enumerate(fap.numbers):
        if number in HEAD_FAPS:
            continue
        unit = units[int(number)]
        ours = fap.values[:n, j] * ours_fapu.unit_mm(unit) / true_fapu.unit_mm(unit)
        for a, b in (not_measured or {}).get(str(int(number)), []):
            ours[a : b + 1] = np.nan
        ours = ours[keep]
        true = np.interp(t_grid[keep], t_true, truth.fap(int(number)))
        out.append((int(number), ours, true))
    return out


@dataclass(frozen=True)
class FapScore:
    """One FAP against the truth: its true range (FAPU), correlation, RMS error / range."""

    number: int
    range_fapu: float
    correlation: float
    rms_share: float


def score_faps(series: list[tuple[int, np.ndarray, np.ndarray]]) -> list[FapScore]:
    """Score the FAPs of `series` (from :func:`fap_series`) that move in the truth."""
    scores = []
    for number, ours, true in series:
        span = float(np.ptp(true))
        if span <= MOVING_FAPU:
            continue
        ok = np.isfinite(ours)
        c = np.corrcoef(ours[ok], true[ok])[0, 1] if ok.sum() > 2 else np.nan
        e = np.sqrt(np.mean((ours[ok] - true[ok]) ** 2)) / span if ok.any() else np.nan
        scores.append(FapScore(number, span, float(c), float(e)))
    return scores


# --- all stages -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Accuracy:
    """A processed take against its truth, stage by stage (see the module notes)."""

    frames: int
    start: int
    tracking: TrackingScore
    rectify: RectifyScore
    head: HeadScore | None
    faps: list[FapScore]
    av_sync_ms: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""

        def clean(v: Any) -> Any:
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            if isinstance(v, float) and not np.isfinite(v):
                return None
            return v

        return clean(asdict(self))

    def table(self) -> str:
        """A short table for a terminal: one line per figure."""
        t, r = self.tracking, self.rectify
        rows = [
            ("markers: centre error RMS", f"{t.rms_px:.3f} px", "visible markers within 3 px"),
            ("markers: ≥ 3 px off", f"{t.wrong}", f"of {t.visible} visible marker-frames"),
            ("markers: lost", f"{t.lost_pct:.2f} %", "visible but not reported"),
            ("markers: identity switches", f"{t.switches}", "nearer another marker's truth"),
            ("markers: on hidden ones", f"{t.on_hidden}", "reported while hidden"),
            (
                "head motion removed: error RMS",
                f"{r.rms_mm:.2f} mm",
                f"moving markers, p95 {r.p95_mm:.2f} mm, head up to {r.max_angle_deg:.0f}°",
            ),
        ]
        bins = [
            f"{lo:g}–{min(hi, 45):g}° {v:.2f} mm"
            for (lo, hi), v in zip(ANGLE_BINS_DEG, r.by_angle_mm, strict=True)
            if np.isfinite(v)
        ]
        rows.append(("  by head angle", "", ", ".join(bins)))
        if self.head is not None:
            h = self.head
            rows.append(
                (
                    "head pose: error RMS",
                    "/".join(f"{v:.2f}" for v in h.rms_deg) + "°",
                    "yaw/pitch/roll, true range ±"
                    + "/".join(f"{v:.0f}" for v in h.range_deg)
                    + "°",
                )
            )
        if self.faps:
            corr = np.array([f.correlation for f in self.faps])
            share = np.array([f.rms_share for f in self.faps])
            worst = self.faps[int(np.nanargmin(corr))]
            rows.append(
                (
                    "FAPs: correlation",
                    f"{np.nanmedian(corr):.3f}",
                    f"median of {len(self.faps)} moving FAPs; lowest {worst.correlation:.3f} "
                    f"(FAP {worst.number})",
                )
            )
            rows.append(
                (
                    "FAPs: RMS error / range",
                    f"{100 * np.nanmedian(share):.1f} %",
                    f"median; highest {100 * np.nanmax(share):.1f} % "
                    f"(FAP {self.faps[int(np.nanargmax(share))].number})",
                )
            )
        if self.av_sync_ms is not None:
            rows.append(
                ("A/V sync: click − flash", f"{self.av_sync_ms:+.3f} ms", "in the exported WAV")
            )
        w0 = max(len(a) for a, _, _ in rows)
        w1 = max(len(b) for _, b, _ in rows)
        return "\n".join(f"{a:<{w0}}  {b:>{w1}}  {c}".rstrip() for a, b, c in rows)


def evaluate(result: ProcessResult, truth: GroundTruth, rigid: np.ndarray) -> Accuracy:
    """Score a :class:`~facecap.process.pipeline.ProcessResult` against `truth`.

    Parameters
    ----------
    result : ProcessResult
        Its tracks, head pose (if written), FAP file, WAV and report are read back.
    truth : GroundTruth
        Of the processed session: row i is its frame i.
    rigid : (n,) bool
        The layout's rigid (reference) markers, left out of the rectification error.
    """
    from facecap.process.audio import SyncError, find_click

    frames, n = truth.visible.shape
    arrays = read_track_arrays(result.tracks_path, frames, n)
    start = int(arrays["start"])
    report = json.loads(Path(result.report_path).read_text(encoding="utf-8"))
    head_path = result.paths.get("head")
    faps = (
        score_faps(
            fap_series(
                result.fap_path, report["fapu_mm"], truth, report["faps"].get("not_measured")
            )
        )
        if result.fap_path is not None
        else []
    )
    sync = None
    flash = int(truth.meta.get("flash_frame", -1))
    if result.wav_path is not None and flash >= 0:
        try:
            click_s = find_click(result.wav_path)
        except SyncError:
            click_s = None
        if click_s is not None:
            sync = (click_s - (truth.time_ns[flash] - truth.time_ns[0]) / 1e9) * 1e3
    return Accuracy(
        frames=frames,
        start=start,
        tracking=score_tracking(arrays["xy"], truth, start),
        rectify=score_rectify(arrays["rxy"], truth, rigid, start),
        head=score_head(head_path, truth) if head_path is not None else None,
        faps=faps,
        av_sync_ms=sync,
    )
