"""Compiled inner loops of detection and tracking (numba).

Tracking a frame is a few hundred small operations on 23 windows of 13×13 pixels; as NumPy
calls each costs more in Python overhead than in arithmetic. These loops are compiled once and
cached beside this file (``cache=True``), so a process pays a few tens of milliseconds to load
them, not the compile. Each kernel works on a frame's pixels laid out flat, so a stack of frames
is just a longer array with a per-point offset.

The callers (`detect.refine`, `track.Tracker`) own the arguments' meaning and checks; these
functions assume valid, contiguous input.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)
SQRT_PI = math.sqrt(math.pi)


@njit(cache=True, nogil=True)
def refine_spots(
    pixels: np.ndarray,
    width: int,
    height: int,
    base: np.ndarray,
    guesses: np.ndarray,
    half: int,
    peak_fraction: np.ndarray,
    scale: float,
    others: np.ndarray,
    models: np.ndarray,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Background-subtracted, intensity-weighted centroids in (2·half + 1)² windows.

    For each guess: the window is centred on the rounded estimate (kept inside the frame); an
    other light with a model (`models` amplitude > 0) is subtracted from the window's pixels
    (a disc of that radius, its edge blurred by that sigma; not below 0); the background is the
    dimmest of the window's four sides (mean); a pixel weighs its value above
    background + peak_fraction[i]·(peak − background); window pixels nearer one of the guess's
    other lights without a model (NaN: none) than to the estimate weigh nothing, when such a
    light lies within 2·half + 2 px of the guess. The window is re-centred until it holds
    still, at most `iterations` times.

    pixels : flat frame(s), any numeric dtype, times `scale` gives 8-bit units.
    base : (n,) offset of each guess's frame in `pixels`.
    guesses : (n, 2) float64; others : (n, k, 2) float64; models : (n, k, 3) float64
        radius, edge sigma and amplitude (8-bit units) of each other light, or (n, 0, 3).

    Returns centres (n, 2), peaks above background (n,), pixels that weighed in (n,).
    """
    n = guesses.shape[0]
    k = others.shape[1]
    side = 2 * half + 1
    xy = guesses.copy()
    peak = np.zeros(n)
    area = np.zeros(n, dtype=np.int64)
    win = np.empty((side, side), dtype=np.float64)
    reach = 2.0 * half + 2.0
    modelled = np.zeros(k, dtype=np.bool_)
    for i in range(n):
        gx, gy = guesses[i, 0], guesses[i, 1]
        masked = subtracted = False
        for j in range(k):
            ox, oy = others[i, j, 0], others[i, j, 1]
            modelled[j] = models.shape[1] > 0 and models[i, j, 2] > 0.0 and not np.isnan(ox)
            subtracted |= modelled[j]
            if not modelled[j] and not np.isnan(ox) and np.hypot(ox - gx, oy - gy) < reach:
                masked = True
        qx, qy = gx, gy
        for _ in range(iterations):
            cx = min(max(int(np.rint(qx)), half), width - half - 1)
            cy = min(max(int(np.rint(qy)), half), height - half - 1)
            top = -np.inf
            for r in range(side):
                row = base[i] + (cy - half + r) * width + cx - half
                for c in range(side):
                    v = pixels[row + c] * scale
                    if subtracted:
                        px, py = cx - half + c, cy - half + r
                        for j in range(k):
                            if modelled[j]:
                                rad, sig, amp = models[i, j, 0], models[i, j, 1], models[i, j, 2]
                                d = np.hypot(px - others[i, j, 0], py - others[i, j, 1])
                                v -= amp * 0.5 * math.erfc((d - rad) / (SQRT2 * sig))
                        v = max(v, 0.0)
                    win[r, c] = v
                    if v > top:
                        top = v
            s_top = s_bot = s_lft = s_rgt = 0.0
            for t in range(side):
                s_top += win[0, t]
                s_bot += win[side - 1, t]
                s_lft += win[t, 0]
                s_rgt += win[t, side - 1]
            bg = min(min(s_top, s_bot), min(s_lft, s_rgt)) / side
            level = bg + peak_fraction[i] * (top - bg)
            # Relative to the estimate: a window pixel at (c - half, r - half) from the centre.
            ex, ey = cx - qx, cy - qy
            sw = sx = sy = 0.0
            used = 0
            for r in range(side):
                ry = ey + r - half
                for c in range(side):
                    wt = win[r, c] - level
                    if wt <= 0.0:
                        continue
                    if masked:
                        rx = ex + c - half
                        theirs = False
                        for j in range(k):
                            if modelled[j]:
                                continue
                            ox, oy = others[i, j, 0] - qx, others[i, j, 1] - qy
                            if 2.0 * (rx * ox + ry * oy) > ox * ox + oy * oy:
                                theirs = True
                                break
                        if theirs:
                            continue
                    sw += wt
                    sx += wt * (c - half)
                    sy += wt * (r - half)
                    used += 1
            peak[i] = top - bg
            area[i] = used
            if sw <= 0.0:
                break
            qx, qy = cx + sx / sw, cy + sy / sw
            xy[i, 0], xy[i, 1] = qx, qy
            if int(np.rint(qx)) == cx and int(np.rint(qy)) == cy:
                break  # the window would not move
    return xy, peak, area


@njit(cache=True, nogil=True)
def share_out(
    image: np.ndarray,
    threshold: np.ndarray,
    centres: np.ndarray,
    reach_share: float,
    min_reach: float,
    max_reach: float,
    rank: np.ndarray,
    iterations: int,
    skin: float,
    reflection: np.ndarray,
    reflection_peak: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Share the bright pixels around markers out among them and re-centre each on its share
    (Lloyd iterations).

    A marker reaches `reach_share` of the distance from its centre to the nearest other's
    (clipped to [min_reach, max_reach] px). The box around all reaches is looked at on every
    other row and column; a pixel is bright above its marker's `threshold` (m,) plus how far
    the median of every fourth of those (the face's own background) lies above `skin`, the
    face's usual level (a sync flash lifts the whole frame), and weighs its value above that.
    A pixel goes to the nearest centre if within that centre's reach and above its threshold.
    Markers of `rank` 0 share the pixels first; those of rank 1 may only take what no rank-0
    marker claims, so a re-appearing marker never steals a tracked one's spot. A pixel nearer
    the second reflection of a rank-0 marker, or of the marker it would go to, (at
    `reflection` (dx, dy) from it; NaN for a rig without) than to that marker, and no brighter
    than that reflection can be (`reflection_peak` (m,), the image's units), is the
    reflection's, in no marker's share: a bright marker's reflection rises above the
    threshold, and would double its share or pull a neighbour's centre onto it.

    Returns the new centres (m, 2), each marker's pixel count (m,), on the coarse grid, and the
    median (0 for an empty box).
    """
    m = centres.shape[0]
    h, w = image.shape
    r2 = np.empty(m)
    lo_x = lo_y = np.inf
    hi_x = hi_y = -np.inf
    for a in range(m):
        near = np.inf
        for b in range(m):
            if b != a:
                dx, dy = centres[a, 0] - centres[b, 0], centres[a, 1] - centres[b, 1]
                near = min(near, dx * dx + dy * dy)
        reach = min(max(reach_share * np.sqrt(near), min_reach), max_reach)
        r2[a] = reach * reach
        lo_x, hi_x = min(lo_x, centres[a, 0] - reach), max(hi_x, centres[a, 0] + reach)
        lo_y, hi_y = min(lo_y, centres[a, 1] - reach), max(hi_y, centres[a, 1] + reach)
    x0, y0 = int(max(np.floor(lo_x), 0.0)), int(max(np.floor(lo_y), 0.0))
    x1, y1 = int(min(np.ceil(hi_x) + 1, w)), int(min(np.ceil(hi_y) + 1, h))
    out = centres.copy()
    count = np.zeros(m, dtype=np.int64)
    if x1 <= x0 or y1 <= y0:
        return out, count, 0.0
    sample = image[y0:y1:8, x0:x1:8].ravel().astype(np.float64)
    mid = len(sample) // 2
    level = np.partition(sample, mid)[mid]
    lift = max(level - skin, 0.0)
    thr = threshold.min() + lift
    cap = ((y1 - y0 + 1) // 2) * ((x1 - x0 + 1) // 2)
    px = np.empty(cap)
    py = np.empty(cap)
    pv = np.empty(cap)
    k = 0
    for y in range(y0, y1, 2):
        for x in range(x0, x1, 2):
            v = float(image[y, x])
            if v > thr:
                px[k], py[k], pv[k] = x, y, v
                k += 1
    owner = np.full(k, -1, dtype=np.int64)
    claimed = np.zeros(k, dtype=np.bool_)
    with_reflection = not np.isnan(reflection[0])
    tracked = np.flatnonzero(rank == 0)
    brightest_reflection = reflection_peak.max() if m else 0.0
    sw = np.zeros(m)
    sx = np.zeros(m)
    sy = np.zeros(m)
    for group in range(2):
        members = np.flatnonzero(rank == group)
        if len(members) == 0:
            continue
        for _ in range(iterations):
            sw[:] = 0.0
            sx[:] = 0.0
            sy[:] = 0.0
            for p in range(k):
                owner[p] = -1
                if claimed[p]:
                    continue
                best, best_d2 = members[0], np.inf
                for i in members:
                    dx, dy = px[p] - out[i, 0], py[p] - out[i, 1]
                    d2 = dx * dx + dy * dy
                    if d2 < best_d2:
                        best, best_d2 = i, d2
                if best_d2 > r2[best] or pv[p] <= threshold[best] + lift:
                    continue
                if with_reflection and pv[p] <= brightest_reflection + lift:
                    # Nearer a tracked marker's reflection, or its own, than to any marker: the
                    # reflection's.
                    on_reflection = False
                    for t in range(len(tracked) + 1):
                        i = tracked[t] if t < len(tracked) else best
                        if pv[p] > reflection_peak[i] + lift:
                            continue
                        dx = px[p] - out[i, 0] - reflection[0]
                        dy = py[p] - out[i, 1] - reflection[1]
                        if dx * dx + dy * dy < best_d2:
                            on_reflection = True
                            break
                    if on_reflection:
                        owner[p] = -2  # taken, but into no marker's share
                        continue
                owner[p] = best
                weight = pv[p] - threshold[best] - lift
                sw[best] += weight
                sx[best] += weight * px[p]
                sy[best] += weight * py[p]
            for i in members:
                if sw[i] > 0.0:
                    out[i, 0], out[i, 1] = sx[i] / sw[i], sy[i] / sw[i]
        for i in members:
            count[i] = 0
        for p in range(k):
            if owner[p] >= 0:
                count[owner[p]] += 1
            claimed[p] |= owner[p] != -1
    return out, count, level


@njit(cache=True, nogil=True)
def nearest_lights(
    centres: np.ndarray, found: np.ndarray, reflection: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """What else lights each marker's window: the k nearest of the other found markers and,
    when `reflection` (dx, dy) is not NaN, the second reflections they cast. A marker is not
    its own neighbour, but its own reflection is one of the lights.

    Returns their positions (n, k, 2), NaN where there are fewer, and their sources (n, k):
    2·j for marker j's spot, 2·j + 1 for its reflection, -1 for none.
    """
    n = centres.shape[0]
    out = np.full((n, k, 2), np.nan)
    src = np.full((n, k), -1, dtype=np.int64)
    best = np.empty(k)
    with_reflection = not np.isnan(reflection[0])
    for i in range(n):
        best[:] = np.inf
        for j in range(n):
            if not found[j]:
                continue
            for r in range(2 if with_reflection else 1):
                if r == 0 and j == i:
                    continue
                ox = centres[j, 0] + (reflection[0] if r else 0.0)
                oy = centres[j, 1] + (reflection[1] if r else 0.0)
                dx, dy = centres[i, 0] - ox, centres[i, 1] - oy
                d2 = dx * dx + dy * dy
                # Insert into the k nearest so far, kept sorted.
                t = k
                while t > 0 and d2 < best[t - 1]:
                    t -= 1
                if t < k:
                    for u in range(k - 1, t, -1):
                        best[u] = best[u - 1]
                        out[i, u, 0], out[i, u, 1] = out[i, u - 1, 0], out[i, u - 1, 1]
                        src[i, u] = src[i, u - 1]
                    best[t] = d2
                    out[i, t, 0], out[i, t, 1] = ox, oy
                    src[i, t] = 2 * j + r
    return out, src


@njit(cache=True, nogil=True)
def affine_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """2×3 least-squares affine map from src to dst points ((k, 2) each, k ≥ 3); all NaN when
    the points are collinear."""
    k = src.shape[0]
    mx = my = mu = mv = 0.0
    for i in range(k):
        mx += src[i, 0]
        my += src[i, 1]
        mu += dst[i, 0]
        mv += dst[i, 1]
    mx, my, mu, mv = mx / k, my / k, mu / k, mv / k
    sxx = sxy = syy = sxu = syu = sxv = syv = 0.0
    for i in range(k):
        x, y = src[i, 0] - mx, src[i, 1] - my
        u, v = dst[i, 0] - mu, dst[i, 1] - mv
        sxx += x * x
        sxy += x * y
        syy += y * y
        sxu += x * u
        syu += y * u
        sxv += x * v
        syv += y * v
    out = np.full((2, 3), np.nan)
    det = sxx * syy - sxy * sxy
    if abs(det) <= 1e-12 * max(sxx * syy, 1e-300):
        return out
    a11, a12 = (syy * sxu - sxy * syu) / det, (sxx * syu - sxy * sxu) / det
    a21, a22 = (syy * sxv - sxy * syv) / det, (sxx * syv - sxy * sxv) / det
    out[0, 0], out[0, 1], out[0, 2] = a11, a12, mu - a11 * mx - a12 * my
    out[1, 0], out[1, 1], out[1, 2] = a21, a22, mv - a21 * mx - a22 * my
    return out


@njit(cache=True, nogil=True)
def conflicts(
    xy: np.ndarray,
    found: np.ndarray,
    peak: np.ndarray,
    merge_d2: np.ndarray,
    reflection: np.ndarray,
    reflection_ratio: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Found markers on one spot, and found spots that are a brighter one's reflection.

    Returns (k, 2) index pairs (a < b, in order) of found markers closer than `merge_d2`
    (n, n squared px), and (n,) True where a found marker lies within 2 px of where a found
    marker `1 / reflection_ratio` times brighter casts its second reflection (`reflection`
    (dx, dy), NaN: the rig has none).
    """
    n = xy.shape[0]
    pairs = np.empty((n * (n - 1) // 2, 2), dtype=np.int64)
    k = 0
    on_reflection = np.zeros(n, dtype=np.bool_)
    with_reflection = not np.isnan(reflection[0])
    for a in range(n):
        if not found[a]:
            continue
        for b in range(n):
            if b == a or not found[b]:
                continue
            dx, dy = xy[a, 0] - xy[b, 0], xy[a, 1] - xy[b, 1]
            if b > a and dx * dx + dy * dy < merge_d2[a, b]:
                pairs[k, 0], pairs[k, 1] = a, b
                k += 1
            if with_reflection and peak[b] * reflection_ratio > peak[a]:
                rx, ry = dx - reflection[0], dy - reflection[1]
                if rx * rx + ry * ry < 4.0:
                    on_reflection[a] = True
    return pairs[:k], on_reflection


@njit(cache=True, nogil=True)
def light_models(
    centres: np.ndarray,
    src: np.ndarray,
    lights: np.ndarray,
    spots: np.ndarray,
    brightness: np.ndarray,
    reflection: np.ndarray,
) -> np.ndarray:
    """(n, k, 3) radius, edge blur and amplitude of each marker's other lights (`nearest_lights`)
    whose spot overlaps the marker's own; amplitude 0 (cut off, not subtracted) for the rest,
    for the marker's own reflection (the centre bias accounts for it), for a light so close it
    must be the same spot, and where unknown.

    spots : (n, 3) each marker's neutral radius, blur, amplitude (NaN: unknown);
    brightness : (n,) each marker's peak now against its neutral peak;
    reflection : gain, extra blur, radius ratio of the second reflection.
    """
    n, k = src.shape
    out = np.zeros((n, k, 3))
    for i in range(n):
        if np.isnan(spots[i, 0]):
            continue
        for t in range(k):
            s = src[i, t]
            if s < 0:
                continue
            j, second = s // 2, s % 2 == 1
            if np.isnan(spots[j, 0]) or (second and (j == i or reflection[0] <= 0.0)):
                continue
            rad, sig, amp = spots[j, 0], spots[j, 1], spots[j, 2] * brightness[j]
            if second:
                rad, sig, amp = rad * reflection[2], sig + reflection[1], amp * reflection[0]
            d = np.hypot(lights[i, t, 0] - centres[i, 0], lights[i, t, 1] - centres[i, 1])
            # Two markers' discs seen apart hardly overlap (the nearer covers the farther): two
            # estimates much closer are on one spot, which the conflict test settles, and
            # subtracting would take the spot from itself. A reflection may lie anywhere.
            apart = 0.0 if second else 0.6 * (spots[i, 0] + rad)
            if apart <= d < spots[i, 0] + rad + 2.0 * (spots[i, 1] + sig):  # skirts overlap
                out[i, t, 0], out[i, t, 1], out[i, t, 2] = rad, sig, amp
    return out


@njit(cache=True, nogil=True)
def phase_bias(table: np.ndarray, which: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(n, 2) values of per-marker tables (n, f, k, k, 2) over the sub-pixel phase ([i, w, jy,
    jx] at phase (jx, jy) / k; w: which of f tables, `which` (n,)), at positions xy (n, 2):
    periodic bilinear interpolation; 0 at NaN."""
    n, k = table.shape[0], table.shape[2]
    out = np.zeros((n, 2))
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        if np.isnan(x) or np.isnan(y):
            continue
        u, v = (x - np.floor(x)) * k, (y - np.floor(y)) * k
        x0, y0 = int(np.floor(u)) % k, int(np.floor(v)) % k
        x1, y1 = (x0 + 1) % k, (y0 + 1) % k
        wx, wy = u - np.floor(u), v - np.floor(v)
        t = table[i, which[i]]
        for c in range(2):
            top = (1 - wx) * t[y0, x0, c] + wx * t[y0, x1, c]
            bot = (1 - wx) * t[y1, x0, c] + wx * t[y1, x1, c]
            out[i, c] = (1 - wy) * top + wy * bot
    return out


@njit(cache=True, nogil=True)
def carry(
    xy: np.ndarray,
    pred: np.ndarray,
    anchors: np.ndarray,
    at: np.ndarray,
    rigid: np.ndarray,
    jaw: np.ndarray,
    follows_jaw: np.ndarray,
    found: np.ndarray,
    resid: np.ndarray,
    gain: float,
) -> tuple[np.ndarray, bool]:
    """Predictions carried by the motion that `anchors` (indices of reference and jaw markers,
    found at `at` in this frame; last at `xy`) show: the reference markers' affine motion
    carries every marker found last frame, plus `gain` times its own last step less the head's
    (`resid`); markers that follow the jaw also take the jaw markers' motion beyond the head's.
    Anchors are where they were found; other markers keep `pred`.

    Returns (n, 2) and True, or `pred` and False with fewer than 3 reference anchors or when
    they are collinear.
    """
    n = xy.shape[0]
    out = pred.copy()
    rig = np.zeros(len(anchors), dtype=np.bool_)
    for t in range(len(anchors)):
        rig[t] = rigid[anchors[t]]
    k = int(rig.sum())
    if k < 3:
        return out, False
    src = np.empty((k, 2))
    dst = np.empty((k, 2))
    u = 0
    for t in range(len(anchors)):
        if rig[t]:
            src[u] = xy[anchors[t]]
            dst[u] = at[t]
            u += 1
    a = affine_fit(src, dst)
    if np.isnan(a[0, 0]):
        return out, False
    moved = np.empty((n, 2))
    for i in range(n):
        moved[i, 0] = a[0, 0] * xy[i, 0] + a[0, 1] * xy[i, 1] + a[0, 2]
        moved[i, 1] = a[1, 0] * xy[i, 0] + a[1, 1] * xy[i, 1] + a[1, 2]
    # The jaw's own motion in this frame, and in the last, beyond the head's.
    jaw_now = np.zeros(2)
    jaw_last = np.zeros(2)
    nj = 0
    for t in range(len(anchors)):
        if not rig[t]:
            j = anchors[t]
            jaw_now += at[t] - moved[j]
            jaw_last += resid[j]
            nj += 1
    for i in range(n):
        if not found[i] or rigid[i] or jaw[i]:
            continue
        if nj and follows_jaw[i]:
            for c in range(2):
                out[i, c] = moved[i, c] + jaw_now[c] / nj + gain * (resid[i, c] - jaw_last[c] / nj)
        else:
            for c in range(2):
                out[i, c] = moved[i, c] + gain * resid[i, c]
    for t in range(len(anchors)):
        out[anchors[t]] = at[t]
    return out, True
