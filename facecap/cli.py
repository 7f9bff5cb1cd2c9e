"""The ``facecap`` command line: thin commands over the library.

Each command parses options, builds parameter objects, calls one library function and prints a
one-line summary. A user mistake (FacecapError) ends in one line on stderr and exit code 1.
"""

from __future__ import annotations

import json
import logging
import sys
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
    overwrite: bool,
) -> None:
    """Write a synthetic take of SCENARIO and its ground truth.

    Scenarios: still, brow-left, lips, jaw, speech, turn15, turn30, turn45, nod, tilt, mixed.
    Each starts with 1.5 s of a neutral, head-on face.
    """
    from dataclasses import replace

    from facecap.synth import SCENARIOS, SynthParams, synthesize
    from facecap.synth.render import Optics

    if scenario not in SCENARIOS:
        raise click.BadParameter(
            f"{scenario!r}; choose one of: {', '.join(SCENARIOS)}", param_hint="SCENARIO"
        )
    try:
        width, height = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(
            f"{size!r} is not WIDTHxHEIGHT, e.g. 640x480", param_hint="--size"
        ) from None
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
    )
    r = synthesize(scenario, output, params, overwrite=overwrite)
    _say(
        ctx,
        f"wrote {r.session_path} ({r.frames} frames, {r.bytes_written / 1e6:.1f} MB) and "
        f"{r.truth_path.name} in {r.seconds_taken:.1f} s",
    )


@main.command()
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--image-topic", help="Image channel to use when the file has several.")
@click.option("--audio-topic", help="Audio channel to use when the file has several.")
@_friendly
def inspect(file: Path, as_json: bool, image_topic: str | None, audio_topic: str | None) -> None:
    """Summarize a session file: frames, rate, gaps, audio, sync offset, metadata."""
    from facecap.session import open_session

    with open_session(file, image_topic=image_topic, audio_topic=audio_topic) as session:
        summary = session.summary()
    click.echo(json.dumps(summary.to_dict(), indent=2) if as_json else summary.to_text())


if __name__ == "__main__":
    main()
