"""Each reported point's uncertainty, from the take itself.

A marker's measurement noise is estimated from its own track: the residual of each point about
the quadratic fitted to it and its two neighbours on each side (five consecutive tracked
frames) is the point's error less what a smooth path explains. Its robust scale over the take
(from the median residual distance), divided by the residual's share of a point's error for
that fit, is the marker's uncertainty per point and axis, px. Fast real motion that a quadratic over
five frames does not follow counts as noise: the figure errs on the large side for the lips.
"""

from __future__ import annotations

import numpy as np

#: A centre point's residual about the least-squares quadratic through 5 equally spaced points
#: has sqrt(1 - 17/35) of the points' own error (the centre's leverage is 17/35).
_RESIDUAL_SHARE = float(np.sqrt(1.0 - 17.0 / 35.0))
#: The quadratic's value at the centre from the 5 points (Savitzky-Golay, order 2).
_SG5 = np.array([-3.0, 12.0, 17.0, 12.0, -3.0]) / 35.0


def point_sigma_px(xy: np.ndarray, found: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(F, n) each reported point's uncertainty (px; NaN where not reported): its marker's
    noise (module notes), from the runs of five consecutive frames (by `frame` index) in
    which it was tracked; NaN for a marker with fewer than 5 such runs."""
    f, n = found.shape
    sigma = np.full((f, n), np.nan)
    if f < 5:
        return sigma
    consecutive = np.diff(np.asarray(frame)) == 1
    runs = consecutive[:-3] & consecutive[1:-2] & consecutive[2:-1] & consecutive[3:]
    for j in range(n):
        ok = found[:, j]
        window = runs & ok[:-4] & ok[1:-3] & ok[2:-2] & ok[3:-1] & ok[4:]
        if window.sum() < 5:
            continue
        starts = np.flatnonzero(window)
        stack = np.stack([xy[starts + i, j] for i in range(5)], axis=0)  # (5, k, 2)
        resid = stack[2] - np.tensordot(_SG5, stack, axes=1)
        # The distance of a 2-D Gaussian error is Rayleigh: its median is σ·sqrt(2 ln 2).
        r = np.hypot(resid[:, 0], resid[:, 1])
        noise = float(np.median(r)) / np.sqrt(2.0 * np.log(2.0)) / _RESIDUAL_SHARE
        sigma[ok, j] = noise
    return sigma
