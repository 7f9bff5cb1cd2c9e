"""Session files: ``inspect``, ``repair``, ``import`` (an archived video into a session) and
``frames`` (a session's frames as images).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from facecap.cli.app import (
    OUTPUT,
    OVERWRITE,
    Renamed,
    checked,
    friendly,
    main,
    say,
    storage_options,
)
from facecap.paths import check_not_inputs, printable


@main.command()
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--image-topic", help="Image channel to use when the file has several.")
@click.option("--audio-topic", help="Audio channel to use when the file has several.")
@friendly
def inspect(file: Path, as_json: bool, image_topic: str | None, audio_topic: str | None) -> None:
    """Summarize a session file: frames, rate, gaps, audio, sync offset, metadata.

    Every chunk and frame is read and checked; damage is listed, and then the exit code is 1.
    """
    from facecap.errors import SessionError
    from facecap.jsonout import strict_json
    from facecap.session import open_session

    with open_session(file, image_topic=image_topic, audio_topic=audio_topic) as session:
        summary = session.summary()
    click.echo(
        printable(strict_json(summary.to_dict(), indent=2) if as_json else summary.to_text())
    )
    if summary.damage:
        raise SessionError(
            f"{file} is damaged ({len(summary.damage)} problems, listed above); "
            f"`facecap repair {file}` writes a copy with every intact chunk"
        )


@main.command("import")
@click.argument("video", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=OUTPUT, required=True, help="Session file to write.")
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
@storage_options
@click.option("--overwrite", is_flag=True, help=OVERWRITE)
@click.pass_context
@friendly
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
    say(ctx, import_video(params).summary())


@main.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    "--out",
    "out_dir",
    cls=Renamed,
    old=("--out",),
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
@click.option("--overwrite", is_flag=True, help="Replace frame images already in the folder.")
@click.pass_context
@friendly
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

    params = checked(
        GrabParams,
        source=source,
        out_dir=out_dir,
        format=ImageFormat(image_format),
        start=start,
        stop=stop,
        every=every,
        overwrite=overwrite,
        image_topic=image_topic,
    )
    say(ctx, grab_frames(params).summary())


@main.command()
@click.argument("file", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=OUTPUT,
    help="The repaired file [default: FILE with .repaired.mcap].",
)
@click.option("--overwrite", is_flag=True, help=OVERWRITE)
@click.pass_context
@friendly
def repair(ctx: click.Context, file: Path, output: Path | None, overwrite: bool) -> None:
    """Rewrite a session cut short (a recorder killed) or damaged into a complete, indexed file.

    Every intact chunk is kept, every damaged one listed as lost; FILE is not changed.
    """
    from facecap.session import repair as repair_session

    out = output or file.with_name(f"{file.stem}.repaired.mcap")
    check_not_inputs([out], [file])
    r = repair_session(file, out, overwrite=overwrite)
    topics = ", ".join(f"{n} {topic}" for topic, n in sorted(r.messages.items()))
    cut = (
        f"; {r.bytes_dropped} bytes after its last complete chunk were lost"
        if r.source_truncated
        else "; it was complete"
    )
    for line in r.lost:
        click.echo(f"lost: {printable(line)}", err=True)
    lost = f"; {len(r.lost)} damaged parts lost (listed above)" if r.lost else ""
    say(ctx, f"wrote {r.path} ({topics or 'no messages'}) from {r.source}{cut}{lost}")
