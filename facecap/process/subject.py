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
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from facecap.errors import LayoutError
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
    # Jacobian structure: a reprojection depends on its frame's pose and its marker's position.
    n_obs = (n_f + 1) * m * 2
    # (Through the scale, every residual depends on the whole model.)
    sp = lil_matrix((n_obs + 2 * m + 1, 3 * m + 6 * n_f), dtype=np.int8)
    sp[:, : 3 * m] = 1
    for f in range(1, n_f + 1):
        sp[f * 2 * m : (f + 1) * 2 * m, 3 * m + 6 * (f - 1) : 3 * m + 6 * f] = 1
    # Lateral positions are what the images tell best; a weak prior only keeps them bounded.
    lateral_sigma_mm = 20.0

    def scaled(x: np.ndarray) -> np.ndarray:
        """The model of parameters `x`, scaled about the neutral camera to the layout's spread
        (a scale the images cannot tell; held exactly, not by a stiff residual)."""
        pts = x[: 3 * m].reshape(m, 3)
        return c0 + (pts - c0) * (target / _spread(pts))

    def residuals(x: np.ndarray, noise: float) -> np.ndarray:
        pts = scaled(x)
        pose = np.concatenate([np.r_[rv0, t0][None], x[3 * m :].reshape(n_f, 6)])
        r = Rotation.from_rotvec(pose[:, :3]).as_matrix()
        cam = np.einsum("fij,mj->fmi", r, pts) + pose[:, None, 3:]
        p = cam @ k_mat.T
        res = (p[..., :2] / p[..., 2:3] - obs) / noise
        res[~seen] = 0.0
        off = pts - start
        along = np.sum(off * d, axis=1)
        across = np.linalg.norm(off - along[:, None] * d, axis=1)
        prior = np.stack([along / prior_sigma_mm, across / lateral_sigma_mm], axis=1)
        raw = _spread(x[: 3 * m].reshape(m, 3)) - target  # pins what `scaled` ignores
        return np.concatenate([res.ravel(), prior.ravel(), [raw / 0.01]])

    noise = noise_px
    x = x0
    for attempt in range(3):
        # Again while the noise estimate moves: the first pass's residuals measure the tracking
        # noise without the layout's model error, which the starting estimate still contained.
        sol = least_squares(
            residuals,
            x,
            jac_sparsity=sp.tocsr(),
            method="trf",
            x_scale="jac",
            ftol=1e-5,
            xtol=1e-6,
            args=(noise,),
        )
        x = sol.x
        res = sol.fun[:n_obs].reshape(n_f + 1, m, 2)[seen] * noise
        dof = max(int(seen.sum()) * 2 - 6 * n_f - 3 * m + 1, 1)
        new = max(float(np.sqrt(np.sum(res**2) / dof)), MIN_NOISE_PX)
        if abs(new - noise) < 0.1 * noise or attempt == 2:
            break
        noise = new
    cov_x = _model_covariance(sol.jac, 3 * m, n_f)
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
    res = sol.fun[:n_obs].reshape(n_f + 1, m, 2)[seen] * noise
    # Keep the measured model only where it fits clearly better than the layout's: a model
    # that is right already gains only noise (about 3m in χ²), and its refit would add noise
    # to every pose.
    layout_poses = np.concatenate(
        [Rotation.from_matrix(rot[frames]).as_rotvec(), trans_mm[frames]], axis=1
    )
    gain = _layout_chi2(prior_mm, obs, seen, k_mat, layout_poses, rl0, tl0, noise) - float(
        np.sum(sol.fun[:n_obs] ** 2)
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
    known = {f.name for f in fields(FapuProfile)}
    bad = sorted(set(fapu) - known)
    if bad:
        raise LayoutError(f"subject file {p}: [fapu] has unknown key(s) {bad}; use {sorted(known)}")
    if layout is not None and sub.names != layout.names:
        raise LayoutError(
            f"subject file {p} has markers {list(sub.names)}, but layout {layout.name!r} has "
            f"{list(layout.names)}; measure the subject with the layout you process with"
        )
    return Subject(
        sub, FapuProfile(**{k: float(v) for k, v in fapu.items()}), data.get("measured", {})
    )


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
