"""A processed take's results, computed once (`TakeResults`), and its output files.

Each output format is one writer module of this package that registers itself with
`register`: its name (what ``--formats`` lists), its suffix (``X<suffix>`` beside the others)
and a function ``write(result, path)`` that writes the whole file to `path` (a temporary name:
`write_outputs` renames it when complete). `process`, batch skipping, `report` and the
synthetic scorer all take the file names from here. Adding a format is adding one module and
naming it in `_MODULES`. Asking for names and suffixes imports every writer module, so a writer
imports its heavy dependencies (SciPy, mcap, c3d, audio) inside ``write``: `facecap.load` and
batch skipping do not pay for them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facecap.errors import ParameterError
from facecap.process.fapfile import ExportError, atomic_output

if TYPE_CHECKING:
    from facecap.fap import FapuProfile
    from facecap.layout import Layout
    from facecap.process.audio import AudioExport
    from facecap.process.pipeline import ProcessParams
    from facecap.process.rectify import Rectified
    from facecap.process.subject import Subject
    from facecap.process.sync import AvSync
    from facecap.process.tracking import TrackedTake

__all__ = [
    "REPORT_SUFFIX",
    "TakeResults",
    "Writer",
    "default_formats",
    "output_paths",
    "partial_export",
    "register",
    "write_outputs",
    "writers",
]

#: Written last: its presence means the take's outputs are complete.
REPORT_SUFFIX = ".report.json"


@dataclass
class TakeResults:
    """Everything `process` found in one take, in memory; every output file is written from it.

    Per-frame arrays have one row per tracked video frame (F), in frame order; markers (n) in
    the layout's order; NaN where unknown (lost, hidden, no head pose).

    Attributes
    ----------
    stem : the outputs' file stem (the session's).
    session_path : the session read.
    layout : the marker layout used.
    frame : (F,) int64, 0-based index among the session's video frames.
    time_s : (F,) seconds since the session's first video frame.
    time_ns : (F,) int64, the session's log times of those frames.
    first_ns : int, the first video frame's log time (the WAV's and C3D's sample 0).
    fps : float, the nominal video rate.
    neutral_row : int, the neutral frame's row.
    xy_px : (F, n, 2) image pixels (pixel centres at integer coordinates).
    found : (F, n) bool, reported (tracked) in that frame.
    rxy_px : (F, n, 2) head motion removed, pixels of the neutral view.
    head_mm : (F, n, 3) 3-D positions in the head's (face's) axes, mm: x toward the subject's
        left, y up, z toward the camera, head-on in the neutral frame — what the face did,
        head motion removed. x, y are measured; z is each marker's neutral depth (one camera
        does not see motion along its axis; `z_source` says how that depth was obtained and
        `depth_se_mm` its standard error).
    camera_mm : (F, n, 3) the same points in the camera's axes (x right, y down, z away), mm.
    z_source : str, ``"subject neutral depth"`` (the depths measured from this take, the layout's
        where not measured), ``"subject file"`` (the ``--subject`` file's) or ``"none"`` (no
        3-D: the head pose was not solved).
    depth_se_mm : (n,) standard error of each marker's depth, mm (NaN where not measured).
    sigma_px : (F, n) each reported point's uncertainty, px (NaN where not reported).
    sigma_mm : (F, n) the same in mm on the face (NaN where not reported or no scale).
    ypr_deg : (F, 3) head yaw, pitch, roll relative to the neutral frame, degrees.
    shift_mm : (F, 3) head translation relative to the neutral frame, camera axes, mm.
    pose_quality : (reproj_px (F,), se_deg (F,), se_mm (F,), words [F]) or None.
    fap_numbers : FAP numbers, ascending.
    fap_values : (F, K) unrounded FAPs of each video frame (FAPU; 48-50 in AU); NaN where not
        measured.
    fap_fps : int, the ``.fap`` file's rate.
    fap_grid : (M, K) the FAPs resampled onto the ``.fap`` file's frames (frame k at k /
        fap_fps from the first video frame), unrounded; NaN where not measured.
    take, rect, profile, params, subject : the stages' own results (tracking, head-motion
        removal, FAPU, parameters, the subject file's content or None without a pose).
    report : dict, ``X.report.json`` (complete once every output is written).
    written : paths written so far, by format name (the wav writer's path is what C3D reads).
    audio : the WAV written (`facecap.process.audio.AudioExport`), None before or without.
    av_sync : the A/V offset applied to the WAV and the C3D's audio, and the take's sync flashes
        (`facecap.process.sync.AvSync`); None: no offset, no flashes.
    timings : seconds spent per stage.
    """

    stem: str
    session_path: Path
    layout: Layout
    frame: np.ndarray
    time_s: np.ndarray
    time_ns: np.ndarray
    first_ns: int
    fps: float
    neutral_row: int
    xy_px: np.ndarray
    found: np.ndarray
    rxy_px: np.ndarray
    head_mm: np.ndarray
    camera_mm: np.ndarray
    z_source: str
    depth_se_mm: np.ndarray
    sigma_px: np.ndarray
    sigma_mm: np.ndarray
    ypr_deg: np.ndarray
    shift_mm: np.ndarray
    pose_quality: tuple[np.ndarray, np.ndarray, np.ndarray, list[str]] | None
    fap_numbers: list[int]
    fap_values: np.ndarray
    fap_fps: int
    fap_grid: np.ndarray
    take: TrackedTake
    rect: Rectified
    profile: FapuProfile
    params: ProcessParams
    subject: Subject | None
    report: dict[str, Any] = field(default_factory=dict)
    written: dict[str, Path] = field(default_factory=dict)
    audio: AudioExport | None = None
    av_sync: AvSync | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return list(self.layout.names)

    @property
    def pose3d(self) -> bool:
        return self.z_source != "none"

    @property
    def audio_start_ns(self) -> int:
        """Session time of the WAV's (and the C3D's) audio sample 0: the first video frame's,
        plus the A/V offset applied."""
        return self.first_ns + (0 if self.av_sync is None else self.av_sync.offset_ns)


@dataclass(frozen=True)
class Writer:
    """One output format: ``name`` (for ``--formats``), ``suffix`` and ``write(result, path)``.

    `default`: written unless ``--formats`` says otherwise; `pose3d_only`: only for takes with
    a 3-D head pose (skipped otherwise: `process_session` says so when it was asked for by
    name); `own_temp`: the writer writes `path` itself atomically (given the final path)."""

    name: str
    suffix: str
    write: Callable[[TakeResults, Path], None]
    default: bool = True
    pose3d_only: bool = False
    own_temp: bool = False


_REGISTRY: dict[str, Writer] = {}
#: The writer modules, in the order outputs are written (the WAV before the C3D, which reads it).
_MODULES = ("tracks", "faps_csv", "head", "subject", "fap", "results", "wav", "c3d", "trc")


def register(writer: Writer) -> Writer:
    _REGISTRY[writer.name] = writer
    return writer


def writers() -> list[Writer]:
    """Every registered format, in writing order."""
    for m in _MODULES:
        importlib.import_module(f"facecap.outputs.{m}")
    order = {f"facecap.outputs.{m}": i for i, m in enumerate(_MODULES)}
    return sorted(_REGISTRY.values(), key=lambda w: order.get(w.write.__module__, len(order)))


def default_formats() -> list[str]:
    return [w.name for w in writers() if w.default]


def parse_formats(spec: str | Sequence[str] | None) -> list[str]:
    """``"fap,tracks,c3d"`` (or a list; ``"all"``, ``"default"``) into format names, checked."""
    if spec is None:
        return default_formats()
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec)]
    items = [s for s in items if s]
    known = {w.name: w for w in writers()}
    out: list[str] = []
    for s in items:
        if s == "all":
            out += list(known)
        elif s == "default":
            out += default_formats()
        elif s in known:
            out.append(s)
        else:
            raise ParameterError(
                f"formats: unknown format {s!r}; use any of {', '.join(known)} (or all, default)"
            )
    return [w for w in known if w in out]


def output_paths(
    out_dir: str | Path, stem: str, formats: Iterable[str] | None = None
) -> dict[str, Path]:
    """Each format's output path for take `stem` in `out_dir` (every format by default)."""
    chosen = None if formats is None else set(formats)
    return {
        w.name: Path(out_dir) / f"{stem}{w.suffix}"
        for w in writers()
        if chosen is None or w.name in chosen
    }


def all_suffixes() -> list[str]:
    """Every output suffix, the report's last."""
    return [w.suffix for w in writers()] + [REPORT_SUFFIX]


def write_outputs(result: TakeResults, out_dir: str | Path, formats: Iterable[str]) -> list[Path]:
    """Write the chosen formats of `result` into `out_dir`, each under a temporary name renamed
    when complete; returns the paths written, in order."""
    chosen = set(formats)
    done: list[Path] = []
    for w in writers():
        if w.name not in chosen or (w.pose3d_only and not result.pose3d):
            continue
        path = Path(out_dir) / f"{result.stem}{w.suffix}"
        try:
            if w.own_temp:
                w.write(result, path)
            else:
                with atomic_output(path) as tmp:
                    w.write(result, tmp)
        except ExportError as e:
            raise partial_export(e, done) from None
        if path.exists():
            result.written[w.name] = path
            done.append(path)
    return done


def partial_export(error: ExportError, written: Sequence[Path]) -> ExportError:
    """`error` (an output of a take not written) saying which of its outputs were: those are
    complete and kept, but without the report the take counts as unfinished."""
    if error.written:
        return error
    names = ", ".join(p.name for p in written)
    kept = f"{names} written and kept" if names else "no output written"
    return ExportError(f"{error} ({kept}; no report: re-run the take)", written)
