"""What a marker's spot looks like, and how far its measured centre is off because of it.

The rig's bent filter images every marker a second time, dimmer and blurrier, a fixed offset
below; where a pixel floor zeroed the faint pixels (``--floor``), the second image's upper skirt
still lifts the marker's lower edge above the floor while its upper edge is cut. The intensity
centroid (`detect.refine`) is then pulled toward the reflection by a few hundredths of a pixel,
and more as a spot blurs (a head turning away from the focal plane). This module fits, once per
take on the neutral frame, what tracking then fits to every spot in every frame:

1. the spot model — a blurred disc plus its reflection (gain, extra blur, size and offset
   against the marker's), censored at the floor — fitted to the reference markers, which fixes
   the reflection's shape and its offset for all (the detector's estimate of the offset is
   good to about a pixel);
2. every marker's own spot (radius, edge blur, amplitude, background), fitted as tracking fits
   it (`spotkernels.fit_markers`), which starts the per-frame fits;
3. for the centres whose per-frame fit fails, the centroid's bias: each fitted spot rendered
   without noise at a grid of sub-pixel phases, floored, measured with `refine` exactly as
   tracking does, each phase's offset kept (it holds the pull toward the nearest pixel centre,
   pixel locking, about ±0.012 px on the synthetic face); read at a centre's phase by `bias_at`.

Without a reflection the spots are fitted with none, and there is no bias.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from facecap.process.detect import as_8bit_float, frame_pixels, refine
from facecap.process.kernels import phase_bias
from facecap.process.spotkernels import censored, fit_markers, fit_spot, spot_model

log = logging.getLogger(__name__)

#: The largest centre bias believed (px).
MAX_BIAS_PX = 0.15
#: Sub-pixel phases per axis at which the bias is measured.
PHASES = 4
#: Half size of the window a spot is fitted in (px), in every frame and (widened down to the
#: reflection, `_window`) on the neutral frame: a spot (radius ~3.5 px, edge blur ~1) fills it.
FIT_HALF_PX = 5
#: A fitted spot's radius and blur stay within these shares of its neutral spot's.
SHAPE_RANGE = np.array([0.5, 2.0])
#: Gauss-Newton steps of the neutral frame's fits (from the reference markers' median spot).
NEUTRAL_FIT_STEPS = 8


@dataclass(frozen=True)
class Reflection:
    """The second image's shape against its marker's: gain (intensity share), extra edge blur
    (px of sigma) and radius ratio, at `offset_px` (dx, dy)."""

    offset_px: tuple[float, float]
    gain: float
    extra_blur_px: float
    radius_ratio: float


def bias_at(table: np.ndarray, xy: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
    """(n, 2) bias of each marker at its position `xy` (n, 2), measured with `which` (n,) of the
    table's peak fractions (default the first): `centre_bias`'s table read by periodic bilinear
    interpolation of the sub-pixel phase."""
    w = np.zeros(len(xy), np.int64) if which is None else np.asarray(which, np.int64)
    return np.asarray(phase_bias(np.ascontiguousarray(table, np.float64), w, xy))


def _render(q: np.ndarray, x: np.ndarray, y: np.ndarray, refl: Reflection) -> np.ndarray:
    """The spot model (`spotkernels.spot_model`) for parameters q (m, 6) (cx, cy, r, s, a, b) at
    pixel coordinates x, y (any shape): (m, *x.shape)."""
    full = np.column_stack(
        [q, np.tile([refl.gain, refl.extra_blur_px, refl.radius_ratio], (len(q), 1))]
    )
    fx, fy = (np.ascontiguousarray(v, np.float64).ravel() for v in (x, y))
    value, _ = spot_model(full, fx, fy, np.asarray(refl.offset_px, np.float64), 0)
    return np.asarray(value).reshape(len(q), *x.shape)


def _window(img: np.ndarray, c: np.ndarray, offset: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """Pixel coordinates and values around marker `c`, down (or up) to its reflection."""
    h, w = img.shape
    x0, y0 = int(round(c[0])), int(round(c[1]))
    lo = np.floor(np.minimum(offset, 0.0)).astype(int) - FIT_HALF_PX
    hi = np.ceil(np.maximum(offset, 0.0)).astype(int) + FIT_HALF_PX
    xs = np.arange(max(x0 + lo[0], 0), min(x0 + hi[0] + 1, w))
    ys = np.arange(max(y0 + lo[1], 0), min(y0 + hi[1] + 1, h))
    y, x = np.meshgrid(ys, xs, indexing="ij")
    return x.astype(np.float64), y.astype(np.float64), img[y, x].astype(np.float64)


def _fit(
    img: np.ndarray,
    c: np.ndarray,
    floor: float,
    refl: Reflection | None,
    offset: tuple[float, float],
) -> np.ndarray:
    """Least-squares spot parameters (cx, cy, r, s, a, b), plus the reflection's (gain, extra
    blur, radius ratio) when `refl` is None. Pixels the floor zeroed only say "below the floor"."""
    x, y, z = (v.ravel() for v in _window(img, c, offset))
    off = np.asarray(offset, np.float64)
    full = np.zeros((1, 9))  # the parameters fitted, then the reflection's shape
    if refl is not None:
        full[0, 6:] = refl.gain, refl.extra_blur_px, refl.radius_ratio

    def censored_fit(q: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
        full[0, : len(q)] = q
        value, grad = spot_model(full, x, y, off, columns)
        return censored(value[0], grad[0], z, floor)

    def residual(q: np.ndarray) -> np.ndarray:
        return np.asarray(censored_fit(q, 0)[0])

    def jacobian(q: np.ndarray) -> np.ndarray:
        return np.asarray(censored_fit(q, len(q))[1])

    q0 = [c[0], c[1], 3.0, 0.9, max(float(z.max()) - 10.0, 1.0), 10.0]
    lo = [c[0] - 2, c[1] - 2, 0.5, 0.2, 1.0, -50.0]
    hi = [c[0] + 2, c[1] + 2, 20.0, 5.0, 2000.0, 255.0]
    if refl is None:
        q0, lo, hi = [*q0, 0.3, 0.5, 1.0], [*lo, 0.0, 0.0, 0.5], [*hi, 1.0, 3.0, 2.0]
    # Levenberg-Marquardt on the exact Jacobian is quick; where it ends outside the bounds
    # (a poor start, a clipped spot), the bounded trust-region fit decides.
    full[0, : len(q0)] = q0
    q = np.asarray(fit_spot(x, y, z, floor, full[0], off, len(q0), 100))[: len(q0)]
    if np.all(np.isfinite(q)) and np.all((q > lo) & (q < hi)):
        return q
    sol = least_squares(residual, q0, jac=jacobian, bounds=(lo, hi), max_nfev=200)
    return np.asarray(sol.x)


def _fit_reflection(
    img: np.ndarray, c: np.ndarray, floor: float, offset: tuple[float, float]
) -> np.ndarray:
    """Marker `c`'s spot and its reflection's shape and place: (cx, cy, r, s, a, b, gain, extra
    blur, radius ratio, dx, dy), fitted from `_fit`'s start, `offset` the rough estimate
    (`detect.estimate_reflection_offset` is good to about a pixel, not to a hundredth)."""
    q = _fit(img, c, floor, None, offset)
    x, y, z = (v.ravel() for v in _window(img, c, offset))
    nothing = np.zeros(2)

    def parts(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        full = np.ascontiguousarray(p[:9]).reshape(1, 9)
        value, grad = spot_model(full, x, y, np.ascontiguousarray(p[9:11]), 9)
        # The reflection alone, as a spot at (cx + dx, cy + dy): its centre derivatives are
        # the offset's.
        alone = np.array(
            [[p[0] + p[9], p[1] + p[10], p[8] * p[2], p[3] + p[7], p[6] * p[4], 0.0, 0, 0, 1]]
        )
        _, g2 = spot_model(alone, x, y, nothing, 6)
        res, jac = censored(value[0], np.hstack([grad[0], g2[0][:, :2]]), z, floor)
        return np.asarray(res), np.asarray(jac)

    # From the fit at the rough offset, a few Levenberg-Marquardt steps with the offset free.
    p0 = np.concatenate([q, offset])
    sol = least_squares(
        lambda p: parts(p)[0], p0, jac=lambda p: parts(p)[1], method="lm", max_nfev=5
    )
    out = np.asarray(sol.x)
    if not np.all(np.isfinite(out)) or np.abs(out[9:] - offset).max() > 2.0:
        return np.asarray(p0)  # no better than the rough estimate
    return out


def _fit_or_none(img: np.ndarray, c: np.ndarray, floor: float, refl: Reflection) -> np.ndarray:
    """`_fit`, or an empty array where the window is cut by the image border."""
    try:
        return _fit(img, c, floor, refl, refl.offset_px)
    except ValueError:
        return np.empty(0)


def _fit_spots(
    image: np.ndarray,
    img: np.ndarray,
    xy: np.ndarray,
    floor: float,
    refl: Reflection,
    start: np.ndarray,
) -> np.ndarray:
    """Every marker's spot (n, 4) (r, s, a, b) on the neutral frame, fitted as tracking fits
    it (`spotkernels.fit_markers`, its other lights held as models) from `start` (the reference
    markers' median spot); a marker whose fit fails gets `_fit`'s (NaN where that fails too)."""
    n = len(xy)
    shape = np.tile(np.asarray(start, np.float64), (n, 1))
    pixels, w, h, scale = frame_pixels(image)
    with_reflection = refl.gain > 0
    ok = np.ones(n, dtype=bool)
    held, _ = fit_markers(
        pixels,
        w,
        h,
        np.array(xy, dtype=np.float64),
        ok,
        ok,
        shape,
        shape.copy(),
        np.asarray(refl.offset_px if with_reflection else (np.nan, np.nan), np.float64),
        np.array([refl.gain, refl.extra_blur_px, refl.radius_ratio]),
        floor,
        scale,
        FIT_HALF_PX,
        NEUTRAL_FIT_STEPS,
        NEUTRAL_FIT_STEPS,
        SHAPE_RANGE,
    )
    for i in np.flatnonzero(~held):
        q = _fit_or_none(img, xy[i], floor, refl)
        shape[i] = q[2:6] if q.size else np.nan
    return shape


def centre_bias(
    image: np.ndarray,
    xy: np.ndarray,
    offset_px: tuple[float, float] | None,
    *,
    floor: float,
    half: int,
    peak_fraction: float | tuple[float, ...],
    anchors: np.ndarray,
) -> tuple[np.ndarray, Reflection | None, np.ndarray]:
    """Each marker's centre bias as `refine` measures it, the fitted reflection, and each
    marker's fitted spot (n, 4): radius, edge blur (sigma) px, amplitude and background (8-bit
    units), NaN where it could not be fitted.

    The bias is a table (n, f, PHASES, PHASES, 2) px, for each of f peak fractions: entry
    [i, w, jy, jx] is marker i's bias, measured with peak fraction w, when its true position's
    sub-pixel part is (jx, jy) / PHASES; `bias_at` reads it at any position.

    image: the neutral frame; xy (n, 2) its marker centres; offset_px the rig's reflection offset
    (None: no reflection, no bias); floor the session's pixel floor (8-bit units, 0 for none);
    half, peak_fraction: `refine`'s (peak fractions: one or several); anchors (k,) indices of
    well-separated markers whose spots fix the reflection's shape (the median of their fits).
    """
    n = len(xy)
    fractions = np.atleast_1d(np.asarray(peak_fraction, np.float64))
    table = np.zeros((n, len(fractions), PHASES, PHASES, 2))
    img = as_8bit_float(image)
    if offset_px is None or len(anchors) == 0:
        # No reflection to pull the centroids: no bias, but the spots still start the fits.
        none = Reflection((0.0, 0.0), 0.0, 0.0, 1.0)
        fitted = [q for q in (_fit_or_none(img, xy[i], floor, none) for i in anchors) if q.size]
        start = np.median(fitted, axis=0)[2:6] if fitted else np.array([3.0, 0.9, 150.0, 0.0])
        return table, None, _fit_spots(image, img, xy, floor, none, start)
    offset = (float(offset_px[0]), float(offset_px[1]))
    try:
        shapes = np.array([_fit_reflection(img, xy[i], floor, offset) for i in anchors])
    except ValueError as e:  # a window cut by the image border
        log.info("no centre-bias model: %s", e)
        return table, None, np.full((n, 4), np.nan)
    gain, blur, ratio, dx, dy = np.median(shapes[:, 6:], axis=0)
    offset = (float(dx), float(dy))
    refl = Reflection(offset, float(gain), float(blur), float(ratio))
    spots = _fit_spots(image, img, xy, floor, refl, np.median(shapes[:, 2:6], axis=0))
    # Each marker's own spot, rendered at PHASES × PHASES sub-pixel phases and measured like a
    # frame: the centroid's pull toward the pixel centre (pixel locking) depends on the phase.
    # Only refine's window is rendered (its reflection's skirt reaches in through the model),
    # with a pixel to spare: the spot's whole pixel sits at (half + 1, half + 1).
    side = 2 * half + 3
    grid_y, grid_x = np.mgrid[0:side, 0:side].astype(np.float64)
    step = np.arange(PHASES) / PHASES
    fy, fx = (a.ravel() for a in np.meshgrid(step, step, indexing="ij"))
    at = half + 1.0 + np.stack([fx, fy], axis=1)
    frames, owner = [], []
    for i in np.flatnonzero(np.isfinite(spots).all(axis=1)):
        r, s, a, b = spots[i]
        # Peak 1 and no background at each phase, then scaled: (phases, h, w).
        phased = np.column_stack([at, np.tile([r, s, 1.0, 0.0], (len(at), 1))])
        shape = _render(phased, grid_x, grid_y, refl)
        spot = np.minimum(b + a * shape, 255.0)  # a saturated spot's flat top, as the frame's
        frames.append(np.where(spot > floor, spot, 0.0).astype(np.float32))
        owner.append(i)
    if not frames:
        return table, refl, spots
    stack = np.concatenate(frames)
    truth_xy = np.tile(at, (len(stack) // len(at), 1))
    others = np.full((len(truth_xy), 3, 2), np.nan)
    others[:, 0] = truth_xy + np.asarray(offset)
    for w, fraction in enumerate(fractions):
        est, _, _ = refine(
            stack,
            truth_xy,
            half=half,
            peak_fraction=fraction,
            others=others,
            iterations=1,
            frame=np.arange(len(stack)),
        )
        table[owner, w] = (est - truth_xy).reshape(len(owner), PHASES, PHASES, 2)
    return np.clip(table, -MAX_BIAS_PX, MAX_BIAS_PX), refl, spots
