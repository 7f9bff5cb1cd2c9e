"""Which found point is which marker, by the layout's one rule: sections stacked top to bottom.

A layout's contract is its sections and their order: in the neutral head-on view each section lies
wholly below the one before, and within a section the markers run left to right in the order of
their template x (markers sharing a template x form a column, ordered top to bottom). Metric
template positions are only a prior: faces differ in size and proportions, reference plates in
size and slope, markers are stuck on by hand.

`identify` searches the head's roll (the face's "up") over a grid; at each angle the points,
sorted by height, are cut into sections by count, each section sorted by x into columns by count,
each column by height (the original design's sort, generalised to a tilted head and to columns).
An angle's assignment holds when every section lies wholly below the one before and every column
wholly left of the next. Stray blobs (glints: at most `MAX_STRAYS` beyond the layout's count) are
handled by trying every choice of which points to leave out. Among the assignments that hold, the
one the template prior fits best (each section by an affine map of its own, so proportions may
differ) wins; if none holds, or a section fits its template too badly, the frame is not
identified: a wrong identification is never reported. A frame with markers missing cannot be
complete; it is matched to the metric template (`_template_match`) only to say what was found.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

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
    rejected : str, why a match of every marker was still not taken ("" when it was).
    """

    index: np.ndarray
    transform: np.ndarray
    residual_px: np.ndarray
    tolerance_px: float
    rejected: str = ""

    @property
    def complete(self) -> bool:
        return bool(np.all(self.index >= 0)) and not self.rejected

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


def _template_match(
    points: np.ndarray, layout: Layout, *, guess: np.ndarray | None = None, tolerance: float = 0.35
) -> Identification:
    """Match `points` (k, 2) to the layout's metric template (similarity, then affine).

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


#: Stray blobs (glints, lamps) beyond the layout's count that identification sees through.
MAX_STRAYS = 3
#: Choices of kept points sorted per vectorized call (bounds memory).
SUBSETS_PER_CALL = 128
#: Head roll searched at the neutral frame (degrees, ±) and the grid's step.
ROLL_SEARCH_DEG = 30.0
ROLL_STEP_DEG = 1.5
#: Template markers of a section whose x differ by less than this (mm) share a column.
COLUMN_MM = 2.0
#: A section whose markers lie farther than this share of its smallest template spacing (RMS,
#: after its own affine fit, at the face's scale) from its template is not that section.
SECTION_FIT = 0.6
#: The rule holds in the neutral head-on view; a nodding or turned head may break it in the
#: image by up to this share of the template's smallest spacing (a cost, not a failure).
RULE_SLACK = 0.25
#: Two orders whose costs differ by less than this are not told apart: not identified.
AMBIGUOUS = 0.02
#: Cost of keeping a blob per squared log of its area against the median blob's.
SIZE_WEIGHT = 0.05
#: Sections of one face agree on its roll within this (degrees) ...
SECTION_ROLL_DEG = 20.0
#: ... and on its scale within this factor (the reference plate's size is free).
SECTION_SCALE = 1.8


@dataclass(frozen=True)
class _Structure:
    """The layout's rule as index lists: sections top to bottom, columns left to right."""

    sizes: tuple[int, ...]  # markers per section
    # per section: (marker indices in column order, each column top to bottom; column sizes)
    order: tuple[np.ndarray, ...]
    columns: tuple[tuple[int, ...], ...]
    spacing_mm: tuple[float, ...]  # each section's smallest template spacing


def _structure(layout: Layout) -> _Structure:
    tmpl = template_xy(layout)
    sizes, order, columns, spacing = [], [], [], []
    for s in range(len(layout.sections)):
        members = np.flatnonzero(layout.section_index == s)
        by_x = members[np.argsort(tmpl[members, 0], kind="stable")]
        cols: list[list[int]] = []
        for i in by_x.tolist():
            if cols and tmpl[i, 0] - tmpl[cols[-1][0], 0] < COLUMN_MM:
                cols[-1].append(i)
            else:
                cols.append([i])
        cols = [sorted(c, key=lambda i: tmpl[i, 1]) for c in cols]
        sizes.append(len(members))
        order.append(np.array([i for c in cols for i in c], dtype=np.int64))
        columns.append(tuple(len(c) for c in cols))
        t = tmpl[members]
        d = np.hypot(*(t[:, None] - t[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        spacing.append(float(d.min()) if len(members) > 1 else np.inf)
    return _Structure(tuple(sizes), tuple(order), tuple(columns), tuple(spacing))


def _rule_assignments(
    points: np.ndarray, keep: np.ndarray, st: _Structure, angles: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sort at each roll angle for each choice of kept points, and how well the rule holds.

    Besides the plain sort, each boundary between two sections is also tried with the points
    on either side of it swapped: a nodding head can lift a marker just past the next
    section's top in the image (the margin then says by how much).

    Parameters
    ----------
    points : (k, 2) image points.
    keep : (c, n) int, each row a choice of n of the k points.
    st : the layout's structure.
    angles : (a,) roll angles (radians) to undo.

    Returns
    -------
    index : (a, c', n) int, for each marker (layout order) its point; c' = c × (1 + boundaries).
    margin : (a, c') float, the smallest gap (px) between consecutive sections and columns;
        the rule holds where it is > 0.
    """
    n = keep.shape[1]
    c, s = np.cos(angles), np.sin(angles)
    p = points[keep]  # (c, n, 2)
    # Undo a roll of angle a: rotate image points by -a.
    x = c[:, None, None] * p[None, ..., 0] + s[:, None, None] * p[None, ..., 1]
    y = -s[:, None, None] * p[None, ..., 0] + c[:, None, None] * p[None, ..., 1]
    sorted_y = np.argsort(y, axis=2, kind="stable")
    variants = [sorted_y]
    for b in np.cumsum(st.sizes)[:-1].tolist():
        v = sorted_y.copy()
        v[..., [b - 1, b]] = v[..., [b, b - 1]]
        variants.append(v)
    by_y = np.concatenate(variants, axis=1)
    keep = np.concatenate([keep] * len(variants), axis=0)
    x, y = np.concatenate([x] * len(variants), axis=1), np.concatenate([y] * len(variants), axis=1)
    ys = np.take_along_axis(y, by_y, axis=2)
    xs = np.take_along_axis(x, by_y, axis=2)
    index = np.empty((len(angles), len(keep), n), dtype=np.int64)
    margin = np.full((len(angles), len(keep)), np.inf)
    start = 0
    for sec, size in enumerate(st.sizes):
        chunk = slice(start, start + size)
        if start > 0:
            gap = ys[..., start:].min(axis=2) - ys[..., :start].max(axis=2)
            margin = np.minimum(margin, gap)
        # Within the section: by x into columns, each column by y.
        bx = np.argsort(xs[..., chunk], axis=2, kind="stable")
        sec_pts = np.take_along_axis(by_y[..., chunk], bx, axis=2)
        sec_x = np.take_along_axis(xs[..., chunk], bx, axis=2)
        sec_y = np.take_along_axis(ys[..., chunk], bx, axis=2)
        out = np.empty_like(sec_pts)
        a = 0
        for col in st.columns[sec]:
            if a > 0:
                margin = np.minimum(margin, sec_x[..., a] - sec_x[..., a - 1])
            by = np.argsort(sec_y[..., a : a + col], axis=2, kind="stable")
            out[..., a : a + col] = np.take_along_axis(sec_pts[..., a : a + col], by, axis=2)
            a += col
        rows = np.take_along_axis(np.broadcast_to(keep[None], (*out.shape[:2], n)), out, axis=2)
        index[..., st.order[sec]] = rows
        start += size
    return index, margin


def _prior_costs(
    points: np.ndarray, index: np.ndarray, layout: Layout, st: _Structure
) -> np.ndarray:
    """How well assignments fit the template, section by section; inf where one cannot be.

    Each section is mapped onto its points by a similarity of its own (so proportions may
    differ); the sections must agree on the face's roll (within `SECTION_ROLL_DEG`) and scale
    (within `SECTION_SCALE`; the reference plate's size is free), and each must keep its shape:
    the RMS residual of an affine fit (a similarity for 3 markers), in units of its smallest
    template spacing at the face's scale, at most `SECTION_FIT`. The cost is the sum of the
    squared misfits.

    Parameters
    ----------
    points : (k, 2) image points.
    index : (b, n) int, assignments (each marker's point).

    Returns
    -------
    (b,) float costs.
    """
    tmpl = template_xy(layout)
    z = points[:, 0] + 1j * points[:, 1]
    rigid_sections = {int(layout.section_index[i]) for i in np.flatnonzero(layout.rigid)}
    secs = [s for s in range(len(st.sizes)) if st.sizes[s] >= 2]
    gains, rms = [], []
    for sec in secs:
        members = st.order[sec]
        src = tmpl[members, 0] + 1j * tmpl[members, 1]
        src = src - src.mean()
        dst = z[index[:, members]]
        dst = dst - dst.mean(axis=1, keepdims=True)
        # Least-squares similarity as one complex gain: dst ≈ g · src.
        g = (dst @ np.conj(src)) / np.sum(np.abs(src) ** 2)
        gains.append(g)
        if len(members) >= 4:
            a = np.column_stack([tmpl[members], np.ones(len(members))])
            resid = np.eye(len(members)) - a @ np.linalg.pinv(a)  # affine residual maker
            d = np.stack([dst.real, dst.imag], axis=2)
            r = np.einsum("ij,bjc->bic", resid, d)
            rms.append(np.sqrt(np.mean(np.sum(r * r, axis=2), axis=1)))
        elif len(members) == 3:
            r = dst - g[:, None] * src[None]
            rms.append(np.sqrt(np.mean(np.abs(r) ** 2, axis=1)))
        else:
            rms.append(np.zeros(len(index)))
    gain = np.stack(gains, axis=1)  # (b, sections)
    soft = [k for k, sec in enumerate(secs) if sec not in rigid_sections] or list(range(len(secs)))
    face_scale = np.median(np.abs(gain[:, soft]), axis=1)
    face_roll = np.angle(np.sum(gain[:, soft] / np.abs(gain[:, soft]), axis=1))
    cost = np.zeros(len(index))
    for k, sec in enumerate(secs):
        turn = np.abs(np.angle(gain[:, k] * np.exp(-1j * face_roll)))
        bad = np.degrees(turn) > SECTION_ROLL_DEG
        if sec not in rigid_sections:
            ratio = np.abs(gain[:, k]) / face_scale
            bad |= (ratio < 1 / SECTION_SCALE) | (ratio > SECTION_SCALE)
        misfit = rms[k] / np.maximum(st.spacing_mm[sec] * face_scale, 1e-9)
        bad |= misfit > SECTION_FIT
        cost = np.where(bad, np.inf, cost + misfit * misfit)
    return cost


def _candidates(k: int, n: int) -> np.ndarray:
    """(c, n) every choice of n of k points, in increasing order."""
    from itertools import combinations

    if k == n:
        return np.arange(n, dtype=np.int64)[None]
    drops = np.array(list(combinations(range(k), k - n)), dtype=np.int64)
    keep = np.ones((len(drops), k), dtype=bool)
    np.put_along_axis(keep, drops, False, axis=1)
    return np.nonzero(keep)[1].reshape(len(drops), n)


def _trim_strays(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of `points` without those far from the face (beyond 3× the median radius),
    as long as at least n are left."""
    med = np.median(points, axis=0)
    r = np.hypot(*(points - med).T)
    order = np.argsort(r)
    far = r[order] > 3.0 * max(float(np.median(r)), 1e-9)
    keep = order[~far] if (~far).sum() >= n else order[: max(n, int((~far).sum()))]
    return np.sort(keep)


def _face_px_per_mm(points: np.ndarray, layout: Layout) -> float:
    """Rough image scale: the points' median nearest-neighbour distance against the template's."""

    def nn(p: np.ndarray) -> float:
        d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        return float(np.median(d.min(axis=1)))

    return nn(points) / max(nn(template_xy(layout)), 1e-9)


def _ranked(
    pts: np.ndarray, layout: Layout, st: _Structure, roll_deg: float, area: np.ndarray | None
) -> list[tuple[float, np.ndarray]]:
    """Every distinct assignment the rule allows (within its slack), best first, with its cost.

    With blob areas given, keeping a blob whose size is far from the markers' usual one costs
    (markers of one face are of one size within tens of percent; strays rarely are)."""
    m = len(layout)
    if len(pts) < m:
        return []
    # Far blobs are dropped only when there are too many to try every choice: a large
    # reference plate's corners lie far from the rest of the face too.
    sub = np.arange(len(pts)) if len(pts) - m <= MAX_STRAYS else _trim_strays(pts, m)
    if len(sub) - m > MAX_STRAYS:
        return []
    keep = sub[_candidates(len(sub), m)]
    step = np.radians(ROLL_STEP_DEG)
    angles = np.arange(-np.radians(roll_deg), np.radians(roll_deg) + step / 2, step)
    unit = min(st.spacing_mm) * _face_px_per_mm(pts[sub], layout)
    found: dict[bytes, tuple[float, np.ndarray]] = {}
    for c in range(0, len(keep), SUBSETS_PER_CALL):
        index, margin = _rule_assignments(pts, keep[c : c + SUBSETS_PER_CALL], st, angles)
        ok = margin > -RULE_SLACK * unit
        if not ok.any():
            continue
        flat, gaps = index[ok], margin[ok]
        uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
        widest = np.full(len(uniq), -np.inf)
        np.maximum.at(widest, inverse.ravel(), gaps)
        for idx, gap in zip(uniq, widest.tolist(), strict=True):
            key = idx.tobytes()
            if key not in found or found[key][0] < gap:
                found[key] = (gap, idx)
    if not found:
        return []
    gaps = np.array([g for g, _ in found.values()])
    orders = np.stack([idx for _, idx in found.values()])
    odd = np.zeros(len(pts))
    if area is not None:
        a = np.maximum(np.asarray(area, dtype=np.float64), 1.0)
        odd = SIZE_WEIGHT * np.minimum(np.log(a / np.median(a)) ** 2, 9.0)
    cost = _prior_costs(pts, orders, layout, st)
    cost += np.maximum(0.0, -gaps / unit) ** 2 / RULE_SLACK + odd[orders].sum(axis=1)
    out = [(float(c), idx) for c, idx in zip(cost, orders, strict=True) if np.isfinite(c)]
    out.sort(key=lambda c: c[0])
    return out


def identify(
    points: np.ndarray,
    layout: Layout,
    *,
    area_px: np.ndarray | None = None,
    roll_deg: float = ROLL_SEARCH_DEG,
) -> Identification:
    """Match `points` (k, 2), one frame's candidate marker centres, to the markers of `layout`.

    Parameters
    ----------
    points : (k, 2) float, candidate marker centres (image px).
    layout : Layout
    area_px : (k,) float, optional
        Each point's blob area: with stray blobs present, an odd-sized one is the likelier
        stray.
    roll_deg : float
        The head's roll (tilt) searched, ± degrees from upright.

    Returns
    -------
    Identification: complete when the rule holds for one assignment of n of the points that
    also fits the template's sections; otherwise incomplete (the markers the metric template
    finds, for the error message; never a complete guess).
    """
    pts = np.asarray(points, dtype=np.float64)
    st = _structure(layout)
    ranked = _ranked(pts, layout, st, roll_deg, area_px)
    why = "no order of the points puts every section wholly below the one before"
    if len(ranked) > 1 and ranked[1][0] - ranked[0][0] < AMBIGUOUS:
        diff = ranked[0][1] != ranked[1][1]
        names = ", ".join(layout.names[i] for i in np.flatnonzero(diff))
        why, ranked = f"markers that cannot be told apart: {names}", []
    if not ranked:
        found = _template_match(pts, layout)
        # The metric template only explains what was found; it never makes a frame complete.
        return replace(found, rejected=why) if len(pts) >= len(layout) else found
    index = ranked[0][1]
    tmpl = template_xy(layout)
    a = _affine(tmpl, pts[index])
    res = np.hypot(*(_apply(a, tmpl) - pts[index]).T)
    scale = float(np.sqrt(abs(np.linalg.det(a[:, :2]))))
    return Identification(index, a, res, 0.35 * min(st.spacing_mm) * scale)


def identify_by_sort(points: np.ndarray, layout: Layout) -> Identification:
    """The original design's identification, exactly: sort by y into sections by count, each
    section by x (`sort_guess`). It needs exactly the layout's count of points; with any other
    count nothing is identified (the template match says what was found)."""
    pts = np.asarray(points, dtype=np.float64)
    index = sort_guess(pts, layout)
    if index is None:
        found = _template_match(pts, layout)
        why = f"the original sort needs exactly {len(layout)} points, found {len(pts)}"
        return replace(found, rejected=why)
    tmpl = template_xy(layout)
    a = _affine(tmpl, pts[index])
    res = np.hypot(*(_apply(a, tmpl) - pts[index]).T)
    spacing = min(_structure(layout).spacing_mm)
    return Identification(
        index, a, res, 0.35 * spacing * float(np.sqrt(abs(np.linalg.det(a[:, :2]))))
    )


def describe_mismatch(ident: Identification, layout: Layout, n_points: int) -> str:
    """'reference 4/4, eyebrow 5/6, ...; 2 points unexplained' for error messages."""
    parts = []
    for s, name in enumerate(layout.sections):
        members = layout.section_index == s
        parts.append(f"{name} {int((ident.index[members] >= 0).sum())}/{int(members.sum())}")
    extra = n_points - ident.found
    text = ", ".join(parts) + (f"; {extra} point(s) unexplained" if extra else "")
    return text + (f"; {ident.rejected}" if ident.rejected else "")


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
