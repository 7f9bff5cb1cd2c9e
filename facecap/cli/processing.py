"""``process`` (a batch of takes), ``sync`` (the audio-video offset of a clapper take), ``sweep``,
``report``, ``subject`` (a subject file from a calibration take) and ``calibrate`` (the camera).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from facecap.cli.app import (
    CAMERA_OPTION,
    OUTPUT,
    OVERWRITE,
    camera_settings,
    checked,
    compiles,
    friendly,
    log_settings,
    main,
    refuse_existing,
    say,
    usage,
)
from facecap.errors import FacecapError
from facecap.paths import check_not_inputs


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
@click.option(
    "--force",
    is_flag=True,
    help="Redo takes whose outputs are current (same input, parameters and version); a take "
    "that is processed always replaces its outputs.",
)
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
@CAMERA_OPTION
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
@click.option(
    "--av-offset-ms",
    type=float,
    default=None,
    help="Audio − video offset to remove from X.wav and the C3D's audio (ms; `facecap sync` "
    "measures it) [default: the --sync file's, else each take's own X.sync.json, else 0].",
)
@click.option(
    "--sync",
    "sync_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Apply this sync file's offset to every take (e.g. a clapper take's of the same rig).",
)
@click.pass_context
@friendly
@compiles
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
    av_offset_ms: float | None,
    sync_path: str | None,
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

    options: list[Any] = []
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
        "av_offset_ms": "av_offset_ms",
        "sync_path": "sync_path",
    }
    for option in ctx.command.params:
        if option.name in keys and ctx.get_parameter_source(option.name) is not (
            ParameterSource.DEFAULT
        ):
            value = ctx.params[option.name]
            options.append(Setting(keys[option.name], value, f"{option.opts[-1]} {value}"))
    sets = [usage(parse_set, text) for text in overrides]
    checked(build_params, settings=options + sets)  # a bad option value is a usage error
    settings = load_config(config_path) if config_path is not None else []
    settings += options + camera_settings(camera_path) + sets
    params = build_params(settings)
    log_settings(settings)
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
        say(ctx, result.line())
    if result.failed:
        names = ", ".join(o.take for o in result.failed[:3]) + (
            ", ..." if len(result.failed) > 3 else ""
        )
        raise FacecapError(
            f"{len(result.failed)} of {len(result.outcomes)} takes failed ({names}); "
            f"see {result.summary_path}"
        )


@main.command()
@click.argument("take", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Sync file to write [default: TAKE.sync.json beside the take, which process applies].",
)
@click.option(
    "--roi",
    default=None,
    metavar="X,Y,W,H",
    help="Watch this region's brightness (an LED's) instead of the whole frame's.",
)
@click.option(
    "--exposure-ms",
    type=click.FloatRange(0.0, 1000.0, min_open=True),
    default=None,
    help="The camera's exposure: times a light that stays on ≥ 3 frames inside the frame.",
)
@click.option(
    "--max-offset-ms",
    type=click.FloatRange(0.0, 10_000.0, min_open=True),
    default=500.0,
    show_default=True,
    help="Pair a click with a flash only this close to it.",
)
@click.option(
    "--min-rise",
    type=click.FloatRange(0.0, 255.0, min_open=True),
    default=5.0,
    show_default=True,
    help="Smallest brightness step taken for a flash (8-bit levels).",
)
@click.option(
    "--min-click",
    type=click.FloatRange(0.0, 1.0, min_open=True, max_open=True),
    default=0.05,
    show_default=True,
    help="Smallest click peak, a share of full scale.",
)
@click.option(
    "--seconds",
    type=click.FloatRange(0.0, min_open=True),
    default=None,
    help="Look only at the take's first seconds [default: all of it].",
)
@click.option("--image-topic", default=None, help="Image channel when the file has several.")
@click.option("--audio-topic", default=None, help="Audio channel when the file has several.")
@click.option("--overwrite", is_flag=True, help="Replace an existing sync file.")
@click.pass_context
@friendly
def sync(
    ctx: click.Context,
    take: Path,
    output: Path | None,
    roi: str | None,
    exposure_ms: float | None,
    max_offset_ms: float,
    min_rise: float,
    min_click: float,
    seconds: float | None,
    image_topic: str | None,
    audio_topic: str | None,
    overwrite: bool,
) -> None:
    """Measure the audio − video offset of a clapper or LED take and write it to a sync file.

    Each sync flash (a step in the frame's brightness, or the --roi's) is paired with the
    loudest click or clap within --max-offset-ms of it; the offset is the click's onset minus
    the flash's, ± its uncertainty (half a frame interval, less with --exposure-ms and
    a light that stays on). `facecap process` applies TAKE.sync.json to that take, or
    --sync FILE to every take. See docs/sync.md.
    """
    from facecap.process.sync import SyncParams, measure_sync, sync_path_for, write_sync

    box = None
    if roi is not None:
        try:
            x, y, w, h = (int(v) for v in roi.split(","))
        except ValueError:
            raise click.BadParameter(
                f"{roi!r} is not X,Y,W,H in pixels, e.g. 600,20,24,24", param_hint="--roi"
            ) from None
        box = (x, y, w, h)
    try:
        params = SyncParams(
            roi=box,
            exposure_ms=exposure_ms,
            max_offset_ms=max_offset_ms,
            min_rise=min_rise,
            min_click=min_click,
            max_seconds=seconds,
            image_topic=image_topic,
            audio_topic=audio_topic,
        )
    except FacecapError as error:
        raise click.UsageError(str(error)) from None
    path = output or sync_path_for(take)
    check_not_inputs([path], [take])
    refuse_existing(path, overwrite)
    measurement = measure_sync(take, params)
    write_sync(measurement, path)
    say(ctx, f"{measurement.line()}; wrote {path}")


def _board(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    from facecap.process.calibrate import parse_board

    return usage(parse_board, value)


@main.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=OUTPUT, required=True, help="Camera file to write (JSON).")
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
@click.option("--overwrite", is_flag=True, help=OVERWRITE)
@click.pass_context
@friendly
def calibrate(
    ctx: click.Context,
    source: Path,
    output: Path,
    board: Any,
    square_mm: float,
    max_frames: int,
    overwrite: bool,
) -> None:
    """Measure the camera's intrinsics from SOURCE: a session, image folder or video of a
    checkerboard held at several angles. `facecap process --camera OUTPUT` then uses them."""
    from facecap.process.calibrate import calibrate as calibrate_camera

    check_not_inputs([output], [source])
    refuse_existing(output, overwrite)
    camera = calibrate_camera(source, board=board, square_mm=square_mm, max_frames=max_frames)
    camera.save(output)
    say(ctx, f"{camera.summary()} → {output}")


@main.command()
@click.argument("take", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=OUTPUT, required=True, help="Subject file to write (TOML).")
@click.option(
    "--layout",
    "layout_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Marker layout TOML the subject wears (default: the built-in 23-marker layout).",
)
@CAMERA_OPTION
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="SECTION.KEY=VALUE",
    help="Set one processing parameter (repeatable), as for `facecap process`.",
)
@click.option("--overwrite", is_flag=True, help=OVERWRITE)
@click.pass_context
@friendly
@compiles
def subject(
    ctx: click.Context,
    take: Path,
    output: Path,
    layout_path: str | None,
    camera_path: str | None,
    overrides: tuple[str, ...],
    overwrite: bool,
) -> None:
    """Measure a subject from TAKE — best a calibration take: face neutral, the head turned
    slowly 20-30° each way and nodded — and write OUTPUT (X.subject.toml): this person's
    marker geometry and FAPU. `facecap process --subject OUTPUT` then uses them."""
    from facecap.process.config import Setting, build_params, parse_set
    from facecap.process.pipeline import calibrate_subject

    check_not_inputs([output], [take])
    refuse_existing(output, overwrite)
    settings = [] if layout_path is None else [Setting("layout_path", layout_path, "--layout")]
    settings += camera_settings(camera_path)
    params = build_params(settings + [parse_set(text) for text in overrides])
    found = calibrate_subject(take, output, params)
    moved = sum(w == "from head motion" for w in found.measured.get("rigid_depth", []))
    rigid = len(found.measured.get("rigid_depth", []))
    say(
        ctx,
        f"{take.name}: {len(found.layout)} markers, MW0 {found.fapu.mw0_mm:.1f} mm, rigid "
        f"depths from head motion {moved}/{rigid} → {output}",
    )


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
@friendly
@compiles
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
    from facecap.progress import FrameProgress
    from facecap.report import find_takes, write_report

    takes = [take for target in targets for take in find_takes(target)]
    if session_path is not None and len(takes) > 1:
        raise click.BadParameter(
            f"names one session, but {len(takes)} takes were given", param_hint="--session"
        )
    for out_dir, stem in takes:
        frames = FrameProgress(f"{out_dir / stem}: overlay video", quiet=ctx.obj.get("quiet"))
        try:
            paths = write_report(
                out_dir,
                stem,
                session_path=session_path,
                video=video,
                formats=[PlotFormat(f) for f in formats],
                progress=frames,
            )
        finally:
            frames.close()
        say(ctx, f"{out_dir / stem}: wrote {', '.join(p.name for p in paths)}")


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
@friendly
@compiles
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
    key, values = usage(parse_sweep, swept)
    settings = load_config(config_path) if config_path is not None else []
    settings += [usage(parse_set, s) for s in fixed]
    log_settings(settings)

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
    say(ctx, f"wrote {png} and {table}")
