"""Identity checks in every tracked frame: a marker carried from frame to frame is checked
against the layout and the face, so a gap of dropped frames never leaves two markers swapped.

The checks, the cheaper one every frame:

- **The face.** An affine camera is fitted to the face above the mouth (reference, brows,
  cheeks, nose: what neither the jaw nor the lips move) on the layout's 3-D positions moved to
  where this subject's neutral frame has them (a face unlike the layout's would otherwise image
  the lower face tens of pixels apart under cameras fitted to different subsets of markers),
  held toward the last frame's camera where the markers found hardly spread in depth, and each
  moving marker's point is expressed as its offset (mm, in the face's plane) from where that
  camera images the marker's layout position. Where each marker was last seen on the face is
  remembered. If the points are much better explained with identities exchanged — a marker
  that took its neighbour's spot — they are exchanged back.
- **The layout's rule** (`identify`, the neutral frame's identification), where identities are
  at risk: after a gap, and while any marker is or just was lost. The tracker's points are
  identified afresh (or the whole frame's spots, when some markers are missing and the frame
  has the layout's count of them). Where that identification, complete and unambiguous, and
  agreeing on the reference markers (a rule that moves them took a stray for a marker),
  disagrees with the tracker's, the markers concerned are lost for the frame; one whose spot
  the rule finds under another's point is looked for there where the face agrees (nearer
  where it was last seen than where the point's holder was).
- **Found again.** A marker found after a gap or after it was lost is reported only where its
  point is plainly its own (`plainly_own`): near where it was, nearer there than any other
  marker, and within reach of every place it has been seen at on the face.

Either way a marker that cannot be told apart is reported lost, never as another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

from facecap.layout import Layout
from facecap.process.detect import DetectParams, find_markers
from facecap.process.identify import identify

#: Identities are exchanged back only where that leaves the points' squared distances to where
#: their markers were last seen at most this share of what they are as tracked ...
SWAP_SHARE = 0.5
#: ... and each point within this share of its new marker's nearest-neighbour spacing of where
#: that marker was last seen.
SWAP_REACH = 0.4
#: A frame whose every point lies within this share of its marker's nearest-neighbour spacing
#: of where that marker was last seen needs no search for exchanged identities.
NEAR_SHARE = 0.2
#: The face camera is fitted again without its worst marker if that one is off by more (px).
REFIT_PX = 1.0
#: The face camera's linear part is held toward the last frame's with the weight of markers
#: spread this much (mm², summed over them) in every direction.
CAMERA_PRIOR_MM2 = 100.0
#: ... a camera becomes that prior only where the markers it was fitted to spread this much in
#: depth (mm, root of their summed squares), as with the nose and cheeks: one held by its prior
#: would carry its own error on.
PRIOR_SPREAD_MM = 20.0
#: A marker whose skin is turned further than this from the camera (degrees) is hidden by the
#: face itself.
FACING_DEG = 60.0
#: A point within this (px) of the rule's is the rule's.
SAME_PX = 1.0


@njit(cache=True, nogil=True)
def affine_camera(
    xyz: np.ndarray,
    xy: np.ndarray,
    use: np.ndarray,
    refit_px: float,
    prior: np.ndarray,
    prior_mm2: float,
) -> np.ndarray:
    """(4, 2) least-squares affine camera, image = [X 1] @ m, from the markers `use` (n,) bool
    of 3-D positions `xyz` (n, 3) and image points `xy` (n, 2); fitted again without the worst
    one if it is off by more than `refit_px` and 7 or more are used. The camera's linear part
    is held toward `prior` (4, 2; NaN: none) with the weight of `prior_mm2` (mm², a sum of
    squared spreads): where the markers used hardly spread in some direction (the nose and
    cheeks hidden leave the forehead's plane), the prior, not noise, tells how that direction
    images. All NaN with fewer than 6 or a degenerate set."""
    n = xyz.shape[0]
    out = np.full((4, 2), np.nan)
    keep = use.copy()
    held = not np.isnan(prior[0, 0])
    for _ in range(2):
        ata = np.zeros((4, 4))
        atb = np.zeros((4, 2))
        if held:
            for a in range(3):
                ata[a, a] += prior_mm2
                atb[a, 0] += prior_mm2 * prior[a, 0]
                atb[a, 1] += prior_mm2 * prior[a, 1]
        count = 0
        for i in range(n):
            if not keep[i]:
                continue
            count += 1
            row = (xyz[i, 0], xyz[i, 1], xyz[i, 2], 1.0)
            for a in range(4):
                for b in range(4):
                    ata[a, b] += row[a] * row[b]
                atb[a, 0] += row[a] * xy[i, 0]
                atb[a, 1] += row[a] * xy[i, 1]
        if count < 6 or abs(np.linalg.det(ata)) < 1e-9:
            return out
        m = np.linalg.solve(ata, atb)
        out = m
        worst, worst_d = -1, refit_px
        for i in range(n):
            if not keep[i]:
                continue
            x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
            du = x * m[0, 0] + y * m[1, 0] + z * m[2, 0] + m[3, 0] - xy[i, 0]
            dv = x * m[0, 1] + y * m[1, 1] + z * m[2, 1] + m[3, 1] - xy[i, 1]
            d = math.hypot(du, dv)
            if d > worst_d:
                worst, worst_d = i, d
        if worst < 0 or count < 7:
            return m
        keep[worst] = False
    return out


@njit(cache=True, nogil=True)
def own_offsets(xyz: np.ndarray, xy: np.ndarray, which: np.ndarray, cam: np.ndarray) -> np.ndarray:
    """(k, 2) the markers `which` (indices) as offsets (mm, in the face's plane) from where the
    affine camera `cam` (4, 2) images their own layout positions `xyz` (n, 3)."""
    a, b, c, d = cam[0, 0], cam[0, 1], cam[1, 0], cam[1, 1]
    det = a * d - b * c
    out = np.empty((which.shape[0], 2))
    for k in range(which.shape[0]):
        i = which[k]
        u = xy[i, 0] - (xyz[i, 0] * a + xyz[i, 1] * c + xyz[i, 2] * cam[2, 0] + cam[3, 0])
        v = xy[i, 1] - (xyz[i, 0] * b + xyz[i, 1] * d + xyz[i, 2] * cam[2, 1] + cam[3, 1])
        # [u v] = [dx dy] @ [[a b], [c d]]
        out[k, 0] = (u * d - v * c) / det
        out[k, 1] = (v * a - u * b) / det
    return out


@njit(cache=True, nogil=True)
def all_near(
    xyz: np.ndarray,
    xy: np.ndarray,
    use: np.ndarray,
    last: np.ndarray,
    reach2: np.ndarray,
    cam: np.ndarray,
) -> bool:
    """Whether every marker `use` (n,) bool has its point within `reach2` (n,, squared mm) of
    where it was last seen on the face (`last`, (n, 2) offsets, `own_offsets` measure)."""
    which = np.flatnonzero(use)
    off = own_offsets(xyz, xy, which, cam)
    for k in range(which.shape[0]):
        i = which[k]
        du, dv = off[k, 0] - last[i, 0], off[k, 1] - last[i, 1]
        if du * du + dv * dv >= reach2[i]:
            return False
    return True


@njit(cache=True, nogil=True)
def remember(
    xyz: np.ndarray,
    xy: np.ndarray,
    found: np.ndarray,
    upper: np.ndarray,
    prior: np.ndarray,
    prior_mm2: float,
    last: np.ndarray,
    seen_lo: np.ndarray,
    seen_hi: np.ndarray,
) -> np.ndarray:
    """`IdentityCheck.update` compiled: where the `found` markers are on the face (`last`, by
    the upper face's `affine_camera` held toward `prior`; nothing without one), and the box of
    every place each has been seen at (`seen_lo`, `seen_hi`), all (n, 2) and updated in place.
    Returns the camera (all NaN: none)."""
    cam = affine_camera(xyz, xy, found & upper, REFIT_PX, prior, prior_mm2)
    if np.isnan(cam[0, 0]) or not found.any():
        return np.full((4, 2), np.nan)
    which = np.flatnonzero(found)
    off = own_offsets(xyz, xy, which, cam)
    for k in range(which.shape[0]):
        i = which[k]
        for c in range(2):
            last[i, c] = off[k, c]
            seen_lo[i, c] = np.minimum(seen_lo[i, c], off[k, c])
            seen_hi[i, c] = np.maximum(seen_hi[i, c], off[k, c])
    return cam


def toward_camera(cam: np.ndarray) -> np.ndarray | None:
    """(3,) unit direction from the head toward the camera, in head coordinates, of the
    affine camera `cam` (4, 2); None where its image axes are parallel."""
    view = np.cross(cam[:3, 0], cam[:3, 1])  # normal to the image plane
    norm = float(np.linalg.norm(view))
    if norm == 0.0:
        return None
    # Image y points down: the cross product of the image axes points away from the camera.
    return np.asarray(-view / norm)


@dataclass
class Checked:
    """One frame's identities after the check.

    xy, found, how : the tracker's points, found flags and measurement kinds, exchanged where
        identities were put right.
    hint : (n, 2) where a marker that lost its point should be looked for next frame (NaN: as
        usual).
    confirmed : the layout's rule identified the frame (every found marker is the rule's).
    """

    xy: np.ndarray
    found: np.ndarray
    how: np.ndarray
    hint: np.ndarray
    confirmed: bool = False


class IdentityCheck:
    """The face as each marker was last seen on it, and the checks of every frame.

    Parameters
    ----------
    layout : Layout
    neutral_xy : (n, 2) the neutral frame's points (every marker found).
    detect : DetectParams, for the whole-frame spots of the rule's check.
    """

    def __init__(self, layout: Layout, neutral_xy: np.ndarray, detect: DetectParams):
        self.layout, self.detect = layout, detect
        self.xyz = np.array(layout.xyz_mm, dtype=np.float64)  # writable, as `_fitted_to` makes it
        # Above the mouth: the sections before the one the lower lip is in.
        lower = layout.section_index[layout.follows_jaw | layout.jaw]
        self.upper = layout.section_index < (lower.min() if len(lower) else len(layout.sections))
        self.soft = ~layout.rigid
        self.normals = layout.normals
        self.xyz = self._fitted_to(np.asarray(neutral_xy, dtype=np.float64))
        gap = np.linalg.norm(self.xyz[:, None, :2] - self.xyz[None, :, :2], axis=-1)
        np.fill_diagonal(gap, np.inf)
        self.spacing_mm = gap.min(axis=1)
        self.near2 = (NEAR_SHARE * self.spacing_mm) ** 2
        n = len(layout)
        self.last = np.zeros((n, 2))  # where each marker was last seen on the face, mm
        # The box of every place each marker has been seen at on the face (mm): how far it
        # moves on the face, which bounds where it can be after it was lost for a while.
        self.seen_lo, self.seen_hi = np.zeros((n, 2)), np.zeros((n, 2))
        self.corrections = 0  # frames where identities were put right
        self.prior = np.full((4, 2), np.nan)  # the last frame's face camera
        self._spreads: dict[bytes, float] = {}
        self.update(np.asarray(neutral_xy, dtype=np.float64), np.ones(n, dtype=bool))

    def _fitted_to(self, neutral_xy: np.ndarray) -> np.ndarray:
        """(n, 3) the layout's positions moved in the face's plane to where this subject's
        neutral frame has them, as the upper face's camera sees it (the layout's depths kept).
        A face unlike the layout's leaves every camera fitted to a different subset of its
        markers imaging the lower face tens of pixels apart; fitted to the subject's own, they
        agree, and a marker's place on the face stays comparable from frame to frame."""
        none = np.full((4, 2), np.nan)
        cam = affine_camera(
            self.xyz, np.ascontiguousarray(neutral_xy), self.upper, np.inf, none, 0.0
        )
        if np.isnan(cam[0, 0]):
            return self.xyz
        at = self.xyz @ cam[:3] + cam[3]
        out = self.xyz.copy()
        out[:, :2] += (neutral_xy - at) @ np.linalg.inv(cam[:2])
        return out

    def camera(self, xy: np.ndarray, found: np.ndarray) -> np.ndarray | None:
        """(4, 2) affine camera of the upper face (`affine_camera`); None when too few."""
        m = affine_camera(
            self.xyz,
            np.ascontiguousarray(xy),
            found & self.upper,
            REFIT_PX,
            self.prior,
            CAMERA_PRIOR_MM2,
        )
        return None if np.isnan(m[0, 0]) else m

    def offsets(self, cam: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """(k, n, 2) each point of `xy` (k, 2) as an offset (mm, in the face's plane) from
        where `cam` images each marker's layout position."""
        at = self.xyz @ cam[:3] + cam[3]
        return np.asarray((xy[:, None, :] - at[None]) @ np.linalg.inv(cam[:2]))

    def _costs(self, cam: np.ndarray, points: np.ndarray, owners: np.ndarray) -> np.ndarray:
        """(k, m) squared distance (mm²) of each point of `points` (k, 2), taken as each of the
        markers `owners` (indices), from where that marker was last seen on the face."""
        return self._misfit(self.offsets(cam, points), owners)

    def _misfit(self, off: np.ndarray, owners: np.ndarray) -> np.ndarray:
        """(k, m) `_costs` of points already as `offsets` (k, n, 2)."""
        return np.asarray(((off[:, owners] - self.last[owners][None]) ** 2).sum(axis=-1))

    def where(self, xy: np.ndarray, found: np.ndarray, which: np.ndarray) -> np.ndarray | None:
        """(k, 2) where the markers `which` (indices) would be in this frame at their last
        places on the face, by the upper face's camera from the `found` points (None: too few
        found)."""
        cam = self.camera(xy, found)
        if cam is None:
            return None
        return np.asarray(self.xyz[which] @ cam[:3] + cam[3] + self.last[which] @ cam[:2])

    def plainly_own(
        self, xy: np.ndarray, found: np.ndarray, which: np.ndarray, frames: int | np.ndarray = 1
    ) -> np.ndarray:
        """(k,) bool: each of the markers `which` (indices) has its point in `xy` near where it
        was last seen on the face (within ``SWAP_REACH`` of its spacing, times the root of the
        `frames` since: one for all, or (k,) one each), within that reach of every place it has
        been seen at (the longer it was lost the farther it may have gone, but not beyond where
        it moves), clearly nearer where it was than where any other moving marker was
        (``SWAP_SHARE`` of the squared distance; the upper face's camera from the `found`),
        and not within that reach of where a moving marker without a point in this frame has
        been seen (the first spot back from under a hand may be either's)."""
        cam = self.camera(xy, found)
        if cam is None or len(which) == 0:
            return np.zeros(len(which), dtype=bool)
        owners = np.flatnonzero(self.soft)
        k = np.arange(len(which))
        off = self.offsets(cam, xy[which])  # (k, n, 2): each point as each marker
        cost = self._misfit(off, owners)
        own = np.searchsorted(owners, which)
        mine = cost[k, own].copy()
        cost[k, own] = np.inf
        reach2 = (SWAP_REACH * self.spacing_mm[which]) ** 2
        at = off[k, which]
        beyond = self._beyond(at, which)
        # A spot where a marker without a point this frame has been seen on the face may be
        # that one's (the first lip spot back from under a hand, say): told apart by neither.
        absent = np.flatnonzero(self.soft & ~found & self._facing(cam))
        theirs = (SWAP_REACH * self.spacing_mm[absent]) ** 2
        shared = (self._beyond(off[:, absent], absent) <= theirs).any(axis=1)
        return (
            (mine <= SWAP_SHARE * cost.min(axis=1))
            & (mine <= reach2 * frames)
            & (beyond <= reach2)
            & ~shared
        )

    def _facing(self, cam: np.ndarray) -> np.ndarray:
        """(n,) bool: each marker's skin faces the camera `cam` within ``FACING_DEG`` (a
        marker turned away is hidden by the face, not by a hand, and its spot is not there)."""
        view = toward_camera(cam)
        if view is None:
            return np.ones(len(self.xyz), dtype=bool)
        return np.asarray(self.normals @ view >= np.cos(np.radians(FACING_DEG)))

    def _beyond(self, at: np.ndarray, which: np.ndarray) -> np.ndarray:
        """(...) squared distance (mm²) of offsets `at` (..., 2), taken as the markers `which`
        (indices, the last axis of `at` but one), from the box of every place each has been
        seen at on the face."""
        lo, hi = self.seen_lo[which], self.seen_hi[which]
        return np.asarray(((np.maximum(lo - at, 0.0) + np.maximum(at - hi, 0.0)) ** 2).sum(-1))

    def confirms(self, xy: np.ndarray) -> bool:
        """The layout's rule identifies the points `xy` (n, 2), one for each marker, completely
        and as those markers."""
        ident = identify(np.asarray(xy, dtype=np.float64), self.layout)
        return bool(ident.complete and np.array_equal(ident.index, np.arange(len(xy))))

    def update(self, xy: np.ndarray, found: np.ndarray) -> None:
        """Remember where the `found` markers are on the face now (after `check`): `remember`;
        the face camera becomes the next frames' prior where it is determined in depth."""
        xy = np.ascontiguousarray(xy, dtype=np.float64)
        cam = remember(
            self.xyz,
            xy,
            found,
            self.upper,
            self.prior,
            CAMERA_PRIOR_MM2,
            self.last,
            self.seen_lo,
            self.seen_hi,
        )
        if not np.isnan(cam[0, 0]) and self._spread(found & self.upper) >= PRIOR_SPREAD_MM:
            # C-ordered as the first prior is: the kernels are loaded for one kind of array.
            self.prior = np.ascontiguousarray(cam)

    def _spread(self, use: np.ndarray) -> float:
        """The markers `use` (mask)'s least spread (mm, root of summed squares) about their
        centre in any direction, kept for each set of markers met."""
        key = use.tobytes()
        if key not in self._spreads:
            x = self.xyz[use] - self.xyz[use].mean(axis=0)
            least = np.linalg.svd(x, compute_uv=False)[-1] if len(x) >= 3 else 0.0
            self._spreads[key] = float(least)
        return self._spreads[key]

    def check(
        self,
        image: np.ndarray,
        xy: np.ndarray,
        found: np.ndarray,
        how: np.ndarray,
        was_found: np.ndarray,
        frames: int,
    ) -> Checked:
        """The checks of one frame (see the module notes); `was_found`: the last frame's."""
        n = len(xy)
        hint = np.full_like(xy, np.nan)
        # The rule's check costs several times a frame's tracking: it is made where identities
        # are at risk.
        if frames > 1 or not was_found.all() or not found.all():
            points: np.ndarray | None = xy
            if not found.all():
                det = find_markers(image, self.detect)
                points = det.xy if len(det) == n else None
            if points is not None:
                ident = identify(points, self.layout)
                at = points[ident.index] if ident.complete else xy
                wrong = found & ~(np.hypot(*(at - xy).T) < SAME_PX)
                # The reference markers, big and apart on the skull, are not what swaps: a rule
                # that finds them elsewhere took a stray for a marker.
                if ident.complete and not (wrong & ~self.soft).any():
                    self.corrections += int(wrong.any())
                    # A marker whose spot the rule finds under another's point looks for it
                    # there; a spot no tracked marker holds may be a stray, and is no guide.
                    d = np.hypot(*(at[:, None] - xy[None]).transpose(2, 0, 1))
                    d[:, ~found] = np.inf
                    np.fill_diagonal(d, np.inf)
                    nearest = d.min(axis=1)  # px from the rule's spot to a tracked point
                    taken = np.flatnonzero(nearest < SAME_PX)
                    cam = self.camera(xy, found)
                    if len(taken) and cam is not None:
                        # ... where the face agrees: nearer its own last place than its holder's.
                        holder = d[taken].argmin(axis=1)
                        off = self.offsets(cam, at[taken])
                        mine = np.diag(self._misfit(off, taken))
                        theirs = np.diag(self._misfit(off, holder))
                        taken = taken[mine <= SWAP_SHARE * theirs]
                    hint[taken] = at[taken]
                    if cam is not None and points is not xy:
                        # A lost marker whose spot the rule finds where no tracked marker is
                        # looks for it there, within reach of where it moves on the face (a
                        # glint elsewhere is no marker of the layout's).
                        free = np.flatnonzero(self.soft & ~found & (nearest >= SAME_PX))
                        off = own_offsets(self.xyz, np.ascontiguousarray(at), free, cam)
                        reach2 = (SWAP_REACH * self.spacing_mm[free]) ** 2
                        near = self._beyond(off, free) <= reach2
                        hint[free[near]] = at[free[near]]
                    return Checked(xy, found & ~wrong, how, hint, confirmed=True)
        cam = self.camera(xy, found)
        unchanged = Checked(xy, found, how, hint)
        # Every point near where its own marker was: no other marker can explain it better.
        if cam is None or all_near(self.xyz, xy, found & self.soft, self.last, self.near2, cam):
            return unchanged
        pts = np.flatnonzero(found & self.soft)
        if len(pts) < 2:
            return unchanged
        # A marker lost before this frame (hidden, say) has no recent place to claim a point by.
        owners = np.flatnonzero(self.soft & (found | was_found))
        cost = self._costs(cam, xy[pts], owners)
        rows, cols = linear_sum_assignment(cost)
        new, old = owners[cols], pts[rows]
        moved = new != old
        if not moved.any():
            return unchanged
        own = cost[rows, np.searchsorted(owners, old)]
        # Only a clear case: the exchanged identities must explain those points far better,
        # and each well: near where its new marker was, against its neighbours' spacing.
        fit = cost[rows[moved], cols[moved]]
        if fit.sum() > SWAP_SHARE * own[moved].sum() or np.any(
            fit > (SWAP_REACH * self.spacing_mm[new[moved]]) ** 2
        ):
            return unchanged
        self.corrections += 1
        out = Checked(xy.copy(), found.copy(), how.copy(), hint)
        out.found[old[moved]] = False
        out.xy[new[moved]] = xy[old[moved]]
        out.how[new[moved]] = how[old[moved]]
        out.found[new[moved]] = True
        return out
