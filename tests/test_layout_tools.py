"""`facecap layout check` and `facecap layout draw`: a lab's layout file before a take."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.layout import Layout, Marker, layout_toml, load_layout
from facecap.layout_check import Severity, check_layout
from facecap.layout_draw import _LIST_W, _ROLES, draw_layout

TWO_SQUARES = Path(__file__).resolve().parents[1] / "examples" / "layouts" / "two-squares.toml"


def _moved(layout: Layout, name: str, **changes: object) -> Layout:
    markers = tuple(replace(m, **changes) if m.name == name else m for m in layout.markers)
    return replace(layout, markers=markers)


def _errors(layout: Layout, marker_mm: float = 4.0) -> list[str]:
    return [p.message for p in check_layout(layout, marker_mm) if p.severity is Severity.ERROR]


@pytest.mark.parametrize("path", [None, TWO_SQUARES])
def test_the_shipped_layouts_are_fit_to_use(path: Path | None) -> None:
    assert check_layout(load_layout(path)) == []


def test_markers_too_close_for_their_size() -> None:
    base = load_layout()
    # lip_corner_l 8.5 mm further in: sqrt(6² + 6.5²) = 8.85 mm from lip_upper_l (13, -40.5) and
    # sqrt(6² + 7²) = 9.22 mm from lip_lower_l (13, -54) — told apart at 2 mm markers, not at 4.
    near = _moved(base, "lip_corner_l", xyz_mm=(19.0, -47.0, -4.0))
    assert _errors(near, marker_mm=2.0) == []
    assert _errors(near, marker_mm=4.0) == [
        f"markers {other} and lip_corner_l are {d} mm apart head-on; 4 mm markers need 10 mm "
        "(2.5 diameters) to be told apart"
        for other, d in (("lip_upper_l", "8.8"), ("lip_lower_l", "9.2"))
    ]


def test_a_face_without_a_reference_plate() -> None:
    base = load_layout()
    flat = replace(base, markers=tuple(replace(m, rigid=False) for m in base.markers))
    assert _errors(flat)[0].startswith("reference plate: 0 rigid markers")
    line = base
    for name, x in (("ref_r_top", -15.0), ("ref_l_top", -5.0), ("ref_r_bottom", 5.0)):
        line = _moved(line, name, xyz_mm=(x, 50.0, 0.0))
    line = _moved(line, "ref_l_bottom", xyz_mm=(15.0, 50.0, 0.0))
    assert "reference plate: the rigid markers lie on one line" in _errors(line)[0]


def test_sections_out_of_order_and_empty() -> None:
    base = load_layout()
    low_brow = _moved(base, "brow_r_outer", xyz_mm=(-60.0, -15.0, -15.0))
    assert any(
        e.startswith("sections 'eyebrow' and 'cheek_nose' overlap in height")
        for e in _errors(low_brow)
    )
    spare = replace(base, sections=(*base.sections, "forehead_extra"))
    assert "section 'forehead_extra' has no markers; remove it from sections" in _errors(spare)


def test_almost_a_column_is_an_error() -> None:
    base = load_layout()
    lip = base.markers[base.index("lip_lower_mid")].xyz_mm
    skewed = _moved(base, "lip_lower_mid", xyz_mm=(1.5, lip[1], lip[2]))
    assert any("lip_upper_mid and lip_lower_mid" in e and "in x" in e for e in _errors(skewed))


def test_jaw_and_feature_point_rules() -> None:
    base = load_layout()
    no_jaw = replace(base, markers=tuple(replace(m, jaw=False) for m in base.markers))
    no_jaw = replace(no_jaw, derived_points={})
    assert any("follow the jaw, but no marker is on it" in e for e in _errors(no_jaw))
    twice = _moved(base, "cheek_r", fp="5.1")
    assert "feature point 5.1 is claimed by cheek_r, cheek_l; one marker each" in _errors(twice)
    odd = _moved(base, "cheek_r", fp="cheek")
    assert "marker cheek_r: fp 'cheek' is not an MPEG-4 point like 8.3" in _errors(odd)


def test_uncovered_feature_points_are_warnings() -> None:
    base = load_layout()
    nose = replace(base, markers=tuple(m for m in base.markers if m.name != "nose_tip"))
    found = check_layout(nose)
    assert [p.line() for p in found] == [
        "warning: no marker carries feature point 9.3: FAPs 63, 64 are not written"
    ]


def test_cli_check_reports_each_problem_and_exits_1(tmp_path: Path) -> None:
    base = load_layout()
    bad = _moved(base, "brow_r_outer", xyz_mm=(-60.0, -15.0, -15.0))
    bad = replace(
        bad, markers=(*bad.markers, Marker("spare", "chin", "", False, (60, -90, 0), (0, 0, 1)))
    )
    path = tmp_path / "lab.toml"
    path.write_text(layout_toml(bad))
    r = CliRunner().invoke(main, ["layout", "check", str(path)])
    assert r.exit_code == 1
    lines = r.output.splitlines()
    assert sum(line.startswith("error: sections") for line in lines) == 1
    assert lines[-1].startswith(f"error: {path}: 24 markers in 5 sections: 1 error(s)")
    ok = CliRunner().invoke(main, ["layout", "check", "default"])
    assert ok.exit_code == 0 and ok.output == "default: 23 markers in 5 sections: fit to use\n"
    dup = tmp_path / "dup.toml"
    dup.write_text(layout_toml(base).replace('name = "chin_l"', 'name = "chin_r"'))
    r = CliRunner().invoke(main, ["layout", "check", str(dup)])
    assert r.exit_code == 1 and "marker names repeat: chin_r" in r.output


def test_draw_shows_every_marker_in_its_role_colour(tmp_path: Path) -> None:
    layout = load_layout(TWO_SQUARES)
    out = tmp_path / "layout.png"
    r = CliRunner().invoke(main, ["layout", "draw", str(TWO_SQUARES), "-o", str(out)])
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(out))
    assert img is not None and np.array_equal(img, draw_layout(layout))
    face = img[:, : img.shape[1] - _LIST_W]
    roles = [layout.rigid, layout.jaw, layout.follows_jaw & ~layout.jaw]
    roles.append(~(roles[0] | roles[1] | roles[2]))
    for (label, colour), members in zip(_ROLES, roles, strict=True):
        mask = np.all(face == colour, axis=2).astype(np.uint8)
        _, _, stats, centres = cv2.connectedComponentsWithStats(mask)
        discs = centres[1:][stats[1:, cv2.CC_STAT_AREA] > 50]
        assert len(discs) == members.sum(), label
        if not members.any():
            continue
        # Head-on as the camera sees it, 6 px a mm: +x (the subject's left) to the right, +y up.
        xy = layout.xyz_mm[members, :2]
        want = xy * [6.0, -6.0]
        d = np.linalg.norm(
            (discs - discs.mean(axis=0))[:, None] - (want - want.mean(axis=0))[None], axis=2
        )
        nearest = d.argmin(axis=0)
        assert sorted(nearest) == list(range(len(want))), label  # one disc per marker
        assert d.min(axis=0).max() < 1.5, label
    wrong = CliRunner().invoke(main, ["layout", "draw", "default", "-o", str(tmp_path / "l.jpg")])
    assert wrong.exit_code == 1 and "written as .png, .svg or .pdf" in wrong.output


def test_draw_as_svg_keeps_every_label_as_text(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    layout = load_layout()
    out = tmp_path / "layout.svg"
    r = CliRunner().invoke(main, ["layout", "draw", "default", "-o", str(out)])
    assert r.exit_code == 0, r.output
    svg = out.read_text()
    texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
    for i, m in enumerate(layout.markers):
        assert str(i + 1) in texts, m.name
        assert m.fp == "" or m.fp in texts, m.name
    assert any("facecap-23: 23 markers" in t for t in texts)
    assert set(layout.sections) <= {t.strip() for t in texts}
