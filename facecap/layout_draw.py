"""A marker-placement diagram drawn from a layout file, to stick markers on by.

The face is drawn as the camera sees it head-on (the subject's left on the image's right), at
the layout's neutral positions in mm: each section a tinted band with its name, the reference
plate (the ``rigid`` markers) as a grey plate, every marker a disc of the marker size numbered in
layout order with its MPEG-4 feature point, derived feature points as crosses; beside it the
numbered list of names and what each colour means, and a 10 mm scale bar. PNG is drawn with
OpenCV only; SVG and PDF, the same drawing, with matplotlib (the ``plots`` extra).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facecap.layout import Layout
from facecap.layout_check import DEFAULT_MARKER_MM
from facecap.plot import INK, PALETTE, PlotFormat, require, rgb, save_mpl, save_png

__all__ = ["draw_layout", "write_layout"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_WHITE = (255, 255, 255)
_PLATE = (205, 205, 205)
_BANDS = ((246, 238, 228), (228, 240, 246))  # BGR tints, alternating down the face
#: Marker roles and their colours (Okabe-Ito, `facecap.plot.PALETTE`), most specific first.
_ROLES = (
    ("rigid: reference plate (head pose)", PALETTE[0]),
    ("jaw: on the jaw bone", PALETTE[1]),
    ("follows the jaw (lower lip)", PALETTE[4]),
    ("moves with the face", PALETTE[2]),
)
_MARGIN_MM = 14.0
_LIST_W = 330


def _role(layout: Layout, i: int) -> int:
    if layout.rigid[i]:
        return 0
    if layout.jaw[i]:
        return 1
    if layout.follows_jaw[i]:
        return 2
    return 3


def _text(
    img: np.ndarray,
    text: str,
    at: tuple[int, int],
    scale: float = 0.45,
    color: tuple[int, int, int] = INK,
    thickness: int = 1,
) -> None:
    cv2.putText(img, text, at, _FONT, scale, color, thickness, cv2.LINE_AA)


def _centred(
    img: np.ndarray, text: str, centre: tuple[int, int], scale: float, color: tuple[int, int, int]
) -> None:
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, 1)
    _text(img, text, (centre[0] - w // 2, centre[1] + h // 2), scale, color)


def draw_layout(
    layout: Layout, marker_mm: float = DEFAULT_MARKER_MM, px_per_mm: float = 6.0
) -> np.ndarray:
    """The placement diagram of `layout` as a (height, width, 3) uint8 BGR image.

    Parameters
    ----------
    layout : Layout
    marker_mm : float
        Diameter the markers are drawn at.
    px_per_mm : float
        Scale of the face drawing.
    """
    xy = layout.xyz_mm[:, :2]
    lo = xy.min(axis=0) - _MARGIN_MM
    hi = xy.max(axis=0) + _MARGIN_MM
    face_w = int(np.ceil((hi[0] - lo[0]) * px_per_mm)) + 90  # room for the section names
    face_h = int(np.ceil((hi[1] - lo[1]) * px_per_mm))
    top = 70
    height = max(top + face_h + 50, top + 40 + 20 * (len(layout) + len(_ROLES) + 6))
    img = np.full((height, face_w + _LIST_W, 3), 255, np.uint8)

    def px(p: np.ndarray) -> tuple[int, int]:
        return (
            int(round(90 + (p[0] - lo[0]) * px_per_mm)),
            int(round(top + (hi[1] - p[1]) * px_per_mm)),
        )

    _text(img, f"{layout.name}: {len(layout)} markers", (12, 26), 0.65, thickness=2)
    if layout.description:
        _text(img, layout.description, (12, 50), 0.42)

    # Sections: a band from each section's highest to its lowest marker.
    for k, s in enumerate(layout.sections):
        members = layout.section_index == k
        if not members.any():
            continue
        y_top = px(np.array([0.0, xy[members, 1].max() + 6.0]))[1]
        y_bottom = px(np.array([0.0, xy[members, 1].min() - 6.0]))[1]
        cv2.rectangle(img, (88, y_top), (face_w - 4, y_bottom), _BANDS[k % 2], -1)
        _text(img, s, (8, (y_top + y_bottom) // 2 + 4), 0.42)

    # The reference plate: the rigid markers' outline, widened by a marker.
    rigid = xy[layout.rigid]
    if len(rigid) >= 3:
        hull = cv2.convexHull(np.array([px(p) for p in rigid], np.int32)).reshape(-1, 2)
        centre = hull.mean(axis=0)
        grown = hull + np.sign(hull - centre) * marker_mm * px_per_mm
        cv2.fillConvexPoly(img, grown.astype(np.int32), _PLATE, cv2.LINE_AA)
        label = f"reference plate ({layout.reference_size_mm:g} mm)"
        below = int(grown[:, 1].max()) + 14
        _centred(img, label, (int(centre[0]), below), 0.4, INK)

    # Derived feature points: crosses at the mean of their markers.
    for fp, names in layout.derived_points.items():
        at = px(np.mean([xy[layout.index(n)] for n in names], axis=0))
        cv2.drawMarker(img, at, INK, cv2.MARKER_CROSS, 12, 1, cv2.LINE_AA)
        _text(img, fp, (at[0] + 7, at[1] - 5), 0.38)

    # Markers: discs of the marker size, numbered, the feature point below.
    radius = max(9, int(round(marker_mm / 2 * px_per_mm)))
    for i, m in enumerate(layout.markers):
        at = px(xy[i])
        cv2.circle(img, at, radius, _ROLES[_role(layout, i)][1], -1, cv2.LINE_AA)
        _centred(img, str(i + 1), at, 0.42, _WHITE)
        if m.fp:
            _centred(img, m.fp, (at[0], at[1] + radius + 9), 0.36, INK)

    # Scale bar and orientation, under the face.
    x0, y0 = 96, top + face_h + 20
    cv2.line(img, (x0, y0), (x0 + int(round(10 * px_per_mm)), y0), INK, 2)
    _text(img, "10 mm", (x0 + int(round(10 * px_per_mm)) + 8, y0 + 5), 0.4)
    _text(img, "camera's view: the subject's left is on the right", (x0 + 130, y0 + 5), 0.4)

    # The list: number, name, feature point; then the colours.
    x, y = face_w + 10, top
    _text(img, "#  marker  (feature point)", (x, y), 0.45, thickness=1)
    for i, m in enumerate(layout.markers):
        y += 20
        cv2.circle(img, (x + 5, y - 5), 6, _ROLES[_role(layout, i)][1], -1, cv2.LINE_AA)
        _text(img, f"{i + 1:>2} {m.name}" + (f"  ({m.fp})" if m.fp else ""), (x + 16, y), 0.42)
    y += 30
    for label, color in _ROLES:
        cv2.circle(img, (x + 5, y - 5), 6, color, -1, cv2.LINE_AA)
        _text(img, label, (x + 16, y), 0.42)
        y += 20
    if layout.derived_points:
        cv2.drawMarker(img, (x + 5, y - 5), INK, cv2.MARKER_CROSS, 12, 1, cv2.LINE_AA)
        _text(img, "feature point: mean of markers", (x + 16, y), 0.42)
    return img


def write_layout(layout: Layout, path: str | Path, marker_mm: float = DEFAULT_MARKER_MM) -> Path:
    """Draw `layout` and write it to `path`: ``.png`` (:func:`draw_layout`), or ``.svg`` or
    ``.pdf`` (the same drawing with matplotlib, text kept as text).

    Raises
    ------
    PlotError
        `path`'s suffix is none of .png, .svg, .pdf, or SVG/PDF without matplotlib.
    ExportError
        The file cannot be written.
    """
    fmt = PlotFormat.of_path(path)
    if not fmt.needs_matplotlib:
        return save_png(path, draw_layout(layout, marker_mm))
    require(fmt)
    import matplotlib as mpl

    with mpl.rc_context({"svg.fonttype": "none", "svg.hashsalt": "facecap", "pdf.fonttype": 42}):
        return save_mpl(_mpl_layout(layout, marker_mm), path, fmt)


def _mpl_layout(layout: Layout, marker_mm: float) -> Any:
    """:func:`draw_layout`'s drawing as a matplotlib figure, in mm (the camera's view)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    xy = layout.xyz_mm[:, :2]
    lo, hi = xy.min(axis=0) - _MARGIN_MM, xy.max(axis=0) + _MARGIN_MM
    fig = Figure(figsize=(11, 11 * (hi[1] - lo[1]) / (hi[0] - lo[0] + 60)))
    ax = fig.add_axes((0.08, 0.06, 0.6, 0.86))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.axis("off")
    fig.suptitle(f"{layout.name}: {len(layout)} markers", x=0.02, ha="left", fontsize=13)
    for k, section in enumerate(layout.sections):
        members = layout.section_index == k
        if members.any():
            top, bottom = xy[members, 1].max() + 6.0, xy[members, 1].min() - 6.0
            ax.axhspan(bottom, top, color=rgb(_BANDS[k % 2]), zorder=0)
            ax.text(lo[0], (top + bottom) / 2, section + " ", ha="right", va="center")
    rigid = xy[layout.rigid]
    if len(rigid) >= 3:
        centre = rigid.mean(axis=0)
        order = np.argsort(np.arctan2(*(rigid - centre).T[::-1]))
        grown = rigid[order] + np.sign(rigid[order] - centre) * marker_mm
        ax.add_patch(Polygon(grown, color=rgb(_PLATE), zorder=1))
        ax.text(
            centre[0],
            grown[:, 1].min() - 3,
            f"reference plate ({layout.reference_size_mm:g} mm)",
            ha="center",
            va="top",
            fontsize=8,
        )
    for fp, names in layout.derived_points.items():
        at = np.mean([xy[layout.index(n)] for n in names], axis=0)
        ax.plot(*at, "+", color=rgb(INK), markersize=10, zorder=2)
        ax.text(at[0] + 1.5, at[1] + 1.5, fp, fontsize=7)
    radius = max(marker_mm / 2, 1.5)
    for i, m in enumerate(layout.markers):
        color = rgb(_ROLES[_role(layout, i)][1])
        ax.add_patch(Circle(tuple(xy[i]), radius, color=color, zorder=3))
        ax.text(
            xy[i, 0],
            xy[i, 1],
            str(i + 1),
            color="white",
            ha="center",
            va="center",
            fontsize=7,
            zorder=4,
        )
        if m.fp:
            ax.text(xy[i, 0], xy[i, 1] - radius - 0.8, m.fp, ha="center", va="top", fontsize=6)
    ax.plot([lo[0] + 2, lo[0] + 12], [lo[1] + 3, lo[1] + 3], color=rgb(INK), lw=2)
    ax.text(
        lo[0] + 14,
        lo[1] + 3,
        "10 mm   camera's view: the subject's left is on the right",
        va="center",
        fontsize=8,
    )
    rows = [
        f"{i + 1:>2} {m.name}" + (f"  ({m.fp})" if m.fp else "")
        for i, m in enumerate(layout.markers)
    ]
    rows += [""] + [label for label, _ in _ROLES]
    fig.text(
        0.72,
        0.92,
        "#  marker  (feature point)\n" + "\n".join(rows),
        va="top",
        fontsize=8,
        family="monospace",
    )
    return fig
