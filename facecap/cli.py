"""The ``facecap`` command line: thin commands over the library.

Each command parses options, builds parameter objects, calls one library function and prints a
one-line summary. A user mistake (FacecapError) ends in one line on stderr and exit code 1.
"""

from __future__ import annotations

import json
import logging
import sys
import time
import warnings
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Any

import click

from facecap import __version__
from facecap.errors import FacecapError, FacecapWarning

log = logging.getLogger("facecap")


def _friendly(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn FacecapError into one line and exit 1; show FacecapWarnings as one line each."""

    @wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", FacecapWarning)
            try:
                return fn(*args, **kwargs)
            except FacecapError as e:
                click.echo(f"error: {e}", err=True)
                sys.exit(1)
            finally:
                for w in caught:
                    if issubclass(w.category, FacecapWarning):
                        click.echo(f"warning: {w.message}", err=True)
                    else:
                        warnings.showwarning(w.message, w.category, w.filename, w.lineno)

    return run


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="facecap")
@click.option("-v", "--verbose", count=True, help="More detail (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """Low-cost facial motion capture for speech research.

    Record a speaker's face markers and voice to an MCAP session, then process it into MPEG-4
    FAPs, point tracks, aligned audio and a report.
    """
    level = (
        logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    )
    logging.basicConfig(level=level, format="%(message)s")
    ctx.obj = {"quiet": quiet}


#: ``--camera camera.json``, as `process` and `subject` take it (`_camera_settings`).
_CAMERA_OPTION = click.option(
    "--camera",
    "camera_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Camera intrinsics from `facecap calibrate` (default: 43.6° field of view).",
)


def _camera_settings(camera_path: str | None) -> list[Any]:
    """The rectify settings a ``--camera camera.json`` gives (those that differ from the
    defaults), as `build_params` takes them."""
    if camera_path is None:
        return []
    from dataclasses import fields

    from facecap.process.calibrate import CameraModel
    from facecap.process.config import Setting
    from facecap.process.rectify import RectifyParams

    camera, default = CameraModel.load(camera_path).rectify_params(), RectifyParams()
    return [
        Setting(f"rectify.{f.name}", getattr(camera, f.name), f"--camera {camera_path}")
        for f in fields(RectifyParams)
        if f.name != "method" and getattr(camera, f.name) != getattr(default, f.name)
    ]


def _say(ctx: click.Context, text: str) -> None:
    if not ctx.obj.get("quiet"):
        click.echo(text)


@main.command()
@click.argument("scenario")
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Session file to write (the ground truth goes beside it, .truth.npz).",
)
@click.option("--seconds", type=float, default=10.0, show_default=True, help="Take length.")
@click.option(
    "--seed", type=int, default=0, show_default=True, help="Subject, motion and noise seed."
)
@click.option("--fps", type=click.Choice(["30", "60", "120"]), default="30", show_default=True)
@click.option("--size", default="640x480", show_default=True, help="Frame size WIDTHxHEIGHT.")
@click.option(
    "--bits",
    type=click.Choice(["8", "16"]),
    default="8",
    show_default=True,
    help="Pixel depth (16 writes mono16 frames).",
)
@click.option(
    "--floor",
    "pixel_floor",
    type=int,
    default=40,
    show_default=True,
    help="Pixels below this are stored as 0 (0 keeps every pixel).",
)
@click.option(
    "--reflection/--no-reflection",
    default=True,
    show_default=True,
    help="The dim second reflection below each marker seen on the real rig.",
)
@click.option(
    "--glints/--no-glints",
    default=False,
    show_default=True,
    help="Small bright glints from the eyes and skin.",
)
@click.option("--audio-rate", type=int, default=48000, show_default=True, help="Audio Hz.")
@click.option(
    "--channels",
    type=click.IntRange(0, 2),
    default=1,
    show_default=True,
    help="Audio channels (0: no audio).",
)
@click.option(
    "--motion",
    "motion_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Real mocap .npz (xyz_mm, marker_names, rate_hz) to drive the face, e.g. "
    "shared/data/animface/CheeksMoCap.npz; the scenario still moves the head.",
)
@click.option(
    "--layout",
    "layout_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Marker layout TOML to wear (default: the built-in 23-marker layout).",
)
@click.option(
    "--subject",
    default=None,
    metavar="default|N",
    help="Whose face: N = population subject N (the same face whatever --seed), default = the "
    "face the processing was tuned on [default: the population subject drawn from --seed].",
)
@click.option(
    "--drop",
    type=click.FloatRange(0.0, 0.6),
    default=0.0,
    show_default=True,
    metavar="SHARE",
    help="Share of the frames after the neutral start that the camera drops, in bursts of 1-5 "
    "(a busy machine, a USB webcam); the truth holds the frames written.",
)
@click.option(
    "--artefacts",
    default="",
    metavar="NAMES",
    help="Real rigs' and faces' artefacts, comma-separated, or all: spots (3-5 mm markers, "
    "±30 %% brightness, incidence falloff, saturated centres), mjpeg, shutter (rolling), "
    "flicker, distortion (lens), hand (over the mouth for 1.5 s), falloff (a marker falls "
    "off), blinks (corneal glints); each one's strength drawn from --seed.",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.pass_context
@_friendly
def synth(
    ctx: click.Context,
    scenario: str,
    output: Path,
    seconds: float,
    seed: int,
    fps: str,
    size: str,
    bits: str,
    pixel_floor: int,
    reflection: bool,
    glints: bool,
    audio_rate: int,
    channels: int,
    motion_file: str | None,
    layout_path: str | None,
    subject: str | None,
    drop: float,
    artefacts: str,
    overwrite: bool,
) -> None:
    """Write a synthetic take of SCENARIO and its ground truth.

    Scenarios: still, brow-left, lips, jaw, speech, turn15, turn30, turn45, nod, tilt, mixed.
    Each starts with 1.5 s of a neutral, head-on face. The face is a subject drawn from a
    population (size, proportions, reference plate, placement) unless --subject default.

    SCENARIO board writes a printed 9x6 checkerboard (25 mm squares) held at many angles, for
    `facecap calibrate`, seen through the lens that --artefacts distortion gives the same
    --seed (no truth file; the lens is in the session's metadata).
    """
    from dataclasses import replace

    from facecap.synth import SCENARIOS, SynthParams, synthesize
    from facecap.synth.artefacts import parse_artefacts
    from facecap.synth.render import Optics

    if scenario not in SCENARIOS and scenario != "board":
        raise click.BadParameter(
            f"{scenario!r}; choose one of: {', '.join(SCENARIOS)}, board", param_hint="SCENARIO"
        )
    try:
        width, height = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(
            f"{size!r} is not WIDTHxHEIGHT, e.g. 640x480", param_hint="--size"
        ) from None
    if subject is None:
        subject = "seed"
    elif not (subject in ("default", "seed") or (subject.isdigit() and subject.isascii())):
        raise click.BadParameter(
            f"{subject!r}; use default or a population subject number such as 17",
            param_hint="--subject",
        )
    try:
        shown = parse_artefacts(artefacts)
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="--artefacts") from None
    if scenario == "board":
        from facecap.synth.artefacts import lens
        from facecap.synth.board import synthesize_board
        from facecap.synth.render import Camera

        camera = Camera(width, height, dist=lens(seed) if "distortion" in shown else ())
        t0 = time.perf_counter()
        path = synthesize_board(
            output, camera, seconds=seconds, fps=float(fps), seed=seed, overwrite=overwrite
        )
        _say(ctx, f"wrote {path} (a 9x6 checkerboard) in {time.perf_counter() - t0:.1f} s")
        return
    params = SynthParams(
        seconds=seconds,
        seed=seed,
        fps=float(fps),
        width=width,
        height=height,
        bits=int(bits),
        pixel_floor=pixel_floor,
        audio_rate_hz=audio_rate,
        audio_channels=channels,
        optics=replace(Optics(), reflection=reflection, glints=glints),
        motion_file=motion_file,
        subject=subject,
        drop=drop,
        artefacts=shown,
    )
    from facecap.layout import load_layout

    layout = load_layout(layout_path)
    r = synthesize(scenario, output, params, layout=layout, overwrite=overwrite)
    _say(
        ctx,
        f"wrote {r.session_path} ({r.frames} frames"
        + (f", {r.dropped} dropped" if r.dropped else "")
        + f", {r.bytes_written / 1e6:.1f} MB) and "
        f"{r.truth_path.name} in {r.seconds_taken:.1f} s",
    )


@main.command()
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--image-topic", help="Image channel to use when the file has several.")
@click.option("--audio-topic", help="Audio channel to use when the file has several.")
@_friendly
def inspect(file: Path, as_json: bool, image_topic: str | None, audio_topic: str | None) -> None:
    """Summarize a session file: frames, rate, gaps, audio, sync offset, metadata.

    Every chunk and frame is read and checked; damage is listed, and then the exit code is 1.
    """
    from facecap.errors import SessionError
    from facecap.session import open_session

    with open_session(file, image_topic=image_topic, audio_topic=audio_topic) as session:
        summary = session.summary()
    click.echo(json.dumps(summary.to_dict(), indent=2) if as_json else summary.to_text())
    if summary.damage:
        raise SessionError(
            f"{file} is damaged ({len(summary.damage)} problems, listed above); "
            f"`facecap repair {file}` writes a copy with every intact chunk"
        )


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for the outputs and summary.csv (created if missing).",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Parameters from a TOML file: [detect], [track], [neutral], [rectify], [fap] tables "
    "and top-level layout_path, image_topic (see examples/params.toml).",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="SECTION.KEY=VALUE",
    help="Set one parameter, after --config and the options below (repeatable); VALUE is "
    "TOML, a bare word is text: --set detect.threshold=110 --set rectify.method=multi.",
)
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(min=1),
    default=None,
    help="Local worker processes [default: every core]; 1 processes the takes here, in turn.",
)
@click.option(
    "--scheduler",
    metavar="tcp://HOST:PORT",
    default=None,
    help="Run the takes on this Dask scheduler instead (the dask extra); its workers must "
    "see the files and the output folder at the same paths.",
)
@click.option("--force", is_flag=True, help="Process every take, even those already current.")
@click.option(
    "--json",
    "as_json",
    is_flag=True,
    help="Print progress and results as JSON lines (one object each) on stdout.",
)
@click.option(
    "--method",
    type=click.Choice(["default", "seed"]),
    default="default",
    show_default=True,
    help="Marker finder: facecap's, or the original design's.",
)
@click.option(
    "--threshold",
    type=float,
    default=None,
    help="White-pixel threshold in 8-bit units [default: 90; seed method: 125].",
)
@click.option(
    "--layout",
    "layout_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Marker layout TOML (default: the built-in 23-marker layout).",
)
@click.option(
    "--rectify",
    "rectify_method",
    type=click.Choice(["pose3d", "multi", "square"]),
    default="pose3d",
    show_default=True,
    help="Head-motion removal: 3-D head pose, least-squares or 4-point homography.",
)
@_CAMERA_OPTION
@click.option("--focal-px", type=float, default=None, help="Focal length in px, if known.")
@click.option(
    "--fap-fps",
    type=click.IntRange(1, 1000),
    default=None,
    help="Frame rate of the .fap file [default: the session's]; 25 for Greta.",
)
@click.option(
    "--profile",
    "profile_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Subject FAPU profile TOML in mm (es0_mm, ens0_mm, mns0_mm, irisd0_mm).",
)
@click.option(
    "--subject",
    "subject_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Subject file (X.subject.toml of an earlier take, or `facecap subject`): this "
    "person's geometry for head pose and head-motion removal, and FAPU.",
)
@click.option(
    "--neutral-frame",
    type=int,
    default=None,
    help="Initialize on this frame instead of the first still one.",
)
@click.option(
    "--neutral-time",
    type=float,
    default=None,
    help="Initialize on the first still frame from this time (s) on.",
)
@click.option("--image-topic", default=None, help="Image channel when the file has several.")
@click.option(
    "--formats",
    default=None,
    help="Outputs to write, comma-separated: tracks, faps, head, subject, fap, results, wav, "
    "c3d, trc, or all [default: all but trc]; the report is always written.",
)
@click.pass_context
@_friendly
def process(
    ctx: click.Context,
    files: tuple[Path, ...],
    out_dir: Path,
    config_path: Path | None,
    overrides: tuple[str, ...],
    jobs: int | None,
    scheduler: str | None,
    force: bool,
    as_json: bool,
    method: str,
    threshold: float | None,
    layout_path: str | None,
    rectify_method: str,
    camera_path: str | None,
    focal_px: float | None,
    fap_fps: int | None,
    profile_path: str | None,
    subject_path: str | None,
    neutral_frame: int | None,
    neutral_time: float | None,
    image_topic: str | None,
    formats: str | None,
) -> None:
    """Find, identify and track the markers of session FILES, remove head motion, and write
    OUT/X.fap, X.tracks.csv, X.head.csv, X.wav, X.results.mcap (open it over the session in
    Foxglove) and X.report.json for each, and OUT/summary.csv.

    FILES are session files, folders (every *.mcap below, outputs mirroring the subfolders) and
    glob patterns ('archive/**/*.mcap'). Takes whose outputs are current (same input, parameters
    and facecap version) are skipped. A take that fails is named in the summary and the others
    go on; the exit code is then 1. Parameters: defaults < --config < options < --set.

    A status line on stderr shows the takes and frames done (on a terminal), each finished take
    prints a line; `facecap -q process` prints only errors. Ctrl-C stops the running takes and
    removes their partial outputs (exit code 130): run the same command again to finish.
    """
    from click.core import ParameterSource

    from facecap.process.batch import BatchInterrupted, process_batch
    from facecap.process.config import Setting, build_params, load_config, parse_set
    from facecap.progress import BatchDisplay

    settings = load_config(config_path) if config_path is not None else []
    keys = {
        "method": "detect.method",
        "threshold": "detect.threshold",
        "layout_path": "layout_path",
        "rectify_method": "rectify.method",
        "focal_px": "rectify.focal_px",
        "fap_fps": "fap.fps",
        "profile_path": "fap.profile_path",
        "subject_path": "subject_path",
        "neutral_frame": "neutral.frame",
        "neutral_time": "neutral.time_s",
        "image_topic": "image_topic",
        "formats": "formats",
    }
    for option in ctx.command.params:
        if option.name in keys and ctx.get_parameter_source(option.name) is not (
            ParameterSource.DEFAULT
        ):
            value = ctx.params[option.name]
            settings.append(Setting(keys[option.name], value, f"{option.opts[-1]} {value}"))
    settings += _camera_settings(camera_path)
    settings += [parse_set(text) for text in overrides]
    params = build_params(settings)
    display = BatchDisplay(out_dir, quiet=ctx.obj.get("quiet", False), as_json=as_json)
    try:
        result = process_batch(
            files, out_dir, params, jobs=jobs, scheduler=scheduler, force=force, progress=display
        )
    except BatchInterrupted as stop:
        display.close()
        done = len(stop.result.outcomes) - len(stop.result.failed)
        click.echo(
            f"interrupted: {done} of {len(stop.result.outcomes)} takes finished "
            f"(see {stop.result.summary_path}); run the same command again to finish the rest",
            err=True,
        )
        sys.exit(130)
    finally:
        display.close()
    if not as_json:
        _say(ctx, result.line())
    if result.failed:
        names = ", ".join(o.take for o in result.failed[:3]) + (
            ", ..." if len(result.failed) > 3 else ""
        )
        raise FacecapError(
            f"{len(result.failed)} of {len(result.outcomes)} takes failed ({names}); "
            f"see {result.summary_path}"
        )


# --- recording: record, import, frames, repair ------------------------------------------------


def _usage(parse: Callable[[str], Any], value: str | None) -> Any:
    """Parse an option value with a library parser; its error becomes a usage error (exit 2)."""
    if value is None:
        return None
    try:
        return parse(value)
    except FacecapError as error:
        raise click.BadParameter(str(error)) from None


def _video_spec(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    from facecap.record.sources import parse_video_spec

    return _usage(parse_video_spec, value)


def _audio_spec(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    from facecap.record.sources import parse_audio_spec

    return _usage(parse_audio_spec, value)


def _roi(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    from facecap.record.storage import Roi

    return _usage(Roi.parse, value)


def _size(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT, e.g. 640x480") from None
    return width, height


class _StatusLine:
    """The recorder's status, refreshed in place on a terminal (a line a second elsewhere)."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.shown = False

    def status(self, status: Any) -> None:
        if self.quiet:
            return
        if self.tty:
            click.echo(f"\r{status.line()}\x1b[K", nl=False, err=True)
            self.shown = True
        else:
            click.echo(status.line(), err=True)

    def event(self, line: str) -> None:
        if not self.quiet:
            click.echo(("\r\x1b[K" if self.shown else "") + line, err=True)
            self.shown = False

    def done(self) -> None:
        if self.shown:
            click.echo(err=True)
            self.shown = False


_COMPRESSIONS = click.Choice(["zstd", "lz4", "none"])
_OUTPUT = click.Path(dir_okay=False, path_type=Path)


def _storage_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """What record and import keep of each frame, and the metadata they add."""
    options = [
        click.option(
            "--floor",
            "pixel_floor",
            type=click.IntRange(0, 255),
            default=40,
            show_default=True,
            help="Pixels below this are stored as 0 (0: lossless).",
        ),
        click.option("--roi", callback=_roi, help="Keep only X,Y,W,H (pixels) of each frame."),
        click.option(
            "--compression", type=_COMPRESSIONS, default="zstd", show_default=True, help="Chunks."
        ),
        click.option("--subject", default="", help="Who is recorded (stored in the metadata)."),
        click.option("--notes", default="", help="Free text stored in the metadata."),
    ]
    for option in reversed(options):  # so --help lists them in this order
        command = option(command)
    return command


@main.command()
@click.option("-o", "--output", type=_OUTPUT, required=True, help="Session file to write.")
@click.option(
    "--source",
    "video",
    metavar="SPEC",
    default="camera:0",
    show_default=True,
    callback=_video_spec,
    help="camera:N, a device path or URL, file:VIDEO or synthetic:SCENARIO.",
)
@click.option(
    "--audio",
    metavar="SPEC",
    default="mic",
    show_default=True,
    callback=_audio_spec,
    help="mic, mic:DEVICE (the live extra), file:WAV, synthetic or none.",
)
@click.option(
    "--duration",
    type=click.FloatRange(min=0, min_open=True),
    help="Seconds to record [default: until Ctrl-C, SIGTERM or the end of a file].",
)
@click.option(
    "--size",
    callback=_size,
    help="WIDTHxHEIGHT to ask of the camera or render [synthetic: 640x480].",
)
@click.option(
    "--fps",
    type=click.FloatRange(1, 240),
    help="Frame rate to ask of the camera (30, 60, 120), render, or pace a file at.",
)
@click.option(
    "--audio-rate",
    type=click.IntRange(8000, 48000),
    help="Audio Hz [default: 48000, or a WAV's own].",
)
@click.option(
    "--audio-channels",
    type=click.IntRange(1, 2),
    help="1 or 2 [default: 1, or a WAV's own].",
)
@click.option("--loop", is_flag=True, help="Restart file sources at their end.")
@_storage_options
@click.option(
    "--preview",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Rewrite this PNG (or .jpg, .bmp) every second with the latest frame.",
)
@click.option(
    "--min-free",
    "min_free_mb",
    type=click.FloatRange(min=0),
    default=200.0,
    show_default=True,
    help="Stop cleanly when the disk has less free space (MB).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Synthetic face seed.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.pass_context
@_friendly
def record(
    ctx: click.Context,
    output: Path,
    video: Any,
    audio: Any,
    duration: float | None,
    size: tuple[int, int] | None,
    fps: float | None,
    audio_rate: int | None,
    audio_channels: int | None,
    loop: bool,
    pixel_floor: int,
    roi: Any,
    compression: str,
    subject: str,
    notes: str,
    preview: Path | None,
    min_free_mb: float,
    seed: int,
    overwrite: bool,
) -> None:
    """Record video and audio, in real time, to a session file.

    Ctrl-C (or SIGTERM) stops and finishes the file; pressing it again while the file is
    being finished only reminds you that it is. Without a camera, --source file:VIDEO or
    synthetic:speech, and --audio file:WAV or synthetic, stand in.
    """
    from facecap.record import RecordParams, SourceParams, record
    from facecap.session import Compression

    width, height = size if size else (None, None)
    params = RecordParams(
        output=output,
        sources=SourceParams(
            video=video,
            audio=audio,
            width=width,
            height=height,
            fps=fps,
            audio_rate_hz=audio_rate,
            audio_channels=audio_channels,
            loop=loop,
            seed=seed,
        ),
        duration_s=duration,
        pixel_floor=pixel_floor,
        roi=roi,
        compression=Compression(compression),
        subject=subject,
        notes=notes,
        overwrite=overwrite,
        preview=preview,
        min_free_mb=min_free_mb,
    )
    line = _StatusLine(ctx.obj.get("quiet", False))
    try:
        result = record(params, on_status=line.status, on_event=line.event)
    finally:
        line.done()
    _say(ctx, result.summary())


@main.command("import")
@click.argument("video", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=_OUTPUT, required=True, help="Session file to write.")
@click.option(
    "--audio", "audio", type=click.Path(dir_okay=False, path_type=Path), help="Its WAV file."
)
@click.option(
    "--fps",
    type=click.FloatRange(min=0, min_open=True),
    help="Frame rate to use [default: the container's].",
)
@click.option(
    "--audio-offset",
    "audio_offset_ms",
    type=float,
    default=0.0,
    show_default=True,
    help="The audio starts this many ms after the first frame (negative: before).",
)
@_storage_options
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.pass_context
@_friendly
def import_(
    ctx: click.Context,
    video: Path,
    output: Path,
    audio: Path | None,
    fps: float | None,
    audio_offset_ms: float,
    pixel_floor: int,
    roi: Any,
    compression: str,
    subject: str,
    notes: str,
    overwrite: bool,
) -> None:
    """Import an archived VIDEO (AVI, MP4, ...) and its WAV into a session, at full speed.

    Frame k is stamped k / fps, fps being the container's frame rate.
    """
    from facecap.record.importer import ImportParams, import_video
    from facecap.session import Compression

    params = ImportParams(
        video=video,
        output=output,
        audio=audio,
        fps=fps,
        audio_offset_ms=audio_offset_ms,
        pixel_floor=pixel_floor,
        roi=roi,
        compression=Compression(compression),
        subject=subject,
        notes=notes,
        overwrite=overwrite,
    )
    _say(ctx, import_video(params).summary())


@main.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for the images (created if missing).",
)
@click.option(
    "--format",
    "image_format",
    type=click.Choice(["png", "bmp"]),
    default="png",
    show_default=True,
)
@click.option("--start", type=click.IntRange(min=0), default=0, help="First frame index.")
@click.option("--stop", type=click.IntRange(min=1), help="Stop before this frame index.")
@click.option("--every", type=click.IntRange(min=1), default=1, help="Every n-th frame.")
@click.option("--image-topic", help="Image channel to use when the file has several.")
@click.option("--overwrite", is_flag=True, help="Replace images already in the folder.")
@click.pass_context
@_friendly
def frames(
    ctx: click.Context,
    source: Path,
    out_dir: Path,
    image_format: str,
    start: int,
    stop: int | None,
    every: int,
    image_topic: str | None,
    overwrite: bool,
) -> None:
    """Save the frames of SOURCE (a session, or any video) as images: frame_NNNNNN.png."""
    from facecap.record.grabber import GrabParams, ImageFormat, grab_frames

    params = GrabParams(
        source=source,
        out_dir=out_dir,
        format=ImageFormat(image_format),
        start=start,
        stop=stop,
        every=every,
        overwrite=overwrite,
        image_topic=image_topic,
    )
    _say(ctx, grab_frames(params).summary())


@main.command()
@click.argument("file", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=_OUTPUT,
    help="The repaired file [default: FILE with .repaired.mcap].",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.pass_context
@_friendly
def repair(ctx: click.Context, file: Path, output: Path | None, overwrite: bool) -> None:
    """Rewrite a session cut short (a recorder killed) or damaged into a complete, indexed file.

    Every intact chunk is kept, every damaged one listed as lost; FILE is not changed.
    """
    from facecap.session import repair as repair_session

    out = output or file.with_name(f"{file.stem}.repaired.mcap")
    r = repair_session(file, out, overwrite=overwrite)
    topics = ", ".join(f"{n} {topic}" for topic, n in sorted(r.messages.items()))
    cut = (
        f"; {r.bytes_dropped} bytes after its last complete chunk were lost"
        if r.source_truncated
        else "; it was complete"
    )
    for line in r.lost:
        click.echo(f"lost: {line}", err=True)
    lost = f"; {len(r.lost)} damaged parts lost (listed above)" if r.lost else ""
    _say(ctx, f"wrote {r.path} ({topics or 'no messages'}) from {r.source}{cut}{lost}")


# --- calibration ------------------------------------------------------------------------------


def _board(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    from facecap.process.calibrate import parse_board

    return _usage(parse_board, value)


@main.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=_OUTPUT, required=True, help="Camera file to write (JSON).")
@click.option(
    "--board",
    default="9x6",
    show_default=True,
    callback=_board,
    help="Inner corners, COLUMNSxROWS (a board of 10 × 7 squares is 9x6).",
)
@click.option(
    "--square-mm",
    type=click.FloatRange(min=0, min_open=True),
    default=25.0,
    show_default=True,
    help="Side of one square, mm.",
)
@click.option(
    "--max-frames",
    type=click.IntRange(min=5),
    default=40,
    show_default=True,
    help="Most board views to fit, spread over the take.",
)
@click.pass_context
@_friendly
def calibrate(
    ctx: click.Context, source: Path, output: Path, board: Any, square_mm: float, max_frames: int
) -> None:
    """Measure the camera's intrinsics from SOURCE: a session, image folder or video of a
    checkerboard held at several angles. `facecap process --camera OUTPUT` then uses them."""
    from facecap.process.calibrate import calibrate as calibrate_camera

    camera = calibrate_camera(source, board=board, square_mm=square_mm, max_frames=max_frames)
    camera.save(output)
    _say(ctx, f"{camera.summary()} → {output}")


@main.command()
@click.argument("take", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=_OUTPUT, required=True, help="Subject file to write (TOML).")
@click.option(
    "--layout",
    "layout_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Marker layout TOML the subject wears (default: the built-in 23-marker layout).",
)
@_CAMERA_OPTION
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="SECTION.KEY=VALUE",
    help="Set one processing parameter (repeatable), as for `facecap process`.",
)
@click.pass_context
@_friendly
def subject(
    ctx: click.Context,
    take: Path,
    output: Path,
    layout_path: str | None,
    camera_path: str | None,
    overrides: tuple[str, ...],
) -> None:
    """Measure a subject from TAKE — best a calibration take: face neutral, the head turned
    slowly 20-30° each way and nodded — and write OUTPUT (X.subject.toml): this person's
    marker geometry and FAPU. `facecap process --subject OUTPUT` then uses them."""
    from facecap.process.config import Setting, build_params, parse_set
    from facecap.process.pipeline import calibrate_subject

    settings = [] if layout_path is None else [Setting("layout_path", layout_path, "--layout")]
    settings += _camera_settings(camera_path)
    params = build_params(settings + [parse_set(text) for text in overrides])
    found = calibrate_subject(take, output, params)
    moved = sum(w == "from head motion" for w in found.measured.get("rigid_depth", []))
    rigid = len(found.measured.get("rigid_depth", []))
    _say(
        ctx,
        f"{take.name}: {len(found.layout)} markers, MW0 {found.fapu.mw0_mm:.1f} mm, rigid "
        f"depths from head motion {moved}/{rigid} → {output}",
    )


# --- looking at results: report, sweep --------------------------------------------------------


@main.command()
@click.argument("targets", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--session",
    "session_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="The session the take was processed from, for the video [default: the one its "
    "report names]; with one take only.",
)
@click.option(
    "--video/--no-video",
    default=True,
    show_default=True,
    help="Also write the overlay video, X.overlay.mp4.",
)
@click.option(
    "--format",
    "formats",
    type=click.Choice(["png", "svg", "pdf"]),
    multiple=True,
    default=("png",),
    show_default=True,
    help="The plots' format; repeat for several (svg and pdf need matplotlib: pip install "
    "'facecap[plots]').",
)
@click.pass_context
@_friendly
def report(
    ctx: click.Context,
    targets: tuple[Path, ...],
    session_path: Path | None,
    video: bool,
    formats: tuple[str, ...],
) -> None:
    """Plot processed takes: X.faps.png (FAP curves over the audio waveform, in FAPU and mm),
    X.tracking.png (tracked share per marker), X.head.png (head pose) and X.overlay.mp4 (the
    video with every marker circled and named, lost ones crossed in orange), beside the take's
    outputs.

    TARGETS are OUT/X.report.json files, take stems (OUT/X) or output folders (every take in
    them and their subfolders).
    """
    from facecap.plot import PlotFormat
    from facecap.report import find_takes, write_report

    takes = [take for target in targets for take in find_takes(target)]
    if session_path is not None and len(takes) > 1:
        raise click.BadParameter(
            f"names one session, but {len(takes)} takes were given", param_hint="--session"
        )
    for out_dir, stem in takes:
        paths = write_report(
            out_dir,
            stem,
            session_path=session_path,
            video=video,
            formats=[PlotFormat(f) for f in formats],
        )
        _say(ctx, f"{out_dir / stem}: wrote {', '.join(p.name for p in paths)}")


@main.command()
@click.argument("take", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--set",
    "overrides",
    multiple=True,
    required=True,
    metavar="SECTION.KEY=VALUES",
    help="The parameter to sweep, as start:stop:step (inclusive) or a,b,c: --set "
    "detect.threshold=90:160:10; repeat with single values to fix other parameters.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Parameters from a TOML file, as for facecap process.",
)
@click.option(
    "-o",
    "--output",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("."),
    show_default=True,
    help="Folder for TAKE.sweep.png and TAKE.sweep.csv (created if missing).",
)
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(min=1),
    default=None,
    help="Values tracked at once, one worker process each [default: every core].",
)
@click.pass_context
@_friendly
def sweep(
    ctx: click.Context,
    take: Path,
    overrides: tuple[str, ...],
    config_path: Path | None,
    out_dir: Path,
    jobs: int | None,
) -> None:
    """Track TAKE once for each value of one parameter and print its tracking quality per value
    (tracked share, frames with a marker lost, rescans, the neutral frame or why none was found;
    the centre error when the ground truth TAKE.truth.npz is beside it), to choose a parameter
    on archived data. Writes a plot of quality against the value and the table as CSV."""
    from facecap.plot import save_png
    from facecap.process.config import load_config, parse_set
    from facecap.process.sweep import (
        default_jobs,
        parse_sweep,
        split_overrides,
        sweep_chart,
    )
    from facecap.process.sweep import sweep as run_sweep

    try:
        swept, fixed = split_overrides(overrides)
    except FacecapError as error:
        raise click.BadParameter(str(error)) from None
    key, values = _usage(parse_sweep, swept)
    settings = load_config(config_path) if config_path is not None else []
    settings += [_usage(parse_set, s) for s in fixed]

    def done(point: Any) -> None:
        if not ctx.obj.get("quiet"):
            what = "tracked" if point.error is None else "no neutral frame"
            click.echo(f"{key}={point.value}: {what} ({point.seconds:.1f} s CPU)", err=True)

    result = run_sweep(
        take, key, values, settings=settings, jobs=jobs or default_jobs(), on_point=done
    )
    click.echo(result.table())
    if not out_dir.is_dir():
        try:
            out_dir.mkdir(parents=True)
        except OSError as e:
            raise FacecapError(f"cannot create output folder {out_dir}: {e.strerror}") from None
    png = save_png(out_dir / f"{take.stem}.sweep.png", sweep_chart(result))
    table = result.write_csv(out_dir / f"{take.stem}.sweep.csv")
    _say(ctx, f"wrote {png} and {table}")


@main.command()
@click.option(
    "-o",
    "--output",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    metavar="DIR",
    default=Path("facecap-demo"),
    show_default=True,
    help="Folder for the take, its outputs, plots and accuracy.json (replaced on a re-run).",
)
@click.option(
    "--scenario",
    default="turn30",
    show_default=True,
    help="Synthetic scenario to record (see `facecap synth --help`); mixed shows the limits.",
)
@click.option(
    "--seconds",
    type=float,
    default=20.0,
    show_default=True,
    help="Length of the take, recorded in real time (3 to 600).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Synthetic face seed.")
@click.pass_context
@_friendly
def demo(ctx: click.Context, out_dir: Path, scenario: str, seconds: float, seed: int) -> None:
    """Record the synthetic face and its speech in real time, process and plot the take, and
    print its accuracy against the ground truth, stage by stage (also in DIR/accuracy.json)."""
    from facecap.demo import DemoParams, run_demo

    params = DemoParams(out_dir=out_dir, scenario=scenario, seconds=seconds, seed=seed)
    line = _StatusLine(ctx.obj.get("quiet", False))
    try:
        result = run_demo(params, on_status=line.status, on_event=line.event)
    finally:
        line.done()
    _say(ctx, f"\naccuracy against the ground truth ({result.accuracy_path}):\n")
    _say(ctx, result.accuracy.table())


if __name__ == "__main__":
    main()
