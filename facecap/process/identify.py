"""Which found point is which marker: matching the layout's 2-D template.

The original design sorted the points by y into sections, then each section by x. That breaks
when the head is tilted, cannot tell the upper from the lower lip when they line up, and confuses
the corners of the reference square. Here the sort is only a first guess: the layout's neutral
template (its markers' x, y, seen head-on) is fitted to the points by a similarity transform, then
points and markers are matched by optimal assignment (Hungarian, with a "missing" option per
marker), the transform is refitted on the matches (similarity, then affine for the foreshortening
of a slightly turned head), and the two steps alternate until the matching holds. Several starts
(the sort, the point cloud's principal axes) are tried and the best fit kept, so a head tilted
20° at the start still comes out right.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from facecap.errors import FacecapError
from facecap.layout import Layout


class IdentifyError(FacecapError):
    """The points found in a frame do not fit the layout."""


@dataclass(frozen=True)
class Identification:
    """Result of matching points to a layout.

    Attributes
    ----------
    index : (n_markers,) int64, for each layout marker the index of its point, or -1 if missing.
    transform : (2, 3) float64 affine map from template (mm, y up) to image pixels.
    residual_px : (n_markers,) float64 distance from each matched point to the fitted template.
    tolerance_px : float, the largest residual accepted as a match.
    """

    index: np.ndarray
    transform: np.ndarray
    residual_px: np.ndarray
    tolerance_px: float

    @property
    def complete(self) -> bool:
        return bool(np.all(self.index >= 0))

    @property
    def found(self) -> int:
        return int(np.sum(self.index >= 0))


def template_xy(layout: Layout) -> np.ndarray:
    """(n, 2) the layout seen head-on: x as is, y flipped so it grows downward like the image."""
    xyz = layout.xyz_mm
    return np.stack([xyz[:, 0], -xyz[:, 1]], axis=1)


def _apply(a: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ a[:, :2].T + a[:, 2]


def _similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares similarity (2, 3) mapping src onto dst (Umeyama, no reflection)."""
    ms, md = src.mean(0), dst.mean(0)
    s, d = src - ms, dst - md
    u, sig, vt = np.linalg.svd(d.T @ s)
    sign = np.sign(np.linalg.det(u @ vt))
    r = u @ np.diag([1.0, sign]) @ vt
    scale = (sig * [1.0, sign]).sum() / max((s**2).sum(), 1e-12)
    return np.hstack([scale * r, (md - scale * r @ ms)[:, None]])


def _affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    a = np.hstack([src, np.ones((len(src), 1))])
    sol, *_ = np.linalg.lstsq(a, dst, rcond=None)
    return sol.T


def sort_guess(points: np.ndarray, layout: Layout) -> np.ndarray | None:
    """The original identification: sort by y into sections, each section by x.

    Returns the (n_markers,) point index per marker, or None when the count differs.
    """
    if len(points) != len(layout):
        return None
    order = np.argsort(points[:, 1], kind="stable")
    index = np.empty(len(layout), dtype=np.int64)
    start = 0
    for s in range(len(layout.sections)):
        members = np.flatnonzero(layout.section_index == s)
        # Markers of a section in layout order are listed left to right in the image.
        tmpl = template_xy(layout)[members]
        chunk = order[start : start + len(members)]
        chunk = chunk[np.argsort(points[chunk, 0], kind="stable")]
        index[members[np.argsort(tmpl[:, 0], kind="stable")]] = chunk
        start += len(members)
    return index


def _pca_starts(points: np.ndarray, tmpl: np.ndarray) -> list[np.ndarray]:
    """Similarity guesses from centroids, spreads and principal axes (two 180° choices)."""
    out = []
    # Stray blobs far from the face (glints, lamps) would skew the spread: trim them first.
    med = np.median(points, axis=0)
    r = np.hypot(*(points - med).T)
    core = points[r <= 2.5 * max(float(np.median(r)), 1e-9)]
    points = core if len(core) >= 3 else points
    cp, ct = points.mean(0), tmpl.mean(0)
    sp, st = points - cp, tmpl - ct
    scale = np.sqrt((sp**2).sum(1).mean() / max((st**2).sum(1).mean(), 1e-12))

    def axis_angle(v: np.ndarray) -> float:
        w, vec = np.linalg.eigh(v.T @ v)
        major = vec[:, np.argmax(w)]
        return float(np.arctan2(major[1], major[0]))

    base = axis_angle(sp) - axis_angle(st)
    for extra in (0.0, np.pi):
        for a in (base + extra, 0.0):
            c, s = np.cos(a), np.sin(a)
            r = scale * np.array([[c, -s], [s, c]])
            out.append(np.hstack([r, (cp - r @ ct)[:, None]]))
    return out


def _match(points: np.ndarray, pred: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
    """Optimal assignment of points to predicted marker positions; a marker may stay unmatched."""
    m = len(pred)
    d2 = ((pred[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    cost = np.hstack([d2, np.full((m, m), tol * tol)])
    rows, cols = linear_sum_assignment(cost)
    index = np.full(m, -1, dtype=np.int64)
    real = cols < len(points)
    index[rows[real]] = cols[real]
    return index, float(cost[rows, cols].sum())


def identify(
    points: np.ndarray, layout: Layout, *, guess: np.ndarray | None = None, tolerance: float = 0.35
) -> Identification:
    """Match `points` (k, 2) to the markers of `layout`.

    Parameters
    ----------
    points : (k, 2) float, candidate marker centres in one frame.
    layout : Layout
    guess : (2, 3) float, optional
        A template → image transform to start from (e.g. the previous head pose).
    tolerance : float
        A point matches a marker when it lies within this share of the template's smallest
        marker spacing (scaled to the image) from the fitted template position.

    Returns
    -------
    Identification (possibly incomplete; check `complete`).
    """
    pts = np.asarray(points, dtype=np.float64)
    tmpl = template_xy(layout)
    d = np.hypot(*(tmpl[:, None] - tmpl[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    spacing_mm = float(np.min(d))
    m = len(layout)
    if len(pts) < 3:
        return Identification(np.full(m, -1), np.zeros((2, 3)), np.full(m, np.nan), 0.0)
    starts = [] if guess is None else [np.asarray(guess, dtype=np.float64)]
    first = sort_guess(pts, layout)
    if first is not None:
        starts.append(_similarity(tmpl, pts[first]))
    starts += _pca_starts(pts, tmpl)
    best: tuple[float, np.ndarray, np.ndarray, float] | None = None
    for a in starts:
        index = np.full(m, -1, dtype=np.int64)
        for it in range(12):
            scale = float(np.sqrt(abs(np.linalg.det(a[:, :2]))))
            tol = tolerance * spacing_mm * scale * (2.0 if it < 2 else 1.0)
            new, _ = _match(pts, _apply(a, tmpl), tol)
            ok = new >= 0
            if ok.sum() < 3:
                break
            a = (_similarity if it < 3 or ok.sum() < 6 else _affine)(tmpl[ok], pts[new[ok]])
            if np.array_equal(new, index) and it >= 4:
                break
            index = new
        scale = float(np.sqrt(abs(np.linalg.det(a[:, :2]))))
        tol = tolerance * spacing_mm * scale
        index, cost = _match(pts, _apply(a, tmpl), tol)
        score = cost / max(tol * tol, 1e-12)  # missing markers cost 1 each
        if best is None or score < best[0]:
            best = (score, index, a, tol)
    assert best is not None
    _, index, a, tol = best
    res = np.full(m, np.nan)
    ok = index >= 0
    res[ok] = np.hypot(*(_apply(a, tmpl)[ok] - pts[index[ok]]).T)
    return Identification(index, a, res, tol)


def describe_mismatch(ident: Identification, layout: Layout, n_points: int) -> str:
    """'reference 4/4, eyebrow 5/6, ...; 2 points unexplained' for error messages."""
    parts = []
    for s, name in enumerate(layout.sections):
        members = layout.section_index == s
        parts.append(f"{name} {int((ident.index[members] >= 0).sum())}/{int(members.sum())}")
    extra = n_points - ident.found
    return ", ".join(parts) + (f"; {extra} point(s) unexplained" if extra else "")


def draw_found(
    image: np.ndarray, points: np.ndarray, ident: Identification, layout: Layout, path: str
) -> None:
    """PNG of a frame with the points found (green: matched, red: unexplained) and where the
    fitted layout expects each marker (yellow circles, named)."""
    img = image if image.dtype == np.uint8 else (image // 257).astype(np.uint8)
    vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    matched = set(int(i) for i in ident.index if i >= 0)
    for j, (x, y) in enumerate(points):
        col = (0, 200, 0) if j in matched else (0, 0, 255)
        cv2.drawMarker(vis, (int(round(x)), int(round(y))), col, cv2.MARKER_CROSS, 9, 1)
    if ident.tolerance_px > 0:
        for name, (x, y) in zip(
            layout.names, _apply(ident.transform, template_xy(layout)), strict=True
        ):
            c = (int(round(x)), int(round(y)))
            cv2.circle(vis, c, max(int(ident.tolerance_px), 2), (0, 220, 220), 1)
            cv2.putText(
                vis, name, (c[0] + 6, c[1] - 4), cv2.FONT_HERSHEY_PLAIN, 0.7, (0, 220, 220), 1
            )
    cv2.imwrite(path, vis)
