"""Synthetic subjects drawn from a population, so that tests can tell one face from another.

A population subject is the layout's average face, redrawn from a number: its size, each section's
width, height and height on the face, the forehead reference plate (its size, aspect, slope and
where it sits), a left/right asymmetry and every marker's placement. The draw is repeated, with the
same generator, until the layout's one rule holds in the neutral head-on view (`rule_violations`),
so subject N is the same face whatever take it appears in.

Head coordinates as in `facecap.synth.face`: mm, +x the subject's left, +y up, +z toward the camera.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from facecap.errors import LayoutError, ParameterError, check_fields
from facecap.layout import Layout
from facecap.synth.render import Camera

#: The generator stream of population subject N is ``default_rng([N, SUBJECT_STREAM])``.
SUBJECT_STREAM = 5
#: Shapes drawn at one scale before the scale too is drawn again.
SHAPE_DRAWS = 500


@dataclass(frozen=True)
class Anatomy:
    """What a face has besides markers, in head coordinates (mm): the defaults are the average face.

    Attributes
    ----------
    jaw_pivot_yz_mm : the jaw rotates about the x axis through this (y, z).
    nose_centre_mm, nose_radius_mm : the nose as an occluding sphere; its front is the nose tip.
    eyes_mm : the two eyes (where corneal glints appear), left then right.
    skin_centre_mm, skin_axes_mm : the faint skin as an ellipse about this centre, semi-axes x, y.
    """

    jaw_pivot_yz_mm: tuple[float, float] = (-20.0, -85.0)
    nose_centre_mm: tuple[float, float, float] = (0.0, -14.0, 6.0)
    nose_radius_mm: float = 14.0
    eyes_mm: tuple[tuple[float, float, float], ...] = ((32.0, 14.0, -12.0), (-32.0, 14.0, -12.0))
    skin_centre_mm: tuple[float, float, float] = (0.0, -5.0, -20.0)
    skin_axes_mm: tuple[float, float] = (80.0, 115.0)


@dataclass(frozen=True)
class Population:
    """How far population subjects differ from the layout's average face.

    Every draw is uniform in its range unless said otherwise.

    Attributes
    ----------
    scale : the whole face (positions, depth and expression magnitudes) about the head origin.
    proportion : each section's width and height about its own centre, independently, 1 ± this.
    gap : each section's vertical offset from the one above (for the plate, from the brows to
        its lower edge), 1 ± this times the average face's.
    plate_side_mm : each side of the rigid reference plate (scaled about its centroid).
    plate_aspect_max : the longer side over the shorter at most.
    plate_slope_deg : the plate's plane slopes back (top away from the camera) this much, about
        the head x axis through its centroid; its normals tilt up with it.
    plate_shift_mm : the plate sits this much higher or lower on the forehead; ``plate_x_mm``
        off the midline.
    placement_mm, placement_z_mm : each non-rigid marker's placement error, a normal of half
        this standard deviation clipped at this, in x and y and in z.
    asymmetry : the subject's left and right halves (markers off the midline) each widened by
        1 ± this about the section centre; ``asymmetry_mm`` each raised or lowered up to this.
    section_margin_mm, min_spacing_mm, frame_margin_px : the rule a draw must pass, see
        `rule_violations`.
    max_draws : draws tried before giving up (ParameterError).
    """

    scale: tuple[float, float] = (0.85, 1.15)
    proportion: float = 0.20
    gap: float = 0.20
    plate_side_mm: tuple[float, float] = (20.0, 60.0)
    plate_aspect_max: float = 1.3
    plate_slope_deg: tuple[float, float] = (0.0, 25.0)
    plate_shift_mm: float = 10.0
    plate_x_mm: float = 2.0
    placement_mm: float = 4.0
    placement_z_mm: float = 1.5
    asymmetry: float = 0.03
    asymmetry_mm: float = 1.5
    section_margin_mm: float = 3.0
    min_spacing_mm: float = 10.0  # 2.5 diameters of a 4 mm marker
    frame_margin_px: float = 8.0
    max_draws: int = 10_000

    def __post_init__(self) -> None:
        lo, hi = self.scale
        side_lo, side_hi = self.plate_side_mm
        slope_lo, slope_hi = self.plate_slope_deg
        checks = [
            ("scale", 0.0 < lo <= hi <= 3.0, "(low, high) with 0 < low ≤ high ≤ 3"),
            ("proportion", 0.0 <= self.proportion < 1.0, "between 0 and 1 (0.2 is ±20 %)"),
            ("gap", 0.0 <= self.gap < 1.0, "between 0 and 1 (0.2 is ±20 %)"),
            ("plate_side_mm", 0.0 < side_lo <= side_hi, "(low, high) mm with 0 < low ≤ high"),
            ("plate_aspect_max", self.plate_aspect_max >= 1.0, "≥ 1 (1 is a square)"),
            ("plate_slope_deg", 0.0 <= slope_lo <= slope_hi < 90.0, "(low, high) in [0, 90)"),
            ("plate_shift_mm", self.plate_shift_mm >= 0.0, "≥ 0"),
            ("plate_x_mm", self.plate_x_mm >= 0.0, "≥ 0"),
            ("placement_mm", self.placement_mm >= 0.0, "≥ 0"),
            ("placement_z_mm", self.placement_z_mm >= 0.0, "≥ 0"),
            ("asymmetry", 0.0 <= self.asymmetry < 1.0, "between 0 and 1 (0.03 is ±3 %)"),
            ("asymmetry_mm", self.asymmetry_mm >= 0.0, "≥ 0"),
            ("section_margin_mm", self.section_margin_mm >= 0.0, "≥ 0"),
            ("min_spacing_mm", self.min_spacing_mm >= 0.0, "≥ 0"),
            ("frame_margin_px", self.frame_margin_px >= 0.0, "≥ 0"),
            ("max_draws", self.max_draws >= 1, "≥ 1"),
        ]
        check_fields(self, "population ", checks)


POPULATION = Population()


@dataclass(frozen=True, eq=False)
class Subject:
    """One drawn subject: its true neutral geometry and the draws that made it.

    Compare subjects by their ``neutral_mm`` and `to_dict` (it holds arrays, so ``==`` is
    identity).

    Attributes
    ----------
    number : int, the population subject's number.
    scale : float, the face scale.
    neutral_mm : (n, 3) float64 neutral positions in head coordinates, layout order.
    normals : (n, 3) float64 unit outward normals (the plate's tilted by its slope).
    anatomy : Anatomy, moved with the face.
    sections : {section: {"width", "height", "gap"}} the proportions drawn (factors on top of
        `scale`; the plate's section has its own entries below instead).
    plate_size_mm : (x, y) sides of the reference plate.
    plate_slope_deg : float, how far it slopes back.
    plate_shift_mm : (x, y) where it sits against the average face's place for it.
    asymmetry : {"left"|"right": {"width", "dy_mm"}}.
    draws : int, how many draws it took to pass the rule.
    """

    number: int
    scale: float
    neutral_mm: np.ndarray
    normals: np.ndarray
    anatomy: Anatomy
    sections: dict[str, dict[str, float]]
    plate_size_mm: tuple[float, float]
    plate_slope_deg: float
    plate_shift_mm: tuple[float, float]
    asymmetry: dict[str, dict[str, float]]
    draws: int = 1
    population: Population = field(default=POPULATION)

    def to_dict(self) -> dict[str, Any]:
        """The draws, JSON-ready (what the ground truth's ``meta["subject"]`` holds)."""
        return {
            "kind": "population",
            "id": self.number,
            "scale": self.scale,
            "sections": self.sections,
            "reference_size_x_mm": self.plate_size_mm[0],
            "reference_size_y_mm": self.plate_size_mm[1],
            "reference_slope_deg": self.plate_slope_deg,
            "reference_shift_mm": list(self.plate_shift_mm),
            "asymmetry": self.asymmetry,
            "draws": self.draws,
        }


def _plate_section(layout: Layout) -> int:
    """The section of the rigid reference plate: the first, and all of it rigid."""
    if not layout.rigid.any():
        raise LayoutError(f"layout {layout.name!r}: a population subject needs rigid markers")
    plate = set(layout.section_index[layout.rigid].tolist())
    if plate != {0} or not layout.rigid[layout.section_index == 0].all():
        raise LayoutError(
            f"layout {layout.name!r}: a population subject needs the rigid markers to be the "
            f"first section ({layout.sections[0]!r}), all of it"
        )
    if len(layout.sections) < 2:
        raise LayoutError(f"layout {layout.name!r}: a population subject needs a face section")
    return 0


def _clipped_normal(rng: np.random.Generator, bound: float, size: tuple[int, ...]) -> np.ndarray:
    return np.clip(rng.normal(0.0, bound / 2.0, size), -bound, bound)


def _draw_once(
    layout: Layout, rng: np.random.Generator, pop: Population, number: int, s: float
) -> Subject:
    """Everything of a subject but its scale `s`."""
    x0, n0 = layout.xyz_mm, layout.normals
    sec, rigid = layout.section_index, layout.rigid
    out = np.empty_like(x0)
    sections: dict[str, dict[str, float]] = {}
    centre0: dict[int, np.ndarray] = {}
    centre: dict[int, np.ndarray] = {}
    prev = None
    for k, name in enumerate(layout.sections):
        idx = sec == k
        if k == 0 or not idx.any():
            continue
        c0 = x0[idx, :2].mean(axis=0)
        wx, wy = rng.uniform(1.0 - pop.proportion, 1.0 + pop.proportion, 2)
        g = 1.0
        cy = s * c0[1]  # the first face section stays where the head's scale puts it
        if prev is not None:
            g = float(rng.uniform(1.0 - pop.gap, 1.0 + pop.gap))
            cy = centre[prev][1] - s * (centre0[prev][1] - c0[1]) * g
        c = np.array([s * c0[0], cy])
        out[idx, 0] = c[0] + s * wx * (x0[idx, 0] - c0[0])
        out[idx, 1] = c[1] + s * wy * (x0[idx, 1] - c0[1])
        out[idx, 2] = s * x0[idx, 2]
        sections[name] = {"width": float(wx), "height": float(wy), "gap": g}
        centre0[k], centre[k] = c0, c
        prev = k
    first = min(centre)

    # Left/right asymmetry of the soft markers off the midline.
    asym: dict[str, dict[str, float]] = {}
    for side, on in (("left", x0[:, 0] > 0.5), ("right", x0[:, 0] < -0.5)):
        widen = float(rng.uniform(1.0 - pop.asymmetry, 1.0 + pop.asymmetry))
        dy = float(rng.uniform(-pop.asymmetry_mm, pop.asymmetry_mm))
        on = on & ~rigid
        cx = np.array([centre[k][0] for k in sec[on]])
        out[on, 0] = cx + (out[on, 0] - cx) * widen
        out[on, 1] += dy
        asym[side] = {"width": widen, "dy_mm": dy}

    soft = ~rigid
    out[soft, :2] += _clipped_normal(rng, pop.placement_mm, (int(soft.sum()), 2))
    out[soft, 2] += _clipped_normal(rng, pop.placement_z_mm, (int(soft.sum()),))

    # The plate: sides, slope, then its lower edge a drawn gap above the brows, shifted.
    lo_side, hi_side = pop.plate_side_mm
    w = float(rng.uniform(lo_side, hi_side))
    h = float(
        rng.uniform(max(lo_side, w / pop.plate_aspect_max), min(hi_side, w * pop.plate_aspect_max))
    )
    slope = float(rng.uniform(*pop.plate_slope_deg))
    g_plate = float(rng.uniform(1.0 - pop.gap, 1.0 + pop.gap))
    shift = (
        float(rng.uniform(-pop.plate_x_mm, pop.plate_x_mm)),
        float(rng.uniform(-pop.plate_shift_mm, pop.plate_shift_mm)),
    )
    p0 = x0[rigid]
    pc0 = p0.mean(axis=0)
    # The layout's plate (its unit: reference_size_mm) stretched to w × h, its depth kept.
    d = (p0 - pc0) * np.array([w, h, layout.reference_size_mm]) / layout.reference_size_mm
    t = np.radians(slope)
    back = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), np.sin(t)], [0.0, -np.sin(t), np.cos(t)]])
    d = d @ back.T
    bottom = centre[first][1] + s * (p0[:, 1].min() - centre0[first][1]) * g_plate + shift[1]
    pc = np.array([s * pc0[0] + shift[0], bottom - d[:, 1].min(), s * pc0[2]])
    out[rigid] = pc + d
    normals = np.array(n0)
    normals[rigid] = n0[rigid] @ back.T
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sections[layout.sections[0]] = {"gap": g_plate}

    anatomy = _move_anatomy(
        layout,
        out,
        s,
        sections[layout.sections[first]]["width"],
        centre[first][1] - s * centre0[first][1],
    )
    return Subject(
        number=number,
        scale=s,
        neutral_mm=out,
        normals=normals,
        anatomy=anatomy,
        sections=sections,
        plate_size_mm=(w, h),
        plate_slope_deg=slope,
        plate_shift_mm=shift,
        asymmetry=asym,
        population=pop,
    )


def _move_anatomy(
    layout: Layout, neutral_mm: np.ndarray, scale: float, brow_width: float, brow_dy_mm: float
) -> Anatomy:
    """The average anatomy moved with a drawn face: scaled, the nose behind its tip marker, the
    eyes under the first face section (the brows)."""
    a = Anatomy()
    nose = np.asarray(a.nose_centre_mm) * scale
    tip = layout.feature_point_weights("9.3")
    if tip is not None:
        nose = tip @ neutral_mm + scale * (np.asarray(a.nose_centre_mm) - tip @ layout.xyz_mm)
    eyes = tuple(
        (scale * brow_width * x, scale * y + brow_dy_mm, scale * z) for x, y, z in a.eyes_mm
    )
    return Anatomy(
        jaw_pivot_yz_mm=(scale * a.jaw_pivot_yz_mm[0], scale * a.jaw_pivot_yz_mm[1]),
        nose_centre_mm=(float(nose[0]), float(nose[1]), float(nose[2])),
        nose_radius_mm=scale * a.nose_radius_mm,
        eyes_mm=tuple((float(x), float(y), float(z)) for x, y, z in eyes),
        skin_centre_mm=(0.0, scale * a.skin_centre_mm[1], scale * a.skin_centre_mm[2]),
        skin_axes_mm=(scale * a.skin_axes_mm[0], scale * a.skin_axes_mm[1]),
    )


def neutral_view_mm(xyz_mm: np.ndarray, camera: Camera | None = None) -> np.ndarray:
    """(n, 2) where head-coordinate points image in the neutral head-on view, as mm on the plate.

    The pinhole view of `camera` (default: `Camera()`, 460 mm from the forehead) with the head
    unturned, its pixels scaled back to mm at the forehead's distance; +x the image's right (the
    subject's left), +y up.
    """
    cam = camera or Camera()
    r, t = cam.head_to_camera(np.zeros(3), np.zeros(3))
    xy = cam.project(np.asarray(xyz_mm, dtype=np.float64) @ r.T + t)
    k = cam.matrix
    mm_per_px = cam.distance_mm / cam.focal_px
    return np.stack([xy[:, 0] - k[0, 2], k[1, 2] - xy[:, 1]], axis=1) * mm_per_px


def rule_violations(
    layout: Layout,
    xyz_mm: np.ndarray,
    population: Population = POPULATION,
    camera: Camera | None = None,
    marker_diameter_mm: float = 4.0,
) -> list[str]:
    """Why neutral positions `xyz_mm` break the layout's rule in the head-on view ([] if not).

    The rule (`neutral_view_mm`): every section lies wholly below the one before, its highest
    marker at least ``section_margin_mm`` under the previous one's lowest; within a section,
    markers the layout puts apart in x (> 1 mm) keep its left-right order; no two markers are
    closer than ``min_spacing_mm``; every marker's disc images inside the frame with
    ``frame_margin_px`` to spare.
    """
    cam = camera or Camera()
    v = neutral_view_mm(xyz_mm, cam)
    names, sec, x0 = layout.names, layout.section_index, layout.xyz_mm[:, 0]
    bad: list[str] = []
    used = [k for k in range(len(layout.sections)) if (sec == k).any()]
    for a, b in itertools.pairwise(used):
        ia, ib = np.flatnonzero(sec == a), np.flatnonzero(sec == b)
        low, high = ia[np.argmin(v[ia, 1])], ib[np.argmax(v[ib, 1])]
        gap = v[low, 1] - v[high, 1]
        if gap < population.section_margin_mm:
            bad.append(
                f"section {layout.sections[b]!r} is not wholly below {layout.sections[a]!r}: "
                f"{names[high]} is {gap:.1f} mm under {names[low]} "
                f"(need {population.section_margin_mm:g})"
            )
    for k in used:
        idx = np.flatnonzero(sec == k)
        for i in idx:
            for j in idx:
                if x0[j] - x0[i] > 1.0 and not v[i, 0] < v[j, 0]:
                    bad.append(f"{names[i]} is not left of {names[j]} in the image")
    d = np.linalg.norm(v[:, None] - v[None], axis=-1)
    d[np.diag_indices(len(d))] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] < population.min_spacing_mm:
        bad.append(
            f"{names[i]} and {names[j]} are {d[i, j]:.1f} mm apart "
            f"(need {population.min_spacing_mm:g})"
        )
    r, t = cam.head_to_camera(np.zeros(3), np.zeros(3))
    xyz_cam = np.asarray(xyz_mm, dtype=np.float64) @ r.T + t
    xy = cam.project(xyz_cam)
    room = 0.5 * marker_diameter_mm * cam.focal_px / xyz_cam[:, 2] + population.frame_margin_px
    out = (xy[:, 0] < room) | (xy[:, 0] > cam.width - 1 - room)
    out |= (xy[:, 1] < room) | (xy[:, 1] > cam.height - 1 - room)
    bad += [
        f"{names[i]} images outside the {cam.width}x{cam.height} frame" for i in np.flatnonzero(out)
    ]
    return bad


def draw_subject(layout: Layout, number: int, population: Population = POPULATION) -> Subject:
    """Population subject `number` wearing `layout`: the same face for the same number.

    Draws from ``default_rng([number, SUBJECT_STREAM])``: the scale, then the rest until
    `rule_violations` finds nothing (a fresh scale after ``SHAPE_DRAWS`` failures). Rejecting
    the rest at a fixed scale keeps the scale uniform in its range: a small face is no rarer
    than a large one, though its markers are then more often spread wide (they must stay
    ``min_spacing_mm`` apart).

    Raises
    ------
    LayoutError
        The layout's rigid markers are not its first section (the plate to draw).
    ParameterError
        `number` is negative, or no draw passed the rule in ``population.max_draws``.
    """
    if number < 0:
        raise ParameterError(f"population subject {number} must be a number ≥ 0")
    _plate_section(layout)
    rng = np.random.default_rng([number, SUBJECT_STREAM])
    last: list[str] = []
    scale = float(rng.uniform(*population.scale))
    for draws in range(1, population.max_draws + 1):
        subject = _draw_once(layout, rng, population, number, scale)
        last = rule_violations(layout, subject.neutral_mm, population)
        if not last:
            return replace(subject, draws=draws)
        if draws % SHAPE_DRAWS == 0:
            scale = float(rng.uniform(*population.scale))
    raise ParameterError(
        f"population subject {number}: no face wearing layout {layout.name!r} kept the layout's "
        f"rule in {population.max_draws} draws (last: {last[0]}); loosen the Population ranges"
    )
