"""``facecap layout draw`` and ``facecap layout check``: a marker layout file as a diagram, and
its problems.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from facecap.cli.app import (
    OUTPUT,
    friendly,
    main,
    say,
)
from facecap.errors import FacecapError


@main.group()
def layout() -> None:
    """Marker layouts: draw one as a placement diagram, check a lab's own."""


_LAYOUT_ARGUMENT = click.argument("layout_path", metavar="LAYOUT")


_MARKER_MM = click.option(
    "--marker-mm",
    type=click.FloatRange(min=0, min_open=True),
    default=4.0,
    show_default=True,
    help="Diameter of the markers, mm.",
)


def _load_layout(layout_path: str) -> Any:
    from facecap.layout import load_layout

    return load_layout(None if layout_path == "default" else layout_path)


@layout.command("draw")
@_LAYOUT_ARGUMENT
@click.option(
    "-o",
    "--output",
    type=OUTPUT,
    required=True,
    help="Diagram to write: .png, or .svg or .pdf (matplotlib: pip install 'facecap[plots]').",
)
@_MARKER_MM
@click.pass_context
@friendly
def layout_draw(ctx: click.Context, layout_path: str, output: Path, marker_mm: float) -> None:
    """Draw LAYOUT (a layout TOML file, or default) as a marker-placement diagram: the face
    head-on as the camera sees it, each section, the reference plate, every marker numbered
    in layout order with its MPEG-4 feature point, and the list of names."""
    from facecap.layout_draw import write_layout

    found = _load_layout(layout_path)
    path = write_layout(found, output, marker_mm=marker_mm)
    say(ctx, f"{found.name}: {len(found)} markers → {path}")


@layout.command("check")
@_LAYOUT_ARGUMENT
@_MARKER_MM
@click.pass_context
@friendly
def layout_check(ctx: click.Context, layout_path: str, marker_mm: float) -> None:
    """Check LAYOUT (a layout TOML file, or default) for what processing needs: a reference
    plate, sections one below the other, markers far enough apart to be told apart at
    --marker-mm, feature points; one problem a line, exit code 1 if any is an error."""
    from facecap.layout_check import Severity, check_layout

    found = _load_layout(layout_path)
    problems = check_layout(found, marker_mm=marker_mm)
    errors = sum(p.severity is Severity.ERROR for p in problems)
    for p in problems:
        click.echo(p.line())
    summary = f"{layout_path}: {len(found)} markers in {len(found.sections)} sections"
    if errors:
        raise FacecapError(
            f"{summary}: {errors} error(s), {len(problems) - errors} warning(s); fix the layout "
            "file and check again"
        )
    say(ctx, f"{summary}: fit to use" + (f" ({len(problems)} warning(s))" if problems else ""))
