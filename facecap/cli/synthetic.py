"""``facecap synth`` (a synthetic take with its ground truth) and ``facecap demo`` (record,
process and score one).
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from facecap.cli.app import (
    OVERWRITE,
    Renamed,
    StatusLine,
    checked,
    compiles,
    friendly,
    main,
    say,
)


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
    "--audio-channels",
    "--channels",
    "channels",
    cls=Renamed,
    old=("--channels",),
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
    "examples/data/animface/CheeksMoCap.npz; the scenario still moves the head.",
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
@click.option(
    "--flash-ms",
    type=click.FloatRange(0.0, 1000.0),
    default=0.0,
    show_default=True,
    help="The sync flash: 0 lights one whole frame at 0.5 s (a strobe); more: an LED on from "
    "0.5 s for this long, lighting each frame by the share of its 8 ms exposure it spans.",
)
@click.option(
    "--av-offset-ms",
    type=float,
    default=0.0,
    show_default=True,
    help="The click's lag behind the flash (a rig's A/V latency, for `facecap sync` to find).",
)
@click.option("--overwrite", is_flag=True, help=OVERWRITE)
@click.pass_context
@friendly
@compiles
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
    flash_ms: float,
    av_offset_ms: float,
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
        say(ctx, f"wrote {path} (a 9x6 checkerboard) in {time.perf_counter() - t0:.1f} s")
        return
    params = checked(
        SynthParams,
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
        flash_ms=flash_ms,
        av_offset_ms=av_offset_ms,
    )
    from facecap.layout import load_layout

    layout = load_layout(layout_path)
    r = synthesize(scenario, output, params, layout=layout, overwrite=overwrite)
    say(
        ctx,
        f"wrote {r.session_path} ({r.frames} frames"
        + (f", {r.dropped} dropped" if r.dropped else "")
        + f", {r.bytes_written / 1e6:.1f} MB) and "
        f"{r.truth_path.name} in {r.seconds_taken:.1f} s",
    )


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
@friendly
@compiles
def demo(ctx: click.Context, out_dir: Path, scenario: str, seconds: float, seed: int) -> None:
    """Record the synthetic face and its speech in real time, process and plot the take, and
    print its accuracy against the ground truth, stage by stage (also in DIR/accuracy.json)."""
    from facecap.demo import DemoParams, run_demo
    from facecap.progress import FrameProgress

    params = checked(DemoParams, out_dir=out_dir, scenario=scenario, seconds=seconds, seed=seed)
    line = StatusLine(ctx.obj.get("quiet", False))
    bars: list[FrameProgress] = []

    def frames(label: str) -> FrameProgress:
        bars.append(FrameProgress(label, quiet=ctx.obj.get("quiet", False)))
        return bars[-1]

    def event(text: str) -> None:
        for b in bars:
            b.close()
        line.event(text)

    try:
        result = run_demo(params, on_status=line.status, on_event=event, on_frames=frames)
    finally:
        for b in bars:
            b.close()
        line.done()
    say(ctx, f"\naccuracy against the ground truth ({result.accuracy_path}):\n")
    say(ctx, result.accuracy.table())
