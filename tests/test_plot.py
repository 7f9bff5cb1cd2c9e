"""facecap.plot: tick labels, the audio band's amplitude axis, gaps, and SVG/PDF through
matplotlib with the same ticks as the PNG."""

import re
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from facecap.plot import (
    AMPLITUDE,
    BAND,
    BOTTOM,
    LEFT,
    PALETTE,
    RIGHT,
    TOP,
    Band,
    BarChart,
    Figure,
    LineChart,
    PlotError,
    PlotFormat,
    Series,
    draw,
    nice_ticks,
    save_figure,
    tick_labels,
)


def test_tick_labels_have_the_decimals_their_step_needs():
    # The step is 0.025: two decimals would write 0.03, 0.05, 0.08 for 0.025, 0.05, 0.075.
    assert tick_labels(nice_ticks(0, 0.125)) == [
        "0.000",
        "0.025",
        "0.050",
        "0.075",
        "0.100",
        "0.125",
    ]
    assert tick_labels(nice_ticks(0, 1000)) == ["0", "200", "400", "600", "800", "1000"]
    assert tick_labels(nice_ticks(-0.3, 0.3, 7)) == [
        "-0.3",
        "-0.2",
        "-0.1",
        "0.0",
        "0.1",
        "0.2",
        "0.3",
    ]
    assert tick_labels(nice_ticks(0, 12.5)) == ["0.0", "2.5", "5.0", "7.5", "10.0", "12.5"]


@pytest.mark.parametrize(
    ("lo", "hi", "count"),
    [(0, 0.125, 6), (-0.0731, 0.052, 5), (0, 3.97, 10), (1e-5, 7.3e-4, 5), (-412.0, 287.0, 5),
     (0, 78540.0, 5), (0.9, 1.1, 5), (-2.3e-3, 2.3e-3, 5)],
)  # fmt: skip
def test_every_tick_label_reads_back_as_its_tick_and_no_two_are_alike(lo, hi, count):
    ticks = nice_ticks(lo, hi, count)
    labels = tick_labels(ticks)
    step = ticks[1] - ticks[0]
    assert len(set(labels)) == len(labels)
    np.testing.assert_allclose([float(t) for t in labels], ticks, rtol=0, atol=step * 1e-6)
    assert not any(t.startswith("-0") and float(t) == 0 for t in labels)  # no "-0.0"


def test_percent_ticks_of_a_bar_chart_also_have_enough_decimals():
    bars = BarChart(("a",), np.array([0.5]), xlim=(0.9875, 1.0))
    ticks, labels = bars.tick_values()
    assert labels == ["98.75 %", "99.00 %", "99.25 %", "99.50 %", "99.75 %", "100.00 %"]
    np.testing.assert_allclose(ticks, [0.9875, 0.99, 0.9925, 0.995, 0.9975, 1.0])


def blue_rows(image, x0, x1):
    """Per column x0..x1 of `image`, the rows drawn in PALETTE[0] (the first series)."""
    b, g, r = (image[..., c].astype(int) for c in range(3))
    blue = (abs(b - PALETTE[0][0]) < 40) & (abs(g - PALETTE[0][1]) < 40) & (r < 60)
    return [np.flatnonzero(blue[:, x]) for x in range(x0, x1)]


def test_a_line_is_drawn_at_its_value_and_broken_where_it_is_nan():
    x = np.linspace(0.0, 10.0, 101)
    y = np.full(101, 0.4)
    y[40:60] = np.nan  # 4 s to 6 s not measured
    chart = LineChart((Series(x, y, "brow"),), size=(1000, 260), ylim=(-1.0, 1.0))
    image = draw(chart)
    x0, x1, y0, y1 = LEFT, 1000 - RIGHT, TOP, 260 - BOTTOM
    rows = blue_rows(image, x0 + 2, x1 - 1)
    row_of = y1 - (0.4 + 1.0) / 2.0 * (y1 - y0)  # 0.4 on a -1..1 axis
    col_s = (np.arange(x0 + 2, x1 - 1) - x0) / (x1 - x0) * 10.0
    drawn = [r for r, t in zip(rows, col_s, strict=True) if t < 3.8 or t > 6.2]
    assert all(len(r) and abs(np.median(r) - row_of) <= 1.0 for r in drawn)
    gap = [r for r, t in zip(rows, col_s, strict=True) if 4.05 < t < 5.85]
    assert gap and not any(len(r) for r in gap)


def test_the_audio_band_has_a_labelled_amplitude_scale_and_fills_to_it():
    x = np.linspace(0.0, 2.0, 400)
    lo, hi = np.full(400, -0.5), np.full(400, 0.5)
    band = Band(x, lo, hi, "audio", axis="audio (full scale)")
    # The 99th percentile of the level is at BAND_FILL (95 %) of the half-height.
    assert band.half_range() == pytest.approx(0.5 / 0.95)
    plain = draw(LineChart((Series(x, np.zeros(400), "z"),), size=(1000, 260), band=band))
    grey = (np.abs(plain.astype(int) - BAND).sum(axis=2) < 8)[:, LEFT + 50]
    rows = np.flatnonzero(grey)
    mid, half = (TOP + 260 - BOTTOM) / 2, (260 - BOTTOM - TOP) / 2
    assert rows.min() == pytest.approx(mid - 0.95 * half, abs=1.5)
    assert rows.max() == pytest.approx(mid + 0.95 * half, abs=1.5)
    # The plot ends AMPLITUDE px earlier; the axis' tick labels stand right of it at their ticks.
    x1 = 1000 - RIGHT - AMPLITUDE
    assert (plain[TOP : 260 - BOTTOM, x1] < 100).all()  # the plot's frame
    full = band.half_range()
    ticks = nice_ticks(-full, full, 5)
    assert tick_labels(ticks) == ["-0.50", "-0.25", "0.00", "0.25", "0.50"]
    for v in ticks:
        row = round(mid - v / full * half)
        assert (plain[row - 3 : row + 4, x1 + 8 : x1 + 40] < 128).any(), v
        assert (plain[row, x1 : x1 + 4] < 100).all(), v  # its tick mark
    between = round(mid - (ticks[2] + ticks[3]) / 2 / full * half)
    assert not (plain[between - 1 : between + 2, x1 + 1 : x1 + 40] < 128).any()


def test_the_format_is_named_by_the_suffix():
    assert PlotFormat.of_path("out/take.faps.SVG") is PlotFormat.SVG
    assert PlotFormat.of_path("take.faps.pdf") is PlotFormat.PDF
    assert PlotFormat.of_path("take.faps.png") is PlotFormat.PNG
    with pytest.raises(PlotError, match=r"take\.faps\.jpg: a chart is written as .png, .svg"):
        PlotFormat.of_path("take.faps.jpg")


def figure_2x2():
    x = np.linspace(0.0, 4.0, 121)
    y = np.sin(x)
    y[50:60] = np.nan
    level = np.abs(np.sin(3 * x)) / 4
    band = Band(x, -level, level, "audio", axis="audio (full scale)")
    left = LineChart((Series(x, y, "a"), Series(x, 2 * y, "b")), "top", "s", "FAPU", (1000, 260))
    right = LineChart((Series(x, y / 8, "a"),), "top mm", "s", "mm", (1000, 260), band=band)
    return Figure(((left, right), (right, left)))


def svg_groups(path):
    """Ids of the SVG's groups, and every text comment (matplotlib writes each label's text as
    a comment before its glyphs), by group id."""
    tree = ET.parse(path, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    ns = "{http://www.w3.org/2000/svg}"
    assert tree.getroot().tag == f"{ns}svg"
    groups = {}
    for g in tree.iter(f"{ns}g"):
        gid = g.get("id", "")
        if re.fullmatch(r"(panel|amplitude)\d+\.\d+", gid):
            groups[gid] = [c.text.strip() for c in g.iter() if c.tag is ET.Comment]
    return groups


def test_svg_is_valid_xml_with_a_group_per_panel_and_the_png_tick_labels(tmp_path):
    pytest.importorskip("matplotlib")
    fig = figure_2x2()
    path = save_figure(tmp_path / "fig.svg", fig)
    groups = svg_groups(path)
    assert sorted(g for g in groups if g.startswith("panel")) == [
        "panel1.1",
        "panel1.2",
        "panel2.1",
        "panel2.2",
    ]
    assert sorted(g for g in groups if g.startswith("amplitude")) == [
        "amplitude1.2",
        "amplitude2.1",
    ]
    for gid, chart in (("panel1.1", fig.rows[0][0]), ("panel1.2", fig.rows[0][1])):
        (xmin, xmax), (ymin, ymax) = chart.limits()
        texts = groups[gid]
        for want in tick_labels(nice_ticks(xmin, xmax, 10)) + tick_labels(
            nice_ticks(ymin, ymax, 5)
        ):
            assert want in texts, (gid, want)
        assert chart.title in texts and chart.ylabel in texts
    full = fig.rows[0][1].band.half_range()
    assert set(tick_labels(nice_ticks(-full, full, 5))) <= set(groups["amplitude1.2"])
    assert "audio (full scale)" in groups["amplitude1.2"]
    # The same figure, the same bytes (no date, fixed ids).
    again = save_figure(tmp_path / "again.svg", fig)
    assert again.read_bytes() == path.read_bytes()
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def test_pdf_is_written_whole(tmp_path):
    pytest.importorskip("matplotlib")
    data = save_figure(tmp_path / "fig.pdf", figure_2x2()).read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    assert b"/FontFile2" in data  # TrueType embedded: text stays text


def test_png_needs_no_matplotlib_and_svg_without_it_says_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    fig = figure_2x2()
    png = save_figure(tmp_path / "fig.png", fig)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(PlotError) as e:
        save_figure(tmp_path / "fig.svg", fig)
    assert str(e.value) == (
        "SVG charts need matplotlib: pip install 'facecap[plots]' (PNG works without it)"
    )
    assert not (tmp_path / "fig.svg").exists() and not list(tmp_path.glob(".*"))
