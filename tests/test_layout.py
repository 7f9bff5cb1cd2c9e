"""Layouts written back to TOML: `layout_toml` is the inverse of `parse_layout`."""

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from facecap.errors import LayoutError
from facecap.layout import Marker, layout_toml, load_layout, parse_layout

EXAMPLE = Path(__file__).parents[1] / "examples" / "layouts" / "two-squares.toml"


@pytest.mark.parametrize("path", [None, EXAMPLE])
def test_layout_toml_round_trips(path):
    layout = load_layout(path)
    back = parse_layout(tomllib.loads(layout_toml(layout)), "written")
    assert back == layout
    assert back.derived_points == layout.derived_points


def test_layout_toml_keeps_awkward_floats_and_strings():
    base = load_layout()
    odd = Marker(
        name='odd "one"',
        section=base.sections[-1],
        fp="2.10",
        rigid=False,
        xyz_mm=(0.1 + 0.2, -1e-300, 123456.789012345678),
        normal=(0.6, 0.0, 0.8),  # unit already: not re-normalized into other bits
        jaw=True,
        follows_jaw=True,
    )
    layout = replace(base, markers=(*base.markers, odd), description='ünïcode\tand \\ "quotes"')
    back = parse_layout(tomllib.loads(layout_toml(layout)), "written")
    assert back == layout
    assert back.markers[-1].xyz_mm == (0.30000000000000004, -1e-300, 123456.78901234568)


def test_layout_toml_extra_keys_and_tables_are_written_and_ignored_by_the_parser():
    layout = load_layout()
    text = layout_toml(layout, {"kind": "population", "id": 17, "fapu_mm": {"mw0_mm": 55.5}})
    data = tomllib.loads(text)
    assert (data["kind"], data["id"], data["fapu_mm"]) == ("population", 17, {"mw0_mm": 55.5})
    assert parse_layout(data, "written") == layout
    with pytest.raises(LayoutError, match="sections"):
        layout_toml(layout, {"sections": []})
