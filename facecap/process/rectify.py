"""Removing head motion: every tracked point taken back to the neutral (initialization) view.

Three methods (``--rectify``):

- ``square`` — the original design's: the perspective transform (homography) that maps the four
  reference markers to their neutral positions, applied to every point. Exact only for points on
  the forehead plane: the nose, lips and chin sit 20-40 mm off it, so a turned head leaves a
  parallax error as large as the lip motion itself.
- ``multi`` — a least-squares homography over all of a layout's reference markers (normalized
  DLT; a robust fit that survives one bad reference point). Same plane assumption.
- ``pose3d`` (default) — the rigid head pose from the reference markers against their 3-D model,
  chosen over the whole take between the two poses a nearly flat plate fits and flagged where
  uncertain (`facecap.process.headpose`); the model is the subject's, measured from the take's
  head motion when it fits clearly better than the layout's (`facecap.process.subject`), or
  given by a subject file; each moving marker's depth is measured from the take's own head
  motion (the depth at which the marker's rectified track moves least with the head: a
  triangulation across head poses), the layout's face-depth template its prior, weighed by how
  well the motion tells it; each point is taken back onto its local face surface (a plane facing
  the camera in the neutral frame at that depth: the face's own head-on axes, whatever the
  plate's slope) and re-projected into the neutral view. One camera cannot see motion toward it
  (lips rounding forward, the chin swinging back): that is the method's limit.

Camera intrinsics come from ``facecap calibrate`` or a focal length from a field of view
(default 43.6° horizontal: f = 800 px at 640 px wide, a 1/3" sensor behind a 6 mm lens).
Head pose angles use MPEG-4's signs: yaw + toward the subject's left, pitch + nodding down,
roll + tilting toward the subject's right.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from facecap.errors import ParameterError
from facecap.layout import Layout
from facecap.process.headpose import (
    HEAD_ON,
    HeadPose,
    PoseSettings,
    choose_poses,
    solve_head_pose,
)
from facecap.process.subject import RigidFit, fit_rigid_model, neutral_plate, subject_layout

#: pose3d refines marker depths from this much of the take's start (s) ...
REFINE_SECONDS = 300.0
#: ... and maps frames back onto the face in blocks of this many (bounded memory).
BLOCK_FRAMES = 4096
#: pose3d's moving-marker depths: the layout's depth is a prior of this standard deviation (mm:
#: a face ±15 % in size moves a 20 mm depth by 3 mm; one further off, the AnimFace performer's
#: lips 15-25 mm, is measured where the head turns) ...
DEPTH_PRIOR_MM = 3.0
#: ... and the measurement repeats from the new depth this many times at most.
DEPTH_STEPS = 6


class RectifyMethod(Enum):
    SQUARE = "square"
    MULTI = "multi"
    POSE3D = "pose3d"


@dataclass(frozen=True)
class RectifyParams:
    """Rectification parameters.

    Attributes
    ----------
    method : RectifyMethod
    focal_px : float or None
        Camera focal length in pixels; None derives it from `hfov_deg` and the frame width.
    hfov_deg : float
        Horizontal field of view used when `focal_px` is None.
    camera_matrix : tuple of 9 floats or None
        Full intrinsics (row-major 3×3) from ``facecap calibrate``; overrides the two above.
    dist_coeffs : tuple of floats or None
        Lens distortion (OpenCV's k1, k2, p1, p2[, k3]) from ``facecap calibrate``: points are
        undistorted before pose3d uses them.
    refine_depth : bool
        Refine each moving marker's depth from the take's head motion (pose3d).
    depth_search_mm : float
        How far (±) from the template depth the refinement looks.
    pose_smoothing_s : float
        Length (s) of the quadratic Savitzky-Golay window smoothing the head pose over time: a
        head is a heavy rigid body, while four markers 30 mm apart give a noisy pitch and yaw.
        0 turns it off.
    fit_rigid_model : bool
        Measure the rigid markers' 3-D model from the take (`facecap.process.subject`) and take
        the head pose against it rather than the layout's (pose3d).
    pose_accel_deg_s2 : float
        Scale of the head's angular acceleration (deg/s²) in the choice between the two poses
        a nearly flat plate fits (`facecap.process.headpose`).
    pose_ambiguity_deg, pose_uncertain_deg, pose_uncertain_mm : float
        A frame's pose is ``ambiguous`` when an about equally good explanation puts it more than
        `pose_ambiguity_deg` elsewhere, ``uncertain`` when its standard error exceeds
        `pose_uncertain_deg` or `pose_uncertain_mm`.
    pose_noise_px : float or None
        Tracking noise of the rigid markers (px); None measures it from the pose fits.
    """

    method: RectifyMethod = RectifyMethod.POSE3D
    focal_px: float | None = None
    hfov_deg: float = 43.6
    camera_matrix: tuple[float, ...] | None = None
    dist_coeffs: tuple[float, ...] | None = None
    refine_depth: bool = True
    depth_search_mm: float = 40.0
    pose_smoothing_s: float = 0.5
    fit_rigid_model: bool = True
    pose_accel_deg_s2: float = 900.0
    pose_ambiguity_deg: float = 1.0
    pose_uncertain_deg: float = 0.5
    pose_uncertain_mm: float = 2.0
    pose_noise_px: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.method, RectifyMethod):
            raise ParameterError(f"rectify.method = {self.method!r}: use square, multi or pose3d")
        if self.focal_px is not None and not 10 <= self.focal_px <= 100_000:
            raise ParameterError(f"rectify.focal_px = {self.focal_px} must be 10-100000")
        if not 5 <= self.hfov_deg <= 170:
            raise ParameterError(f"rectify.hfov_deg = {self.hfov_deg} must be 5-170")
        if self.camera_matrix is not None:
            _check_camera_matrix(self.camera_matrix)
        if self.dist_coeffs is not None and not (
            len(self.dist_coeffs) in (4, 5, 8, 12, 14) and np.isfinite(self.dist_coeffs).all()
        ):
            raise ParameterError(
                f"rectify.dist_coeffs = {list(self.dist_coeffs)} must be 4, 5, 8, 12 or 14 "
                "finite numbers (OpenCV's k1, k2, p1, p2[, k3 ...]); take them from facecap "
                "calibrate"
            )
        if not 0 <= self.pose_smoothing_s <= 10:
            raise ParameterError(
                f"rectify.pose_smoothing_s = {self.pose_smoothing_s} must be 0-10 s"
            )
        if not 0 <= self.depth_search_mm <= 60:
            raise ParameterError(f"rectify.depth_search_mm = {self.depth_search_mm} must be 0-60")
        if not 1 <= self.pose_accel_deg_s2 <= 1e6:
            raise ParameterError(
                f"rectify.pose_accel_deg_s2 = {self.pose_accel_deg_s2} must be 1-1000000"
            )
        for name in ("pose_ambiguity_deg", "pose_uncertain_deg", "pose_uncertain_mm"):
            if not 0 < getattr(self, name) <= 90:
                raise ParameterError(f"rectify.{name} = {getattr(self, name)} must be in (0, 90]")
        if self.pose_noise_px is not None and not 0 < self.pose_noise_px <= 10:
            raise ParameterError(
                f"rectify.pose_noise_px = {self.pose_noise_px} must be in (0, 10] px, or none"
            )

    def pose_settings(self) -> PoseSettings:
        """The head-pose stage's settings."""
        return PoseSettings(
            smoothing_s=self.pose_smoothing_s,
            accel_deg_s2=self.pose_accel_deg_s2,
            ambiguity_deg=self.pose_ambiguity_deg,
            uncertain_deg=self.pose_uncertain_deg,
            uncertain_mm=self.pose_uncertain_mm,
            noise_px=self.pose_noise_px,
        )

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """3×3 K for frames of `width` × `height` (pixel centres at integers)."""
        if self.camera_matrix is not None:
            return np.asarray(self.camera_matrix, dtype=np.float64).reshape(3, 3)
        f = self.focal_px or (width / 2.0) / np.tan(np.radians(self.hfov_deg) / 2.0)
        return np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])


def _check_camera_matrix(values: tuple[float, ...]) -> None:
    """A pinhole K, row-major: ``fx 0 cx  0 fy cy  0 0 1`` with fx, fy > 0, all finite."""
    k = np.asarray(values, dtype=np.float64)
    if not (
        k.shape == (9,)
        and np.isfinite(k).all()
        and k[0] > 0
        and k[4] > 0
        and k[1] == k[3] == 0
        and list(k[6:]) == [0, 0, 1]
    ):
        raise ParameterError(
            f"rectify.camera_matrix = {list(values)} must be 9 finite numbers, row-major "
            "[fx, 0, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0; take it from facecap calibrate "
            "(--camera)"
        )


@dataclass(frozen=True)
class Rectified:
    """A take with head motion removed.

    Attributes
    ----------
    rxy_px : (F, n, 2) positions in the neutral view, px (NaN where unknown).
    disp_mm : (F, n, 2) displacement from the neutral frame in head axes (x toward the
        subject's left, y up), mm — what FAPs are computed from.
    ypr_deg : (F, 3) head yaw, pitch, roll relative to the neutral frame (NaN where unknown).
    shift_mm : (F, 3) head translation relative to the neutral frame, camera axes (pose3d).
    px_per_mm : float, neutral-view scale at the reference markers.
    depth_mm : (n,) marker depths used (z in the face's axes, head-on in the neutral frame, mm;
        pose3d), NaN otherwise.
    neutral_mm : (n, 2) the markers' neutral positions in the face's axes (x left, y up), mm.
    xyz_mm : (n, 3) the markers' neutral 3-D positions used (pose3d: the subject's measured
        geometry), NaN otherwise.
    pose : HeadPose or None, the head pose with its per-frame quality (pose3d).
    rigid_fit : RigidFit or None, the rigid model measured from the take (pose3d with
        `fit_rigid_model`).
    depth_se_mm : (n,) or None, each moving marker's depth standard error, mm (pose3d; NaN
        for markers not refined: the layout's depth, ±`DEPTH_PRIOR_MM`, stands).
    head_mm : (F, n, 3) or None, each marker's 3-D position in the face's axes (those of
        `xyz_mm`: x toward the subject's left, y up, z toward the camera, head-on in the
        neutral frame), mm: where the camera's ray to it meets its neutral depth (pose3d; NaN
        where lost or without a pose).
    camera_mm : (F, n, 3) or None, the same points in the camera's axes (x right, y down, z
        away from the camera), mm (pose3d).
    """

    rxy_px: np.ndarray
    disp_mm: np.ndarray
    ypr_deg: np.ndarray
    shift_mm: np.ndarray
    px_per_mm: float
    depth_mm: np.ndarray
    neutral_mm: np.ndarray
    xyz_mm: np.ndarray | None = None
    pose: HeadPose | None = None
    rigid_fit: RigidFit | None = None
    depth_se_mm: np.ndarray | None = None
    head_mm: np.ndarray | None = None
    camera_mm: np.ndarray | None = None


def _homography(src: np.ndarray, dst: np.ndarray, robust: bool) -> np.ndarray | None:
    """Least-squares homography (OpenCV's normalized DLT + refinement) mapping src onto dst.

    `robust`: with 5 or more points, one point whose residual stands far out (over 1 px and 4×
    the median) is dropped and the fit redone: a bad reference marker cannot bend the map.
    (Random-sample methods are unsafe here: reference markers sit in rows, and four points
    with three on a line give a degenerate map.)
    """
    if len(src) < 4:
        return None
    h, _ = cv2.findHomography(src, dst, 0)
    if h is None or not robust or len(src) < 5:
        return h
    res = np.hypot(*(_apply_h(h, src) - dst).T)
    worst = int(np.argmax(res))
    if res[worst] > max(1.0, 4.0 * float(np.median(res))):
        keep = np.arange(len(src)) != worst
        h2, _ = cv2.findHomography(src[keep], dst[keep], 0)
        return h if h2 is None else h2
    return h


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = pts @ h[:2, :2].T + h[:2, 2]
    return q / (pts @ h[2, :2] + h[2, 2])[:, None]


def ypr_from_rotation(r: np.ndarray) -> np.ndarray:
    """(…, 3) yaw, pitch, roll (degrees) of rotations (…, 3, 3) = Ry(yaw)·Rx(pitch)·Rz(roll)."""
    pitch = np.arcsin(np.clip(-r[..., 1, 2], -1.0, 1.0))
    yaw = np.arctan2(r[..., 0, 2], r[..., 2, 2])
    roll = np.arctan2(r[..., 1, 0], r[..., 1, 1])
    return np.degrees(np.stack([yaw, pitch, roll], axis=-1))


def _reference_scale(layout: Layout, neutral: np.ndarray) -> float:
    """Neutral-view px per mm, from the rigid markers' spacing against the layout's."""
    rig = np.flatnonzero(layout.rigid)
    if len(rig) < 2:
        raise ParameterError(f"layout {layout.name!r} needs ≥ 2 rigid reference markers")
    a, b = np.triu_indices(len(rig), 1)
    mm = np.hypot(*(layout.xyz_mm[rig[a], :2] - layout.xyz_mm[rig[b], :2]).T)
    px = np.hypot(*(neutral[rig[a]] - neutral[rig[b]]).T)
    return float(np.sum(px * mm) / np.sum(mm * mm))


def rectify(
    xy: np.ndarray,
    neutral_index: int,
    layout: Layout,
    params: RectifyParams,
    image_size: tuple[int, int],
    fps: float = 30.0,
) -> Rectified:
    """Take every frame's points back to the neutral view.

    Parameters
    ----------
    xy : (F, n, 2) tracked image positions, NaN where lost; frame `neutral_index` is complete.
    neutral_index : int, row of `xy` that is the neutral frame.
    layout : Layout (its rigid markers are the reference).
    params : RectifyParams
    image_size : (width, height) of the frames.
    fps : frame rate (pose3d's depth refinement low-passes over half a second).
    """
    xy = np.asarray(xy, dtype=np.float64)
    neutral = xy[neutral_index]
    scale = _reference_scale(layout, neutral)
    if params.method is RectifyMethod.POSE3D:
        return _rectify_pose3d(xy, neutral_index, layout, params, image_size, scale, fps)
    rig = np.flatnonzero(layout.rigid)
    if params.method is RectifyMethod.SQUARE:
        rig = rig[:4]
    f_n = len(xy)
    rxy = np.full_like(xy, np.nan)
    for k in range(f_n):
        ok = ~np.isnan(xy[k, rig, 0])
        h = _homography(xy[k, rig[ok]], neutral[rig[ok]], params.method is RectifyMethod.MULTI)
        if params.method is RectifyMethod.SQUARE and not ok.all():
            h = None  # the original method needs all four corners
        if h is not None:
            rxy[k] = _apply_h(h, xy[k])
    disp = (rxy - neutral) / scale
    disp[..., 1] *= -1.0  # image y down → head y up
    nan3 = np.full((f_n, 3), np.nan)
    neutral_mm = (neutral - neutral[rig].mean(axis=0)) / scale * np.array([1.0, -1.0])
    return Rectified(
        rxy,
        disp,
        nan3,
        nan3.copy(),
        scale,
        np.full(len(layout), np.nan),
        neutral_mm,
        np.full((len(layout), 3), np.nan),
    )


def _lowpass(v: np.ndarray, frames: int) -> np.ndarray:
    """Moving average along axis 0 over `frames`, NaNs filled by interpolation first."""
    from scipy.ndimage import uniform_filter1d

    v = np.array(v, dtype=np.float64)
    for c in range(v.shape[1]):
        ok = ~np.isnan(v[:, c])
        if ok.sum() < 2:
            return np.full_like(v, np.nan)
        if not ok.all():
            v[~ok, c] = np.interp(np.flatnonzero(~ok), np.flatnonzero(ok), v[ok, c])
    return uniform_filter1d(v, max(frames, 1), axis=0, mode="nearest")


def _refine_depths(
    depth: np.ndarray,
    soft: np.ndarray,
    on_plane: Callable[[float, int], np.ndarray],
    project0: Callable[[np.ndarray], np.ndarray],
    params: RectifyParams,
    fps: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Each moving marker's depth from the take's head motion (a triangulation across poses),
    the layout's depth its prior.

    A depth error dz shifts the rectified point by about dz · a_k, where a_k (the parallax per
    mm of depth) follows the head pose. Speech moves the lips at 3-6 Hz, heads turn at well
    under 1 Hz: after a 0.5 s moving average, what of the rectified track still follows a_k is
    the depth error, and a least-squares fit of the one on the other measures it, with a
    variance from what is left. The measurement and the prior (the layout's depth, ±
    `DEPTH_PRIOR_MM`) are weighed by their variances, so a head that hardly moves leaves the
    layout's depth, and a turning one the subject's own. Steps repeat from the new depth (a
    face far from the layout's is beyond one linear step) within ±`depth_search_mm`.

    Returns the depths (n,) and each one's standard error (mm; NaN for markers not refined).
    """
    frames = int(round(0.5 * fps))
    out, se = depth.copy(), np.full(len(depth), np.nan)
    for i in soft:
        z = depth.copy()
        for _ in range(DEPTH_STEPS):
            r0 = project0(on_plane(z[i], i))
            a = project0(on_plane(z[i] + 1.0, i)) - r0  # parallax per mm of depth
            lr, la = _lowpass(r0, frames), _lowpass(a, frames)
            if not np.isfinite(lr).any():
                break  # never seen: no parallax to measure its depth by
            lr -= np.nanmean(lr, axis=0)
            la -= np.nanmean(la, axis=0)
            den = float(np.nansum(la * la))
            if not den > 0:
                break
            step = -float(np.nansum(lr * la)) / den
            res = lr + step * la
            n_eff = max(np.isfinite(res[:, 0]).sum() / max(frames, 1), 1.0)
            var = float(np.nansum(res * res)) / den / n_eff
            measured = z[i] + step
            w = DEPTH_PRIOR_MM**2 / (DEPTH_PRIOR_MM**2 + var)
            new = depth[i] + np.clip(
                w * (measured - depth[i]), -params.depth_search_mm, params.depth_search_mm
            )
            done = abs(new - z[i]) < 0.05
            z[i] = new
            se[i] = float(np.sqrt(1.0 / (1.0 / DEPTH_PRIOR_MM**2 + 1.0 / max(var, 1e-12))))
            if done:
                break
        out[i] = z[i]
    return out, se


def _rectify_pose3d(
    xy: np.ndarray,
    neutral_index: int,
    layout: Layout,
    params: RectifyParams,
    image_size: tuple[int, int],
    scale: float,
    fps: float,
) -> Rectified:
    k_mat = params.intrinsics(*image_size)
    if params.dist_coeffs is not None and np.any(params.dist_coeffs):
        ok = ~np.isnan(xy[..., 0])
        und = cv2.undistortPoints(
            xy[ok].reshape(-1, 1, 2), k_mat, np.asarray(params.dist_coeffs), P=k_mat
        )
        xy = xy.copy()
        xy[ok] = und.reshape(-1, 2)
    k_inv = np.linalg.inv(k_mat)
    rig = np.flatnonzero(layout.rigid)
    if len(rig) < 4:
        raise ParameterError(
            f"pose3d needs ≥ 4 rigid markers; layout {layout.name!r} has {len(rig)}"
        )
    settings = params.pose_settings()
    try:
        fit = None
        if params.fit_rigid_model:
            # Poses to adjust from: the plate as the neutral frame shows it, not the layout's
            # (a plate of another shape makes the layout's poses wrong by tens of degrees).
            plate = neutral_plate(xy[neutral_index, rig], k_mat, layout.xyz_mm[rig])
            start = choose_poses(plate, xy[:, rig], k_mat, neutral_index, fps, settings)
            fit = fit_rigid_model(
                xy[:, rig],
                neutral_index,
                k_mat,
                start.raw_rot,
                start.raw_trans_mm,
                plate,
                start.noise_px,
            )
            xyz = layout.xyz_mm.copy()
            xyz[rig] = fit.xyz_mm
            layout = subject_layout(layout, xyz)
            pose = solve_head_pose(fit.xyz_mm, xy[:, rig], k_mat, neutral_index, fps, settings)
        else:
            pose = solve_head_pose(
                layout.xyz_mm[rig], xy[:, rig], k_mat, neutral_index, fps, settings
            )
    except ValueError:
        raise ParameterError(
            "pose3d: the reference markers give no head pose in the neutral frame"
        ) from None
    f_n, n = xy.shape[:2]
    rots, trans = pose.rot, pose.trans_mm
    r0, t0 = rots[neutral_index], trans[neutral_index]
    if np.isnan(r0).any():
        raise ParameterError("pose3d: the reference markers give no head pose in the neutral frame")
    c_head = -np.einsum("fji,fj->fi", rots, trans)  # camera centre, head coordinates
    # The face's own axes: head-on in the neutral frame (X_cam = HEAD_ON · X_face + t0),
    # whatever the plate's slope makes of the head axes; moving markers' depths and
    # displacements are taken in these. face_axes maps face coordinates to head coordinates.
    face_axes = r0.T @ HEAD_ON
    face_z = face_axes[:, 2]

    def rays(frames: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Each frame's camera centre and rays to the markers, head coordinates, and their
        components along the face's depth axis (what `to_plane` needs for any z)."""
        f_xy, f_r, f_c = xy[frames], rots[frames], c_head[frames]
        d_cam = np.concatenate([f_xy, np.ones((*f_xy.shape[:2], 1))], axis=2) @ k_inv.T
        d_head = np.einsum("fji,fnj->fni", f_r, d_cam)  # Rᵀ·d
        return f_c, d_head, f_c @ face_z, d_head @ face_z

    def to_plane(
        z: np.ndarray, frames: slice = slice(None), ray: tuple[np.ndarray, ...] | None = None
    ) -> np.ndarray:
        """(f, n, 3) head coordinates where each frame's ray to each marker meets the face
        plane at depth z (face axes); `ray`: `rays(frames)`, when already computed."""
        f_c, d_head, c_z, d_z = rays(frames) if ray is None else ray
        s = (z[None, :] - c_z[:, None]) / d_z
        return f_c[:, None, :] + s[..., None] * d_head

    def project0(x_head: np.ndarray) -> np.ndarray:
        cam = x_head @ r0.T + t0
        p = cam @ k_mat.T
        return p[..., :2] / p[..., 2:3]

    # The layout describes a face head-on: its depths are the face's, whatever the plate's
    # slope on this subject.
    depth = layout.xyz_mm[:, 2].copy()
    soft = np.flatnonzero(~layout.rigid)
    if params.refine_depth and params.depth_search_mm > 0:
        # The first few minutes of head motion are plenty, and keep memory bounded.
        span = slice(0, min(f_n, int(REFINE_SECONDS * fps)))
        span_rays = rays(span)  # the same for every depth tried

        def on_plane(z: float, i: int) -> np.ndarray:
            """(f, 3) marker i's `to_plane` over the span, at depth z (the others' unused)."""
            f_c, d_head, c_z, d_z = span_rays
            return f_c + ((z - c_z) / d_z[:, i])[:, None] * d_head[:, i]

        depth, depth_se = _refine_depths(depth, soft, on_plane, project0, params, fps)
    else:
        depth_se = np.full(len(depth), np.nan)
    # Back onto the face and into the neutral view, a block of frames at a time.
    rxy = np.full((f_n, n, 2), np.nan)
    disp = np.full((f_n, n, 2), np.nan)
    face_mm = np.full((f_n, n, 3), np.nan)
    cam_mm = np.full((f_n, n, 3), np.nan)
    head0 = to_plane(depth, slice(neutral_index, neutral_index + 1))[0]
    head0[layout.rigid] = layout.xyz_mm[layout.rigid]
    for a in range(0, f_n, BLOCK_FRAMES):
        block = slice(a, min(a + BLOCK_FRAMES, f_n))
        head = to_plane(depth, block)
        head[:, layout.rigid] = np.where(
            np.isnan(xy[block, layout.rigid, :1]), np.nan, layout.xyz_mm[None, layout.rigid]
        )
        rxy[block] = project0(head)
        disp[block] = ((head - head0) @ face_axes)[..., :2]
        face_mm[block] = head @ face_axes
        cam_mm[block] = np.einsum("fij,fnj->fni", rots[block], head) + trans[block, None, :]
    rel = np.einsum("fij,kj->fik", HEAD_ON @ rots, (HEAD_ON @ r0))
    ypr = ypr_from_rotation(rel)
    shift = trans - t0
    xyz0 = head0 @ face_axes
    return Rectified(
        rxy, disp, ypr, shift, scale, depth, xyz0[:, :2], xyz0, pose, fit, depth_se, face_mm, cam_mm
    )
