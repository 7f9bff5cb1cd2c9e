"""The subject's own geometry, measured from a take, and the subject file that carries it.

A layout's 3-D model is an average face; a subject's forehead plate may be larger, sloped, or
stuck on a curved brow. The rigid (reference) markers' model is measured from the take itself:
their neutral-frame image positions fix the rays they lie on (seen from the neutral head pose),
and their depths along those rays are refined by bundle adjustment over tracked frames in which
the head moved (per-frame poses of a subsample of frames + one depth per marker). Gauge: the
neutral pose is held fixed; the metric scale is the layout's (the rigid markers' RMS spread about
their centroid equals the layout's, which follows its ``reference_size_mm``); the layout's own
depths are a prior (`RIGID_PRIOR_MM`, 1σ), so that a still head — whose frames cannot tell
depth — falls back on them.

``OUT/X.subject.toml`` is a layout file (`facecap.layout.load_layout` reads it) with this person's
``xyz_mm``, plus a ``[fapu]`` table of the FAPU distances (mm) and a ``[measured]`` table saying
what was measured and how well; ``facecap process --subject FILE`` uses it for head pose,
head-motion removal and FAPU in later takes of the same person.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from facecap.errors import LayoutError, ParameterError
from facecap.fap import FapuProfile
from facecap.layout import Layout, layout_toml, parse_layout, read_layout_toml
from facecap.process.headpose import HEAD_ON, MIN_NOISE_PX

if TYPE_CHECKING:
    from facecap.process.rectify import Rectified

#: The layout's depth of a rigid marker as a prior, 1σ (mm).
RIGID_PRIOR_MM = 3.0
#: Frames used by the adjustment: this many spread over the take, as many again most turned ...
ADJUST_FRAMES = 60
#: ... among those where the head turned at least this far from the neutral pose (degrees): in
#: the others the depths show only through noise, and the tracker's few-hundredths-of-a-pixel
#: biases would bend them. A speaker's sway of a few degrees already tells a plate's slope.
MIN_TURN_DEG = 1.0
#: A depth whose standard error is under this share of the prior's was measured from motion.
FROM_MOTION_SHARE = 0.5
FROM_MOTION = "from head motion"
FROM_PRIOR = "prior (head hardly moved)"
FROM_LAYOUT = "the neutral frame's plate at the layout's depths (the take fits it within noise)"


@dataclass(frozen=True)
class RigidFit:
    """The rigid markers' model measured from a take.

    Attributes
    ----------
    xyz_mm : (m, 3) head coordinates, mm.
    depth_se_mm : (m,) standard error of each depth along its neutral ray, mm.
    depth_source : tuple of m words: `FROM_MOTION` or `FROM_PRIOR`.
    rms_px : float, RMS reprojection residual over the adjusted frames, px.
    improvement_chi2 : float, how much better the measured model fits those frames than the
        layout's (χ², tracking-noise units); under `accept_chi2` the layout's is kept.
    accept_chi2 : float
    noise_px : float, the tracking noise the adjustment weighted by, px.
    frames : int, frames adjusted.
    """

    xyz_mm: np.ndarray
    depth_se_mm: np.ndarray
    depth_source: tuple[str, ...]
    rms_px: float
    noise_px: float
    frames: int
    improvement_chi2: float = 0.0
    accept_chi2: float = 0.0


def _spread(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=1))))


def _pick_frames(rot: np.ndarray, neutral_index: int) -> np.ndarray:
    """Frames to adjust: `ADJUST_FRAMES` spread in time and as many of the most turned, among
    those turned at least `MIN_TURN_DEG` (none: the head hardly moved)."""
    posed = np.flatnonzero(~np.isnan(rot[:, 0, 0]))
    tr = np.einsum("fij,ij->f", rot[posed], rot[neutral_index])
    angle = np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    posed = posed[angle >= MIN_TURN_DEG]
    if len(posed) <= 2 * ADJUST_FRAMES:
        return posed
    spread = posed[np.linspace(0, len(posed) - 1, ADJUST_FRAMES).round().astype(int)]
    tr = np.einsum("fij,ij->f", rot[posed], rot[neutral_index])
    turned = posed[np.argsort(tr)[:ADJUST_FRAMES]]  # smallest trace: largest rotation
    return np.union1d(spread, turned)


def _neutral_gauge(
    xy0: np.ndarray, k_mat: np.ndarray, prior_mm: np.ndarray, dist_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """The rigid markers as the neutral frame shows them: on their lines of sight, at the
    prior's depths, as far away as gives the prior's spread, the head facing the camera.

    Returns their head coordinates (m, 3) and the neutral head → camera translation (3,).
    The layout's own pose of the neutral frame is not used: with another face's model it can
    be tilted tens of degrees.
    """
    m = len(xy0)
    target = _spread(prior_mm)
    rays = np.concatenate([xy0, np.ones((m, 1))], axis=1) @ np.linalg.inv(k_mat).T
    rel_z = -(prior_mm[:, 2] - prior_mm[:, 2].mean())  # camera depth offsets, mm
    dist = dist_mm if np.isfinite(dist_mm) and dist_mm > 0 else 500.0
    for _ in range(20):
        cam0 = (dist + rel_z)[:, None] * rays
        dist *= target / max(_spread(cam0), 1e-9)
    cam0 = (dist + rel_z)[:, None] * rays
    t0 = cam0.mean(axis=0) - HEAD_ON @ prior_mm.mean(axis=0)
    return (cam0 - t0) @ HEAD_ON, t0  # Rᵀ(P − t), head coordinates


def neutral_plate(
    xy0: np.ndarray, k_mat: np.ndarray, prior_mm: np.ndarray, dist_mm: float = 500.0
) -> np.ndarray:
    """(m, 3) the rigid markers' model as the neutral frame shows it (`_neutral_gauge`), centred
    where the prior's is: the plate's own shape, which a layout's need not be, at the layout's
    depths. Head poses of other frames start from it."""
    pts, _ = _neutral_gauge(xy0, k_mat, prior_mm, dist_mm)
    return pts + prior_mm.mean(axis=0) - pts.mean(axis=0)


def fit_rigid_model(
    xy: np.ndarray,
    neutral_index: int,
    k_mat: np.ndarray,
    rot: np.ndarray,
    trans_mm: np.ndarray,
    prior_mm: np.ndarray,
    noise_px: float,
    *,
    prior_sigma_mm: float = RIGID_PRIOR_MM,
) -> RigidFit:
    """Measure the rigid markers' 3-D model by bundle adjustment (see the module notes).

    Parameters
    ----------
    xy : (F, m, 2) undistorted image positions of the rigid markers, px (NaN: not seen).
    neutral_index : the neutral frame (the gauge: the head faces the camera there).
    k_mat : (3, 3) intrinsics.
    rot, trans_mm : (F, 3, 3), (F, 3) head poses to start from (NaN: no pose), e.g. from the
        layout's model (`facecap.process.headpose.solve_head_pose`, unsmoothed).
    prior_mm : (m, 3) the layout's model of these markers (prior depths and metric scale).
    noise_px : tracking noise, px (1σ).
    prior_sigma_mm : 1σ of the prior depths.

    Returns
    -------
    RigidFit
    """
    m = xy.shape[1]
    target = _spread(prior_mm)
    start, t0 = _neutral_gauge(
        xy[neutral_index], k_mat, prior_mm, float(trans_mm[neutral_index, 2])
    )
    r0 = HEAD_ON
    c0 = -r0.T @ t0  # the neutral camera centre, head coordinates
    d = start - c0  # the neutral lines of sight
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # The layout's poses of the other frames, moved into this gauge, to start from.
    rl0, tl0 = rot[neutral_index], trans_mm[neutral_index]
    rot_g = rot @ rl0.T @ r0
    trans_g = np.einsum("fij,j->fi", rot @ rl0.T, t0 - tl0) + trans_mm
    frames = _pick_frames(rot, neutral_index)
    n_f = len(frames)
    if n_f == 0:
        # Nothing tells the depths: the plate as the neutral frame shows it (its shape, which
        # the layout's need not be), at the layout's depths.
        xyz = neutral_plate(xy[neutral_index], k_mat, prior_mm, float(trans_mm[neutral_index, 2]))
        return RigidFit(xyz, np.full(m, prior_sigma_mm), (FROM_PRIOR,) * m, 0.0, noise_px, 0)
    # The neutral frame is one observation among the others (its pose is the gauge): its
    # positions come from the detector, not the tracker, and may sit a few hundredths of a
    # pixel off the rest — rays fixed through them would bend the model to match.
    obs = np.concatenate([xy[neutral_index][None], xy[frames]])  # (S + 1, m, 2)
    seen = ~np.isnan(obs[..., 0])
    x0 = np.concatenate(
        [
            start.ravel(),
            np.concatenate(
                [Rotation.from_matrix(rot_g[frames]).as_rotvec(), trans_g[frames]], axis=1
            ).ravel(),
        ]
    )
    rv0 = Rotation.from_matrix(r0).as_rotvec()
    n_obs = (n_f + 1) * m * 2
    # Lateral positions are what the images tell best; a weak prior only keeps them bounded.
    lateral_sigma_mm = 20.0
    adjust = _Adjustment(
        obs, seen, k_mat, np.r_[rv0, t0], start, d, c0, target, prior_sigma_mm, lateral_sigma_mm
    )

    def scaled(x: np.ndarray) -> np.ndarray:
        return adjust.scaled(x[: 3 * m].reshape(m, 3))

    noise = noise_px
    x = x0
    for attempt in range(3):
        # Again while the noise estimate moves: the first pass's residuals measure the tracking
        # noise without the layout's model error, which the starting estimate still contained.
        x = adjust.solve(x, noise)
        fun = adjust.residuals(x, noise)
        res = fun[:n_obs].reshape(n_f + 1, m, 2)[seen] * noise
        dof = max(int(seen.sum()) * 2 - 6 * n_f - 3 * m + 1, 1)
        new = max(float(np.sqrt(np.sum(res**2) / dof)), MIN_NOISE_PX)
        if abs(new - noise) < 0.1 * noise or attempt == 2:
            break
        noise = new
    cov_x = _model_covariance(adjust.full_jacobian(x, noise), 3 * m, n_f)
    # Through `scaled` (numerically): the scale direction the parameters leave free drops out.
    js = np.empty((3 * m, 3 * m))
    for c in range(3 * m):
        step = np.zeros_like(x)
        step[c] = 1e-4
        js[:, c] = (scaled(x + step) - scaled(x - step)).ravel() / 2e-4
    cov = js @ cov_x @ js.T
    # Each depth's standard error: the position's covariance along its line of sight.
    se = np.sqrt(
        np.maximum([d[i] @ cov[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] @ d[i] for i in range(m)], 0)
    )
    res = fun[:n_obs].reshape(n_f + 1, m, 2)[seen] * noise
    # Keep the measured model only where it fits clearly better than the layout's: a model
    # that is right already gains only noise (about 3m in χ²), and its refit would add noise
    # to every pose.
    layout_poses = np.concatenate(
        [Rotation.from_matrix(rot[frames]).as_rotvec(), trans_mm[frames]], axis=1
    )
    gain = _layout_chi2(prior_mm, obs, seen, k_mat, layout_poses, rl0, tl0, noise) - float(
        np.sum(fun[:n_obs] ** 2)
    )
    accept = 3.0 * m + 5.0 * np.sqrt(6.0 * m)
    source = tuple(
        FROM_MOTION if v < FROM_MOTION_SHARE * prior_sigma_mm else FROM_PRIOR for v in se
    )
    xyz = scaled(x)
    # The head frame's origin: the plate's centre where the layout has it (the adjustment
    # slides the model along the lines of sight; a rigid move of the model is only a choice of
    # head frame, but the translations reported are of this origin).
    xyz += prior_mm.mean(axis=0) - xyz.mean(axis=0)
    if gain < accept:
        xyz = np.array(prior_mm, dtype=np.float64)
        source = tuple(FROM_LAYOUT if w == FROM_MOTION else w for w in source)
    return RigidFit(
        improvement_chi2=gain,
        accept_chi2=accept,
        xyz_mm=xyz,
        depth_se_mm=se,
        depth_source=source,
        rms_px=float(np.sqrt(np.mean(res**2))) if res.size else 0.0,
        noise_px=noise,
        frames=n_f,
    )


def _left_jacobian(rv: np.ndarray) -> np.ndarray:
    """(n, 3, 3) left Jacobians of rotation vectors `rv` (n, 3): d(R(ω)·X)/dω = −[R X]× J(ω)."""
    theta = np.linalg.norm(rv, axis=1)
    w = _cross_matrix(rv)
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0, (th - np.sin(th)) / th**3)
    return np.eye(3) + a[:, None, None] * w + b[:, None, None] * (w @ w)


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) [v]×, the matrix of v × ·."""
    c = np.zeros((*v.shape[:-1], 3, 3))
    c[..., 0, 1], c[..., 0, 2], c[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return c - np.swapaxes(c, -1, -2)


class _Adjustment:
    """The rigid model's bundle adjustment: residuals, their analytic Jacobian and a
    Levenberg–Marquardt solver that uses its block-arrow structure.

    Parameters x: the raw model (m, 3; the images see it through `scaled`), then each adjusted
    frame's head pose (rotation vector, translation; 6 per frame). Residuals: every
    observation's reprojection error (the neutral frame first, at its fixed pose), px / noise;
    each marker's offset from its neutral-ray start along and across the ray over the priors'
    σ; the raw model's spread off the layout's over 0.01 mm (which `scaled` ignores).
    """

    def __init__(
        self,
        obs: np.ndarray,
        seen: np.ndarray,
        k_mat: np.ndarray,
        pose0: np.ndarray,
        start: np.ndarray,
        rays: np.ndarray,
        c0: np.ndarray,
        target: float,
        along_sigma_mm: float,
        across_sigma_mm: float,
    ) -> None:
        self.obs, self.seen, self.k_mat, self.pose0 = obs, seen, k_mat, pose0
        self.start, self.rays, self.c0, self.target = start, rays, c0, target
        self.along_sigma_mm, self.across_sigma_mm = along_sigma_mm, across_sigma_mm
        self.m = obs.shape[1]
        self.n_f = len(obs) - 1

    def scaled(self, pts: np.ndarray) -> np.ndarray:
        """The model of raw points `pts` (m, 3), scaled about the neutral camera to the layout's
        spread (a scale the images cannot tell; held exactly, not by a stiff residual)."""
        return self.c0 + (pts - self.c0) * (self.target / _spread(pts))

    def _poses(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate([self.pose0[None], x[3 * self.m :].reshape(self.n_f, 6)])

    def residuals(self, x: np.ndarray, noise: float) -> np.ndarray:
        """The residual vector at `x` (see the class notes for its order)."""
        m = self.m
        raw = x[: 3 * m].reshape(m, 3)
        pts = self.scaled(raw)
        pose = self._poses(x)
        r = Rotation.from_rotvec(pose[:, :3]).as_matrix()
        cam = np.einsum("fij,mj->fmi", r, pts) + pose[:, None, 3:]
        p = cam @ self.k_mat.T
        res = (p[..., :2] / p[..., 2:3] - self.obs) / noise
        res[~self.seen] = 0.0
        off = pts - self.start
        along = np.sum(off * self.rays, axis=1)
        across = np.linalg.norm(off - along[:, None] * self.rays, axis=1)
        prior = np.stack([along / self.along_sigma_mm, across / self.across_sigma_mm], axis=1)
        spread = (_spread(raw) - self.target) / 0.01
        return np.concatenate([res.ravel(), prior.ravel(), [spread]])

    def jacobian(self, x: np.ndarray, noise: float) -> tuple[np.ndarray, np.ndarray]:
        """The Jacobian at `x` in blocks: (R, 3m) with respect to the model (every residual),
        and (S, 2m, 6) of each adjusted frame's reprojections with respect to its pose."""
        m, n_f, k_mat = self.m, self.n_f, self.k_mat
        raw = x[: 3 * m].reshape(m, 3)
        spread = _spread(raw)
        s = self.target / spread
        pts = self.c0 + (raw - self.c0) * s
        centred = raw - raw.mean(axis=0)
        # d pts / d raw: the scale's own change (ds/draw = −s·(raw − mean)/(m·spread²)) too.
        ds = -s * centred / (m * spread**2)
        j_scale = s * np.eye(3 * m) + np.outer((raw - self.c0).ravel(), ds.ravel())
        pose = self._poses(x)
        r = Rotation.from_rotvec(pose[:, :3]).as_matrix()
        turned = np.einsum("fij,mj->fmi", r, pts)  # (S + 1, m, 3)
        p = (turned + pose[:, None, 3:]) @ k_mat.T
        proj = p[..., :2] / p[..., 2:3]
        # d proj / d camera point: (K[:2] − proj ⊗ K[2]) / z.
        a = (k_mat[None, None, :2, :] - proj[..., :, None] * k_mat[2]) / p[..., 2:3, None]
        a = np.where(self.seen[..., None, None], a / noise, 0.0)  # (S + 1, m, 2, 3)
        d_pts = np.einsum("fmab,fbc->fmac", a, r)  # wrt the marker's scaled position
        n_obs = (n_f + 1) * m * 2
        jm = np.zeros((n_obs + 2 * m + 1, 3 * m))
        j_rows = j_scale.reshape(m, 3, 3 * m)
        jm[:n_obs] = np.einsum("fmac,mck->fmak", d_pts, j_rows).reshape(n_obs, 3 * m)
        off = pts - self.start
        along = np.sum(off * self.rays, axis=1)
        perp = off - along[:, None] * self.rays
        across = np.linalg.norm(perp, axis=1)
        unit = perp / np.where(across > 0, across, 1.0)[:, None]
        prior = np.stack([self.rays / self.along_sigma_mm, unit / self.across_sigma_mm], axis=1)
        jm[n_obs : n_obs + 2 * m] = np.einsum("mac,mck->mak", prior, j_rows).reshape(2 * m, -1)
        jm[-1] = centred.ravel() / (m * spread) / 0.01
        d_rot = -np.einsum(
            "fmab,fmbc,fcd->fmad", a[1:], _cross_matrix(turned[1:]), _left_jacobian(pose[1:, :3])
        )
        jp = np.concatenate([d_rot, a[1:]], axis=3).reshape(n_f, 2 * m, 6)
        return jm, jp

    def full_jacobian(self, x: np.ndarray, noise: float) -> np.ndarray:
        """The whole Jacobian at `x`, (R, 3m + 6S), dense (`_model_covariance` takes it)."""
        m, n_f = self.m, self.n_f
        jm, jp = self.jacobian(x, noise)
        full = np.zeros((len(jm), 3 * m + 6 * n_f))
        full[:, : 3 * m] = jm
        for f in range(n_f):
            rows = slice((f + 1) * 2 * m, (f + 2) * 2 * m)
            full[rows, 3 * m + 6 * f : 3 * m + 6 * f + 6] = jp[f]
        return full

    def solve(self, x: np.ndarray, noise: float, max_iter: int = 200) -> np.ndarray:
        """Minimise the residuals' squares from `x`: Levenberg–Marquardt, each step's normal
        equations solved for the model through the Schur complement of the block-diagonal
        pose part (12 + 6S unknowns cost a 12×12 solve and S 6×6 ones)."""
        m, n_f = self.m, self.n_f
        rows = np.arange(2 * m, (n_f + 1) * 2 * m).reshape(n_f, 2 * m)
        fun = self.residuals(x, noise)
        cost = float(fun @ fun)
        lam = 1e-3
        for _ in range(max_iter):
            jm, jp = self.jacobian(x, noise)
            h_mm = jm.T @ jm
            g_m = jm.T @ fun
            h_pp = np.einsum("fra,frb->fab", jp, jp)
            g_p = np.einsum("fra,fr->fa", jp, fun[rows])
            h_mp = np.einsum("frk,fra->fka", jm[rows], jp)  # (S, 3m, 6)
            scale_m = np.maximum(np.diag(h_mm), 1e-12)
            scale_p = np.maximum(np.einsum("faa->fa", h_pp), 1e-12)
            while True:
                hp = h_pp + lam * scale_p[:, :, None] * np.eye(6)
                inv_mp = np.linalg.solve(hp, h_mp.transpose(0, 2, 1))  # (S, 6, 3m)
                inv_g = np.linalg.solve(hp, g_p[..., None])[..., 0]
                schur = h_mm + lam * np.diag(scale_m) - np.einsum("fka,fal->kl", h_mp, inv_mp)
                rhs = -g_m + np.einsum("fka,fa->k", h_mp, inv_g)
                step_m = np.linalg.solve(schur, rhs)
                step_p = -inv_g - np.einsum("fak,k->fa", inv_mp, step_m)
                step = np.concatenate([step_m, step_p.ravel()])
                trial = x + step
                fun_t = self.residuals(trial, noise)
                cost_t = float(fun_t @ fun_t)
                if cost_t <= cost:
                    break
                lam *= 10.0
                if lam > 1e12:
                    return x
            small = np.linalg.norm(step) <= 1e-10 * (1e-10 + np.linalg.norm(x))
            converged = cost - cost_t <= 1e-12 * cost or small
            x, fun, cost = trial, fun_t, cost_t
            lam = max(lam / 10.0, 1e-12)
            if converged:
                break
        return x


def _model_covariance(jac: Any, k: int, n_f: int) -> np.ndarray:
    """(k, k) covariance of the first `k` parameters, the per-frame poses (6 each, after them)
    marginalized: the Schur complement of the block-diagonal pose part of JᵀJ."""
    j = jac.tocsc() if hasattr(jac, "tocsc") else jac
    jm = np.asarray(j[:, :k].todense() if hasattr(j, "todense") else j[:, :k])
    h = jm.T @ jm
    for f in range(n_f):
        cols = slice(k + 6 * f, k + 6 * f + 6)
        jf = j[:, cols]
        rows = np.unique(jf.nonzero()[0]) if hasattr(jf, "nonzero") else slice(None)
        a = np.asarray(jf[rows].todense() if hasattr(jf, "todense") else jf[rows])
        b = jm[rows]
        hff = a.T @ a
        hfm = a.T @ b
        h -= hfm.T @ np.linalg.pinv(hff) @ hfm
    return np.linalg.pinv(h)


def _layout_chi2(
    model: np.ndarray,
    obs: np.ndarray,
    seen: np.ndarray,
    k_mat: np.ndarray,
    poses: np.ndarray,
    r0: np.ndarray,
    t0: np.ndarray,
    noise: float,
) -> float:
    """χ² of `obs` (S + 1, m, 2; the neutral frame first, at pose r0, t0) against `model`, each
    other frame at its best pose (refined from `poses`, (S·6,) rotation vectors and shifts)."""
    total = 0.0
    start = poses.reshape(-1, 6)
    for f in range(len(obs)):
        ok = seen[f]
        if ok.sum() < 4:
            continue
        pts, img = model[ok], np.ascontiguousarray(obs[f, ok])
        if f == 0:
            rv, tv = cv2.Rodrigues(r0)[0], t0.reshape(3, 1)
        else:
            rv, tv = cv2.solvePnPRefineLM(
                pts,
                img,
                k_mat,
                None,
                start[f - 1, :3].reshape(3, 1).copy(),
                start[f - 1, 3:].reshape(3, 1).copy(),
            )
        proj, _ = cv2.projectPoints(pts, rv, tv, k_mat, None)
        total += float(np.sum((proj.reshape(-1, 2) - img) ** 2))
    return total / noise**2


# --- the subject file --------------------------------------------------------------------------


@dataclass(frozen=True)
class Subject:
    """A subject's measured geometry.

    Attributes
    ----------
    layout : Layout, the marker layout with this person's ``xyz_mm`` (names and sections of the
        layout it was measured with).
    fapu : FapuProfile, this person's FAPU distances.
    measured : mapping, what was measured and how well (the file's ``[measured]`` table).
    """

    layout: Layout
    fapu: FapuProfile
    measured: Mapping[str, Any]


def subject_layout(layout: Layout, xyz_mm: np.ndarray, normals: np.ndarray | None = None) -> Layout:
    """`layout` with every marker's neutral position (and optionally normal) replaced.

    xyz_mm, normals : (n, 3) in layout order, head coordinates.
    """
    nr = None if normals is None else np.asarray(normals, dtype=np.float64)
    markers = tuple(
        replace(
            mk,
            xyz_mm=(float(p[0]), float(p[1]), float(p[2])),
            normal=mk.normal if nr is None else (float(nr[i, 0]), float(nr[i, 1]), float(nr[i, 2])),
        )
        for i, (mk, p) in enumerate(zip(layout.markers, np.asarray(xyz_mm), strict=True))
    )
    return replace(layout, markers=markers)


def subject_toml(subject: Subject) -> str:
    """The text of ``X.subject.toml``."""
    return layout_toml(
        subject.layout, {"fapu": subject.fapu.to_dict(), "measured": subject.measured}
    )


def write_subject(path: str | Path, subject: Subject) -> None:
    """Write `subject` to `path` (as given; callers write to a temporary name and rename)."""
    Path(path).write_text(subject_toml(subject), encoding="utf-8")


def load_subject(path: str | Path, layout: Layout | None = None) -> Subject:
    """Read a subject file; with `layout`, check it has the same markers in the same order.

    Raises
    ------
    LayoutError
        Missing, not TOML, not a layout, a bad ``[fapu]`` key, or other markers than `layout`'s.
    """
    p = Path(path)
    data = read_layout_toml(p, "subject file", "--subject")
    sub = parse_layout(data, str(p))
    fapu = data.get("fapu", {})
    if not isinstance(fapu, dict):
        raise LayoutError(f"subject file {p}: fapu = {fapu!r} must be a table ([fapu])")
    try:
        profile = FapuProfile.from_dict(fapu, f"subject file {p}: [fapu]")
    except ParameterError as e:
        raise LayoutError(str(e)) from None
    if layout is not None and sub.names != layout.names:
        raise LayoutError(
            f"subject file {p} has markers {list(sub.names)}, but layout {layout.name!r} has "
            f"{list(layout.names)}; measure the subject with the layout you process with"
        )
    measured = data.get("measured", {})
    if not isinstance(measured, dict):
        raise LayoutError(f"subject file {p}: measured = {measured!r} must be a table")
    return Subject(sub, profile, measured)


def take_subject(
    layout: Layout,
    rect: Rectified,
    fapu: FapuProfile,
    source: str,
    known: Subject | None = None,
) -> Subject:
    """The subject as one take measured it (pose3d's `rect`): `layout` with the neutral 3-D
    positions used, the FAPU, and a ``measured`` table saying how (from `source`, the take's
    name; `known`: the subject file the take was processed with, whose rigid model it kept)."""
    if rect.xyz_mm is None or np.isnan(rect.xyz_mm).any():
        raise LayoutError(f"{source}: no 3-D geometry to measure a subject from (use pose3d)")
    rig = layout.rigid
    measured: dict[str, Any] = {"take": source, "fapu_measured": [] if known else ["mw0_mm"]}
    fit = rect.rigid_fit
    if fit is not None:
        measured |= {
            "rigid_rms_px": round(fit.rms_px, 5),
            "rigid_frames_adjusted": fit.frames,
            "rigid_depth_se_mm": [round(float(v), 3) for v in fit.depth_se_mm],
            "rigid_depth": list(fit.depth_source),
        }
    else:
        measured["rigid_depth"] = ["subject file" if known else "layout"] * int(rig.sum())
    depth_changed = ~np.isclose(rect.depth_mm, (known.layout if known else layout).xyz_mm[:, 2])
    measured["moving_depth_refined"] = [bool(v) for v in depth_changed[~rig]]
    normals = np.array(layout.normals)
    if fit is not None:
        # The plate's own normal, toward the camera, for its markers.
        _, _, vt = np.linalg.svd(fit.xyz_mm - fit.xyz_mm.mean(axis=0))
        nrm = vt[2] if vt[2, 2] > 0 else -vt[2]
        normals[rig] = nrm
    return Subject(subject_layout(layout, rect.xyz_mm, normals), fapu, measured)
