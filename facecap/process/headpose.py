"""The rigid head pose of every frame of a take from its reference (rigid) markers.

A few markers on a small, nearly flat forehead plate fit two poses about equally well (the planar
ambiguity: two tilts mirrored about the line of sight, some degrees and millimetres apart), and
tell pitch from distance poorly. Choosing per frame, or greedily from the last frame, lets noise
flip the pose between the two for a run of frames. Here the choice is made over the whole take:

1. per frame, the candidate poses: both planar (IPPE) solutions on the markers' best-fit plane,
   each refined (Levenberg-Marquardt) on the full 3-D model, with their reprojection errors;
2. a dynamic programme (Viterbi) over the candidates, cost = reprojection error in units of the
   tracking noise + a continuity cost on the head's angular and linear acceleration (a head is a
   heavy body: its velocity cannot jump between two frames, a flip to the other solution does),
   with the neutral frame anchored on one candidate, the one nearer a head-on view when the take
   itself cannot tell (both anchors are tried, the cheaper kept);
3. Savitzky-Golay smoothing of the chosen poses;
4. a quality word per frame: ``ok``; ``ambiguous`` — another choice that costs about as little
   (within `AMBIGUOUS_CHI2`) puts this frame's pose more than ``ambiguity_deg`` elsewhere;
   ``uncertain`` — the pose's standard error (from the fit's Jacobian and the tracking noise,
   after smoothing) exceeds ``uncertain_deg`` or ``uncertain_mm``; ``none`` — fewer than 4 rigid
   markers were seen, no pose (NaN).

Poses are OpenCV's: X_cam = R · X_head + t (mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np
from numba import njit
from scipy.signal import savgol_coeffs, savgol_filter
from scipy.spatial.transform import Rotation

#: Head coordinates → camera axes (x stays, y and z flip): the pose of a head facing the camera.
HEAD_ON = np.diag([1.0, -1.0, -1.0])
#: An alternative whose whole-take cost is within this (χ², tracking-noise units) of the best is
#: as good an explanation of the data.
AMBIGUOUS_CHI2 = 4.0
#: The neutral frame is meant to be head-on: a weak prior (degrees, 1σ) on its orientation.
NEUTRAL_PRIOR_DEG = 15.0
#: A model whose points lie within this of their best-fit plane (mm) is treated as planar.
PLANAR_MM = 0.05
#: The tracking noise estimate never goes below this (px): centres are not better than that.
MIN_NOISE_PX = 0.005
#: Frames around the neutral one whose rigid markers all stay within this many tracking-noise
#: units of where they were in it are one still pose, averaged over at most this long (s) on
#: either side.
STILL_NOISE = 4.0
STILL_SPAN_S = 2.0


class PoseQuality(IntEnum):
    """How far a frame's head pose can be trusted (the word in ``X.head.csv``)."""

    OK = 0
    AMBIGUOUS = 1
    UNCERTAIN = 2
    NONE = 3

    @property
    def word(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class PoseSettings:
    """How poses are chosen and judged (from `RectifyParams`).

    Attributes
    ----------
    smoothing_s : float
        Savitzky-Golay window (s); 0: none.
    accel_deg_s2 : float
        Scale (1σ) of the head's angular acceleration between frames, deg/s².
    accel_mm_s2 : float
        Scale (1σ) of the head's linear acceleration, mm/s².
    ambiguity_deg : float
        Two explanations closer than this are not an ambiguity.
    uncertain_deg, uncertain_mm : float
        A pose whose standard error (after smoothing) exceeds either is ``uncertain``.
    noise_px : float or None
        Tracking noise (px, 1σ per coordinate); None estimates it from the fits' residuals.
    """

    smoothing_s: float = 0.5
    accel_deg_s2: float = 900.0
    accel_mm_s2: float = 2000.0
    ambiguity_deg: float = 1.0
    uncertain_deg: float = 0.5
    uncertain_mm: float = 2.0
    noise_px: float | None = None


@dataclass(frozen=True)
class HeadPose:
    """The head pose of every frame.

    Attributes
    ----------
    rot : (F, 3, 3) head → camera rotations (NaN where there is no pose).
    trans_mm : (F, 3) head → camera translations, mm.
    raw_rot, raw_trans_mm : the chosen per-frame poses before smoothing.
    reproj_px : (F,) RMS reprojection error of the rigid markers at the chosen pose, px.
    se_deg, se_mm : (F,) the pose's standard error (largest axis) after smoothing.
    quality : (F,) int, `PoseQuality` codes.
    noise_px : float, the tracking noise: from the fits' changes between frames (a model that
        is not the subject's shows in `reproj_px` instead), or the one given.
    anchor_margin : float, χ² by which the chosen neutral anchor beat the other (inf: one only).
    """

    rot: np.ndarray
    trans_mm: np.ndarray
    raw_rot: np.ndarray
    raw_trans_mm: np.ndarray
    reproj_px: np.ndarray
    se_deg: np.ndarray
    se_mm: np.ndarray
    quality: np.ndarray
    noise_px: float
    anchor_margin: float

    def counts(self) -> dict[str, int]:
        """Frames of each quality word (``X.report.json``)."""
        return {q.word: int(np.sum(self.quality == q)) for q in PoseQuality}


def _plane_frame(model: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centroid, rotation A (rows: in-plane axes, normal; det +1) and the largest distance of
    the (m, 3) model's points from their best-fit plane."""
    c = model.mean(axis=0)
    _, _, vt = np.linalg.svd(model - c)
    a = vt.copy()
    if np.linalg.det(a) < 0:
        a[2] *= -1.0
    return c, a, float(np.max(np.abs((model - c) @ a[2])))


@njit(cache=True, nogil=True)
def _sum_squares(residual: np.ndarray, seen: np.ndarray, made: np.ndarray) -> np.ndarray:
    """(F, 2) the sum of squared residuals (F, 2, m, 2) over the `seen` (F, m) markers of each
    `made` (F, 2) candidate, inf for the others; added as NumPy's ``np.sum`` adds a short row
    (pairwise, eight at a time), so that the sums are the ones it gives."""
    f_n, _, m, _ = residual.shape
    out = np.full((f_n, 2), np.inf)
    row = np.empty(2 * m)
    for k in range(f_n):
        for j in range(2):
            if not made[k, j]:
                continue
            n = 0
            for i in range(m):
                if seen[k, i]:
                    row[n] = residual[k, j, i, 0] ** 2
                    row[n + 1] = residual[k, j, i, 1] ** 2
                    n += 2
            if n < 8:
                total = -0.0
                for i in range(n):
                    total += row[i]
            else:
                r = row[:8].copy()
                i = 8
                while i < n - n % 8:
                    for q in range(8):
                        r[q] += row[i + q]
                    i += 8
                total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
                while i < n:
                    total += row[i]
                    i += 1
            out[k, j] = total
    return out


def candidate_poses(
    model: np.ndarray, xy: np.ndarray, k_mat: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Both pose candidates of every frame.

    Parameters
    ----------
    model : (m, 3) rigid markers in head coordinates, mm.
    xy : (F, m, 2) their undistorted image positions, px (NaN where not seen).
    k_mat : (3, 3) intrinsics.

    Returns
    -------
    rot : (F, 2, 3, 3), trans : (F, 2, 3), sse : (F, 2) sum of squared reprojection errors, px²
        (inf for a missing candidate: fewer than 4 markers seen, or both solutions the same),
    residual : (F, 2, m, 2) reprojection minus image position, px (NaN where not seen).
    """
    f_n, m = xy.shape[:2]
    rot = np.tile(np.eye(3), (f_n, 2, 1, 1))
    trans = np.zeros((f_n, 2, 3))
    proj = np.full((f_n, 2, m, 2), np.nan)
    made = np.zeros((f_n, 2), dtype=bool)
    c, a, flat = _plane_frame(model)
    planar_model = (model - c) @ a.T
    planar_model[:, 2] = 0.0
    points = np.ascontiguousarray(xy, dtype=np.float64)
    seen = ~np.isnan(points[..., 0])
    counts = seen.sum(axis=1)
    for k in np.flatnonzero(counts >= 4).tolist():
        if counts[k] == m:  # every marker: no copies to make
            ok, img, flat_k, model_k = slice(None), points[k], planar_model, model
        else:
            ok = seen[k]
            img, flat_k, model_k = np.ascontiguousarray(points[k, ok]), planar_model[ok], model[ok]
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(flat_k, img, k_mat, None, flags=cv2.SOLVEPNP_IPPE)
        for j, (rv, tv) in enumerate(zip(rvecs[:2], tvecs[:2], strict=True)):
            r = cv2.Rodrigues(rv)[0] @ a
            t = tv.ravel() - r @ c
            if flat > PLANAR_MM:
                rv2, tv2 = cv2.solvePnPRefineLM(
                    model_k, img, k_mat, None, cv2.Rodrigues(r)[0], t.reshape(3, 1).copy()
                )
                r, t = cv2.Rodrigues(rv2)[0], tv2.ravel()
            if j == 1:
                d = (r - rot[k, 0]).ravel()
                if math.sqrt(d.dot(d)) < 1e-6:  # np.linalg.norm's sum, without its overhead
                    continue  # both converged to one pose
            p, _ = cv2.projectPoints(model_k, cv2.Rodrigues(r)[0], t, k_mat, None)
            rot[k, j], trans[k, j], made[k, j] = r, t, True
            proj[k, j, ok] = p.reshape(-1, 2)
    residual = proj - points[:, None]
    return rot, trans, _sum_squares(residual, seen, made), residual


def _accel_costs(
    rot: np.ndarray, trans: np.ndarray, gaps: np.ndarray, s_rad: float, s_mm: float
) -> np.ndarray:
    """(M, 2, 2, 2) cost of the candidate triple (a at j-2, b at j-1, c at j) for j ≥ 2: the
    squared change of angular and linear velocity in units of the acceleration scales."""
    m = len(rot)
    if m < 2:
        return np.zeros((m, 2, 2, 2))
    # Velocities between consecutive posed frames, per candidate pair (a at j-1, b at j).
    rel = np.einsum("jbik,jakl->jabil", rot[1:], np.swapaxes(rot[:-1], -1, -2))
    omega = Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec().reshape(m - 1, 2, 2, 3)
    vel = trans[1:, None, :, :] - trans[:-1, :, None, :]  # (M-1, a, b, 3)
    omega = omega / gaps[:, None, None, None]
    vel = vel / gaps[:, None, None, None]
    cost = np.zeros((m, 2, 2, 2))
    if m > 2:
        dw = omega[1:, None, :, :, :] - omega[:-1, :, :, None, :]  # (M-2, a, b, c, 3)
        dv = vel[1:, None, :, :, :] - vel[:-1, :, :, None, :]
        g = gaps[1:, None, None, None]
        cost[2:] = np.sum(dw**2, -1) / (s_rad * g) ** 2 + np.sum(dv**2, -1) / (s_mm * g) ** 2
    return cost


@njit(cache=True, nogil=True)
def _min2(x0: float, x1: float) -> tuple[float, int]:
    """The smaller of two costs and its index, as NumPy's min and argmin take them (NaN wins,
    the first of equals)."""
    if np.isnan(x0):
        return x0, 0
    if np.isnan(x1) or x1 < x0:
        return x1, 1
    return x0, 0


@njit(cache=True, nogil=True)
def _viterbi_passes(node: np.ndarray, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The forward pass (fwd (M, a, b), back (M, b, c) int8) and backward pass (bwd (M, a, b))
    of `_viterbi` over pair states (candidate at j-1, candidate at j); M ≥ 2."""
    m = len(node)
    fwd = np.empty((m, 2, 2))
    fwd[0] = np.inf  # no pair ends at the first frame (left uninitialized, `_viterbi`'s sum
    # over it could meet inf − inf in whatever the memory held)
    back = np.zeros((m, 2, 2), dtype=np.int8)
    for a in range(2):
        for b in range(2):
            fwd[1, a, b] = node[0, a] + node[1, b]
    for j in range(2, m):
        for b in range(2):
            for c in range(2):
                low, arg = _min2(
                    fwd[j - 1, 0, b] + acc[j, 0, b, c], fwd[j - 1, 1, b] + acc[j, 1, b, c]
                )
                back[j, b, c] = arg
                fwd[j, b, c] = low + node[j, c]
    bwd = np.zeros((m, 2, 2))
    for j in range(m - 2, 0, -1):
        for b in range(2):
            for c in range(2):
                low, _ = _min2(
                    acc[j + 1, b, c, 0] + (node[j + 1, 0] + bwd[j + 1, c, 0]),
                    acc[j + 1, b, c, 1] + (node[j + 1, 1] + bwd[j + 1, c, 1]),
                )
                bwd[j, b, c] = low
    return fwd, back, bwd


def _viterbi(
    chi2: np.ndarray, acc: np.ndarray, anchor: int, anchor_c: int
) -> tuple[np.ndarray, float, np.ndarray]:
    """Cheapest candidate path with frame `anchor` on candidate `anchor_c`.

    Returns the path (M,), its cost and (M, 2) the cheapest cost of a path through each
    candidate (forward + backward minima).
    """
    m = len(chi2)
    node = chi2.copy()
    node[anchor, 1 - anchor_c] = np.inf
    if m == 1:
        return np.array([anchor_c]), float(node[0, anchor_c]), node
    fwd, back, bwd = _viterbi_passes(node, np.ascontiguousarray(acc, dtype=np.float64))
    through = np.full((m, 2), np.inf)
    both = fwd + bwd  # (M, a, b): the cheapest path through the pair at (j-1, j)
    through[1:] = np.min(both[1:], axis=1)
    through[0] = np.min(both[1], axis=1)
    b, c = np.unravel_index(int(np.argmin(fwd[-1])), (2, 2))
    path = np.empty(m, dtype=np.int64)
    path[-1], path[-2] = c, b
    for j in range(m - 1, 1, -1):
        path[j - 2] = back[j][path[j - 1], path[j]]
    return path, float(fwd[-1][b, c]), through


def _angle_deg(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """(…) angle (degrees) between rotations (…, 3, 3)."""
    tr = np.einsum("...ij,...ij->...", r1, r2)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def _smooth(rot: np.ndarray, trans: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Savitzky-Golay smoothing (quadratic) of rotation vectors and translations, run by run
    of posed frames; rotations relative to one pose, so that vectors stay far from 180°."""
    w = window | 1
    out_r, out_t = rot.copy(), trans.copy()
    ok = ~np.isnan(rot[:, 0, 0])
    if not ok.any():
        return out_r, out_t
    ref = rot[np.flatnonzero(ok)[0]]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        if b - a < w:
            continue
        rv = Rotation.from_matrix(rot[a:b] @ ref.T).as_rotvec()
        out_r[a:b] = Rotation.from_rotvec(savgol_filter(rv, w, 2, axis=0)).as_matrix() @ ref
        out_t[a:b] = savgol_filter(trans[a:b], w, 2, axis=0)
    return out_r, out_t


def _still_stretch(xy: np.ndarray, neutral_index: int, noise: float, reach: int) -> np.ndarray:
    """Frames (indices) around the neutral one, contiguous and within `reach` of it, whose
    rigid markers (F, m, 2) are all seen within ``STILL_NOISE`` × `noise` of the neutral
    frame's positions."""
    seen0 = ~np.isnan(xy[neutral_index, :, 0])
    lo, hi = max(neutral_index - reach, 0), min(neutral_index + reach + 1, len(xy))
    near = xy[lo:hi, seen0] - xy[neutral_index, seen0]
    with np.errstate(invalid="ignore"):
        still = np.all(np.hypot(near[..., 0], near[..., 1]) <= STILL_NOISE * noise, axis=1)
    k = neutral_index - lo
    a = k - int(np.argmin(np.concatenate([still[k::-1], [False]])))
    b = k + int(np.argmin(np.concatenate([still[k:], [False]])))
    return np.arange(lo + a + 1, lo + b)


def _pose_se(
    model: np.ndarray, xy: np.ndarray, rot: np.ndarray, trans: np.ndarray, k_mat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(F,) per-frame standard error of the pose for unit tracking noise: the largest axis of
    the rotation (degrees) and translation (mm) blocks of (JᵀJ)⁻¹."""
    f_n = len(xy)
    se_r, se_t = np.full(f_n, np.nan), np.full(f_n, np.nan)
    posed = np.flatnonzero(~np.isnan(rot[:, 0, 0]))
    normal = np.empty((len(posed), 6, 6))
    for i, k in enumerate(posed.tolist()):
        ok = ~np.isnan(xy[k, :, 0])
        _, jac = cv2.projectPoints(model[ok], cv2.Rodrigues(rot[k])[0], trans[k], k_mat, None)
        j6 = jac[:, :6]
        normal[i] = j6.T @ j6
    # LAPACK runs matrix by matrix over a stack: the same numbers as one call per frame.
    try:
        cov = np.linalg.inv(normal)
        good = np.ones(len(posed), dtype=bool)
    except np.linalg.LinAlgError:  # a singular one among them: find it
        cov, good = np.empty_like(normal), np.zeros(len(posed), dtype=bool)
        for i in range(len(posed)):
            try:
                cov[i], good[i] = np.linalg.inv(normal[i]), True
            except np.linalg.LinAlgError:
                continue
    cov = cov[good]
    se_r[posed[good]] = np.degrees(np.sqrt(np.linalg.eigvalsh(cov[:, :3, :3])[:, -1]))
    se_t[posed[good]] = np.sqrt(np.linalg.eigvalsh(cov[:, 3:, 3:])[:, -1])
    return se_r, se_t


def _noise_from_changes(residual: np.ndarray) -> float:
    """Tracking noise (px) from how (M, m, 2) residuals of consecutive posed frames differ: a
    model that is not the subject's leaves residuals of its own, but they change slowly with the
    pose, while the tracking noise is new in every frame."""
    d = residual[1:] - residual[:-1]
    both = ~np.isnan(d[..., 0])
    per = np.nansum(d**2, axis=(1, 2))
    dof = 2.0 * np.maximum(2 * both.sum(axis=1) - 6, 1)  # twice: two frames' noise
    use = both.sum(axis=1) >= 4
    if not use.any():
        return MIN_NOISE_PX
    per, dof = per[use], dof[use]
    keep = per / dof <= 10.0 * np.median(per / dof)  # a jump of a bad marker must not set it
    return float(np.sqrt(np.sum(per[keep]) / np.sum(dof[keep])))


@dataclass(frozen=True)
class ChosenPoses:
    """The candidate chosen in every posed frame, before smoothing (`choose_poses`).

    Attributes
    ----------
    raw_rot : (F, 3, 3), raw_trans_mm : (F, 3) the chosen poses (NaN where there is none).
    noise_px : float, the tracking noise (`HeadPose.noise_px`).
    """

    raw_rot: np.ndarray
    raw_trans_mm: np.ndarray
    noise_px: float


@dataclass(frozen=True)
class _Choice:
    """What `solve_head_pose` judges the chosen poses by: the candidates (`candidate_poses`),
    the posed frames `idx` and the markers `seen` in them, the path's choice there, the
    cheapest costs through each candidate, the neutral anchors' runs (cost, path, through),
    cheapest first, and the margin between them."""

    chosen: ChosenPoses
    rot_c: np.ndarray
    sse: np.ndarray
    idx: np.ndarray
    seen: np.ndarray
    path: np.ndarray
    through: np.ndarray
    runs: list[tuple[float, np.ndarray, np.ndarray]]
    margin: float


def _choose(
    model: np.ndarray,
    xy: np.ndarray,
    k_mat: np.ndarray,
    neutral_index: int,
    fps: float,
    settings: PoseSettings,
) -> _Choice:
    """Steps 1 and 2 of the module notes: the candidates and the cheapest path through them."""
    f_n = len(xy)
    rot_c, trans_c, sse, residual = candidate_poses(model, xy, k_mat)
    posed = np.isfinite(sse[:, 0])
    if not posed[neutral_index]:
        raise ValueError("the neutral frame has fewer than 4 rigid markers")
    idx = np.flatnonzero(posed)
    seen = (~np.isnan(xy[idx, :, 0])).sum(axis=1)
    dof = np.maximum(2 * seen - 6, 1)
    best = np.min(sse[idx], axis=1)
    if settings.noise_px is not None:
        noise = settings.noise_px
    else:
        per = best / dof
        keep = per <= 10.0 * np.median(per)  # a few frames of a bad marker must not set it
        noise = float(np.sqrt(np.sum(best[keep]) / np.sum(dof[keep])))
    noise = max(noise, MIN_NOISE_PX)
    chi2 = sse[idx] / noise**2
    gaps = np.maximum(np.diff(idx).astype(np.float64), 1.0)
    acc = _accel_costs(
        rot_c[idx],
        trans_c[idx],
        gaps,
        np.radians(settings.accel_deg_s2) / fps**2,
        settings.accel_mm_s2 / fps**2,
    )
    anchor = int(np.searchsorted(idx, neutral_index))
    runs = []
    for c in (0, 1):
        if not np.isfinite(chi2[anchor, c]):
            continue
        path, cost, through = _viterbi(chi2, acc, anchor, c)
        off = _angle_deg(rot_c[neutral_index, c], HEAD_ON) / NEUTRAL_PRIOR_DEG
        runs.append((cost + float(off**2), path, through))
    runs.sort(key=lambda r: r[0])
    cost, path, through = runs[0]
    margin = runs[1][0] - cost if len(runs) > 1 else float("inf")
    if settings.noise_px is None:
        noise = max(_noise_from_changes(residual[idx, path]), MIN_NOISE_PX)
    raw_r = np.full((f_n, 3, 3), np.nan)
    raw_t = np.full((f_n, 3), np.nan)
    raw_r[idx] = rot_c[idx, path]
    raw_t[idx] = trans_c[idx, path]
    chosen = ChosenPoses(raw_r, raw_t, noise)
    return _Choice(chosen, rot_c, sse, idx, seen, path, through, runs, margin)


def choose_poses(
    model: np.ndarray,
    xy: np.ndarray,
    k_mat: np.ndarray,
    neutral_index: int,
    fps: float,
    settings: PoseSettings,
) -> ChosenPoses:
    """The unsmoothed poses `solve_head_pose` chooses, and the tracking noise, without their
    smoothing and quality (what a rigid model's adjustment starts from). Parameters and
    raises as `solve_head_pose`."""
    return _choose(model, xy, k_mat, neutral_index, fps, settings).chosen


def solve_head_pose(
    model: np.ndarray,
    xy: np.ndarray,
    k_mat: np.ndarray,
    neutral_index: int,
    fps: float,
    settings: PoseSettings,
) -> HeadPose:
    """The head pose of every frame from the rigid markers (see the module notes).

    Parameters
    ----------
    model : (m, 3) rigid markers in head coordinates, mm (m ≥ 4).
    xy : (F, m, 2) their undistorted image positions, px, NaN where not seen.
    k_mat : (3, 3) intrinsics.
    neutral_index : the neutral frame (must have a pose).
    fps : frame rate (the continuity and smoothing scales are in seconds).
    settings : PoseSettings

    Raises
    ------
    ValueError
        The neutral frame has fewer than 4 rigid markers.
    """
    f_n = len(xy)
    choice = _choose(model, xy, k_mat, neutral_index, fps, settings)
    rot_c, idx, path, through, runs = (
        choice.rot_c,
        choice.idx,
        choice.path,
        choice.through,
        choice.runs,
    )
    raw_r, raw_t, noise = choice.chosen.raw_rot, choice.chosen.raw_trans_mm, choice.chosen.noise_px
    anchor = int(np.searchsorted(idx, neutral_index))
    reproj = np.full(f_n, np.nan)
    reproj[idx] = np.sqrt(choice.sse[idx, path] / choice.seen)
    quality = np.full(f_n, int(PoseQuality.NONE), dtype=np.int64)
    quality[idx] = int(PoseQuality.OK)
    # Ambiguous: the other candidate of this frame, within reach of the best path's cost ...
    other = 1 - path
    excess = through[np.arange(len(idx)), other] - through[np.arange(len(idx)), path]
    apart = _angle_deg(rot_c[idx, other], rot_c[idx, path])
    amb = (excess < AMBIGUOUS_CHI2) & (apart > settings.ambiguity_deg)
    # ... or the other neutral anchor's path, as cheap, with this frame's relative pose elsewhere.
    if choice.margin < AMBIGUOUS_CHI2:
        alt = runs[1][1]
        r0, a0 = rot_c[neutral_index, path[anchor]], rot_c[neutral_index, alt[anchor]]
        rel = rot_c[idx, path] @ r0.T
        rel_alt = rot_c[idx, alt] @ a0.T
        amb |= _angle_deg(rel, rel_alt) > settings.ambiguity_deg
    window = int(round(settings.smoothing_s * fps))
    gain = 1.0
    if window > 2:
        rot, trans = _smooth(raw_r, raw_t, window)
        gain = float(np.sqrt(np.sum(savgol_coeffs(window | 1, 2) ** 2)))
    else:
        rot, trans = raw_r.copy(), raw_t.copy()
    # Every relative pose is taken against the neutral frame's. The frames around it that the
    # markers say are still are one pose, their mean: not one frame's (at a take's start, the
    # smoother's noisy edge).
    stretch = _still_stretch(xy, neutral_index, noise, int(round(STILL_SPAN_S * fps)))
    stretch = stretch[~np.isnan(raw_r[stretch, 0, 0])]
    if len(stretch) > 1:
        rot[stretch] = Rotation.from_matrix(raw_r[stretch]).mean().as_matrix()
        trans[stretch] = raw_t[stretch].mean(axis=0)
    se_r, se_t = _pose_se(model, xy, raw_r, raw_t, k_mat)
    se_r, se_t = se_r * noise * gain, se_t * noise * gain
    unc = (se_r[idx] > settings.uncertain_deg) | (se_t[idx] > settings.uncertain_mm)
    quality[idx[unc]] = int(PoseQuality.UNCERTAIN)
    quality[idx[amb]] = int(PoseQuality.AMBIGUOUS)
    return HeadPose(rot, trans, raw_r, raw_t, reproj, se_r, se_t, quality, noise, choice.margin)
