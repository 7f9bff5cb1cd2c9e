"""The ``facecap`` group and what every command shares: the error wrapper (a FacecapError is one
line on stderr and exit code 1), the compile notice, option helpers, the one-line summary.
"""

from __future__ import annotations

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
from facecap.paths import printable

log = logging.getLogger("facecap")


def friendly(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn FacecapError into one line and exit 1; show FacecapWarnings as one line each."""

    @wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", FacecapWarning)
            try:
                return fn(*args, **kwargs)
            except FacecapError as e:
                click.echo(printable(f"error: {e}"), err=True)
                sys.exit(1)
            finally:
                for w in caught:
                    if issubclass(w.category, FacecapWarning):
                        click.echo(printable(f"warning: {w.message}"), err=True)
                    else:
                        warnings.showwarning(w.message, w.category, w.filename, w.lineno)

    return run


def compiles(fn: Callable[..., Any]) -> Callable[..., Any]:
    """For a command that may compile facecap's numba kernels (ctx first): say so on stderr
    while it does (`facecap.compiling`), unless -q."""

    @wraps(fn)
    def run(ctx: click.Context, *args: Any, **kwargs: Any) -> Any:
        from facecap.compiling import compile_notices

        if ctx.obj.get("quiet"):
            return fn(ctx, *args, **kwargs)
        start = "\r\x1b[K" if sys.stderr.isatty() else ""
        with compile_notices(lambda line: click.echo(start + line, err=True)):
            return fn(ctx, *args, **kwargs)

    return run


class Renamed(click.Option):
    """An option whose former spelling (`old`) still works but is not shown in ``--help``."""

    def __init__(self, *args: Any, old: tuple[str, ...] = (), **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.old = old

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        shown = self.opts
        self.opts = [o for o in shown if o not in self.old]
        try:
            return super().get_help_record(ctx)
        finally:
            self.opts = shown


def checked(build: Callable[..., Any], **kwargs: Any) -> Any:
    """Build a parameter object whose checks name an option: a failed check is a usage error
    (exit code 2), as click's own are."""
    from facecap.errors import ParameterError

    try:
        return build(**kwargs)
    except ParameterError as error:
        raise click.UsageError(str(error)) from None


FLAGS = """Flags mean one thing in every command: -o/--output is what a command writes (a file
    or a folder, as its --help says); --overwrite replaces an existing output file (otherwise
    the command stops before writing); --force, of `process`, redoes takes whose outputs are
    current (a take that is processed always replaces its outputs); --seconds is a length of
    time; --audio-rate and --audio-channels are the audio's; -q prints only errors, -v adds
    the effective parameters and the kernels compiled, -vv debug detail. A usage error (a bad
    option or value) exits with code 2; an error in the input or the environment with 1."""


@click.group(context_settings={"help_option_names": ["-h", "--help"]}, epilog=FLAGS)
@click.version_option(__version__, prog_name="facecap")
@click.option(
    "-v",
    "--verbose",
    count=True,
    help="Also the effective parameters and the kernels compiled (-vv: debug detail).",
)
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


CAMERA_OPTION = click.option(
    "--camera",
    "camera_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Camera intrinsics from `facecap calibrate` (default: 43.6° field of view).",
)


def camera_settings(camera_path: str | None) -> list[Any]:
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


OVERWRITE = "Replace the output file if it exists (otherwise the command stops first)."


def refuse_existing(output: Path, overwrite: bool) -> None:
    """Stop before any work when `output` exists and ``--overwrite`` was not given."""
    if output.exists() and not overwrite:
        raise FacecapError(f"{output} exists; pass --overwrite to replace it, or another -o")


def say(ctx: click.Context, text: str) -> None:
    if not ctx.obj.get("quiet"):
        click.echo(printable(text))


def log_settings(settings: list[Any]) -> None:
    """With -v: each parameter set, in the order applied, and where it came from."""
    for s in settings:
        log.info("parameter %s = %r (%s)", s.key, s.value, s.origin)
    if not settings:
        log.info("parameters: the defaults (see examples/params.toml)")


def usage(parse: Callable[[str], Any], value: str | None) -> Any:
    """Parse an option value with a library parser; its error becomes a usage error (exit 2)."""
    if value is None:
        return None
    try:
        return parse(value)
    except FacecapError as error:
        raise click.BadParameter(str(error)) from None


class StatusLine:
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


COMPRESSIONS = click.Choice(["zstd", "lz4", "none"])


OUTPUT = click.Path(dir_okay=False, path_type=Path)


def _roi(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    from facecap.record.storage import Roi

    return usage(Roi.parse, value)


def storage_options(command: Callable[..., Any]) -> Callable[..., Any]:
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
            "--compression", type=COMPRESSIONS, default="zstd", show_default=True, help="Chunks."
        ),
        click.option("--subject", default="", help="Who is recorded (stored in the metadata)."),
        click.option("--notes", default="", help="Free text stored in the metadata."),
    ]
    for option in reversed(options):  # so --help lists them in this order
        command = option(command)
    return command
