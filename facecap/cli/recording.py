"""``record`` (real-time capture to a session file) and ``devices`` (cameras and microphones)."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import click

from facecap.cli.app import (
    OUTPUT,
    OVERWRITE,
    Renamed,
    StatusLine,
    checked,
    compiles,
    friendly,
    main,
    say,
    storage_options,
    usage,
)


def _video_spec(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    from facecap.record.sources import parse_video_spec

    return usage(parse_video_spec, value)


def _audio_spec(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    from facecap.record.sources import parse_audio_spec

    return usage(parse_audio_spec, value)


def _size(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT, e.g. 640x480") from None
    return width, height


@main.command()
@click.option("-o", "--output", type=OUTPUT, required=True, help="Session file to write.")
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
    "--seconds",
    "--duration",
    "duration",
    cls=Renamed,
    old=("--duration",),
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
    "--fourcc",
    type=click.Choice(["MJPG", "YUYV", "GREY"], case_sensitive=False),
    help="Pixel format to ask of the camera (facecap devices lists what it offers).",
)
@click.option(
    "--exposure",
    type=click.FloatRange(min=0),
    help="Fixed camera exposure, in its driver's units (V4L2: 100 µs steps); auto off.",
)
@click.option("--gain", type=click.FloatRange(min=0), help="Camera gain, in its driver's units.")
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
@storage_options
@click.option(
    "--preview",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Rewrite this PNG (or .jpg, .bmp) every second with the latest frame.",
)
@click.option(
    "--live",
    is_flag=True,
    help="Serve the take to Foxglove as it records (the live extra); see docs/live.md.",
)
@click.option(
    "--live-port",
    type=click.IntRange(0, 65535),
    default=8765,
    show_default=True,
    help="Port of the live view.",
)
@click.option(
    "--live-host",
    default="127.0.0.1",
    show_default=True,
    help="Address of the live view (0.0.0.0: visible to the network).",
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
@click.option(
    "--lsl",
    is_flag=True,
    help="Publish each frame's sequence and time as a Lab Streaming Layer outlet, for "
    "LabRecorder (the lsl extra; docs/sync.md).",
)
@click.option("--lsl-name", default="facecap", show_default=True, help="The LSL stream's name.")
@click.option(
    "--lsl-wait",
    type=click.FloatRange(0, 3600),
    default=0.0,
    show_default=True,
    help="With --lsl, wait up to this many seconds for LabRecorder to connect before starting.",
)
@click.option("--overwrite", is_flag=True, help=OVERWRITE)
@click.pass_context
@friendly
@compiles
def record(
    ctx: click.Context,
    output: Path,
    video: Any,
    audio: Any,
    duration: float | None,
    size: tuple[int, int] | None,
    fps: float | None,
    fourcc: str | None,
    exposure: float | None,
    gain: float | None,
    audio_rate: int | None,
    audio_channels: int | None,
    loop: bool,
    pixel_floor: int,
    roi: Any,
    compression: str,
    subject: str,
    notes: str,
    preview: Path | None,
    live: bool,
    live_port: int,
    live_host: str,
    min_free_mb: float,
    seed: int,
    lsl: bool,
    lsl_name: str,
    lsl_wait: float,
    overwrite: bool,
) -> None:
    """Record video and audio, in real time, to a session file.

    Ctrl-C (or SIGTERM) stops and finishes the file; pressing it again while the file is
    being finished only reminds you that it is. Without a camera, --source file:VIDEO or
    synthetic:speech, and --audio file:WAV or synthetic, stand in.
    """
    from facecap.record import RecordParams, SourceParams, StopReason, record
    from facecap.record.live import LiveParams
    from facecap.session import Compression

    width, height = size if size else (None, None)
    params = checked(
        RecordParams,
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
            fourcc=fourcc,
            exposure=exposure,
            gain=gain,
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
        live=LiveParams(host=live_host, port=live_port) if live else None,
        lsl_name=lsl_name if lsl else None,
        lsl_wait_s=lsl_wait,
    )
    line = StatusLine(ctx.obj.get("quiet", False))
    try:
        result = record(params, on_status=line.status, on_event=line.event)
    finally:
        line.done()
    if result.stop_reason in (StopReason.INTERRUPTED, StopReason.TERMINATED):
        # The file is complete and the user asked to quit: a Ctrl-C pressed twice, arriving
        # as the process exits, must not turn exit 0 into 130.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    say(ctx, result.summary())


@main.command()
@click.pass_context
@friendly
def devices(ctx: click.Context) -> None:
    """List the cameras (with the formats, sizes and rates each offers) and audio inputs.

    The names it prints (camera:N, mic:N) are what record --source and --audio take.
    """
    from facecap.record.devices import list_devices

    say(ctx, "\n".join(list_devices().lines()))
