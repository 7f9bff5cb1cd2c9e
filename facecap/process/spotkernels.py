"""Compiled spot-model fits (numba): the blurred disc and its second reflection, rendered with
their derivatives, censored at the pixel floor, and fitted by Gauss-Newton steps to one spot
(`fit_spot`), to a neutral frame's spots (`fit_spots`) or to every marker of a tracked frame with
its neighbours held as their models (`fit_markers`, `deblend`). The model itself is described
in `spotmodel`; like `kernels`, these are cached beside this file and assume valid, contiguous
input.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from facecap.process.kernels import SQRT2, SQRT_PI, light_models, nearest_lights, refine_spots

#: ½ erfc(u) and its derivative, tabulated for `spot_model` and `fit_spots` (a libm erfc and exp
#: per pixel and light would be most of a frame's fit): u in [-DISC_U, DISC_U], DISC_STEPS per unit.
DISC_U, DISC_STEPS = 6.0, 512
#: A pixel at or above this (8-bit units) is at full scale: IR-lit markers' centres saturate, and
#: such a pixel only says "at least this bright".
FULL_SCALE = 254.5
#: A fit holds only with at least this share of its neutral spot's amplitude: one fitted as
#: hardly brighter than its background (skin under a hand, a spot gone) has no centre.
MIN_AMPLITUDE_SHARE = 0.1
#: Fewer spots fitted with their blur free than this do not move the others' (`follow_blur`).
MIN_FREE_BLURS = 3
#: The share of the way to the others' blur a held blur goes each frame (`follow_blur`).
BLUR_FOLLOW_SHARE = 0.2
#: The least RMS change of image scale (share) of the free spots from which their blur per
#: scale change is measured (`follow_blur`); below it, the held blurs are left.
MIN_GROWTH_SPREAD = 0.03
_U = np.arange(-DISC_U * DISC_STEPS, DISC_U * DISC_STEPS + 1) / DISC_STEPS
DISC_TABLE = np.ascontiguousarray(
    np.stack([0.5 * np.array([math.erfc(u) for u in _U]), -np.exp(-(_U**2)) / SQRT_PI], axis=1)
)


@njit(cache=True, nogil=True, inline="always")
def _disc(u: float) -> tuple[float, float]:
    """½ erfc(u) and its derivative, from `DISC_TABLE` (linear interpolation)."""
    table = DISC_TABLE
    t = (u + DISC_U) * DISC_STEPS
    if t <= 0.0:
        return 1.0, 0.0
    last = table.shape[0] - 1
    if t >= last:
        return 0.0, 0.0
    j = int(t)
    w = t - j
    return (
        table[j, 0] + w * (table[j + 1, 0] - table[j, 0]),
        table[j, 1] + w * (table[j + 1, 1] - table[j, 1]),
    )


@njit(cache=True, nogil=True)
def spot_model(
    q: np.ndarray, x: np.ndarray, y: np.ndarray, offset: np.ndarray, columns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Spots and their second reflections at pixels (x, y) (p,): b + a·disc(cx, cy, r, s) +
    gain·a·disc(cx + dx, cy + dy, ratio·r, s + extra), a disc being ½ erfc((ρ − r) / (√2 s));
    each row of q (m, 9) is (cx, cy, r, s, a, b, gain, extra, ratio); offset = (dx, dy).

    Returns the values (m, p) and the derivatives (m, p, columns) by the first `columns` (0, 6
    or 9) parameters.
    """
    m, p = q.shape[0], x.shape[0]
    value = np.empty((m, p))
    grad = np.zeros((m, p, columns))
    for j in range(m):
        cx, cy, r, s, a, b = q[j, 0], q[j, 1], q[j, 2], q[j, 3], q[j, 4], q[j, 5]
        gain, extra, ratio = q[j, 6], q[j, 7], q[j, 8]
        value[j] = b
        for second in range(2):
            ox = offset[0] if second else 0.0
            oy = offset[1] if second else 0.0
            rr = r * ratio if second else r
            ss = s + extra if second else s
            w = gain if second else 1.0
            dr = ratio if second else 1.0
            du_dd = 1.0 / (SQRT2 * ss)
            for i in range(p):
                ux, uy = x[i] - cx - ox, y[i] - cy - oy
                dist = max(math.hypot(ux, uy), 1e-9)
                u = (dist - rr) * du_dd
                disc, ddisc = _disc(u)
                value[j, i] += a * w * disc
                if columns == 0:
                    continue
                slope = ddisc * (a * w)  # d(a·w·disc)/du
                grad[j, i, 0] += slope * du_dd * (-ux / dist)
                grad[j, i, 1] += slope * du_dd * (-uy / dist)
                grad[j, i, 2] += slope * (-dr * du_dd)
                grad[j, i, 3] += slope * (-u / ss)
                grad[j, i, 4] += w * disc
                grad[j, i, 5] = 1.0
                if columns > 6 and second:
                    grad[j, i, 6] = a * disc
                    grad[j, i, 7] = slope * (-u / ss)
                    grad[j, i, 8] = slope * (-r * du_dd)
    return value, grad


@njit(cache=True, nogil=True, inline="always")
def _censored_pixel(value: float, z: float, floor: float) -> tuple[float, bool]:
    """One pixel's residual against a model's `value`, and whether it tells anything: a pixel
    at or below `floor` only says "not above the floor" (the model's excess over it, if any), a
    saturated one (`FULL_SCALE`) "at least this bright" (the model's shortfall, if any)."""
    if z >= FULL_SCALE:
        return min(value - z, 0.0), value < z
    if z > floor:
        return value - z, True
    return max(value - floor, 0.0), value > floor


@njit(cache=True, nogil=True)
def censored(
    value: np.ndarray, grad: np.ndarray, z: np.ndarray, floor: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (p,) and Jacobian (p, k) of a model's `value` (p,) and derivatives `grad`
    (p, k) against pixels z (p,) cut by a pixel floor and by full scale (`_censored_pixel`)."""
    p = value.shape[0]
    r = np.empty(p)
    jac = grad.copy()
    for i in range(p):
        r[i], informative = _censored_pixel(value[i], z[i], floor)
        if not informative:
            jac[i, :] = 0.0
    return r, jac


@njit(cache=True, nogil=True)
def fit_spot(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    floor: float,
    q0: np.ndarray,
    offset: np.ndarray,
    fitted: int,
    max_iterations: int,
) -> np.ndarray:
    """Least-squares fit of `spot_model`'s first `fitted` parameters (6: the reflection's
    shape, q0[6:], held; 9: fitted too) to pixels z at (x, y) (p,), by Levenberg-Marquardt on
    the exact Jacobian, on the residuals `censored` by the pixel floor.

    Returns the parameters (9,).
    """
    q = q0.copy().reshape(1, 9)
    value, grad = spot_model(q, x, y, offset, fitted)
    r, jac = censored(value[0], grad[0], z, floor)
    cost = (r * r).sum()
    lam = 1e-3
    for _ in range(max_iterations):
        a = jac.T @ jac
        g = jac.T @ r
        step_done = False
        while lam < 1e10:
            m = a.copy()
            for k in range(fitted):
                m[k, k] += lam * max(a[k, k], 1e-12)
            delta = np.linalg.solve(m, -g)
            trial = q.copy()
            trial[0, :fitted] += delta
            value_t, grad_t = spot_model(trial, x, y, offset, fitted)
            r_t, jac_t = censored(value_t[0], grad_t[0], z, floor)
            cost_t = (r_t * r_t).sum()
            if cost_t < cost:
                converged = cost - cost_t <= 1e-12 * cost or np.abs(delta).max() < 1e-9
                q, r, jac, cost = trial, r_t, jac_t, cost_t
                lam = max(lam / 3.0, 1e-12)
                step_done = True
                if converged:
                    return q[0]
                break
            lam *= 4.0
        if not step_done:
            break
    return q[0]


@njit(cache=True, nogil=True)
def _solve6(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> bool:
    """Solve the 6×6 system a·x = b into `out` (Gaussian elimination with partial pivoting;
    a and b are overwritten); False when singular."""
    n = 6
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if abs(a[p, c]) < 1e-12:
            return False
        if p != c:
            for k in range(n):
                a[c, k], a[p, k] = a[p, k], a[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            for k in range(c, n):
                a[r, k] -= f * a[c, k]
            b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        s = b[c]
        for k in range(c + 1, n):
            s -= a[c, k] * out[k]
        out[c] = s / a[c, c]
    return True


@njit(cache=True, nogil=True, fastmath=True)
def fit_spots(
    pixels: np.ndarray,
    width: int,
    height: int,
    xy: np.ndarray,
    shape: np.ndarray,
    todo: np.ndarray,
    reflection: np.ndarray,
    offset: np.ndarray,
    floor: float,
    scale: float,
    half: int,
    lights: np.ndarray,
    models: np.ndarray,
    steps: np.ndarray,
    free_shape: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each marker's spot model fitted to its (2·half + 1)² window by `steps` (n,) Gauss-Newton
    steps.

    The model (`spot_model`'s): b + a·disc(cx, cy, r, s) plus the marker's second reflection,
    gain·a·disc(cx + dx, cy + dy, ratio·r, s + extra), plus the other lights that reach the
    window (held fixed: `lights` (n, k, 2) positions, `models` (n, k, 3) radius, edge blur,
    amplitude; amplitude 0 for none); residuals censored at the pixel `floor` and at full
    scale as `censored` does. Markers with `todo` (n,) False are left as they are; where
    `free_shape` (n,) is False only the centre and amplitude are fitted, the radius, blur and
    background held; a saturated spot's blur is held too.

    xy (n, 2) and shape (n, 4) (r, s, a, b) are the start (the centroid and the marker's last
    fitted shape); reflection = (gain, extra blur, radius ratio) at `offset` (dx, dy), gain 0
    for a rig without; pixels: the flat frame, times `scale` in 8-bit units.

    Returns the fitted centres (n, 2) and shapes (n, 4), which fits held (n,): every step
    solvable, the shape in bounds and the centre within 2 px of its start (as far as a
    centroid cut off at a neighbour that is not there any more can be off), and which held
    their blur for being saturated (n,): in the last step, with their shape free.
    """
    n, k = xy.shape[0], lights.shape[1]
    out_xy = xy.copy()
    out_shape = shape.copy()
    ok = np.zeros(n, dtype=np.bool_)
    fixed_blur = np.zeros(n, dtype=np.bool_)
    jtj = np.empty((6, 6))
    jtr = np.empty(6)
    g = np.empty(6)
    step = np.empty(6)
    gain, extra, ratio = reflection[0], reflection[1], reflection[2]
    for i in range(n):
        if not todo[i]:
            continue
        cx, cy = xy[i, 0], xy[i, 1]
        r, s, a, b = shape[i, 0], shape[i, 1], shape[i, 2], shape[i, 3]
        x0 = min(max(int(np.rint(cx)), half), width - half - 1)
        y0 = min(max(int(np.rint(cy)), half), height - half - 1)
        held = True
        saturated = False
        for _ in range(steps[i]):
            jtj[:, :] = 0.0
            jtr[:] = 0.0
            saturated = False
            inv0 = 1.0 / (SQRT2 * s)
            s1 = s + extra
            inv1 = 1.0 / (SQRT2 * s1)
            r1 = ratio * r
            for yy in range(y0 - half, y0 + half + 1):
                row = yy * width
                for xx in range(x0 - half, x0 + half + 1):
                    z = pixels[row + xx] * scale
                    # The fixed lights first: only the model's value depends on them.
                    value = b
                    for t in range(k):
                        amp = models[i, t, 2]
                        if amp > 0.0:
                            ex, ey = xx - lights[i, t, 0], yy - lights[i, t, 1]
                            d = math.sqrt(ex * ex + ey * ey)
                            v, _ = _disc((d - models[i, t, 0]) / (SQRT2 * models[i, t, 1]))
                            value += amp * v
                    ux, uy = xx - cx, yy - cy
                    d0 = max(math.sqrt(ux * ux + uy * uy), 1e-9)
                    u0 = (d0 - r) * inv0
                    v0, dv0 = _disc(u0)
                    vx, vy = ux - offset[0], uy - offset[1]
                    d1 = max(math.sqrt(vx * vx + vy * vy), 1e-9)
                    u1 = (d1 - r1) * inv1
                    v1, dv1 = _disc(u1)
                    if gain <= 0.0:
                        v1 = dv1 = 0.0
                    value += a * (v0 + gain * v1)
                    saturated |= z >= FULL_SCALE
                    res, informative = _censored_pixel(value, z, floor)
                    if not informative:
                        continue
                    # d(value)/d(cx, cy, r, s, a, b)
                    p0, p1 = a * dv0 * inv0, a * gain * dv1 * inv1
                    g[0] = -(p0 * ux / d0 + p1 * vx / d1)
                    g[1] = -(p0 * uy / d0 + p1 * vy / d1)
                    g[2] = -(p0 + p1 * ratio)
                    g[3] = -(a * dv0 * u0 / s + a * gain * dv1 * u1 / s1)
                    g[4] = v0 + gain * v1
                    g[5] = 1.0
                    for p in range(6):
                        jtr[p] += g[p] * res
                        for q in range(p, 6):
                            jtj[p, q] += g[p] * g[q]
            for p in range(6):
                for q in range(p):
                    jtj[p, q] = jtj[q, p]
                jtj[p, p] *= 1.0 + 1e-6
                jtj[p, p] += 1e-9
                jtr[p] = -jtr[p]
            if not free_shape[i]:
                for p in (2, 3, 5):  # held: no step
                    jtj[p, :] = 0.0
                    jtj[:, p] = 0.0
                    jtj[p, p] = 1.0
                    jtr[p] = 0.0
            elif saturated:
                # A flat top hides the amplitude: only the edge is seen, where a brighter,
                # blurrier spot looks like a dimmer, sharper one. The blur is held.
                jtj[3, :] = 0.0
                jtj[:, 3] = 0.0
                jtj[3, 3] = 1.0
                jtr[3] = 0.0
            if not _solve6(jtj, jtr, step):
                held = False
                break
            cx += step[0]
            cy += step[1]
            r += step[2]
            s += step[3]
            a += step[4]
            b += step[5]
            if not (0.5 < r < 20.0 and 0.2 < s < 5.0 and a > 0.0):
                held = False
                break
        fixed_blur[i] = saturated and free_shape[i]
        if held and math.hypot(cx - xy[i, 0], cy - xy[i, 1]) < 2.0:
            out_xy[i, 0], out_xy[i, 1] = cx, cy
            out_shape[i, 0], out_shape[i, 1], out_shape[i, 2], out_shape[i, 3] = r, s, a, b
            ok[i] = True
    return out_xy, out_shape, ok, fixed_blur


@njit(cache=True, nogil=True)
def fit_markers(
    pixels: np.ndarray,
    width: int,
    height: int,
    xy: np.ndarray,
    ok: np.ndarray,
    todo: np.ndarray,
    shape: np.ndarray,
    neutral: np.ndarray,
    reflection_offset: np.ndarray,
    reflection: np.ndarray,
    floor: float,
    scale: float,
    half: int,
    steps: int,
    overlapped_steps: int,
    shape_range: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """`fit_spots` for a frame's markers `todo` (n,), with the other found markers (`ok`) and
    their second reflections (`nearest_lights`, `light_models` of the last fitted `shape`s)
    held as models; `xy` (n, 2) and `shape` (n, 4) are updated in place where a fit holds
    (`shape` is set to the `neutral` spot where one fails).

    A marker another light overlaps starts from a poorer centroid: it gets `overlapped_steps`
    steps (the others `steps`), and is fitted again with its neighbours at their fitted places;
    one with a light on its disc itself (a reflection on a lip corner) fits only its centre and
    amplitude. A fit whose radius or blur leaves `shape_range` (lo, hi) times the `neutral`
    spot's (n, 4) does not hold. reflection_offset (dx, dy), NaN for a rig without;
    reflection: its gain, extra blur, radius ratio.

    Returns which fits held (n,) bool, and which of the markers fitted held their blur for
    being saturated (`fit_spots`; `follow_blur` moves it with the others').
    """
    n = xy.shape[0]
    held = np.zeros(n, dtype=np.bool_)
    fixed_blur = np.zeros(n, dtype=np.bool_)
    with_reflection = not np.isnan(reflection_offset[0])
    fit_reflection = reflection.copy() if with_reflection else np.zeros(3)
    fit_offset = reflection_offset.copy() if with_reflection else np.zeros(2)
    ones = np.ones(n)
    count = np.empty(n, dtype=np.int64)
    free = np.empty(n, dtype=np.bool_)
    overlapped = np.zeros(n, dtype=np.bool_)
    todo = todo.copy()
    for round_ in range(2):
        lights, src = nearest_lights(xy, ok, reflection_offset, 3)
        models = light_models(xy, src, lights, shape, ones, reflection)
        for i in range(n):
            overlapped[i] = False
            free[i] = True
            for t in range(models.shape[1]):
                if models[i, t, 2] > 0.0:
                    overlapped[i] = True
                    d = math.hypot(lights[i, t, 0] - xy[i, 0], lights[i, t, 1] - xy[i, 1])
                    if d < shape[i, 0] + models[i, t, 0]:
                        free[i] = False
            count[i] = overlapped_steps if overlapped[i] and round_ == 0 else steps
        fxy, fshape, fit, fixed = fit_spots(
            pixels, width, height, xy, shape, todo, fit_reflection, fit_offset, floor, scale,
            half, lights, models, count, free,
        )  # fmt: skip
        again = False
        for i in range(n):
            if not todo[i]:
                continue
            fixed_blur[i] = fixed[i]
            good = fit[i]
            for p in range(2):
                v = fshape[i, p]
                good = good and shape_range[0] * neutral[i, p] < v < shape_range[1] * neutral[i, p]
            good = good and fshape[i, 2] > MIN_AMPLITUDE_SHARE * neutral[i, 2]
            held[i] = good
            if good:
                xy[i, 0], xy[i, 1] = fxy[i, 0], fxy[i, 1]
                for p in range(4):
                    shape[i, p] = fshape[i, p]
            elif round_ == 0:
                # A start that failed (a neighbour's light taken in once, say) would fail
                # every later fit: the next starts from the neutral spot.
                for p in range(4):
                    shape[i, p] = neutral[i, p]
            todo[i] = good and overlapped[i]
            again |= todo[i]
        if not again:
            break
    return held, fixed_blur


@njit(cache=True, nogil=True)
def follow_blur(
    shape: np.ndarray,
    neutral: np.ndarray,
    free: np.ndarray,
    fixed: np.ndarray,
    growth: np.ndarray,
    shape_range: np.ndarray,
) -> bool:
    """Move the blur of the spots that held it for being saturated (`fixed` (n,); a spot with a
    light on its disc holds its whole shape as it was) toward what the spots fitted with their
    blur free (`free` (n,)) show, of `MIN_FREE_BLURS` or more: `BLUR_FOLLOW_SHARE` of the way
    each frame, where that stays within `shape_range` of each one's blur on the `neutral`
    frame (else it is left); `shape` (n, 4) (r, s, a, b) is updated in place.

    A face closer to the camera than the focus (or farther) is defocused, where a saturated
    spot's flat top hides its own blur (`fit_spots` holds it): held at the neutral frame's, the
    model's edge is too sharp and the reflection below pulls the centre. The defocus grows
    with a marker's distance from where it was on the neutral frame, which its image scale
    against that frame's shows (`growth` (n,), NaN where unknown: `track.image_scale`): each
    held blur is its neutral one plus the free spots' blur step per scale change (|growth - 1|,
    least squares) times its own. The free spots are mostly those facing away, whose depth
    changes least as the head turns; where their scales have changed too little to measure
    that (`MIN_GROWTH_SPREAD`: a face that has not come nearer or gone farther), or a scale is
    unknown, the held blurs are left as they are. The share per frame keeps one frame's few
    free spots from jolting the held ones' fits.

    Returns whether the held blurs were moved.
    """
    which = np.flatnonzero(free)
    if which.shape[0] < MIN_FREE_BLURS:
        return False
    num = den = 0.0
    for u in range(which.shape[0]):
        j = which[u]
        x = abs(growth[j] - 1.0)
        if np.isnan(x):
            return False
        num += x * (shape[j, 1] - neutral[j, 1])
        den += x * x
    if den < which.shape[0] * MIN_GROWTH_SPREAD**2:
        return False
    slope = max(num / den, 0.0)
    for i in range(shape.shape[0]):
        if fixed[i] and not np.isnan(growth[i]):
            s0 = neutral[i, 1]
            d = slope * abs(growth[i] - 1.0)
            if shape_range[0] * s0 < s0 + d < shape_range[1] * s0:
                shape[i, 1] += BLUR_FOLLOW_SHARE * (s0 + d - shape[i, 1])
    return True


@njit(cache=True, nogil=True)
def isolated_spots(
    lights: np.ndarray, src: np.ndarray, centres: np.ndarray, reach: float
) -> np.ndarray:
    """(n,) True where no light of `nearest_lights` but the marker's own reflection lies
    within `reach` px of its centre."""
    n, k = src.shape
    out = np.ones(n, dtype=np.bool_)
    for i in range(n):
        for t in range(k):
            if src[i, t] < 0 or src[i, t] == 2 * i + 1:
                continue
            if math.hypot(lights[i, t, 0] - centres[i, 0], lights[i, t, 1] - centres[i, 1]) < reach:
                out[i] = False
    return out


@njit(cache=True, nogil=True)
def deblend(
    pixels: np.ndarray,
    width: int,
    height: int,
    xy: np.ndarray,
    peak: np.ndarray,
    ok: np.ndarray,
    spots: np.ndarray,
    neutral_peak: np.ndarray,
    reflection_offset: np.ndarray,
    reflection: np.ndarray,
    half: int,
    peak_fraction: float,
    scale: float,
    rounds: int,
) -> np.ndarray:
    """`rounds` times: measure again (`refine_spots`, one window) each marker `ok` that another
    found marker's spot or any second reflection overlaps (`light_models` of the neutral
    `spots`, scaled by peak now / `neutral_peak`), with those lights subtracted; a centre that
    moves more than 2 px is not taken. `xy` (n, 2) and `peak` (n,) are updated in place.

    Returns which markers were measured so (n,) bool.
    """
    n = xy.shape[0]
    done = np.zeros(n, dtype=np.bool_)
    base = np.zeros(n, dtype=np.int64)
    for _ in range(rounds):
        lights, src = nearest_lights(xy, ok, reflection_offset, 3)
        models = light_models(xy, src, lights, spots, peak / neutral_peak, reflection)
        again = np.zeros(n, dtype=np.bool_)
        for i in range(n):
            if ok[i]:
                for t in range(models.shape[1]):
                    again[i] |= models[i, t, 2] > 0.0
        idx = np.flatnonzero(again)
        if len(idx) == 0:
            break
        fraction = np.full(len(idx), peak_fraction)
        fine, fine_peak, _ = refine_spots(
            pixels, width, height, base[: len(idx)], xy[idx], half, fraction, scale,
            lights[idx], models[idx], 1,
        )  # fmt: skip
        for m in range(len(idx)):
            i = idx[m]
            # Up to 2 px (as far as refine may wander from the share-out): a reflection cut off
            # at the bisector within a pixel of a marker's centre had halved its spot.
            if math.hypot(fine[m, 0] - xy[i, 0], fine[m, 1] - xy[i, 1]) <= 2.0:
                xy[i, 0], xy[i, 1] = fine[m, 0], fine[m, 1]
                peak[i] = fine_peak[m]
                done[i] = True
    return done
