"""Finding marker centres in one frame.

Two methods behind one interface (`find_markers`):

- ``default``: pixels above `threshold` are grouped into blobs (8-connected); a blob is a marker
  candidate when its size and brightness fit a marker (noise specks are too small or too dim,
  glints too small for their brightness); a dimmer blob just below a brighter one, at the rig's
  reflection offset, is that marker's second reflection and is dropped. Each kept blob's centre is
  refined to sub-pixel precision by `refine`: an intensity-weighted centroid over a small window,
  local background subtracted, above a fraction of the spot's own peak, re-centred until it holds.
- ``seed``: the original design's algorithm (../shared/seed/): threshold to black and white, a
  square of side `min_size` whose white density is ≥ `min_new_density` starts a point, the square
  grows while its density stays ≥ `min_density`, moves to its centre of mass, and repeats until
  the centre holds; a candidate inside a found point's claimed square (its size + 2·min_size,
  ``InPoint``) is skipped.

Intensities are in 8-bit units; 16-bit frames are scaled by 1/257 on the way in. Positions are
(n, 2) float64 (x, y), pixel centres at integer coordinates; nothing found is ``np.empty((0, 2))``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from facecap.errors import ParameterError, check_fields, check_finite
from facecap.process.kernels import refine_spots


class Method(Enum):
    DEFAULT = "default"
    SEED = "seed"


@dataclass(frozen=True)
class DetectParams:
    """Marker detection parameters (8-bit intensity units).

    Attributes
    ----------
    method : Method
        ``default`` or the original ``seed`` algorithm.
    threshold : float
        Pixels above it are "white" (the seed's value is 125).
    min_area_px, max_area_px : int
        Blob size range, in white pixels, of a marker.
    min_peak : float
        A marker's brightest pixel stands at least this far above its local background.
    glint_peak : float
        A blob this bright (or brighter) but smaller than `glint_max_area_px` is a glint.
    glint_max_area_px : int
    reflection_ratio : float
        A blob whose flux is below this share of a brighter blob just above it, at the
        reflection offset, is that blob's second reflection.
    reflection_offset_px : (float, float) or None
        Where a second reflection sits relative to its marker (dx, dy), when known; None
        estimates it from the frame (the most common offset to a dimmer blob straight below).
    window_half_px : int
        Half size of the square window the sub-pixel centre is computed in.
    peak_fraction : float
        Only the part of a spot above this fraction of its height above background weighs in
        its centre (keeps the neighbouring reflection and noise out).
    isolated_peak_fraction : float
        The same in tracking, for a spot with no other light (another marker or another's
        reflection) within 2·window_half_px + 2 px: more of its edge weighs in, less noise.
    centre_bias : bool
        Measure tracked centres free of the second reflection's pull: the spot model
        (`facecap.process.spotmodel`) fitted on the neutral frame and to every spot in every
        frame. False: plain intensity centroids (pulled toward the reflection by ~0.02 px).
    min_size, min_new_density, min_density : seed method's square size and densities.
    """

    method: Method = Method.DEFAULT
    threshold: float = 90.0
    min_area_px: int = 6
    max_area_px: int = 600
    min_peak: float = 60.0
    glint_peak: float = 250.0
    glint_max_area_px: int = 8
    reflection_ratio: float = 0.6
    reflection_offset_px: tuple[float, float] | None = None
    window_half_px: int = 5
    peak_fraction: float = 0.35
    isolated_peak_fraction: float = 0.25
    centre_bias: bool = True
    min_size: int = 3
    min_new_density: float = 1.0
    min_density: float = 0.6

    def __post_init__(self) -> None:
        if not isinstance(self.method, Method):
            raise ParameterError(f"detect.method = {self.method!r}: use 'default' or 'seed'")
        checks = [
            ("threshold", 1 <= self.threshold <= 254, "between 1 and 254 (8-bit units)"),
            ("min_area_px", 1 <= self.min_area_px <= self.max_area_px, "≥ 1 and ≤ max_area_px"),
            ("min_peak", 0 <= self.min_peak <= 255, "between 0 and 255"),
            ("reflection_ratio", 0 <= self.reflection_ratio <= 1, "between 0 and 1"),
            ("window_half_px", 2 <= self.window_half_px <= 30, "between 2 and 30"),
            ("peak_fraction", 0 <= self.peak_fraction < 1, "≥ 0 and < 1"),
            ("isolated_peak_fraction", 0 <= self.isolated_peak_fraction < 1, "≥ 0 and < 1"),
            ("min_size", 1 <= self.min_size <= 31, "between 1 and 31"),
            ("min_new_density", 0 < self.min_new_density <= 1, "in (0, 1]"),
            (
                "min_density",
                0 < self.min_density <= self.min_new_density,
                "in (0, min_new_density]",
            ),
            (
                "reflection_offset_px",
                self.reflection_offset_px is None
                or (
                    len(self.reflection_offset_px) == 2
                    and bool(np.isfinite(self.reflection_offset_px).all())
                ),
                "none (measured) or two finite numbers dx, dy in px",
            ),
        ]
        check_finite(self, "detect.")
        check_fields(self, "detect.", checks)


@dataclass(frozen=True)
class Detections:
    """Marker candidates in a frame.

    Attributes
    ----------
    xy : (n, 2) float64, sub-pixel centres.
    peak : (n,) float64, brightest pixel above local background.
    area_px : (n,) int64, white pixels in the blob.
    flux : (n,) float64, summed intensity above the threshold.
    rejected_xy : (m, 2) float64, blobs dropped as reflections, glints or specks (for plots).
    """

    xy: np.ndarray
    peak: np.ndarray
    area_px: np.ndarray
    flux: np.ndarray
    rejected_xy: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


def as_8bit_float(image: np.ndarray) -> np.ndarray:
    """(h, w) float32 in 8-bit units from a uint8 or uint16 frame."""
    if image.dtype == np.uint8:
        return image.astype(np.float32)
    if image.dtype == np.uint16:
        return image.astype(np.float32) * np.float32(1.0 / 257.0)
    raise ParameterError(f"frames must be uint8 or uint16, got {image.dtype}")


def refine(
    image: np.ndarray,
    guesses: np.ndarray,
    *,
    half: int = 6,
    peak_fraction: float | np.ndarray = 0.35,
    others: np.ndarray | None = None,
    models: np.ndarray | None = None,
    iterations: int = 2,
    frame: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel centres of the spots near `guesses`.

    Parameters
    ----------
    image : (h, w) uint8, uint16 or float frame; uint16 is read in 8-bit units (/257). Or a
        stack of frames (F, h, w), with `frame` naming each guess's.
    guesses : (n, 2) float, starting positions within about `half` px of the spots.
    half : int
        The window is (2·half + 1)² pixels around the current estimate.
    peak_fraction : float or (n,) float
        Weights are the intensity above background + peak_fraction·(peak − background); one
        for all guesses or one each.
    others : (n, k, 2) float, optional
        For each guess, the positions of up to k other spots (NaN for none): window pixels
        nearer one of them than to the estimate are left out, so a close neighbour does not
        pull the centre. See `nearest_others`.
    models : (n, k, 3) float, optional
        For each of those others, the radius, edge blur (sigma, px) and amplitude (8-bit
        units) of its spot: an other with an amplitude > 0 is subtracted from the window as a
        blurred disc instead of being cut off — what two overlapping spots need.
    iterations : int
        Re-centre the window this many times.
    frame : (n,) int, optional
        For a stack of frames, the frame each guess is in.

    Returns
    -------
    xy : (n, 2) float64 centres (the guess where the window holds no spot).
    peak : (n,) float64 window maximum above the local background.
    area : (n,) int64 pixels that weighed in.
    """
    g = np.ascontiguousarray(guesses, dtype=np.float64).reshape(-1, 2)
    n = len(g)
    h, w = image.shape[-2:]
    if n == 0:
        return np.empty((0, 2)), np.empty(0), np.empty(0, dtype=np.int64)
    if w < 2 * half + 1 or h < 2 * half + 1:
        raise ParameterError(f"a {w}×{h} frame is smaller than the {2 * half + 1} px window")
    pixels, w, h, scale = frame_pixels(image)
    base = np.zeros(n, dtype=np.int64) if frame is None else np.asarray(frame, np.int64) * (h * w)
    if others is None:
        others = np.empty((n, 0, 2))
    others = np.ascontiguousarray(others, dtype=np.float64)
    models = np.empty((n, 0, 3)) if models is None else np.ascontiguousarray(models, np.float64)
    fraction = np.asarray(peak_fraction, np.float64)
    fraction = np.full(n, fraction) if fraction.ndim == 0 else np.ascontiguousarray(fraction)
    return refine_spots(pixels, w, h, base, g, half, fraction, scale, others, models, iterations)


#: A pixel this far (8-bit units) above the median of its 3×3 neighbourhood is a glint's (a
#: specular point a pixel or two across), not a marker's: a marker's spot, blurred over pixels,
#: never peaks so sharply.
SPIKE = 60.0


def despike(image: np.ndarray, near: np.ndarray | None = None, margin: int = 16) -> np.ndarray:
    """The frame with every glint spike (`SPIKE` above its 3×3 median) set to that median: a
    glint on a marker's spot would pull its centre by pixels. Only within `margin` px of the
    box around the points `near` (k, 2), when given (the face: elsewhere nothing is measured)."""
    h, w = image.shape
    x0, y0, x1, y1 = 0, 0, w, h
    if near is not None and len(near) and np.isfinite(near).all():
        lo, hi = np.floor(near.min(axis=0)) - margin, np.ceil(near.max(axis=0)) + margin + 1
        x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        x1, y1 = int(min(hi[0], w)), int(min(hi[1], h))
        if x1 - x0 < 3 or y1 - y0 < 3:
            return image
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    med = cv2.medianBlur(crop, 3)
    excess = cv2.subtract(crop, med)  # saturating: 0 where below the median
    limit = SPIKE * (257 if image.dtype == np.uint16 else 1)
    if cv2.minMaxLoc(excess)[1] <= limit:
        return image
    spike = excess > limit
    out = image.copy()
    out[y0:y1, x0:x1][spike] = med[spike]
    return out


def frame_pixels(image: np.ndarray) -> tuple[np.ndarray, int, int, float]:
    """A frame (h, w) or stack (F, h, w) as the compiled kernels take it: its pixels laid out
    flat, its width and height, and the scale that gives 8-bit units (1/257 for uint16)."""
    h, w = image.shape[-2:]
    scale = 1.0 / 257.0 if image.dtype == np.uint16 else 1.0
    return np.ascontiguousarray(image).ravel(), int(w), int(h), scale


def nearest_others(
    points: np.ndarray, k: int = 4, eligible: np.ndarray | None = None
) -> np.ndarray:
    """For each of `points` (n, 2), its `k` nearest other points (among the `eligible` ones).

    Returns (n, k, 2) float64, NaN where there are fewer than k others; a point is never its
    own neighbour.
    """
    pts = np.asarray(points, dtype=np.float64)
    pool = np.arange(len(pts)) if eligible is None else np.flatnonzero(eligible)
    out = np.full((len(pts), k, 2), np.nan)
    if len(pool) == 0:
        return out
    d = np.hypot(pts[:, None, 0] - pts[None, pool, 0], pts[:, None, 1] - pts[None, pool, 1])
    d[pool, np.arange(len(pool))] = np.inf
    kk = min(k, len(pool))
    idx = np.argsort(d, axis=1)[:, :kk]
    valid = np.take_along_axis(d, idx, axis=1) < np.inf
    out[:, :kk] = np.where(valid[..., None], pts[pool[idx]], np.nan)
    return out


def _blobs(img8: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Connected white blobs: centroids (k, 2), areas (k,), bounding boxes (k, 4)."""
    mask = (img8 > threshold).astype(np.uint8)
    _n, _, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return cent[1:].astype(np.float64), stats[1:, cv2.CC_STAT_AREA].astype(np.int64), stats[1:, :4]


def estimate_reflection_offset(
    image: np.ndarray,
    xy: np.ndarray,
    *,
    max_px: int = 30,
    min_ratio: float = 0.1,
    max_ratio: float = 0.7,
) -> tuple[float, float] | None:
    """The rig's second-reflection offset (dx, dy) in px, measured below the markers, or None.

    A bent filter images every marker a second time, dimmer, at one fixed offset straight
    below. Under each marker the brightness falls off and then rises again to that reflection's
    peak; where at least a third of the spots (the reflections themselves are spots too when
    bright enough) show such a peak at the same offset (±1.5 px), that is the offset. Works
    whether or not the reflection is bright enough to form its own blob.
    """
    img = as_8bit_float(image)
    h, w = img.shape
    hits = []
    for x, y in np.asarray(xy, dtype=np.float64):
        xi, yi = int(round(x)), int(round(y))
        if not (2 <= xi < w - 3 and 0 <= yi < h - max_px - 1):
            continue
        strip = img[yi : yi + max_px + 1, xi - 2 : xi + 3]
        prof = strip.max(axis=1)
        top = prof[0]
        low = np.minimum.accumulate(prof)
        rise = (prof - low) > max(5.0, 0.05 * top)
        if not rise.any():
            continue
        k0 = int(np.argmax(rise))
        k = k0 + int(np.argmax(prof[k0:]))
        if not (min_ratio * top <= prof[k] <= max_ratio * top):
            continue
        row = strip[max(k - 2, 0) : k + 3]
        cols = row.sum(axis=0)
        dx = float((cols * np.arange(-2, 3)).sum() / max(cols.sum(), 1e-9)) + xi - x
        hits.append((dx, k + yi - y))
    need = max(3, len(xy) // 3)
    if len(hits) < need:
        return None
    hit = np.array(hits)
    med = np.median(hit, axis=0)
    agree = np.all(np.abs(hit - med) <= 1.5, axis=1)
    if agree.sum() < need:
        return None
    m = hit[agree].mean(axis=0)
    return float(m[0]), float(m[1])


def find_markers(image: np.ndarray, params: DetectParams | None = None) -> Detections:
    """Marker candidates in a whole frame (see the module docstring for both methods).

    Parameters
    ----------
    image : (h, w) uint8 or uint16 frame.
    params : DetectParams

    Returns
    -------
    Detections, sorted by y then x.
    """
    p = params or DetectParams()
    img = as_8bit_float(image)
    if p.method is Method.SEED:
        xy = find_markers_seed(img > p.threshold, p)
        n = len(xy)
        return Detections(
            xy,
            np.full(n, np.nan),
            np.zeros(n, dtype=np.int64),
            np.full(n, np.nan),
            np.empty((0, 2)),
        )
    cent, area, _ = _blobs(img, p.threshold)
    keep = area >= 1
    if len(cent) == 0:
        e = np.empty((0, 2))
        return Detections(e, np.empty(0), np.empty(0, dtype=np.int64), np.empty(0), e)
    xy, peak, _ = refine(
        img, cent, half=p.window_half_px, peak_fraction=p.peak_fraction, others=nearest_others(cent)
    )
    flux = area * peak
    glint = (peak >= p.glint_peak) & (area <= p.glint_max_area_px)
    speck = (area < p.min_area_px) | (area > p.max_area_px) | (peak < p.min_peak)
    keep = ~glint & ~speck
    refl = np.zeros(len(xy), dtype=bool)
    offset = p.reflection_offset_px or estimate_reflection_offset(image, xy[keep])
    if offset is not None:
        tol = max(1.5, 0.15 * float(np.hypot(*offset)))
        for i in np.flatnonzero(keep):
            src = xy[i] - np.asarray(offset)
            d = np.hypot(*(xy - src).T)
            parent = keep & (d <= tol) & (flux * p.reflection_ratio > flux[i])
            refl[i] = bool(parent.any())
    keep &= ~refl
    order = np.lexsort((xy[keep, 0], xy[keep, 1]))
    return Detections(
        xy[keep][order], peak[keep][order], area[keep][order], flux[keep][order], xy[~keep]
    )


def find_markers_seed(white: np.ndarray, params: DetectParams | None = None) -> np.ndarray:
    """The original design's point finder on a black-and-white frame.

    Parameters
    ----------
    white : (h, w) bool, True where the thresholded frame is white.
    params : DetectParams (min_size, min_new_density, min_density).

    Returns
    -------
    (n, 2) float64 point centres (x, y), in the order the scan found them.
    """
    p = params or DetectParams(method=Method.SEED)
    b = np.asarray(white, dtype=bool)
    h, w = b.shape
    ii = cv2.integral(b.astype(np.uint8))  # (h+1, w+1) summed-area table

    def density(cx: float, cy: float, size: int) -> tuple[float, int, int, int, int]:
        r = size // 2
        x0, y0 = max(round(cx) - r, 0), max(round(cy) - r, 0)
        x1, y1 = min(round(cx) + r + 1, w), min(round(cy) + r + 1, h)
        cnt = ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0]
        return cnt / float(size * size), x0, y0, x1, y1

    found: list[tuple[float, float, int]] = []  # (x, y, size)

    def in_point(x: int, y: int) -> bool:
        for fx, fy, fs in found:
            half = (fs + 2 * p.min_size) / 2.0
            if abs(x - fx) <= half and abs(y - fy) <= half:
                return True
        return False

    ys, xs = np.nonzero(b)
    for y, x in zip(ys.tolist(), xs.tolist(), strict=True):
        if in_point(x, y) or density(x, y, p.min_size)[0] < p.min_new_density:
            continue
        cx, cy, size = float(x), float(y), p.min_size
        for _ in range(50):
            while size + 2 <= min(h, w) and density(cx, cy, size + 2)[0] >= p.min_density:
                size += 2
            _, x0, y0, x1, y1 = density(cx, cy, size)
            sub = b[y0:y1, x0:x1]
            m = sub.sum()
            if m == 0:
                break
            yy, xx = np.nonzero(sub)
            nx, ny = x0 + xx.mean(), y0 + yy.mean()
            if abs(nx - cx) < 0.5 and abs(ny - cy) < 0.5:
                cx, cy = nx, ny
                break
            cx, cy = nx, ny
        found.append((cx, cy, size))
    if not found:
        return np.empty((0, 2))
    return np.array([(x, y) for x, y, _ in found], dtype=np.float64)
