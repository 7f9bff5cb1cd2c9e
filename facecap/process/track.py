"""Frame-to-frame marker tracking: small windows around predicted positions, no identity switches.

Each frame, the reference markers and the chin are found first; the head's motion they show
carries every other marker's prediction (plus a share of its own last step), and the lower lip
rides on the jaw's. A marker that is lost is predicted where an affine camera, fitted to the
found markers on the layout's 3-D positions, images it (or, with few found, where the head's
homography carries its neutral position). Only the pixels above the threshold inside the face's
bounding box are looked at. They are shared out among the markers as in the original design's
half-distance rule — a pixel belongs to the marker whose prediction is nearest, and only within
half the distance from that prediction to the nearest other marker's — and each marker's share
is re-centred (Lloyd iterations), which follows fast motion past the point where a fixed window
would lose it, while a marker can never take a pixel that is nearer another marker: identities
do not switch. Each share's intensity centroid (`detect.refine`: a lower peak fraction for an
isolated spot; another spot or reflection overlapping it subtracted as its model) starts the
fit of the spot model (`spotmodel`: a blurred disc and its second reflection, the other lights
that reach the window held as their models) by Gauss-Newton steps from the marker's shape in
the last frame, so a spot that grows, shrinks or blurs as the head turns or comes closer is
measured as it is now, with no pull toward its reflection or the pixel centre. Where a fit
fails (0.1 % of centres on the synthetic takes), an isolated spot's centroid less the spot
model's bias at its sub-pixel phase, measured on the neutral frame, is reported; a spot among
others is followed on its centroid but not reported that frame. A marker with too few pixels, too
dim, on top of another marker, or where another marker's second reflection falls, is reported
lost for that frame and looked for again in the next. When more than half are lost, the whole
frame is scanned and matched to the predictions. Every frame the identities are checked
against the layout and the face (`identity`). The per-frame loops are compiled (`kernels`,
`spotkernels`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from facecap.errors import ParameterError, check_fields
from facecap.layout import Layout
from facecap.process.detect import DetectParams, despike, find_markers
from facecap.process.identity import IdentityCheck, toward_camera
from facecap.process.kernels import affine_fit
from facecap.process.spotmodel import FIT_HALF_PX, SHAPE_RANGE, Reflection

# How a centre was measured (`Tracker._measure`); FIT_FAILED: only roughly (not reported).
from facecap.process.trackkernels import CENTROID as CENTROID
from facecap.process.trackkernels import FIT_FAILED as FIT_FAILED
from facecap.process.trackkernels import FITTED as FITTED
from facecap.process.trackkernels import ISOLATED_CENTROID as ISOLATED_CENTROID
from facecap.process.trackkernels import (
    Markers,
    MeasureParams,
    advance,
    measure_markers,
    observe,
    plausible,
)

#: Gauss-Newton steps per frame of each marker's spot fit (each starts from the last frame's).
FIT_STEPS = 1
#: ... and of a marker that another light overlaps (its centroid, the start, is poorer).
OVERLAPPED_FIT_STEPS = 2
#: A pixel is taken for a marker's second reflection up to this many times the reflection's
#: expected peak, plus this many 8-bit units (`Tracker._measure`).
REFLECTION_PEAK_MARGIN, REFLECTION_PEAK_SLACK = 1.25, 10.0
#: A marker's pixels are those above this share of its last peak (down from the detector's
#: threshold), and this many 8-bit units above the background (`Tracker._measure`).
DIM_SHARE, DIM_MARGIN = 0.5, 15.0
#: ... eased in from none where another marker is predicted this many of its spot's diameters
#: away to all where the nearest is this many away.
DIM_CLEAR = (1.8, 2.8)
#: A marker found again after it was lost is its own where it is near where it was last seen on
#: the face, by the reach of this many frames at most (`IdentityCheck.plainly_own`).
LOST_REACH_FRAMES = 9
#: Each frame a found marker's reference area moves this share of the way to its area now.
AREA_UPDATE = 0.25
#: Over a gap of dropped frames, a moving marker's own last step is carried at most this many
#: times (the head's motion carries it the rest of the way).
SOFT_STEPS_MAX = 1


class Status(Enum):
    TRACKED = "tracked"
    LOST = "lost"


@dataclass(frozen=True)
class TrackParams:
    """Tracking parameters.

    Attributes
    ----------
    velocity_gain : float
        Share of a marker's last step carried into its prediction.
    reach_share : float
        A marker may take pixels up to this share of the distance from its prediction to the
        nearest other marker's (the original design's 0.5: no point moves more than half way to
        another in one frame).
    min_reach_px, max_reach_px : float
        Bounds on that reach.
    iterations : int
        Re-centring rounds per frame.
    min_pixels : int
        A marker needs at least this many pixels above the threshold.
    min_peak_share : float
        ... and a peak at least this share of its peak in the neutral frame.
    rescan_share : float
        Scan the whole frame when more than this share of the markers is lost.
    merge_share : float
        Two markers found closer than this share of their spot diameter are on one spot (one
        covers the other): only one keeps it.
    merged_area_share : float
        A marker whose pixels cover more than this share of its neutral spot's area (times the
        median growth of all spots since the neutral frame) is on two spots run together and is
        reported lost until they part.
    """

    velocity_gain: float = 0.8
    reach_share: float = 0.5
    min_reach_px: float = 4.0
    max_reach_px: float = 40.0
    iterations: int = 2
    min_pixels: int = 4
    min_peak_share: float = 0.3
    rescan_share: float = 0.5
    merge_share: float = 0.6
    merged_area_share: float = 1.6

    def __post_init__(self) -> None:
        checks = [
            ("velocity_gain", 0 <= self.velocity_gain <= 1.5, "between 0 and 1.5"),
            ("reach_share", 0.1 <= self.reach_share <= 1.0, "between 0.1 and 1"),
            ("min_reach_px", 1 <= self.min_reach_px <= self.max_reach_px, "≥ 1, ≤ max_reach_px"),
            ("iterations", 1 <= self.iterations <= 10, "between 1 and 10"),
            ("min_pixels", 1 <= self.min_pixels, "≥ 1"),
            ("min_peak_share", 0 <= self.min_peak_share <= 1, "between 0 and 1"),
            ("rescan_share", 0 <= self.rescan_share <= 1, "between 0 and 1"),
            ("merge_share", 0 < self.merge_share <= 2, "in (0, 2]"),
            ("merged_area_share", 1 < self.merged_area_share, "> 1"),
        ]
        check_fields(self, "track.", checks)


def _homography_or_similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """3×3 map from src to dst points: a homography from ≥ 4, a similarity from 2-3."""
    if len(src) >= 4:
        h, _ = cv2.findHomography(src, dst, 0)
        if h is not None:
            return h
    if len(src) >= 2:
        a, _ = cv2.estimateAffinePartial2D(src, dst)
        if a is not None:
            return np.vstack([a, [0.0, 0.0, 1.0]])
    return None


def image_scale(neutral_xy: np.ndarray, xy: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(n,) how much larger the image is at each marker than on the neutral frame: the larger
    singular value of the Jacobian, at its neutral position, of the homography that takes the
    markers `use` (the reference markers found, 4 or more) from `neutral_xy` to `xy` (n, 2).
    A head nearer the camera is imaged larger; turned, the nearer side more, and foreshortened
    across the turn, not along it. NaN everywhere with fewer than 4 or no homography."""
    n = len(neutral_xy)
    if np.count_nonzero(use) < 4:
        return np.full(n, np.nan)
    h, _ = cv2.findHomography(neutral_xy[use], xy[use], 0)
    if h is None:
        return np.full(n, np.nan)
    x, y = neutral_xy[:, 0], neutral_xy[:, 1]
    w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    u = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w
    v = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w
    a, b = (h[0, 0] - u * h[2, 0]) / w, (h[0, 1] - u * h[2, 1]) / w
    c, d = (h[1, 0] - v * h[2, 0]) / w, (h[1, 1] - v * h[2, 1]) / w
    # The larger singular value of [[a, b], [c, d]], in closed form.
    t = a * a + b * b + c * c + d * d
    det = a * d - b * c
    return np.asarray(np.sqrt(0.5 * (t + np.sqrt(np.maximum(t * t - 4.0 * det * det, 0.0)))))


def _affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """2×3 least-squares affine map from src to dst (k ≥ 3 points, (k, 2) each)."""
    a = affine_fit(src, dst)
    if np.isnan(a[0, 0]):  # collinear points: the least-norm fit
        m, *_ = np.linalg.lstsq(np.hstack([src, np.ones((len(src), 1))]), dst, rcond=None)
        return np.asarray(m.T)
    return np.asarray(a)


def _apply_affine(a: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (k, 2) through the 2×3 affine map `a`."""
    return np.asarray(pts @ a[:, :2].T + a[:, 2])


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = pts @ h[:2, :2].T + h[:2, 2]
    w = pts @ h[2, :2] + h[2, 2]
    return q / w[:, None]


class Tracker:
    """Tracks a layout's markers from an identified neutral frame on.

    Parameters
    ----------
    layout : Layout
    neutral_xy : (n, 2) float, marker positions in the neutral frame (all found).
    neutral_peak : (n,) float, their peaks above background (8-bit units).
    neutral_diameter_px : (n,) float, their spot diameters.
    detect, params : DetectParams, TrackParams
    reflection_offset_px : (dx, dy) or None, the rig's second-reflection offset.
    centre_bias : (n, 2), (n, f, k, k, 2) or None: px to take off every reported centre, one per
        marker or a table over the sub-pixel phase (`spotmodel.centre_bias`), for the peak
        fraction of a spot among others and, when f = 2, of an isolated one.
    spots : (n, 4) or None, each marker's neutral spot: radius, edge blur (px), amplitude and
        background (`spotmodel`; NaN where unknown): each frame, the spot model is fitted to
        every marker with a known spot, starting from its last fitted shape, the other lights
        that reach its window held as their models, each starting from its centroid (a spot
        overlapped by another or by its reflection measured with that one's model
        subtracted); where a fit fails, an isolated spot's centroid less the centre bias is
        reported, a spot among others is not.
    reflection_model : spotmodel.Reflection or None, the second reflection's shape.
    pixel_floor : float, the session's pixel floor (8-bit units; 0 for none).
    """

    def __init__(
        self,
        layout: Layout,
        neutral_xy: np.ndarray,
        neutral_peak: np.ndarray,
        neutral_diameter_px: np.ndarray,
        detect: DetectParams,
        params: TrackParams,
        reflection_offset_px: tuple[float, float] | None = None,
        centre_bias: np.ndarray | None = None,
        spots: np.ndarray | None = None,
        reflection_model: Reflection | None = None,
        pixel_floor: float = 0.0,
        neutral_image: np.ndarray | None = None,
    ):
        self.layout, self.detect, self.params = layout, detect, params
        self.neutral_xy = np.asarray(neutral_xy, dtype=np.float64).copy()
        self.neutral_peak = np.asarray(neutral_peak, dtype=np.float64).copy()
        self.peak = self.neutral_peak.copy()  # each marker's peak when last found
        self.diameter = np.asarray(neutral_diameter_px, dtype=np.float64).copy()
        self.area = np.pi / 4.0 * self.diameter**2
        # Two markers closer than this (squared px) are on one spot.
        self.merge_d2 = (
            self.params.merge_share * 0.5 * (self.diameter[:, None] + self.diameter[None, :])
        ) ** 2
        # The second reflection's offset (dx, dy) as the kernels take it: NaN for a rig without.
        self.reflection = (
            np.full(2, np.nan)
            if reflection_offset_px is None
            else np.asarray(reflection_offset_px, dtype=np.float64)
        )
        self.xy = self.neutral_xy.copy()
        self.step_xy = np.zeros_like(self.xy)
        self.resid_xy = np.zeros_like(self.xy)  # last step less the head's motion
        self.found = np.ones(len(layout), dtype=bool)
        self.lost_for = np.zeros(len(layout), dtype=np.int64)  # frame periods since last found
        self.rigid = layout.rigid.copy()
        self.jaw, self.follows_jaw = layout.jaw & ~layout.rigid, layout.follows_jaw & ~layout.jaw
        d = np.hypot(*(self.neutral_xy[:, None] - self.neutral_xy[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        self.neutral_spacing = d.min(axis=1)
        self.head = np.eye(3)  # neutral view → current image
        self.disp_neutral = np.zeros_like(self.xy)  # lost markers' last offset, neutral view
        self.disp_camera = np.full_like(self.xy, np.nan)  # ... from the affine camera's view
        self.rescans = 0
        self.identity = IdentityCheck(layout, self.neutral_xy, detect)
        # What the second reflection pulls each measured centre by (`spotmodel.centre_bias`):
        # taken off what is reported, not off the tracker's own state.
        bias = np.zeros_like(self.xy) if centre_bias is None else np.asarray(centre_bias)
        n = len(self.xy)
        self.bias = np.ascontiguousarray(
            bias.reshape(n, 1, 1, 1, 2) if bias.ndim == 2 else bias, dtype=np.float64
        )
        self.spots = None if spots is None else np.asarray(spots, dtype=np.float64)
        # Each marker's spot as last fitted (r, s, a, b), which starts the next frame's fit.
        self.shape = None if self.spots is None else self.spots.copy()
        self.fittable = np.zeros(n, dtype=bool)
        # Each spot's image scale against the neutral frame's (`image_scale`), as of the last
        # frame: the spot fits' defocus follows it (`spotkernels.follow_blur`).
        self.growth = np.ones(n)
        if self.spots is not None:
            self.fittable = np.asarray(np.isfinite(self.spots).all(axis=1))
        self.pixel_floor = float(pixel_floor)
        self.skin = np.inf  # the face's background level (`share_out`), lowest seen so far
        # Its shape (gain, extra blur px, radius ratio); gain 0 when it was not fitted.
        r = reflection_model
        self.reflection_shape = (
            np.zeros(3) if r is None else np.array([r.gain, r.extra_blur_px, r.radius_ratio])
        )
        # The measurement's fixed inputs (`trackkernels`); without spots, NaN in their place.
        self._shape = np.full((n, 4), np.nan) if self.shape is None else self.shape
        self._spots = np.full((n, 4), np.nan) if self.spots is None else self.spots
        self._measure_params = MeasureParams(
            threshold=float(detect.threshold),
            dim_share=DIM_SHARE,
            dim_margin=DIM_MARGIN,
            dim_clear_lo=DIM_CLEAR[0],
            dim_clear_hi=DIM_CLEAR[1],
            reach_share=float(params.reach_share),
            min_reach_px=float(params.min_reach_px),
            max_reach_px=float(params.max_reach_px),
            iterations=int(params.iterations),
            min_pixels=int(params.min_pixels),
            window_half_px=int(detect.window_half_px),
            peak_fraction=float(detect.peak_fraction),
            isolated_peak_fraction=float(detect.isolated_peak_fraction),
            reflection_peak_margin=REFLECTION_PEAK_MARGIN,
            reflection_peak_slack=REFLECTION_PEAK_SLACK,
            fit_half_px=FIT_HALF_PX,
            fit_steps=FIT_STEPS,
            overlapped_fit_steps=OVERLAPPED_FIT_STEPS,
            shape_range=np.asarray(SHAPE_RANGE, dtype=np.float64),
            reflection=self.reflection,
            reflection_shape=np.asarray(self.reflection_shape, dtype=np.float64),
            pixel_floor=self.pixel_floor,
            with_spots=self.spots is not None,
            bias_tables=int(self.bias.shape[1]),
            reflection_ratio=float(detect.reflection_ratio),
            min_peak=float(detect.min_peak),
            min_peak_share=float(params.min_peak_share),
            merged_area_share=float(params.merged_area_share),
        )
        self.neutral_area = self.area.copy()
        if neutral_image is not None:
            # Each spot's area as a frame's share-out measures it (`_plausible` bounds it by
            # that): the detector's blob holds a bright marker's second reflection too where
            # the two touch above the threshold.
            share = 4.0 * self._measure(neutral_image, self.neutral_xy)[1]
            self.area = np.where(share >= params.min_pixels, share, self.area)
        self.neutral_area = self.area.copy()

    def _head_pose(self) -> np.ndarray:
        use = self.found & self.rigid
        if use.sum() < 4:
            use = self.found
        h = _homography_or_similarity(self.neutral_xy[use], self.xy[use])
        return self.head if h is None else h

    def predict(self, frames: int = 1) -> np.ndarray:
        """Where each marker should be `frames` frame periods after the last frame tracked.

        A marker tracked in the last frame is carried by its own last step; a lost marker is
        predicted where an affine camera, fitted to the found markers and the layout's 3-D
        positions, images it (plus its offset from there when last seen) — a turned head's lips
        are off the forehead's plane — or, with too few found markers, where the head pose (a
        homography of the reference markers) carries its last offset from the neutral position.
        """
        # The skull keeps its course over a gap; the jaw and lips turn back within a syllable,
        # so their own steps are carried one frame period at most.
        if frames <= SOFT_STEPS_MAX:
            pred = self.xy + self.params.velocity_gain * frames * self.step_xy
        else:
            steps = np.where(self.rigid, frames, SOFT_STEPS_MAX)
            pred = self.xy + self.params.velocity_gain * steps[:, None] * self.step_xy
        if not self.found.all():
            self.head = self._head_pose()
            lost = ~self.found
            pred[lost] = _apply_h(self.head, self.neutral_xy[lost] + self.disp_neutral[lost])
            cam = self._camera(self.xy, self.found)
            known = lost & ~np.isnan(self.disp_camera[:, 0])
            if cam is not None and known.any():
                pred[known] = self._image(cam, known) + self.disp_camera[known]
        return pred

    def _camera(self, xy: np.ndarray, found: np.ndarray) -> np.ndarray | None:
        """(4, 2) affine camera fitted to the found markers: image = [X 1] @ m, X the layout's
        3-D positions (mm); None with fewer than 6 found."""
        use = np.flatnonzero(found)
        if len(use) < 6:
            return None
        a = np.hstack([self.layout.xyz_mm[use], np.ones((len(use), 1))])
        m, *_ = np.linalg.lstsq(a, xy[use], rcond=None)
        return np.asarray(m)

    def _image(self, cam: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Where the affine camera `cam` images the layout's markers `which` (mask)."""
        return np.asarray(self.layout.xyz_mm[which] @ cam[:3] + cam[3])

    def step(self, image: np.ndarray, frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Track one frame, `frames` frame periods after the last one (2 after a dropped frame).

        Returns
        -------
        xy : (n, 2) float64 positions, NaN where not reported.
        found : (n,) bool, reported: found, and measured (a spot whose model did not fit is
            followed but not reported).
        """
        p = self.params
        frames = max(int(frames), 1)
        gain = p.velocity_gain * min(frames, SOFT_STEPS_MAX)
        pred = self.predict(frames)
        image = despike(image, pred)
        # The reference markers (well apart, on the skull) and the chin are found first: the
        # head motion they show in this frame carries the others, plus a share of their own
        # last step; and the lower lip rides on the jaw, whose motion in this frame is most of
        # the lip's when the mouth opens or closes fast. Markers' own steps alone mislead
        # whenever the head or the jaw speeds up, slows down or turns back.
        anchors = np.flatnonzero((self.rigid | self.jaw) & self.found)
        # Held: bright like the marker (not its dim second reflection), near its prediction.
        # An anchor not where its own motion put it (a dropped frame, a jolt): every marker
        # is found from its own motion first, then again from the anchors' (`observe`). Each
        # coarse pixel stands for 2×2. A share much larger than the marker's own spot is two
        # spots run together, against the spots' size in this frame (their median growth since
        # the neutral frame): closer to the camera, every spot grows.
        image = self._frame(image)
        self.growth[:] = image_scale(self.neutral_xy, self.xy, self.found & self.rigid)
        look = observe(
            image, self._unit(image), pred, anchors, gain, self.skin, self._markers(),
            self._measure_params,
        )  # fmt: skip
        self.skin = float(look.skin)  # the face's usual level: the lowest seen (`_measure`)
        pred, xy, count, peak, how = look.pred, look.xy, look.counts, look.peak, look.how
        enough = look.enough
        found = self._resolve_conflicts(xy, peak, pred, look.found, look.pairs, look.on_reflection)
        if np.count_nonzero(~found) > p.rescan_share * len(found):
            xy, found = self._rescan(image, pred, xy, found)
            how[:] = CENTROID  # whole-frame detection measures with the one peak fraction
        checked = self.identity.check(image, xy, found, how, self.found, frames)
        xy, found, how, hint = checked.xy, checked.found, checked.how, checked.hint
        if frames > 1 and not found.all():
            xy, found, how = self._look_again(image, pred, xy, found, how, frames)
        if frames > 1 and not checked.confirmed:
            # After a gap that the rule could not check, a moving marker is reported only where
            # its point is plainly its own: the lips may have moved by a spacing since.
            soft = np.flatnonzero(found & ~self.rigid)
            found[soft] &= self.identity.plainly_own(xy, found, soft, frames)
        back = np.flatnonzero(found & ~self.found & ~self.rigid)
        if len(back) and not checked.confirmed:
            # So too a marker found again after it was lost (hidden by a hand or a neighbour):
            # a spot coming back beside it may be a lost neighbour's.
            since = np.minimum(self.lost_for[back] + frames, LOST_REACH_FRAMES)
            have = found.copy()  # every marker with a point, the ones held back included
            # A point held back is no point: its spot may be a neighbour's still, and the
            # others are judged again without it.
            keep = np.ones(len(back), dtype=bool)
            while keep.any():
                own = self.identity.plainly_own(xy, found, back[keep], since[keep])
                if own.all():
                    break
                found[back[keep][~own]] = False
                keep[np.flatnonzero(keep)[~own]] = False
            held_back = back[~keep]
            # Where every marker has a point (the ones held back their measured spots), the
            # rule may still settle it: identified, completely, as the tracker has them.
            if len(held_back) and have.all() and self.identity.confirms(xy):
                found[held_back] = True
        # A step is only measured between two sightings: a lost marker's stored position is a
        # prediction, and a step from it would be a false velocity.
        rig_both = found & self.found & self.rigid
        moved = np.empty((0, 2))
        if rig_both.sum() >= 3:
            head = _affine(self.xy[rig_both], xy[rig_both])
            moved = _apply_affine(head, self.xy)
        # A lost marker stays at its prediction, or where the whole frame identified it (where
        # the tracker had none or another: looked for there next frame). A share's area is
        # averaged over frames: its count on the coarse grid varies with the spot's sub-pixel
        # phase. A fitted centre has no bias; a centroid has its peak fraction's. A spot its
        # model did not fit is followed (its centroid carries the track on) but not reported:
        # the centroid is no better, and dropping it from the tracker's state would send it
        # looking elsewhere.
        now = advance(
            xy, found, how, pred, hint, moved, frames, peak, count, enough, AREA_UPDATE,
            self.bias, self._markers(),
        )  # fmt: skip
        newly_lost = self.found & ~found
        if newly_lost.any():
            # Remember where it was relative to the face, to look for it there again.
            self._remember_offsets(newly_lost, self.xy[newly_lost])
        self.step_xy, self.resid_xy, self.xy = now.step_xy, now.resid_xy, now.xy
        self.lost_for = now.lost_for
        self.found = found
        if now.known.any():
            # A lost marker is predicted from its offset on the face: the hint's, now.
            self._remember_offsets(now.known, hint[now.known])
        # A place on the face is remembered only from a measured point.
        self.identity.update(xy, now.reported)
        return now.reported_xy, now.reported

    def _remember_offsets(self, which: np.ndarray, at: np.ndarray) -> None:
        """Keep the lost markers `which` (mask) at `at` (k, 2) as offsets on the face, from
        which `predict` places them: from their neutral positions through the head pose, and
        from where the affine camera images them, both of the tracker's present state."""
        inv = np.linalg.inv(self._head_pose())
        self.disp_neutral[which] = _apply_h(inv, at) - self.neutral_xy[which]
        cam = self._camera(self.xy, self.found)
        if cam is not None:
            self.disp_camera[which] = at - self._image(cam, which)

    def _plausible(self, count: np.ndarray, peak: np.ndarray, growth: float) -> np.ndarray:
        """(n,) bool: each marker's share-out (`count` coarse pixels, `peak`) is a spot of its
        own — enough pixels, not more than `growth` times its spot's recent area allows (two
        spots run together, suddenly; inf: no bound: a spot turning to the light or blurring
        as the head comes closer grows over many frames, and two that slowly come together
        are `_resolve_conflicts`'), bright like the marker."""
        return np.asarray(plausible(count, peak, growth, self._markers(), self._measure_params))

    def _look_again(
        self,
        image: np.ndarray,
        pred: np.ndarray,
        xy: np.ndarray,
        found: np.ndarray,
        how: np.ndarray,
        frames: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """After a gap, the markers not found where their motion put them are looked for where
        they last were on the face, as this frame's upper face places it, and kept where found
        there (and the identity check agrees)."""
        lost = np.flatnonzero(~found & ~self.rigid)
        at = self.identity.where(xy, found, lost)
        if at is None:
            return xy, found, how
        again = np.where(found[:, None], xy, pred)
        again[lost] = at
        xy2, count, peak, how2 = self._measure(image, again)
        ok = np.zeros(len(xy), dtype=bool)
        ok[lost] = self._plausible(count, peak, 1.5)[lost]
        # Each one found again must not sit on a marker found already.
        held = xy[found]
        d = np.hypot(*(xy2[:, None] - held[None]).transpose(2, 0, 1))
        ok &= ~(d.min(axis=1, initial=np.inf) < self.diameter)
        if not ok.any():
            return xy, found, how
        xy, found, how = xy.copy(), found.copy(), how.copy()
        xy[ok] = xy2[ok]
        ok[ok] = self.identity.plainly_own(xy, found, np.flatnonzero(ok), frames)
        xy[ok], how[ok], found[ok] = xy2[ok], how2[ok], True
        checked = self.identity.check(image, xy, found, how, self.found, frames)
        return checked.xy, checked.found, checked.how

    def _measure(self, image: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, ...]:
        """Share the bright pixels around `pred` out among the markers, then refine each centre.

        Markers tracked last frame share the pixels first; those that were lost may only take
        what no tracked marker claims, so a re-appearing marker never steals a spot. A marker
        that has dimmed (turned away from the light) has its own lower threshold
        (`DIM_SHARE` of its last peak, at least `DIM_MARGIN` above the pixel floor or the skin),
        eased in with the room around it (`DIM_CLEAR`) so that its share's area does not jump.
        A pixel is taken for a marker's second reflection up to what that reflection's peak may
        be (`REFLECTION_PEAK_MARGIN` times its gain times the marker's amplitude as last fitted,
        plus `REFLECTION_PEAK_SLACK`). Each share's centre is refined (the isolated peak
        fraction where no other light but its own reflection is near and a bias was measured
        for it; the share-out's centre where the fine one wandered over 2 px), deblended where
        another light overlaps it, and fitted with the spot model (again from the share-out's
        centre where the fit failed and the centroid went more than a pixel from it)
        (`trackkernels.measure_markers`).

        Returns sub-pixel centres (n, 2), share-out pixel counts (n,, on every other row and
        column), peaks above the local background (n,) and how each centre was measured (n,)
        int: FITTED, FIT_FAILED (a known spot the model did not fit), or a centroid with the
        isolated peak fraction (ISOLATED_CENTROID) or the other (CENTROID).
        """
        image = self._frame(image)
        xy, count, peak, how, level = measure_markers(
            image, self._unit(image), pred, self.skin, self._markers(), self._measure_params
        )
        # The face's usual level: the lowest seen (a flash only lifts it). Without a pixel
        # floor the skin shows (~20 here), and a threshold taken from it would lose the dimmest
        # turned markers that the same threshold keeps where the floor zeroed the skin.
        self.skin = min(self.skin, level)
        return xy, count, peak, how

    def _frame(self, image: np.ndarray) -> np.ndarray:
        """`image` as the compiled steps take it (C-contiguous, read-only); ParameterError when
        it is smaller than the window a centre is refined in."""
        h, w = image.shape
        side = 2 * self.detect.window_half_px + 1
        if w < side or h < side:
            raise ParameterError(f"a {w}×{h} frame is smaller than the {side} px window")
        # Read-only, as a session's frames are, despiked or not: each kernel is loaded for one
        # kind of array, not two (a process pays tens of milliseconds to load each).
        out = np.ascontiguousarray(image)
        if out.flags.writeable:
            out = out.view()
            out.flags.writeable = False
        return out

    @staticmethod
    def _unit(image: np.ndarray) -> float:
        """The 8-bit unit in `image`'s values."""
        return 257.0 if image.dtype == np.uint16 else 1.0

    def _markers(self) -> Markers:
        """The per-marker state the compiled steps read (`trackkernels.Markers`)."""
        return Markers(
            self.found, self.xy, self.resid_xy, self.rigid, self.jaw, self.follows_jaw,
            self.diameter, self.area, self.neutral_area, self.merge_d2, self.peak,
            self.neutral_peak, self._shape, self._spots, self.fittable, self.lost_for,
            self.growth,
        )  # fmt: skip

    def _resolve_conflicts(
        self,
        xy: np.ndarray,
        peak: np.ndarray,
        pred: np.ndarray,
        found: np.ndarray,
        pairs: np.ndarray,
        on_reflection: np.ndarray,
    ) -> np.ndarray:
        """Two markers on one spot (`pairs` (k, 2) of found markers, `kernels.conflicts`): a
        marker tracked in the last frame wins over one that was lost, then the one predicted
        nearer. A spot where a brighter marker's second reflection falls (`on_reflection`) is
        that reflection, not a marker."""
        found = found.copy()
        nearness = None
        for a, b in pairs.tolist():
            if found[a] and found[b]:
                # A marker that was lost does not take a tracked one's spot; of two tracked
                # ones the nearer the camera covers the other; failing that, the covered one
                # is the one that jumped off its course onto the other.
                if nearness is None:
                    nearness = self._nearness(xy, found)
                key_a = (not self.found[a], -nearness[a], float(np.hypot(*(xy[a] - pred[a]))))
                key_b = (not self.found[b], -nearness[b], float(np.hypot(*(xy[b] - pred[b]))))
                found[a if key_a > key_b else b] = False
        found &= ~on_reflection
        return found

    def _nearness(self, xy: np.ndarray, found: np.ndarray) -> np.ndarray:
        """(n,) how near each marker is to the camera (mm, larger is nearer; 0 everywhere when
        the pose cannot be told), from the layout's 3-D positions: an affine camera fitted to
        the found markers gives the viewing direction in head coordinates."""
        m = self._camera(xy, found)
        view = None if m is None else toward_camera(m)
        if view is None:
            return np.zeros(len(xy))
        return np.asarray(self.layout.xyz_mm @ view)

    def _rescan(
        self, image: np.ndarray, pred: np.ndarray, xy: np.ndarray, found: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Whole-frame detection, matched to the predictions by optimal assignment."""
        self.rescans += 1
        det = find_markers(image, self.detect)
        if len(det) == 0:
            return xy, found
        tol = np.clip(
            self.params.reach_share * self.neutral_spacing,
            self.params.min_reach_px,
            self.params.max_reach_px,
        )
        d2 = ((pred[:, None] - det.xy[None]) ** 2).sum(-1)
        cost = np.hstack([d2, np.diag(tol**2) + np.where(np.eye(len(pred)), 0, np.inf)])
        cost[~np.isfinite(cost)] = 1e18
        rows, cols = linear_sum_assignment(cost)
        xy, found = xy.copy(), np.zeros(len(pred), dtype=bool)
        real = cols < len(det)
        xy[rows[real]] = det.xy[cols[real]]
        found[rows[real]] = True
        return xy, found


class SeedTracker:
    """The original design's tracker, kept for comparison (``--method seed``).

    Each frame, the smallest distance between two points bounds the search square of every
    point (no point may move more than half way to another in one frame); the point's centre is
    found inside its square by the seed point finder; a point not found is not tracked in that
    frame (it is looked for again around its last position).
    """

    def __init__(self, neutral_xy: np.ndarray, detect: DetectParams):
        self.detect = detect
        self.xy = np.asarray(neutral_xy, dtype=np.float64).copy()
        self.rescans = 0

    def step(self, image: np.ndarray, frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
        from facecap.process.detect import as_8bit_float, find_markers_seed

        d = np.hypot(*(self.xy[:, None] - self.xy[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        side = max(int(d.min()), self.detect.min_size + 2)
        half = side // 2
        img = as_8bit_float(image)
        h, w = img.shape
        found = np.zeros(len(self.xy), dtype=bool)
        out = np.full_like(self.xy, np.nan)
        for i, (x, y) in enumerate(self.xy):
            x0, y0 = max(int(round(x)) - half, 0), max(int(round(y)) - half, 0)
            x1, y1 = min(int(round(x)) + half + 1, w), min(int(round(y)) + half + 1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            pts = find_markers_seed(img[y0:y1, x0:x1] > self.detect.threshold, self.detect)
            if len(pts):
                pts = pts + np.array([x0, y0])
                j = int(np.argmin(np.hypot(*(pts - (x, y)).T)))
                out[i] = pts[j]
                found[i] = True
        self.xy = np.where(found[:, None], out, self.xy)
        return out, found
