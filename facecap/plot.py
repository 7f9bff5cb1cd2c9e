"""Small charts drawn with OpenCV and numpy, for reports: no plotting library needed.

:func:`line_chart` draws series against a shared x axis with ticks, axis labels, a title and a
legend, optionally over a grey envelope (an audio waveform); :func:`bar_chart` draws labelled
horizontal bars; :func:`stack` puts charts one above the other; :func:`save_png` writes one.
Charts are (height, width, 3) uint8 BGR images, as OpenCV uses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from facecap.process.fapfile import atomic_output

__all__ = [
    "PALETTE",
    "Band",
    "Series",
    "bar_chart",
    "line_chart",
    "nice_ticks",
    "save_png",
    "stack",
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
# legend, top the title, bottom the x tick labels and the x label.
LEFT, RIGHT, TOP, BOTTOM = 78, 190, 34, 50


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
    """A filled envelope behind the lines, scaled to the plot's height: x (N,), lo/hi (N,)."""

    x: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    label: str = ""


def nice_ticks(lo: float, hi: float, count: int = 6) -> np.ndarray:
    """Round tick values (1, 2 or 5 × 10^k apart) covering [lo, hi], about `count` of them."""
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


def _label(v: float, step: float) -> str:
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 0
    return f"{v:.{decimals}f}"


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


def _polyline(
    img: np.ndarray, px: np.ndarray, py: np.ndarray, color: tuple[int, int, int], thickness: int = 1
) -> None:
    """Draw the finite runs of (px, py) (sub-pixel, antialiased)."""
    ok = np.isfinite(px) & np.isfinite(py)
    if not ok.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.view(np.int8), [0]])))
    runs = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        pts = np.stack([px[a:b], py[a:b]], axis=1)
        runs.append(np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2))
    cv2.polylines(img, runs, False, color, thickness, cv2.LINE_AA, shift=4)
    for run in runs:
        if len(run) == 1:  # a lone point between gaps
            cv2.circle(
                img,
                tuple(int(v) for v in run[0, 0]),
                16 * thickness,
                color,
                -1,
                cv2.LINE_AA,
                shift=4,
            )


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
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0, y1 = LEFT, width - RIGHT, TOP, height - BOTTOM
    xs = [np.asarray(s.x, dtype=np.float64) for s in series] + (
        [np.asarray(band.x, dtype=np.float64)] if band is not None else []
    )
    xmin, xmax = xlim or _limits(xs)
    ymin, ymax = ylim or _limits([np.asarray(s.y, dtype=np.float64) for s in series], pad=0.05)

    def to_px(x: np.ndarray | float) -> np.ndarray:
        return x0 + (np.asarray(x, dtype=np.float64) - xmin) / (xmax - xmin) * (x1 - x0)

    def to_py(y: np.ndarray | float) -> np.ndarray:
        return y1 - (np.asarray(y, dtype=np.float64) - ymin) / (ymax - ymin) * (y1 - y0)

    if band is not None:  # behind everything: a filled envelope, its own vertical scale
        lo, hi = np.asarray(band.lo, np.float64), np.asarray(band.hi, np.float64)
        # Scaled to the loud parts, not to one click: the top 1 % of columns are clipped.
        level = np.abs(np.concatenate([lo, hi]))
        scale = max(float(np.nanpercentile(level, 99)), 1e-12)
        mid, half = (y0 + y1) / 2.0, (y1 - y0) / 2.0 * 0.95
        bx = np.clip(to_px(band.x), x0, x1)
        top, bottom = np.clip(hi / scale, -1, 1), np.clip(lo / scale, -1, 1)
        outline = np.concatenate(
            [np.stack([bx, mid - top * half], 1), np.stack([bx, mid - bottom * half], 1)[::-1]]
        )
        cv2.fillPoly(img, [np.round(outline * 16).astype(np.int32)], BAND, cv2.LINE_AA, shift=4)
    xt, yt = nice_ticks(xmin, xmax, 10), nice_ticks(ymin, ymax, 5)
    xstep = float(xt[1] - xt[0]) if len(xt) > 1 else 1.0
    ystep = float(yt[1] - yt[0]) if len(yt) > 1 else 1.0
    for v in xt:
        px = int(round(float(to_px(v))))
        cv2.line(img, (px, y0), (px, y1), GRID, 1)
        cv2.line(img, (px, y1), (px, y1 + 4), INK, 1)
        _text(img, _label(v, xstep), (px, y1 + 14), align="center")
    for v in yt:
        py = int(round(float(to_py(v))))
        cv2.line(img, (x0, py), (x1, py), GRID, 1)
        cv2.line(img, (x0 - 4, py), (x0, py), INK, 1)
        _text(img, _label(v, ystep), (x0 - 7, py), align="right")
    if ymin < 0 < ymax:
        zero = int(round(float(to_py(0.0))))
        cv2.line(img, (x0, zero), (x1, zero), (170, 170, 170), 1)
    plot = img[y0 : y1 + 1, x0 : x1 + 1]  # draw lines clipped to the plot area
    for k, s in enumerate(series):
        color = s.color or PALETTE[k % len(PALETTE)]
        sx, sy = to_px(s.x) - x0, to_py(s.y) - y0
        _polyline(plot, sx, sy, color, 1)
        if s.dots:
            for x, y in zip(sx.tolist(), sy.tolist(), strict=True):
                if math.isfinite(x) and math.isfinite(y):
                    cv2.circle(plot, (round(x * 16), round(y * 16)), 48, color, -1, cv2.LINE_AA, 4)
    cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
    if title:
        _text(img, title, (x0, TOP // 2), NORMAL)
    if xlabel:
        _text(img, xlabel, ((x0 + x1) // 2, height - 14), align="center")
    if ylabel:
        _vertical_text(img, ylabel, (16, (y0 + y1) // 2))
    entries = [(s.label, s.color or PALETTE[k % len(PALETTE)], False) for k, s in enumerate(series)]
    if band is not None and band.label:
        entries.append((band.label, BAND, True))
    for k, (label, color, filled) in enumerate(entries):
        ly = y0 + 10 + 18 * k
        if ly > y1:
            break
        if filled:
            cv2.rectangle(img, (x1 + 12, ly - 5), (x1 + 36, ly + 5), color, -1)
        else:
            cv2.line(img, (x1 + 12, ly), (x1 + 36, ly), color, 2, cv2.LINE_AA)
        _text(img, label, (x1 + 42, ly))
    return img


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
    values = np.asarray(values, dtype=np.float64)
    (label_w, _), _ = cv2.getTextSize(max(labels, key=len, default=""), FONT, SMALL, 1)
    left = label_w + 20
    right = 90
    height = TOP + BOTTOM + bar_px * len(labels) + 10
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0 = left, width - right, TOP
    lo, hi = xlim
    ticks = nice_ticks(lo, hi, 6)
    step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
    bottom = y0 + bar_px * len(labels) + 10

    def to_px(v: float) -> int:
        return int(round(x0 + (min(max(v, lo), hi) - lo) / (hi - lo) * (x1 - x0)))

    for v in ticks:
        px = to_px(float(v))
        cv2.line(img, (px, y0), (px, bottom), GRID, 1)
        text = value_format.format(v) if "%" in value_format else _label(float(v), step)
        _text(img, text, (px, bottom + 14), align="center")
    for k, (label, v) in enumerate(zip(labels, values.tolist(), strict=True)):
        top = y0 + 5 + bar_px * k
        color = colors[k] if colors is not None else PALETTE[0]
        if math.isfinite(v):
            cv2.rectangle(img, (x0, top + 2), (to_px(v), top + bar_px - 3), color, -1)
            _text(img, value_format.format(v), (to_px(v) + 6, top + bar_px // 2))
        _text(img, label, (x0 - 8, top + bar_px // 2), align="right")
    cv2.rectangle(img, (x0, y0), (x1, bottom), INK, 1)
    if title:
        _text(img, title, (12, TOP // 2), NORMAL)
    if xlabel:
        _text(img, xlabel, ((x0 + x1) // 2, height - 14), align="center")
    return img


def stack(images: Sequence[np.ndarray]) -> np.ndarray:
    """Charts one above the other (narrower ones padded white on the right)."""
    width = max(im.shape[1] for im in images)
    padded = [
        np.pad(im, ((0, 0), (0, width - im.shape[1]), (0, 0)), constant_values=255) for im in images
    ]
    return np.vstack(padded)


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
