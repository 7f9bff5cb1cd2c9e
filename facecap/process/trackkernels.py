"""Compiled steps of `track.Tracker` (numba): the anchors' motion, a frame's measurement of
every marker, which measured spots are plausible, and the state after a frame, each in one
call.

A tracked frame is some forty small operations on 23 markers; as NumPy calls each costs more
in Python than in arithmetic. Here they run as four compiled functions taking the tracker's
state as named structures (`MeasureParams`, fixed for a tracker; `Markers`, its per-marker
arrays, whose spot shapes the fits update in place). The steps and their meaning are
`Tracker`'s (documented there); this module only computes them, in the same order and with the
same floating-point operations. Cached beside this file, like `kernels` and `spotkernels`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from facecap.process.kernels import (
    carry,
    conflicts,
    nearest_lights,
    phase_bias,
    refine_spots,
    share_out,
)
from facecap.process.spotkernels import deblend, fit_markers, follow_blur, isolated_spots

#: How a centre was measured (`track`): a centroid with the peak fraction of spots among
#: others, one with the isolated peak fraction, a fitted spot model, a fit that failed.
CENTROID, ISOLATED_CENTROID, FITTED, FIT_FAILED = 0, 1, 2, 3


class MeasureParams(NamedTuple):
    """What a tracker's measurement takes that stays the same from frame to frame.

    Intensities in 8-bit units, distances in px; see `track.TrackParams`, `detect.DetectParams`
    and the constants of `track` for each one's meaning.
    """

    threshold: float  # the detector's
    dim_share: float
    dim_margin: float
    dim_clear_lo: float
    dim_clear_hi: float
    reach_share: float
    min_reach_px: float
    max_reach_px: float
    iterations: int
    min_pixels: int
    window_half_px: int
    peak_fraction: float
    isolated_peak_fraction: float
    reflection_peak_margin: float
    reflection_peak_slack: float
    fit_half_px: int
    fit_steps: int
    overlapped_fit_steps: int
    shape_range: np.ndarray  # (2,) lo, hi share of the neutral spot's radius and blur
    reflection: np.ndarray  # (2,) the second reflection's offset (dx, dy); NaN: none
    reflection_shape: np.ndarray  # (3,) its gain, extra blur, radius ratio (gain 0: unknown)
    pixel_floor: float
    with_spots: bool  # each marker's spot model is known (`spots`, `shape` hold it)
    bias_tables: int  # peak fractions the centre bias was measured for (2: isolated too)
    reflection_ratio: float
    min_peak: float
    min_peak_share: float
    merged_area_share: float


class Markers(NamedTuple):
    """A tracker's per-marker state as of the last frame tracked, (n,), (n, 2) or (n, 4) each
    (`Tracker`'s attributes of the same names).

    `shape` (each spot as last fitted: radius, blur, amplitude, background) is updated in place
    by the spot fits; without spots (`MeasureParams.with_spots` False) it and `spots` are NaN.
    """

    found: np.ndarray  # bool, found in the last frame
    xy: np.ndarray  # where each was (px; predicted where lost)
    resid_xy: np.ndarray  # its last step less the head's motion
    rigid: np.ndarray  # bool, a reference marker
    jaw: np.ndarray  # bool, on the jaw
    follows_jaw: np.ndarray  # bool, rides on the jaw (the lower lip)
    diameter: np.ndarray  # neutral spot diameters (px)
    area: np.ndarray  # each spot's recent share-out area (px)
    neutral_area: np.ndarray
    merge_d2: np.ndarray  # (n, n) two markers closer than this (squared px) are on one spot
    peak: np.ndarray  # peak above background when last found
    neutral_peak: np.ndarray
    shape: np.ndarray
    spots: np.ndarray  # the neutral spots (r, s, a, b)
    fittable: np.ndarray  # bool, a spot model is known
    lost_for: np.ndarray  # int, frame periods since last found
    growth: np.ndarray  # each spot's image scale against the neutral frame's (NaN: unknown)


@njit(cache=True, nogil=True)
def _nan_min(a: float, b: float) -> float:
    """min as NumPy's reductions take it: NaN wins."""
    if np.isnan(a) or np.isnan(b):
        return np.nan
    return b if b < a else a


@njit(cache=True, nogil=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one value (NaN stays NaN)."""
    return np.minimum(np.maximum(x, lo), hi)


@njit(cache=True, nogil=True)
def _fit(
    pixels: np.ndarray,
    width: int,
    height: int,
    scale: float,
    xy: np.ndarray,
    ok: np.ndarray,
    which: np.ndarray,
    m: Markers,
    p: MeasureParams,
) -> np.ndarray:
    """`Tracker._fit`: the spot model fitted to the markers `which` with a known spot; the
    spots that held their blur take the others' defocus for the next frame (`follow_blur`)."""
    n = xy.shape[0]
    todo = which & m.fittable
    if not p.with_spots or not todo.any():
        return np.zeros(n, dtype=np.bool_)
    held, fixed = fit_markers(
        pixels, width, height, xy, ok, todo, m.shape, m.spots, p.reflection,
        p.reflection_shape, p.pixel_floor, scale, p.fit_half_px, p.fit_steps,
        p.overlapped_fit_steps, p.shape_range,
    )  # fmt: skip
    follow_blur(m.shape, m.spots, held & ~fixed, fixed, m.growth, p.shape_range)
    return held


@njit(cache=True, nogil=True)
def measure_markers(
    image: np.ndarray, unit: float, pred: np.ndarray, skin: float, m: Markers, p: MeasureParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """`Tracker._measure` of one frame: the bright pixels around `pred` (n, 2) shared out
    among the markers, each centre refined, deblended and its spot model fitted.

    image : (h, w) C-contiguous frame; unit : 8-bit unit in its values (257 for uint16);
    skin : the face's usual level so far (image units, inf: none yet).

    Returns centres (n, 2), share-out pixel counts (n,), peaks (n,), how each centre was
    measured (n,) int64, and the share-out's median level (for `skin`).
    """
    n = pred.shape[0]
    height, width = image.shape
    pixels = image.reshape(height * width)
    scale = 1.0 / unit
    thr = p.threshold * unit
    rank = np.empty(n, dtype=np.int64)
    threshold = np.full(n, thr)
    for i in range(n):
        rank[i] = 0 if m.found[i] else 1
    # A dimmed marker's own lower threshold (`track.DIM_SHARE`, `DIM_MARGIN`, `DIM_CLEAR`).
    floor_skin = skin / unit if np.isfinite(skin) else p.threshold
    low = min(max(p.pixel_floor, floor_skin) + p.dim_margin, p.threshold)
    lower = np.empty(n)
    dimmed = False
    for i in range(n):
        lower[i] = _clip(p.dim_share * m.peak[i], low, p.threshold) * unit
        dimmed |= lower[i] < threshold[i]
    if dimmed:
        span = p.dim_clear_hi - p.dim_clear_lo
        for a in range(n):
            gap = np.inf
            for b in range(n):
                if b != a:
                    gap = _nan_min(gap, np.hypot(pred[a, 0] - pred[b, 0], pred[a, 1] - pred[b, 1]))
            size = m.diameter[a]
            if p.with_spots and np.isfinite(m.shape[a, 0]):
                size = 2.0 * m.shape[a, 0]
            room = _clip((gap / size - p.dim_clear_lo) / span, 0.0, 1.0)
            threshold[a] = threshold[a] - room * (threshold[a] - lower[a])
    # The brightest each marker's second reflection may be (`track.REFLECTION_PEAK_MARGIN`).
    gain = p.reflection_shape[0]
    margin = p.reflection_peak_margin * gain
    reflection_peak = np.zeros(n)
    for i in range(n):
        amplitude = m.shape[i, 2] if p.with_spots else m.neutral_peak[i]
        if gain > 0:
            value = margin * (amplitude if np.isfinite(amplitude) else 0.0)
            reflection_peak[i] = (value + p.reflection_peak_slack) * unit
    centres, count, level = share_out(
        image, threshold, pred, p.reach_share, p.min_reach_px, p.max_reach_px, rank,
        p.iterations, skin, p.reflection, reflection_peak,
    )  # fmt: skip
    found = np.empty(n, dtype=np.bool_)
    for i in range(n):
        found[i] = 4 * count[i] >= p.min_pixels
    lights, src = nearest_lights(centres, found, p.reflection, 3)
    alone = isolated_spots(lights, src, centres, 2.0 * p.window_half_px + 2.0)
    isolated = np.empty(n, dtype=np.bool_)
    fraction = np.empty(n)
    for i in range(n):
        isolated[i] = alone[i] and p.bias_tables >= 2
        fraction[i] = p.isolated_peak_fraction if isolated[i] else p.peak_fraction
    xy, peak, _ = refine_spots(
        pixels, width, height, np.zeros(n, dtype=np.int64), centres, p.window_half_px,
        fraction, scale, lights, np.empty((n, 0, 3)), 1,
    )  # fmt: skip
    wandered = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if np.hypot(xy[i, 0] - centres[i, 0], xy[i, 1] - centres[i, 1]) > 2.0:
            wandered[i] = True
            xy[i, 0], xy[i, 1] = centres[i, 0], centres[i, 1]
    if p.with_spots:
        deblended = deblend(
            pixels, width, height, xy, peak, found & ~wandered, m.spots, m.neutral_peak,
            p.reflection, p.reflection_shape, p.window_half_px, p.peak_fraction, scale, 2,
        )  # fmt: skip
    else:
        deblended = np.zeros(n, dtype=np.bool_)
    fitted = _fit(pixels, width, height, scale, xy, found, found, m, p)
    again = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        far = np.hypot(xy[i, 0] - centres[i, 0], xy[i, 1] - centres[i, 1]) > 1.0
        again[i] = found[i] and not fitted[i] and far
    if again.any():
        start = xy.copy()
        for i in range(n):
            if again[i]:
                start[i, 0], start[i, 1] = centres[i, 0], centres[i, 1]
        refitted = _fit(pixels, width, height, scale, start, found, again, m, p)
        for i in range(n):
            if refitted[i]:
                xy[i, 0], xy[i, 1] = start[i, 0], start[i, 1]
                fitted[i] = True
    how = np.empty(n, dtype=np.int64)
    for i in range(n):
        how[i] = ISOLATED_CENTROID if isolated[i] and not deblended[i] else CENTROID
        if found[i] and m.fittable[i] and not fitted[i] and not alone[i]:
            how[i] = FIT_FAILED
        if fitted[i]:
            how[i] = FITTED
    return xy, count, peak, how, level


@njit(cache=True, nogil=True)
def anchor_motion(
    image: np.ndarray, unit: float, pred: np.ndarray, anchors: np.ndarray, gain: float,
    m: Markers, p: MeasureParams,
) -> tuple[np.ndarray, bool, bool]:  # fmt: skip
    """The first look of `Tracker.step`: the `anchors` (indices of the reference and jaw
    markers found last frame) refined where predicted (`pred` (n, 2)), each held where bright
    like its marker and near its prediction, and the predictions carried by the motion the
    held ones show (`kernels.carry`, `gain` times the markers' own residual steps).

    Returns the carried predictions (n, 2), whether they could be carried (3 reference
    anchors held, not collinear) and whether every anchor was held.
    """
    height, width = image.shape
    pixels = image.reshape(height * width)
    k = anchors.shape[0]
    guesses = np.empty((k, 2))
    for t in range(k):
        guesses[t, 0], guesses[t, 1] = pred[anchors[t], 0], pred[anchors[t], 1]
    q, top, _ = refine_spots(
        pixels, width, height, np.zeros(k, dtype=np.int64), guesses, p.window_half_px,
        np.full(k, p.peak_fraction), 1.0 / unit, np.empty((k, 0, 2)), np.empty((k, 0, 3)), 2,
    )  # fmt: skip
    held = np.empty(k, dtype=np.bool_)
    near = 0.5 * p.window_half_px
    for t in range(k):
        bright = top[t] >= p.reflection_ratio * m.neutral_peak[anchors[t]]
        step = np.hypot(q[t, 0] - guesses[t, 0], q[t, 1] - guesses[t, 1])
        held[t] = bright and step < near
    which = np.flatnonzero(held)
    at = np.empty((which.shape[0], 2))
    for u in range(which.shape[0]):
        at[u, 0], at[u, 1] = q[which[u], 0], q[which[u], 1]
    out, ok = carry(
        m.xy, pred, anchors[which], at, m.rigid, m.jaw, m.follows_jaw, m.found, m.resid_xy, gain
    )
    return out, ok, bool(held.all())


@njit(cache=True, nogil=True)
def plausible(
    count: np.ndarray, peak: np.ndarray, growth: float, m: Markers, p: MeasureParams
) -> np.ndarray:
    """`Tracker._plausible`: (n,) each share-out (`count` coarse pixels, `peak`) a spot of its
    own (enough pixels, bright like the marker, and, where `growth` is finite, not more than
    `merged_area_share` × `growth` times its recent area)."""
    n = count.shape[0]
    ok = np.empty(n, dtype=np.bool_)
    bound = p.merged_area_share * growth
    for i in range(n):
        area = 4 * count[i]
        ok[i] = (area >= p.min_pixels) and (peak[i] >= p.min_peak_share * m.neutral_peak[i])
        ok[i] = ok[i] and peak[i] >= p.min_peak
        if np.isfinite(growth):
            recent = m.area[i] if m.found[i] else max(m.area[i], m.neutral_area[i])
            ok[i] = ok[i] and area <= bound * recent
    return ok


@njit(cache=True, nogil=True)
def settle(
    xy: np.ndarray, count: np.ndarray, peak: np.ndarray, m: Markers, p: MeasureParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """After a frame's measurement (`measure_markers`): which markers are plausibly found
    (`plausible`, against the spots' median growth since the neutral frame where 3 or more
    have enough pixels), and their conflicts (`kernels.conflicts`: pairs on one spot, and spots
    on a brighter one's second reflection).

    Returns whether each share had enough pixels (n,), the plausible ones (n,), the pairs
    (k, 2) and the spots on a reflection (n,).
    """
    n = count.shape[0]
    enough = np.empty(n, dtype=np.bool_)
    for i in range(n):
        enough[i] = 4 * count[i] >= p.min_pixels
    growth = np.inf
    which = np.flatnonzero(enough)
    if which.shape[0] >= 3:
        grown = np.empty(which.shape[0])
        for u in range(which.shape[0]):
            grown[u] = 4 * count[which[u]] / m.area[which[u]]
        middle = np.sort(grown)[which.shape[0] // 2]
        growth = 1.0 if 1.0 > middle else middle
    found = plausible(count, peak, growth, m, p)
    pairs, on_reflection = conflicts(xy, found, peak, m.merge_d2, p.reflection, p.reflection_ratio)
    return enough, found, pairs, on_reflection


class Advanced(NamedTuple):
    """The tracker's state after a frame (`advance`), and what it reports."""

    step_xy: np.ndarray  # (n, 2) each marker's step per frame period (0 unless seen twice)
    resid_xy: np.ndarray  # (n, 2) ... less the head's motion
    xy: np.ndarray  # (n, 2) where each is now: found, else predicted (or the rule's hint)
    known: np.ndarray  # (n,) bool, lost but placed by the rule's hint
    lost_for: np.ndarray  # (n,) frame periods since last found
    reported_xy: np.ndarray  # (n, 2) centres less their bias, NaN where not reported
    reported: np.ndarray  # (n,) bool


@njit(cache=True, nogil=True)
def advance(
    xy: np.ndarray, found: np.ndarray, how: np.ndarray, pred: np.ndarray, hint: np.ndarray,
    moved: np.ndarray, frames: int, peak: np.ndarray, count: np.ndarray, enough: np.ndarray,
    area_update: float, bias: np.ndarray, m: Markers,
) -> Advanced:  # fmt: skip
    """The end of `Tracker.step`: a frame's points `xy` (n, 2), `found` and measurement kinds
    `how` (n,) made the tracker's state, `frames` frame periods after the last (`m`).

    A step is measured only between two sightings, and less the head's motion where the
    reference markers' affine motion moved the last points to `moved` (n, 2; empty: not
    measured, the step is the residual); a marker not found stays at its prediction `pred`
    or the rule's `hint` (NaN: none). Each found marker's peak is kept, and the recent area
    (`area_update` of the way to `count` × 4, where there were `enough` pixels) of each found
    or FITTED one, in place in `m`. Reported: found and not a failed fit, less the centre bias
    at its sub-pixel phase (`kernels.phase_bias` of `bias` (n, f, k, k, 2); none for a fitted
    centre).
    """
    n = xy.shape[0]
    step = np.zeros((n, 2))
    resid = np.zeros((n, 2))
    now = np.empty((n, 2))
    known = np.zeros(n, dtype=np.bool_)
    lost_for = np.empty(n, dtype=np.int64)
    out = np.full((n, 2), np.nan)
    reported = np.zeros(n, dtype=np.bool_)
    with_moved = moved.shape[0] == n
    for i in range(n):
        both = found[i] and m.found[i]
        for c in range(2):
            step[i, c] = (xy[i, c] - m.xy[i, c] if both else 0.0) / frames
            if with_moved:
                resid[i, c] = (xy[i, c] - moved[i, c] if both else 0.0) / frames
            else:
                resid[i, c] = step[i, c]
            now[i, c] = xy[i, c] if found[i] else pred[i, c]
        if not found[i] and not np.isnan(hint[i, 0]):
            known[i] = True
            now[i, 0], now[i, 1] = hint[i, 0], hint[i, 1]
        lost_for[i] = 0 if found[i] else m.lost_for[i] + frames
        if found[i]:
            m.peak[i] = peak[i]
        # A spot its model fitted is one spot: its area is kept even where it was judged too
        # large (a small spot's share on the coarse grid jumps with its sub-pixel phase, and a
        # spot that never matched its recent area would stay lost).
        if enough[i] and (found[i] or how[i] == FITTED):
            m.area[i] += area_update * (4 * count[i] - m.area[i])
    off = phase_bias(bias, np.minimum(how, ISOLATED_CENTROID), xy)  # by the peak fraction
    for i in range(n):
        if how[i] == FITTED:
            off[i, 0] = off[i, 1] = 0.0
        reported[i] = found[i] and how[i] != FIT_FAILED
        if reported[i]:
            out[i, 0], out[i, 1] = xy[i, 0] - off[i, 0], xy[i, 1] - off[i, 1]
    return Advanced(step, resid, now, known, lost_for, out, reported)


class Observed(NamedTuple):
    """A frame's observation (`observe`): where the markers were looked for and what was found."""

    pred: np.ndarray  # (n, 2) the predictions measured from (carried by the anchors' motion)
    xy: np.ndarray  # (n, 2) measured centres
    counts: np.ndarray  # (n,) share-out pixel counts (coarse grid)
    peak: np.ndarray  # (n,) peaks above background
    how: np.ndarray  # (n,) int64 how each centre was measured
    enough: np.ndarray  # (n,) bool, the share had enough pixels
    found: np.ndarray  # (n,) bool, plausibly a spot of its own (`settle`)
    pairs: np.ndarray  # (k, 2) found markers on one spot
    on_reflection: np.ndarray  # (n,) bool, on a brighter marker's second reflection
    skin: float  # the face's usual level, updated by every measurement


@njit(cache=True, nogil=True)
def _lower(skin: float, level: float) -> float:
    """``min(skin, level)`` as Python takes it."""
    return level if level < skin else skin


@njit(cache=True, nogil=True)
def observe(
    image: np.ndarray, unit: float, pred: np.ndarray, anchors: np.ndarray, gain: float,
    skin: float, m: Markers, p: MeasureParams,
) -> Observed:  # fmt: skip
    """`Tracker.step` up to the identity check, in one call: the anchors' first look
    (`anchor_motion`); where every anchor held and carried the predictions, one measurement
    (`measure_markers`) from there; else one from the markers' own motion, and another from
    the motion the anchors found there show if that moves a prediction by more than a pixel;
    then `settle`. `skin` is lowered by each measurement's level, as `Tracker._measure` does.
    """
    carried, carries, held = anchor_motion(image, unit, pred, anchors, gain, m, p)
    if carries and held:
        pred = carried
        xy, count, peak, how, level = measure_markers(image, unit, pred, skin, m, p)
        skin = _lower(skin, level)
    else:
        xy, count, peak, how, level = measure_markers(image, unit, pred, skin, m, p)
        skin = _lower(skin, level)
        n = xy.shape[0]
        seen = np.empty(n, dtype=np.bool_)
        for i in range(n):
            seen[i] = (m.rigid[i] or m.jaw[i]) and m.found[i] and 4 * count[i] >= p.min_pixels
        which = np.flatnonzero(seen)
        at = np.empty((which.shape[0], 2))
        for u in range(which.shape[0]):
            at[u, 0], at[u, 1] = xy[which[u], 0], xy[which[u], 1]
        again, ok = carry(
            m.xy, pred, which, at, m.rigid, m.jaw, m.follows_jaw, m.found, m.resid_xy, gain
        )
        if ok:
            # np.abs(again - pred).max() > 1: a NaN makes the maximum NaN, and no move.
            moves = False
            undefined = False
            for i in range(n):
                for c in range(2):
                    d = abs(again[i, c] - pred[i, c])
                    undefined |= np.isnan(d)
                    moves |= d > 1.0
            if moves and not undefined:
                pred = again
                xy, count, peak, how, level = measure_markers(image, unit, pred, skin, m, p)
                skin = _lower(skin, level)
    enough, found, pairs, on_reflection = settle(xy, count, peak, m, p)
    return Observed(pred, xy, count, peak, how, enough, found, pairs, on_reflection, skin)
