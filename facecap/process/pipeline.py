"""``facecap process``: a session file in; FAPs, point tracks, head pose, audio and a report out.

Streams the session frame by frame (the video never loads into memory; the tracks of the whole
take, about 0.5 KB a frame, are kept for rectification): finds the neutral frame (the first where
the whole layout is identified with the face still, or the one asked for), tracks every marker
from there on, removes head motion, computes FAPs and writes ``OUT/X.fap``, ``X.tracks.csv``,
``X.head.csv``, ``X.wav``, ``X.results.mcap`` (for Foxglove, `facecap.process.results`) and
``X.report.json``, each under a temporary name renamed when complete.
"""

from __future__ import annotations

import hashlib
import time
import tomllib
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facecap import __version__
from facecap.errors import FacecapError, FacecapWarning, ParameterError, check_finite
from facecap.fap import FapuProfile, faps_from_displacements, head_faps
from facecap.jsonout import strict_json
from facecap.layout import Layout, load_layout
from facecap.paths import check_not_inputs, check_writable, printable, read_text_file
from facecap.process.detect import DetectParams
from facecap.process.fapfile import ExportError, atomic_output
from facecap.process.headpose import PoseQuality
from facecap.process.rectify import Rectified, RectifyMethod, RectifyParams, rectify
from facecap.process.subject import (
    Subject,
    load_subject,
    take_subject,
    write_subject,
)
from facecap.process.sync import resolve_av_sync
from facecap.process.track import TrackParams
from facecap.process.tracking import Progress, TrackedTake, track_session

if TYPE_CHECKING:
    from facecap.outputs import TakeResults


@dataclass(frozen=True)
class NeutralParams:
    """How the neutral (initialization) frame is chosen.

    Attributes
    ----------
    frame : int or None
        Use this frame index.
    time_s : float or None
        Or the first frame at/after this time (s since the first video frame).
    still_px : float
        Otherwise: the first frame where the whole layout is found and no marker moves more
        than this between it and each of the next `still_frames` frames.
    still_frames : int
    search_s : float
        Give up looking after this many seconds of video.
    """

    frame: int | None = None
    time_s: float | None = None
    still_px: float = 1.0
    still_frames: int = 3
    search_s: float = 20.0

    def __post_init__(self) -> None:
        if self.frame is not None and self.frame < 0:
            raise ParameterError(f"neutral.frame = {self.frame} must be ≥ 0")
        if self.time_s is not None and not 0 <= self.time_s < 1e9:
            raise ParameterError(f"neutral.time_s = {self.time_s} must be ≥ 0 s (a finite time)")
        if not 0 < self.search_s < 1e9:
            raise ParameterError(f"neutral.search_s = {self.search_s} must be > 0 s (finite)")
        if not 0 < self.still_px <= 20:
            raise ParameterError(f"neutral.still_px = {self.still_px} must be in (0, 20]")
        if not 1 <= self.still_frames <= 100:
            raise ParameterError(f"neutral.still_frames = {self.still_frames} must be 1-100")


@dataclass(frozen=True)
class FapParams:
    """FAP export parameters.

    Attributes
    ----------
    fps : int or None
        Frame rate of the .fap file; None: the session's nominal rate. Greta plays at 25
        whatever the header says: ``--fap-fps 25`` resamples.
    profile_path : str or None
        Subject profile TOML with the FAPU distances in mm (``es0_mm``, ``ens0_mm``, ``mns0_mm``,
        ``irisd0_mm``, and ``mw0_mm`` to override the mouth width measured from the lip corners).
        Missing keys take the defaults of `facecap.fap.FapuProfile`.
    """

    fps: int | None = None
    profile_path: str | None = None

    def __post_init__(self) -> None:
        if self.fps is not None and not 1 <= self.fps <= 1000:
            raise ParameterError(f"fap.fps = {self.fps} must be 1-1000")


@dataclass(frozen=True)
class ProcessParams:
    """Everything `process_session` can be told, one frozen dataclass per stage.

    `subject_path`: a subject file (``X.subject.toml`` of an earlier take of the same person, or
    of `calibrate_subject`): its geometry is used for head pose and head-motion removal (the
    rigid model is not measured again) and its FAPU for the FAPs; the markers are still
    identified by the layout's sections.
    """

    detect: DetectParams = field(default_factory=DetectParams)
    track: TrackParams = field(default_factory=TrackParams)
    neutral: NeutralParams = field(default_factory=NeutralParams)
    rectify: RectifyParams = field(default_factory=RectifyParams)
    fap: FapParams = field(default_factory=FapParams)
    layout_path: str | None = None
    image_topic: str | None = None
    subject_path: str | None = None
    #: Output formats, comma-separated (`facecap.outputs`: fap, tracks, faps, head, subject,
    #: results, wav, c3d, trc; "all"); None: the default ones.
    formats: str | None = None
    #: Audio − video offset (ms) to remove from the WAV and the C3D's audio; None: the sync
    #: file's (`sync_path`, else the take's own ``X.sync.json``), else none.
    av_offset_ms: float | None = None
    #: A sync file (`facecap sync`) whose offset to apply, e.g. a clapper take's of the same rig.
    sync_path: str | None = None

    def __post_init__(self) -> None:
        if self.av_offset_ms is not None and not abs(self.av_offset_ms) <= 10_000:
            raise ParameterError(
                f"av_offset_ms = {self.av_offset_ms} must be between -10000 and 10000 (ms)"
            )
        for stage in ("detect", "track", "neutral", "rectify", "fap"):
            check_finite(getattr(self, stage), f"{stage}.")
        if self.formats is not None:
            from facecap.outputs import parse_formats

            parse_formats(self.formats)


@dataclass(frozen=True)
class ProcessResult:
    tracks_path: Path
    report_path: Path
    frames: int
    neutral_frame: int
    tracked_share: float
    seconds: float
    report: dict[str, Any]
    fap_path: Path | None = None
    wav_path: Path | None = None
    #: Every output written, by format name (`facecap.outputs`).
    paths: dict[str, Path] = field(default_factory=dict)


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _not_measured(numbers: list[int], values: np.ndarray) -> dict[str, list[list[int]]]:
    """For each FAP, the runs of `.fap` frames [first, last] where it was not measured (a
    marker it needs lost or hidden): the file, which has a value for every frame, holds the
    last measured one there."""
    out: dict[str, list[list[int]]] = {}
    for j, number in enumerate(numbers):
        gap = np.concatenate([[False], np.isnan(values[:, j]), [False]])
        edges = np.flatnonzero(np.diff(gap.astype(np.int8)))
        if len(edges):
            out[str(number)] = [[int(a), int(b) - 1] for a, b in edges.reshape(-1, 2)]
    return out


def take_faps(
    layout: Layout, rect: Rectified, profile: FapuProfile, method: RectifyMethod
) -> tuple[list[int], np.ndarray]:
    """A take's FAPs per tracked frame from its head-motion removal (`rectify`'s result):
    numbers ascending and values (F, K), in FAPU — with pose3d also the head's yaw, pitch and
    roll as FAPs 48-50 (AU)."""
    faps, values = faps_from_displacements(rect.disp_mm, layout, profile)
    numbers = [f.number for f in faps]
    if method is RectifyMethod.POSE3D:
        numbers += [48, 49, 50]
        values = np.concatenate([values, head_faps(rect.ypr_deg)], axis=1)
    order = np.argsort(numbers)
    return [numbers[i] for i in order], values[:, order]


def fapu_profile(
    layout: Layout,
    neutral_mm: np.ndarray,
    path: str | None,
    *,
    subject: FapuProfile | None = None,
) -> FapuProfile:
    """The subject's FAPU: MW0 from the neutral lip corners (or all from the `subject` file's
    ``[fapu]``), then what `path` gives, else the defaults."""
    values: dict[str, float] = {}
    w3, w4 = layout.feature_point_weights("8.3"), layout.feature_point_weights("8.4")
    if subject is not None:
        values.update(subject.to_dict())
    elif w3 is not None and w4 is not None:
        values["mw0_mm"] = float(abs((w3 - w4) @ neutral_mm[:, 0]))
    if path is not None:
        try:
            data = tomllib.loads(read_text_file(path, "subject profile", "--profile"))
        except tomllib.TOMLDecodeError as e:
            raise ParameterError(f"subject profile {path} is not valid TOML: {e}") from None
        checked = FapuProfile.from_dict(data, f"subject profile {path}").to_dict()
        values.update({k: checked[k] for k in data})  # the file's own keys; the rest as above
    return FapuProfile(**values)


def _warn_dropped(take: TrackedTake) -> None:
    """Say plainly that a take lost frames, and what the tracker made of it."""
    missing, gaps = take.dropped
    if not missing:
        return
    share = missing / (missing + len(take.frame))
    lost = float((~take.found).mean())
    warnings.warn(
        f"{missing} frames ({share:.0%}) missing between the frames tracked, in "
        f"{gaps} gaps (dropped by the camera or recorder); nothing is reported for them, the "
        f"FAP file interpolates across them. Identities were checked every frame "
        f"({take.identity_corrections} frames put right); {lost:.1%} of marker·frames lost",
        FacecapWarning,
        stacklevel=3,
    )


def compute_take(
    path: str | Path,
    params: ProcessParams | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> TakeResults:
    """Track session `path`, remove head motion and compute the FAPs: every result of the take
    in one object (`facecap.outputs.TakeResults`), from which each output file is written.

    `out_dir`: where a failed identification's picture goes (the session's folder by default).
    Raises as `process_session`."""
    from facecap.outputs import TakeResults, parse_formats
    from facecap.process.fapfile import resample_faps
    from facecap.process.quality import point_sigma_px

    p = params or ProcessParams()
    path = Path(path)
    layout = load_layout(p.layout_path)
    known = None if p.subject_path is None else load_subject(p.subject_path, layout)
    started = time.perf_counter()
    # The audio read with the frames, for the outputs that write it (no second reading).
    keep_audio = bool({"wav", "c3d"} & set(parse_formats(p.formats)))
    take = track_session(
        path, layout, p, Path(out_dir or path.parent), progress, keep_audio=keep_audio
    )
    av_sync = resolve_av_sync(
        path, take.first_ns, av_offset_ms=p.av_offset_ms, sync_path=p.sync_path
    )
    _warn_dropped(take)
    t1 = time.perf_counter()
    rect, profile = rectify_take(take, layout, p, known)
    numbers, values = take_faps(layout, rect, profile, p.rectify.method)
    fps_out = p.fap.fps or max(int(round(take.nominal_fps)), 1)
    # FAP frame k is at k / fps from the first video frame, like the WAV's sample k·rate/fps.
    lead = take.time_s[0] > 0
    grid_times = np.concatenate([[0.0], take.time_s]) if lead else take.time_s
    grid_values = np.vstack([np.full((1, values.shape[1]), np.nan), values]) if lead else values
    fap_grid, _ = resample_faps(grid_values, grid_times, fps_out)
    pose3d = p.rectify.method is RectifyMethod.POSE3D
    f_n, n = take.found.shape
    # NaN where lost already: rectify's rays through a lost marker's (NaN) point.
    none3 = np.full((f_n, n, 3), np.nan)
    head_mm = rect.head_mm if rect.head_mm is not None else none3
    camera_mm = rect.camera_mm if rect.camera_mm is not None else none3
    sigma_px = point_sigma_px(take.xy, take.found, take.frame)
    quality = None
    if pose3d and rect.pose is not None:
        hp = rect.pose
        words = [PoseQuality(q).word for q in hp.quality.tolist()]
        quality = (hp.reproj_px, hp.se_deg, hp.se_mm, words)
    if not pose3d or rect.head_mm is None:
        z_source = "none"
    else:
        z_source = "subject file" if known is not None else "subject neutral depth"
    t2 = time.perf_counter()
    return TakeResults(
        stem=path.stem,
        session_path=path,
        layout=layout,
        frame=take.frame,
        time_s=take.time_s,
        time_ns=take.first_ns + np.round(take.time_s * 1e9).astype(np.int64),
        first_ns=take.first_ns,
        fps=float(take.nominal_fps or 30.0),
        neutral_row=take.neutral_row,
        xy_px=take.xy,
        found=take.found,
        rxy_px=rect.rxy_px,
        head_mm=head_mm,
        camera_mm=camera_mm,
        z_source=z_source,
        depth_se_mm=(rect.depth_se_mm if rect.depth_se_mm is not None else np.full(n, np.nan)),
        sigma_px=sigma_px,
        sigma_mm=sigma_px / rect.px_per_mm,
        ypr_deg=rect.ypr_deg,
        shift_mm=rect.shift_mm,
        pose_quality=quality,
        fap_numbers=numbers,
        fap_values=values,
        fap_fps=fps_out,
        fap_grid=fap_grid,
        take=take,
        rect=rect,
        profile=profile,
        params=p,
        subject=take_subject(layout, rect, profile, printable(path.name), known)
        if pose3d
        else None,
        av_sync=av_sync,
        timings={"track": t1 - started, "rectify_and_faps": t2 - t1},
    )


def process_session(
    path: str | Path,
    out_dir: str | Path,
    params: ProcessParams | None = None,
    *,
    progress: Progress | None = None,
) -> ProcessResult:
    """Process session `path` into ``OUT/X.fap``, ``X.tracks.csv``, ``X.faps.csv``,
    ``X.head.csv``, ``X.subject.toml``, ``X.wav``, ``X.results.mcap`` (the formats
    `ProcessParams.formats` chooses: `facecap.outputs`) and ``X.report.json``.

    Every output is written under a temporary name and renamed when complete; an earlier
    ``X.report.json`` is removed before the first output is replaced and the new one is written
    last, so a report's presence means its take is finished. The session is only read.

    Parameters
    ----------
    progress : callable, optional
        Called as ``progress(frames_read, frames_total)`` after each tracked frame.

    Raises
    ------
    SessionError : the session cannot be read.
    IdentifyError : the layout is not found (the message names the frame and a PNG).
    ParameterError : bad parameters.
    """
    from facecap.outputs import (
        REPORT_SUFFIX,
        output_paths,
        parse_formats,
        partial_export,
        write_outputs,
        writers,
    )

    p = params or ProcessParams()
    path, out = Path(path), Path(out_dir)
    formats = parse_formats(p.formats)
    if not out.is_dir():
        try:
            out.mkdir(parents=True)
        except OSError as e:
            raise FacecapError(f"cannot create output folder {out}: {e.strerror}") from None
    report_path = out / f"{path.stem}{REPORT_SUFFIX}"
    check_not_inputs([*output_paths(out, path.stem).values(), report_path], [path])
    check_writable(out)
    started = time.perf_counter()
    result = compute_take(path, p, out_dir=out, progress=progress)
    t2 = time.perf_counter()
    try:
        report_path.unlink(missing_ok=True)  # it would describe outputs about to be replaced
    except OSError as e:
        raise ExportError(f"cannot replace {report_path} ({e.strerror or e})") from None
    written = write_outputs(result, out, formats)
    skipped = [w.name for w in writers() if w.name in formats and w.pose3d_only]
    if p.formats is not None and skipped and not result.pose3d:
        warnings.warn(
            f"--formats {', '.join(skipped)} not written (a 3-D head pose is needed: "
            f"--rectify pose3d, not {p.rectify.method.value})",
            FacecapWarning,
            stacklevel=2,
        )
    seconds = time.perf_counter() - started
    result.timings["export"] = seconds - (t2 - started)
    result.timings["total"] = seconds
    result.report = take_report(result, [file.name for file in written])
    try:
        with atomic_output(report_path) as tmp:
            tmp.write_text(strict_json(result.report, indent=2), encoding="utf-8")
    except ExportError as e:
        raise partial_export(e, written) from None
    take = result.take
    return ProcessResult(
        result.written.get("tracks", output_paths(out, path.stem, ["tracks"])["tracks"]),
        report_path,
        int(len(take.frame)),
        int(take.neutral.frame.index),
        float(take.found.mean()),
        seconds,
        result.report,
        result.written.get("fap"),
        None if result.audio is None else result.audio.path,
        dict(result.written),
    )


def take_report(result: TakeResults, outputs: list[str]) -> dict[str, Any]:
    """``X.report.json`` of a processed take whose `outputs` (file names) are written."""
    take, rect, layout, p = result.take, result.rect, result.layout, result.params
    path, audio = result.session_path, result.audio
    share = take.found.mean(axis=0)
    rig = layout.rigid
    timings = result.timings
    return {
        "software_version": __version__,
        "input": {"path": printable(str(path)), "sha256": _file_hash(path)},
        "parameters": _params_dict(p),
        "layout": layout.name,
        "neutral_frame": int(take.neutral.frame.index),
        "frames": int(len(take.frame)),
        "skipped_frames": take.skipped,
        "reordered_frames": take.reordered,
        # The offset tracking used: the spot model's fit where there is one, which refines the
        # detector's estimate (good to about a pixel), also reported.
        "reflection_offset_px": (
            take.neutral.reflection
            if take.reflection_model is None
            else list(take.reflection_model.offset_px)
        ),
        "reflection_offset_estimate_px": take.neutral.reflection,
        "centre_bias": _bias_report(take),
        "tracked_share": {name: float(s) for name, s in zip(layout.names, share, strict=True)},
        "tracked_share_all": float(share.mean()),
        "lost_frames": int((~take.found).any(axis=1).sum()),
        "rescans": take.rescans,
        "dropped_frames": take.dropped[0],
        "dropped_gaps": take.dropped[1],
        "identity_corrections": take.identity_corrections,
        "rectify": {
            "method": p.rectify.method.value,
            "px_per_mm": rect.px_per_mm,
            "depth_mm": {
                n: (None if np.isnan(d) else float(d))
                for n, d in zip(layout.names, rect.depth_mm, strict=True)
            },
            "depth_se_mm": (
                None
                if rect.depth_se_mm is None
                else {
                    n: (None if np.isnan(d) else round(float(d), 3))
                    for n, d in zip(layout.names, rect.depth_se_mm, strict=True)
                    if not layout.rigid[layout.index(n)]
                }
            ),
            "frames_without_pose": int(np.isnan(rect.rxy_px[:, rig][..., 0]).all(axis=1).sum()),
            "pose": _pose_report(rect),
            "subject_geometry": _geometry_report(layout, rect, p.subject_path),
            "head_yaw_pitch_roll_deg_range": (
                [
                    [float(np.nanmin(rect.ypr_deg[:, i])), float(np.nanmax(rect.ypr_deg[:, i]))]
                    for i in range(3)
                ]
                if np.isfinite(rect.ypr_deg).any()
                else None
            ),
        },
        "points_3d": {
            "z_source": result.z_source,
            # One camera measures in units of the reference plate: every mm figure scales with
            # the plate's size as the geometry used gives it.
            "scale_from": (
                f"the reference plate of {'the subject file' if p.subject_path else 'the layout'}"
                f" {layout.name!r}"
            ),
            "reference_plate_mm": _plate_mm(rect.xyz_mm, layout),
            "sigma_px_median": _median_or_none(result.sigma_px),
            "sigma_mm_median": _median_or_none(result.sigma_mm),
        },
        "fapu_mm": result.profile.to_dict(),
        "faps": {
            "numbers": result.fap_numbers,
            "fps": result.fap_fps,
            "frames": int(len(result.fap_grid)),
            "not_measured": _not_measured(result.fap_numbers, result.fap_grid),
        },
        "audio": None
        if audio is None
        else {
            "path": audio.path.name,
            "sample_rate_hz": audio.sample_rate_hz,
            "channels": audio.channels,
            "samples": audio.samples,
            "padded_samples": audio.padded_samples,
            "trimmed_samples": audio.trimmed_samples,
            "start_ns": audio.start_ns,
        },
        "sync": None if result.av_sync is None else result.av_sync.to_report(),
        "outputs": outputs,
        "timings_s": {
            "track": timings.get("track", 0.0),
            "rectify_and_faps": timings.get("rectify_and_faps", 0.0),
            "export": timings.get("export", 0.0),
            "total": timings.get("total", 0.0),
            "track_fps": len(take.frame) / max(timings.get("track", 0.0), 1e-9),
        },
    }


def _plate_mm(xyz: np.ndarray | None, layout: Layout) -> list[float]:
    """The reference plate's extent (x, y) in the geometry used, mm."""
    pts = (layout.xyz_mm if xyz is None or np.isnan(xyz).any() else xyz)[layout.rigid]
    return [round(float(np.ptp(pts[:, 0])), 2), round(float(np.ptp(pts[:, 1])), 2)]


def _median_or_none(v: np.ndarray) -> float | None:
    return None if not np.isfinite(v).any() else round(float(np.nanmedian(v)), 4)


def rectify_take(
    take: TrackedTake, layout: Layout, p: ProcessParams, known: Subject | None = None
) -> tuple[Rectified, FapuProfile]:
    """Head motion removed from a tracked take, and the FAPU; with a `known` subject, its
    geometry and FAPU are used (the rigid model is not measured again)."""
    geometry, rp = layout, p.rectify
    if known is not None:
        geometry, rp = known.layout, replace(p.rectify, fit_rigid_model=False)
    rect = rectify(
        take.xy, take.neutral_row, geometry, rp, take.image_size, take.nominal_fps or 30.0
    )
    profile = fapu_profile(
        layout,
        rect.neutral_mm,
        p.fap.profile_path,
        subject=None if known is None else known.fapu,
    )
    return rect, profile


def calibrate_subject(
    path: str | Path,
    out_path: str | Path,
    params: ProcessParams | None = None,
    *,
    progress: Progress | None = None,
) -> Subject:
    """Measure a subject from a take (best a calibration take with slow head turns of 20-30°
    each way, face neutral) and write the subject file `out_path` (``X.subject.toml``).

    Raises what `process_session` raises; ParameterError unless the method is pose3d.
    """
    from facecap.process.fapfile import atomic_output

    p = params or ProcessParams()
    if p.rectify.method is not RectifyMethod.POSE3D:
        raise ParameterError("a subject is measured with rectify.method = pose3d")
    path, out_path = Path(path), Path(out_path)
    check_not_inputs([out_path], [path])
    layout = load_layout(p.layout_path)
    known = None if p.subject_path is None else load_subject(p.subject_path, layout)
    take = track_session(path, layout, p, out_path.parent, progress)
    rect, profile = rectify_take(take, layout, p, known)
    subject = take_subject(layout, rect, profile, printable(path.name), known)
    with atomic_output(out_path) as tmp:
        write_subject(tmp, subject)
    return subject


def _pose_report(rect: Rectified) -> dict[str, Any] | None:
    """Frames of each pose quality and what decided them (report.json)."""
    hp = rect.pose
    if hp is None:
        return None
    return {
        "frames": hp.counts(),
        "tracking_noise_px": hp.noise_px,
        "reproj_px_median": float(np.nanmedian(hp.reproj_px)),
        "se_deg_median": float(np.nanmedian(hp.se_deg)),
        "se_mm_median": float(np.nanmedian(hp.se_mm)),
        "neutral_anchor_margin_chi2": (
            None if not np.isfinite(hp.anchor_margin) else hp.anchor_margin
        ),
    }


def _geometry_report(
    layout: Layout, rect: Rectified, subject_path: str | None
) -> dict[str, Any] | None:
    """The subject geometry used (report.json): per marker xyz_mm, how the rigid model was
    measured."""
    if rect.xyz_mm is None or np.isnan(rect.xyz_mm).all():
        return None
    rig = np.flatnonzero(layout.rigid)
    fit = rect.rigid_fit
    out: dict[str, Any] = {
        "source": "subject file" if subject_path else ("take" if fit else "layout"),
        "subject_file": subject_path,
        "xyz_mm": {
            n: [round(float(v), 3) for v in x]
            for n, x in zip(layout.names, rect.xyz_mm, strict=True)
        },
    }
    if fit is not None:
        out |= {
            "rigid_rms_px": fit.rms_px,
            "rigid_frames_adjusted": fit.frames,
            "rigid_depth_se_mm": {
                layout.names[i]: float(v) for i, v in zip(rig, fit.depth_se_mm, strict=True)
            },
            "rigid_depth": {layout.names[i]: w for i, w in zip(rig, fit.depth_source, strict=True)},
        }
    return out


def _bias_report(take: TrackedTake) -> dict[str, Any] | None:
    """The second reflection's fitted shape and the centre bias taken off (report.json)."""
    r, b = take.reflection_model, take.centre_bias
    if r is None or b is None:
        return None
    return {
        "reflection_gain": r.gain,
        "reflection_extra_blur_px": r.extra_blur_px,
        "reflection_radius_ratio": r.radius_ratio,
        "median_px": [float(v) for v in np.median(b.reshape(-1, 2), axis=0)],
        "max_px": float(np.abs(b).max()),
    }


def _params_dict(p: ProcessParams) -> dict[str, Any]:
    def conv(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v.value if hasattr(v, "value") and not isinstance(v, (int, float)) else v

    return conv(asdict(p))
