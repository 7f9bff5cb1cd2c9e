"""Charts for reports: described once, drawn as PNG with OpenCV or as SVG/PDF with matplotlib.

A :class:`LineChart` (series against a shared x axis over an optional grey envelope — an audio
waveform — with its own amplitude axis) or a :class:`BarChart` (labelled horizontal bars) says
what to draw; a :class:`Figure` puts charts in rows. :func:`draw` renders a chart or figure with
OpenCV and numpy as a (height, width, 3) uint8 BGR image — no plotting library needed —
and :func:`save_figure` writes one as PNG (OpenCV) or as SVG or PDF (matplotlib, the optional
``plots`` extra: ``pip install 'facecap[plots]'``). Both renderers use the same limits, ticks
(:func:`nice_ticks`) and tick labels (:func:`tick_labels`). :func:`line_chart`,
:func:`bar_chart` and :func:`stack` draw with OpenCV directly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facecap.errors import FacecapError
from facecap.process.fapfile import atomic_output

__all__ = [
    "PALETTE",
    "Band",
    "BarChart",
    "Figure",
    "LineChart",
    "PlotError",
    "PlotFormat",
    "Series",
    "bar_chart",
    "draw",
    "line_chart",
    "nice_ticks",
    "require",
    "save_figure",
    "save_png",
    "stack",
    "tick_labels",
]

#: Okabe-Ito colours (told apart with most colour vision deficiencies), BGR.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (178, 114, 0),  # blue
    (0, 94, 213),  # vermillion
    (115, 158, 0),  # bluish green
    (167, 121, 204),  # reddish purple
    (0, 159, 230),  # orange
    (233, 180, 86),  # sky blue
    (66, 228, 240),  # yellow
    (0, 0, 0),  # black
)
WHITE = (255, 255, 255)
INK = (40, 40, 40)
GRID = (225, 225, 225)
BAND = (212, 212, 212)
FONT = cv2.FONT_HERSHEY_SIMPLEX
SMALL, NORMAL = 0.42, 0.55
# Margins round the plot area (px): left holds the y tick labels and the y label, right the
# legend (and a band's amplitude axis, AMPLITUDE more), top the title, bottom the x tick labels
# and the x label.
LEFT, RIGHT, TOP, BOTTOM = 78, 190, 34, 50
AMPLITUDE = 64
#: A band's height is scaled to its loud parts, not to one click: the top 1 % of its columns
#: are clipped, and the plot's height is that level / BAND_FILL.
BAND_PERCENTILE, BAND_FILL = 99.0, 0.95
#: The smallest amplitude a band's axis spans (one 16-bit step, in full scale).
BAND_FLOOR = 1.0 / 32768
#: Inches per OpenCV pixel, for a vector figure of the same proportions; its text in points.
INCH_PER_PX, FONT_PT = 1.0 / 140.0, 8.0


class PlotError(FacecapError):
    """A chart cannot be written as asked (an unknown format, or matplotlib missing)."""


class PlotFormat(Enum):
    """The file formats a chart is written in: PNG drawn with OpenCV, SVG and PDF with
    matplotlib."""

    PNG = "png"
    SVG = "svg"
    PDF = "pdf"

    @property
    def suffix(self) -> str:
        return f".{self.value}"

    @property
    def needs_matplotlib(self) -> bool:
        return self is not PlotFormat.PNG

    @classmethod
    def of_path(cls, path: str | Path) -> PlotFormat:
        """The format `path`'s suffix names.

        Raises
        ------
        PlotError : the suffix is none of .png, .svg, .pdf.
        """
        suffix = Path(path).suffix.lower()
        for f in cls:
            if f.suffix == suffix:
                return f
        raise PlotError(
            f"{path}: a chart is written as .png, .svg or .pdf, not {suffix or 'no suffix'!r}"
        )


@dataclass(frozen=True)
class Series:
    """One line: x (N,), y (N,) (NaN breaks the line), a legend label, an optional colour;
    `dots` also marks every point (for a few values, as in a sweep)."""

    x: np.ndarray
    y: np.ndarray
    label: str
    color: tuple[int, int, int] | None = None
    dots: bool = False


@dataclass(frozen=True)
class Band:
    """A filled envelope behind the lines, scaled to the plot's height: x (N,), lo/hi (N,).

    With an `axis` label (e.g. ``"audio (full scale)"``) the chart gives it a labelled
    amplitude axis on the right, in lo/hi's units, 0 at the plot's middle."""

    x: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    label: str = ""
    axis: str = ""

    def half_range(self) -> float:
        """The amplitude at the plot's top (and, negated, its bottom), in lo/hi's units."""
        level = np.abs(np.concatenate([np.asarray(self.lo), np.asarray(self.hi)]))
        level = level[np.isfinite(level)]
        loud = float(np.percentile(level, BAND_PERCENTILE)) if len(level) else 0.0
        return max(loud, BAND_FLOOR) / BAND_FILL


@dataclass(frozen=True)
class LineChart:
    """Series against a shared x axis (see :func:`line_chart`), `size` (width, height) px in
    the PNG; the SVG/PDF has the same proportions.

    Axis limits default to the data's range (y padded by 5 %); the legend lists each series'
    label (and the band's) to the right of the plot."""

    series: tuple[Series, ...]
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    size: tuple[int, int] = (1200, 320)
    xlim: tuple[float, float] | None = None
    ylim: tuple[float, float] | None = None
    band: Band | None = None

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(xmin, xmax), (ymin, ymax) as drawn."""
        xs = [np.asarray(s.x, dtype=np.float64) for s in self.series]
        if self.band is not None:
            xs.append(np.asarray(self.band.x, dtype=np.float64))
        ys = [np.asarray(s.y, dtype=np.float64) for s in self.series]
        return self.xlim or _limits(xs), self.ylim or _limits(ys, pad=0.05)

    def colors(self) -> list[tuple[int, int, int]]:
        return [s.color or PALETTE[k % len(PALETTE)] for k, s in enumerate(self.series)]


@dataclass(frozen=True)
class BarChart:
    """Horizontal bars, one per label top to bottom, each with its value written beside it
    (see :func:`bar_chart`)."""

    labels: tuple[str, ...]
    values: np.ndarray
    title: str = ""
    xlabel: str = ""
    xlim: tuple[float, float] = (0.0, 1.0)
    width: int = 900
    bar_px: int = 18
    colors: tuple[tuple[int, int, int], ...] | None = None
    value_format: str = "{:.1%}"

    @property
    def size(self) -> tuple[int, int]:
        return self.width, TOP + BOTTOM + self.bar_px * len(self.labels) + 10

    def tick_values(self) -> tuple[np.ndarray, list[str]]:
        ticks = nice_ticks(*self.xlim, 6)
        if "%" not in self.value_format:
            return ticks, tick_labels(ticks)
        return ticks, [f"{t} %" for t in tick_labels(ticks * 100.0)]


Chart = LineChart | BarChart


@dataclass(frozen=True)
class Figure:
    """Charts in rows, top to bottom; a row's charts side by side, left to right."""

    rows: tuple[tuple[Chart, ...], ...] = field(default_factory=tuple)

    @property
    def charts(self) -> list[Chart]:
        return [c for row in self.rows for c in row]


def nice_ticks(lo: float, hi: float, count: int = 6) -> np.ndarray:
    """Round tick values (1, 2, 2.5 or 5 × 10^k apart) covering [lo, hi], about `count` of
    them."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo]) if math.isfinite(lo) else np.array([0.0])
    raw = (hi - lo) / max(count - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    steps = [m * mag for m in (0.5, 1, 2, 2.5, 5, 10)]

    def ticks_of(step: float) -> int:
        return math.floor(hi / step + 1e-9) - math.ceil(lo / step - 1e-9) + 1

    step = min(steps, key=lambda st: (abs(ticks_of(st) - count), -st))
    first = math.ceil(lo / step - 1e-9) * step
    ticks = np.arange(first, hi + step * 1e-9, step)
    return np.where(np.abs(ticks) < step * 1e-9, 0.0, ticks)


def _decimals(step: float) -> int:
    """The fewest decimals that write every multiple of `step` exactly (0.025: 3)."""
    if not (math.isfinite(step) and step > 0):
        return 0
    for d in range(16):
        scaled = step * 10.0**d
        if abs(scaled - round(scaled)) <= 1e-6 * scaled:
            return d
    return 16


def tick_labels(ticks: np.ndarray) -> list[str]:
    """Labels for evenly spaced `ticks`, all with the decimals their step needs:
    ``0.000, 0.025, 0.050``, not ``0.00, 0.03, 0.05``."""
    t = np.asarray(ticks, dtype=np.float64)
    decimals = _decimals(float(t[1] - t[0])) if len(t) > 1 else _decimals(abs(float(t[0])))
    # Round before formatting so that -0.0 and 0.30000000000000004 write as 0 and 0.3.
    return [f"{(round(float(v), decimals) + 0.0):.{decimals}f}" for v in t]


def _limits(values: Sequence[np.ndarray], pad: float = 0.0) -> tuple[float, float]:
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if len(v)]
    if not finite:
        return 0.0, 1.0
    lo = min(float(v.min()) for v in finite)
    hi = max(float(v.max()) for v in finite)
    if hi - lo < 1e-12:
        lo, hi = lo - 1.0, hi + 1.0
    span = hi - lo
    return lo - pad * span, hi + pad * span


# --- PNG: OpenCV ------------------------------------------------------------------------------


def _text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    scale: float = SMALL,
    color: tuple[int, int, int] = INK,
    align: str = "left",
) -> None:
    (w, h), _ = cv2.getTextSize(text, FONT, scale, 1)
    x, y = org
    if align == "right":
        x -= w
    elif align == "center":
        x -= w // 2
    cv2.putText(img, text, (int(x), int(y + h // 2)), FONT, scale, color, 1, cv2.LINE_AA)


def _vertical_text(img: np.ndarray, text: str, centre: tuple[int, int]) -> None:
    (w, h), base = cv2.getTextSize(text, FONT, SMALL, 1)
    tile = np.full((h + base + 4, w + 4, 3), 255, np.uint8)
    cv2.putText(tile, text, (2, h + 2), FONT, SMALL, INK, 1, cv2.LINE_AA)
    turned = cv2.rotate(tile, cv2.ROTATE_90_COUNTERCLOCKWISE)
    th, tw = turned.shape[:2]
    y0, x0 = max(centre[1] - th // 2, 0), max(centre[0] - tw // 2, 0)
    region = img[y0 : y0 + th, x0 : x0 + tw]
    np.minimum(region, turned[: region.shape[0], : region.shape[1]], out=region)


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in `ok`."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.view(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _polyline(
    img: np.ndarray, px: np.ndarray, py: np.ndarray, color: tuple[int, int, int], thickness: int = 1
) -> None:
    """Draw the finite runs of (px, py) (sub-pixel, antialiased); a lone point as a dot."""
    ok = np.isfinite(px) & np.isfinite(py)
    if not ok.any():
        return
    runs = [
        np.round(np.stack([px[a:b], py[a:b]], axis=1) * 16).astype(np.int32).reshape(-1, 1, 2)
        for a, b in _runs(ok)
    ]
    cv2.polylines(img, runs, False, color, thickness, cv2.LINE_AA, shift=4)
    for run in runs:
        if len(run) == 1:  # a lone point between gaps
            centre = (int(run[0, 0, 0]), int(run[0, 0, 1]))
            cv2.circle(img, centre, 16 * thickness, color, -1, cv2.LINE_AA, shift=4)


def _draw_line(chart: LineChart) -> np.ndarray:
    width, height = chart.size
    band = chart.band
    amplitude = band is not None and bool(band.axis)
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0, y1 = LEFT, width - RIGHT - (AMPLITUDE if amplitude else 0), TOP, height - BOTTOM
    (xmin, xmax), (ymin, ymax) = chart.limits()

    def to_px(x: np.ndarray | float) -> np.ndarray:
        return x0 + (np.asarray(x, dtype=np.float64) - xmin) / (xmax - xmin) * (x1 - x0)

    def to_py(y: np.ndarray | float) -> np.ndarray:
        return y1 - (np.asarray(y, dtype=np.float64) - ymin) / (ymax - ymin) * (y1 - y0)

    mid, half = (y0 + y1) / 2.0, (y1 - y0) / 2.0
    if band is not None:  # behind everything: a filled envelope on its own vertical scale
        full = band.half_range()
        lo, hi = np.nan_to_num(band.lo), np.nan_to_num(band.hi)  # NaN: silence
        bx = np.clip(to_px(band.x), x0, x1)
        top, bottom = np.clip(hi / full, -1, 1), np.clip(lo / full, -1, 1)
        outline = np.concatenate(
            [np.stack([bx, mid - top * half], 1), np.stack([bx, mid - bottom * half], 1)[::-1]]
        )
        cv2.fillPoly(img, [np.round(outline * 16).astype(np.int32)], BAND, cv2.LINE_AA, shift=4)
    xt, yt = nice_ticks(xmin, xmax, 10), nice_ticks(ymin, ymax, 5)
    for v, text in zip(xt, tick_labels(xt), strict=True):
        px = int(round(float(to_px(v))))
        cv2.line(img, (px, y0), (px, y1), GRID, 1)
        cv2.line(img, (px, y1), (px, y1 + 4), INK, 1)
        _text(img, text, (px, y1 + 14), align="center")
    for v, text in zip(yt, tick_labels(yt), strict=True):
        py = int(round(float(to_py(v))))
        cv2.line(img, (x0, py), (x1, py), GRID, 1)
        cv2.line(img, (x0 - 4, py), (x0, py), INK, 1)
        _text(img, text, (x0 - 7, py), align="right")
    if ymin < 0 < ymax:
        zero = int(round(float(to_py(0.0))))
        cv2.line(img, (x0, zero), (x1, zero), (170, 170, 170), 1)
    if band is not None and amplitude:
        full = band.half_range()
        at = nice_ticks(-full, full, 5)
        for v, text in zip(at, tick_labels(at), strict=True):
            py = int(round(mid - float(v) / full * half))
            cv2.line(img, (x1, py), (x1 + 4, py), INK, 1)
            _text(img, text, (x1 + 7, py))
        _vertical_text(img, band.axis, (x1 + AMPLITUDE - 8, int(mid)))
    plot = img[y0 : y1 + 1, x0 : x1 + 1]  # draw lines clipped to the plot area
    for s, color in zip(chart.series, chart.colors(), strict=True):
        sx, sy = to_px(s.x) - x0, to_py(s.y) - y0
        _polyline(plot, sx, sy, color, 1)
        if s.dots:
            for x, y in zip(sx.tolist(), sy.tolist(), strict=True):
                if math.isfinite(x) and math.isfinite(y):
                    cv2.circle(plot, (round(x * 16), round(y * 16)), 48, color, -1, cv2.LINE_AA, 4)
    cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
    if chart.title:
        _text(img, chart.title, (x0, TOP // 2), NORMAL)
    if chart.xlabel:
        _text(img, chart.xlabel, ((x0 + x1) // 2, height - 14), align="center")
    if chart.ylabel:
        _vertical_text(img, chart.ylabel, (16, (y0 + y1) // 2))
    entries = [(s.label, c, False) for s, c in zip(chart.series, chart.colors(), strict=True)]
    if band is not None and band.label:
        entries.append((band.label, BAND, True))
    lx = x1 + 12 + (AMPLITUDE if amplitude else 0)
    for k, (label, color, filled) in enumerate(entries):
        ly = y0 + 10 + 18 * k
        if ly > y1:
            break
        if filled:
            cv2.rectangle(img, (lx, ly - 5), (lx + 24, ly + 5), color, -1)
        else:
            cv2.line(img, (lx, ly), (lx + 24, ly), color, 2, cv2.LINE_AA)
        _text(img, label, (lx + 30, ly))
    return img


def _draw_bars(chart: BarChart) -> np.ndarray:
    values = np.asarray(chart.values, dtype=np.float64)
    (label_w, _), _ = cv2.getTextSize(max(chart.labels, key=len, default=""), FONT, SMALL, 1)
    width, height = chart.size
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0 = label_w + 20, width - 90, TOP
    lo, hi = chart.xlim
    bottom = y0 + chart.bar_px * len(chart.labels) + 10

    def to_px(v: float) -> int:
        return int(round(x0 + (min(max(v, lo), hi) - lo) / (hi - lo) * (x1 - x0)))

    for v, text in zip(*chart.tick_values(), strict=True):
        px = to_px(float(v))
        cv2.line(img, (px, y0), (px, bottom), GRID, 1)
        _text(img, text, (px, bottom + 14), align="center")
    for k, (label, v) in enumerate(zip(chart.labels, values.tolist(), strict=True)):
        top = y0 + 5 + chart.bar_px * k
        color = chart.colors[k] if chart.colors is not None else PALETTE[0]
        if math.isfinite(v):
            cv2.rectangle(img, (x0, top + 2), (to_px(v), top + chart.bar_px - 3), color, -1)
            _text(img, chart.value_format.format(v), (to_px(v) + 6, top + chart.bar_px // 2))
        _text(img, label, (x0 - 8, top + chart.bar_px // 2), align="right")
    cv2.rectangle(img, (x0, y0), (x1, bottom), INK, 1)
    if chart.title:
        _text(img, chart.title, (12, TOP // 2), NORMAL)
    if chart.xlabel:
        _text(img, chart.xlabel, ((x0 + x1) // 2, height - 14), align="center")
    return img


def line_chart(
    series: Sequence[Series],
    *,
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    size: tuple[int, int] = (1200, 320),
    xlim: tuple[float, float] | None = None,
    ylim: tuple[float, float] | None = None,
    band: Band | None = None,
) -> np.ndarray:
    """A line chart as a (height, width, 3) uint8 BGR image of `size` (width, height).

    Axis limits default to the data's range (y padded by 5 %); the legend lists each series'
    label (and the band's) to the right of the plot.
    """
    return _draw_line(LineChart(tuple(series), title, xlabel, ylabel, size, xlim, ylim, band))


def bar_chart(
    labels: Sequence[str],
    values: np.ndarray,
    *,
    title: str = "",
    xlabel: str = "",
    xlim: tuple[float, float] = (0.0, 1.0),
    width: int = 900,
    bar_px: int = 18,
    colors: Sequence[tuple[int, int, int]] | None = None,
    value_format: str = "{:.1%}",
) -> np.ndarray:
    """Horizontal bars, one per label (top to bottom), each with its value written beside it."""
    return _draw_bars(
        BarChart(
            tuple(labels),
            np.asarray(values, dtype=np.float64),
            title,
            xlabel,
            xlim,
            width,
            bar_px,
            None if colors is None else tuple(colors),
            value_format,
        )
    )


def stack(images: Sequence[np.ndarray]) -> np.ndarray:
    """Charts one above the other (narrower ones padded white on the right)."""
    width = max(im.shape[1] for im in images)
    padded = [
        np.pad(im, ((0, 0), (0, width - im.shape[1]), (0, 0)), constant_values=255) for im in images
    ]
    return np.vstack(padded)


def _side_by_side(images: Sequence[np.ndarray]) -> np.ndarray:
    height = max(im.shape[0] for im in images)
    padded = [
        np.pad(im, ((0, height - im.shape[0]), (0, 0), (0, 0)), constant_values=255)
        for im in images
    ]
    return np.hstack(padded)


def draw(chart: Chart | Figure) -> np.ndarray:
    """`chart` (or every chart of a figure, in its rows) drawn with OpenCV: (height, width, 3)
    uint8 BGR."""
    if isinstance(chart, LineChart):
        return _draw_line(chart)
    if isinstance(chart, BarChart):
        return _draw_bars(chart)
    return stack([_side_by_side([draw(c) for c in row]) for row in chart.rows])


def save_png(path: str | Path, image: np.ndarray) -> Path:
    """Write `image` as a PNG under a temporary name, renamed when complete.

    Raises
    ------
    ExportError : the file cannot be written.
    """
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("OpenCV could not encode the chart as PNG")
    with atomic_output(path) as tmp:
        tmp.write_bytes(data.tobytes())
    return Path(path)


# --- SVG and PDF: matplotlib ------------------------------------------------------------------


def require(fmt: PlotFormat) -> None:
    """Check that charts can be written as `fmt` here.

    Raises
    ------
    PlotError : SVG or PDF is asked and matplotlib is not installed.
    """
    if not fmt.needs_matplotlib:
        return
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise PlotError(
            f"{fmt.name} charts need matplotlib: pip install 'facecap[plots]' (PNG works "
            "without it)"
        ) from None


def save_figure(path: str | Path, figure: Chart | Figure, fmt: PlotFormat | None = None) -> Path:
    """Write `figure` to `path` as `fmt` (default: the one `path`'s suffix names), under a
    temporary name renamed when complete. PNG is drawn with OpenCV (:func:`draw`); SVG and PDF
    with matplotlib, same limits, ticks and labels, text kept as text in the PDF (TrueType).
    Each chart is a group ``panel<row>.<column>`` in the SVG (from 1), its amplitude axis
    ``amplitude<row>.<column>``.

    Raises
    ------
    PlotError : the suffix names no format, or SVG/PDF without matplotlib.
    ExportError : the file cannot be written.
    """
    fmt = fmt or PlotFormat.of_path(path)
    if not fmt.needs_matplotlib:
        return save_png(path, draw(figure))
    require(fmt)
    import matplotlib as mpl

    rows = figure.rows if isinstance(figure, Figure) else ((figure,),)
    with mpl.rc_context(
        {
            "font.size": FONT_PT,
            "axes.titlesize": FONT_PT + 1,
            "axes.titlelocation": "left",
            "svg.hashsalt": "facecap",  # the same figure, the same bytes
            "pdf.fonttype": 42,  # TrueType: text stays text
        }
    ):
        return save_mpl(_mpl_figure(rows), path, fmt)


def save_mpl(fig: Any, path: str | Path, fmt: PlotFormat) -> Path:
    """Write a matplotlib figure as SVG or PDF without a date in it (the same figure, the same
    bytes), atomically; call inside the rc context that made it."""
    with atomic_output(path) as tmp:
        stamp = "Date" if fmt is PlotFormat.SVG else "CreationDate"
        fig.savefig(tmp, format=fmt.value, metadata={stamp: None})
    return Path(path)


def rgb(bgr: tuple[int, int, int]) -> tuple[float, float, float]:
    """An OpenCV (b, g, r) 0-255 colour as matplotlib's (r, g, b) 0-1."""
    return bgr[2] / 255.0, bgr[1] / 255.0, bgr[0] / 255.0


def _mpl_figure(rows: tuple[tuple[Chart, ...], ...]) -> Any:
    from matplotlib.figure import Figure as MplFigure

    widths = [sum(c.size[0] for c in row) for row in rows]
    heights = [max(c.size[1] for c in row) for row in rows]
    fig = MplFigure(
        figsize=(max(widths) * INCH_PER_PX, sum(heights) * INCH_PER_PX), layout="constrained"
    )
    # One grid, so that the layout lines up the plots of a column from row to row; a row of
    # fewer charts than the widest row shares out the figure's width in its own grid.
    ncols = max(len(row) for row in rows)
    grid = fig.add_gridspec(len(rows), ncols, height_ratios=heights)
    for r, row in enumerate(rows):
        if len(row) == ncols:
            cells = [grid[r, c] for c in range(ncols)]
        else:
            own = grid[r, :].subgridspec(1, len(row))
            cells = [own[0, c] for c in range(len(row))]
        for c, chart in enumerate(row):
            ax = fig.add_subplot(cells[c])
            ax.set_gid(f"panel{r + 1}.{c + 1}")
            if isinstance(chart, LineChart):
                _mpl_line(fig, ax, chart, f"amplitude{r + 1}.{c + 1}")
            else:
                _mpl_bars(ax, chart)
    return fig


def _mpl_line(fig: Any, ax: Any, chart: LineChart, band_gid: str) -> None:
    from matplotlib.transforms import offset_copy

    (xmin, xmax), (ymin, ymax) = chart.limits()
    band = chart.band
    handles = []
    if band is not None:
        full = band.half_range()
        amp = ax.twinx()
        amp.set_gid(band_gid)
        fill = amp.fill_between(
            np.asarray(band.x, np.float64),
            np.asarray(band.lo, np.float64),
            np.asarray(band.hi, np.float64),
            color=rgb(BAND),
            linewidth=0,
            label=band.label,
        )
        amp.set_ylim(-full, full)
        at = nice_ticks(-full, full, 5)
        if band.axis:
            amp.set_yticks(at, tick_labels(at))
            amp.set_ylabel(band.axis)
        else:
            amp.set_yticks([])
        # The lines in front of the band: the main axes above its twin, with no background.
        ax.set_zorder(amp.get_zorder() + 1)
        ax.patch.set_visible(False)
        if band.label:
            handles.append(fill)
    lines = []
    for s, color in zip(chart.series, chart.colors(), strict=True):
        x, y = np.asarray(s.x, np.float64), np.asarray(s.y, np.float64)
        (line,) = ax.plot(x, y, color=rgb(color), linewidth=1.0, label=s.label)
        lines.append(line)
        ok = np.isfinite(x) & np.isfinite(y)
        # matplotlib draws no segment for a lone point between gaps: mark it (and every point
        # of a dotted series).
        lone = [a for a, b in _runs(ok) if b - a == 1]
        marked = np.flatnonzero(ok) if s.dots else np.array(lone, dtype=np.intp)
        if len(marked):
            ax.plot(x[marked], y[marked], "o", color=rgb(color), markersize=3 if s.dots else 1.5)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    xt, yt = nice_ticks(xmin, xmax, 10), nice_ticks(ymin, ymax, 5)
    ax.set_xticks(xt, tick_labels(xt))
    ax.set_yticks(yt, tick_labels(yt))
    ax.grid(True, color=rgb(GRID), linewidth=0.6)
    ax.set_axisbelow(True)
    if ymin < 0 < ymax:
        ax.axhline(0.0, color=rgb((170, 170, 170)), linewidth=0.6, zorder=1.5)
    ax.set_title(chart.title)
    ax.set_xlabel(chart.xlabel)
    ax.set_ylabel(chart.ylabel)
    # Right of the plot, past the amplitude axis' labels when there is one.
    gap_pt = 44.0 if band is not None and band.axis else 6.0
    ax.legend(
        lines + handles,
        [h.get_label() for h in lines + handles],
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
        bbox_transform=offset_copy(ax.transAxes, fig=fig, x=gap_pt, units="points"),
        borderaxespad=0.0,
        frameon=False,
    )


def _mpl_bars(ax: Any, chart: BarChart) -> None:
    values = np.asarray(chart.values, dtype=np.float64)
    colors = [rgb(chart.colors[k] if chart.colors else PALETTE[0]) for k in range(len(values))]
    where = np.arange(len(values))
    ax.barh(where, np.nan_to_num(values), height=0.7, color=colors)
    for k, v in enumerate(values.tolist()):
        if math.isfinite(v):
            ax.text(v, k, " " + chart.value_format.format(v), va="center")
    ax.set_yticks(where, list(chart.labels))
    ax.set_ylim(len(values) - 0.5, -0.5)  # the first label on top
    ax.set_xlim(*chart.xlim)
    ax.set_xticks(*chart.tick_values())
    ax.grid(True, axis="x", color=rgb(GRID), linewidth=0.6)
    ax.set_axisbelow(True)
    ax.set_title(chart.title)
    ax.set_xlabel(chart.xlabel)
