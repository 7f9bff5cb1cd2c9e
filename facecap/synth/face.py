"""The synthetic subject: a 3-D marker face with real depth and expressions of real magnitude.

Positions are millimetres in head coordinates (+x toward the subject's left, +y up, +z toward the
camera; the forehead reference square spans z = 0). An expression is a set of action weights; each
action moves named markers along fixed vectors, and the jaw rotates the lower face about the
temporomandibular axis, so the lower lip and chin swing down *and back* as a real jaw does.

Magnitudes (mm at weight 1, for the average face; they scale with a subject's face): inner brows
up 12, jaw opening 40 at the lower lip, mouth width 55 to 85 with a full smile, lip rounding brings
the lips 8-11 forward, cheek lift 6.

``Face.build`` makes the layout's average face with a little variation (the "default" subject);
``Face.from_subject`` a face drawn from the population (`facecap.synth.subject`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from facecap.fap import FapuProfile
from facecap.layout import Layout
from facecap.synth.subject import Anatomy, Subject

#: Action names and their ranges; weights outside are clipped.
ACTIONS: dict[str, tuple[float, float]] = {
    "brow_l": (0.0, 1.0),  # raise the subject's left brow
    "brow_r": (0.0, 1.0),
    "brow_squeeze": (0.0, 1.0),  # inner brows together and down (frown)
    "jaw": (0.0, 1.0),  # open the jaw
    "smile": (0.0, 1.0),  # spread the lips: corners out, up and back
    "pucker": (0.0, 1.0),  # round the lips: corners in, lips forward
    "upper_lip": (-1.0, 1.0),  # + raise the upper lip, - lower it
    "lower_lip": (-1.0, 1.0),  # + drop the lower lip, - press it up (bilabials)
    "cheek": (0.0, 1.0),  # lift the cheeks
    "nose": (0.0, 1.0),  # wrinkle the nose (tip up)
}

# Displacement (dx, dy, dz) mm per unit weight of an action, by marker name; "_l" and "_r" pairs
# are written once for the subject's left and mirrored (x negated) for the right.
_BASIS: dict[str, dict[str, tuple[float, float, float]]] = {
    "brow_l": {
        "brow_l_inner": (0, 12, 1),
        "brow_l_middle": (0, 10, 1),
        "brow_l_outer": (0, 7, 0.5),
    },
    "brow_squeeze": {"brow_l_inner": (-4, -3, 1), "brow_l_middle": (-2, -1.5, 0.5)},
    "smile": {
        "lip_corner_l": (15, 5, -6),
        "lip_upper_l": (6, 2, -2),
        "lip_lower_l": (6, 1, -2),
        "lip_upper_mid": (0, 1, -1),
        "lip_lower_mid": (0, 0, -1),
        "cheek_l": (2, 5, 1),
    },
    "pucker": {
        "lip_corner_l": (-9, 0, 7),
        "lip_upper_l": (-4, 0, 9),
        "lip_lower_l": (-4, 0, 8),
        "lip_upper_mid": (0, -1, 11),
        "lip_lower_mid": (0, 1, 10),
    },
    "upper_lip": {
        "lip_upper_mid": (0, 5, 1),
        "lip_upper_l": (0, 4.5, 0.5),
        "lip_corner_l": (0, 1.5, 0),
    },
    "lower_lip": {
        "lip_lower_mid": (0, -6, 1),
        "lip_lower_l": (0, -5, 0.5),
        "lip_corner_l": (0, -1, 0),
    },
    "cheek": {"cheek_l": (0, 6, 2)},
    "nose": {"nose_tip": (0, 2, -0.5)},
}
# Actions that move both sides; "brow_l" moves only the left, "brow_r" is its mirror.
_SYMMETRIC = {"brow_squeeze", "smile", "pucker", "upper_lip", "lower_lip", "cheek"}

# The average face's jaw rotates about the x axis through this point (y, z), mm; weight 1 opens
# it this far.
JAW_PIVOT_YZ_MM = Anatomy().jaw_pivot_yz_mm
JAW_MAX_DEG = 23.5
_JAW_WEIGHT = {
    "chin_l": 1.0,
    "lip_lower_mid": 1.0,
    "lip_lower_l": 1.0,
    "lip_corner_l": 0.45,
    "cheek_l": 0.05,
}


def _mirror(name: str) -> str | None:
    """The right-side twin of a left-side marker name, or None for a midline marker."""
    if "_l_" in name:
        return name.replace("_l_", "_r_")
    if name.endswith("_l"):
        return name[:-2] + "_r"
    return None


_FLIP_X = np.array([-1.0, 1.0, 1.0])


def _with_mirrors(table: Mapping[str, tuple[float, float, float]]) -> dict[str, np.ndarray]:
    """`table` plus each left-side entry mirrored onto its right-side twin."""
    out = {k: np.asarray(v, dtype=np.float64) for k, v in table.items()}
    for k, v in list(out.items()):
        twin = _mirror(k)
        if twin is not None:
            out.setdefault(twin, v * _FLIP_X)
    return out


def _basis(layout: Layout) -> np.ndarray:
    """(n_actions, n, 3) displacement per unit weight of each action, for the average face."""
    names = layout.names
    basis = np.zeros((len(ACTIONS), len(names), 3))
    for a, action in enumerate(ACTIONS):
        if action == "brow_r":
            table = {_mirror(k) or k: np.asarray(v) * _FLIP_X for k, v in _BASIS["brow_l"].items()}
        elif action in _SYMMETRIC:
            table = _with_mirrors(_BASIS[action])
        else:
            table = {k: np.asarray(v, dtype=np.float64) for k, v in _BASIS.get(action, {}).items()}
        for name, v in table.items():
            if name in names:
                basis[a, names.index(name)] = v
    return basis


def _jaw_weight(layout: Layout) -> np.ndarray:
    jw = dict(_JAW_WEIGHT) | {_mirror(k) or k: w for k, w in _JAW_WEIGHT.items()}
    return np.array([jw.get(n, 0.0) for n in layout.names])


def _mouth_width_mm(layout: Layout, neutral_mm: np.ndarray) -> float | None:
    """MW0: the lip corners' (8.3, 8.4) distance in x, or None without them."""
    w3, w4 = layout.feature_point_weights("8.3"), layout.feature_point_weights("8.4")
    if w3 is None or w4 is None:
        return None
    return float(np.abs((w3 - w4) @ neutral_mm[:, 0]))


#: MPEG-4's MNS0 runs from the nose's bottom (9.15), which no marker carries: on the average
#: face it lies this far (mm, times the face's scale) below the nose tip (9.3) over the mouth's
#: middle — so the average face's MNS0 is the standard default, 17 mm.
NOSE_TIP_OVER_BOTTOM_MM = 10.5


def _nose_to_mouth_mm(layout: Layout, neutral_mm: np.ndarray, scale: float) -> float | None:
    """MNS0 as the markers give it: the nose tip (9.3) over the mouth's middle (the mean of the
    mid lips 8.1, 8.2) in y, less `NOSE_TIP_OVER_BOTTOM_MM` × `scale`; None without them."""
    tip = layout.feature_point_weights("9.3")
    upper, lower = layout.feature_point_weights("8.1"), layout.feature_point_weights("8.2")
    if tip is None or upper is None or lower is None:
        return None
    height = float((tip - 0.5 * (upper + lower)) @ neutral_mm[:, 1])
    return height - NOSE_TIP_OVER_BOTTOM_MM * scale


@dataclass(frozen=True)
class Face:
    """A subject: neutral marker positions, normals, expression basis and FAPU.

    Attributes
    ----------
    layout : Layout
    neutral_mm : (n, 3) float64, neutral positions in head coordinates.
    normals : (n, 3) float64, unit outward normals.
    basis : (n_actions, n, 3) float64, displacement per unit action weight.
    jaw_weight : (n,) float64, how much of the jaw rotation each marker follows.
    fapu : FapuProfile of this subject.
    scale : float, the face's size against the layout's average face.
    anatomy : Anatomy, the jaw pivot, nose, eyes and skin of this face.
    subject : Subject or None, the population draw this face is (None: ``Face.build``'s).
    """

    layout: Layout
    neutral_mm: np.ndarray
    normals: np.ndarray
    basis: np.ndarray
    jaw_weight: np.ndarray
    fapu: FapuProfile
    scale: float = 1.0
    anatomy: Anatomy = field(default_factory=Anatomy)
    subject: Subject | None = None

    @classmethod
    def build(cls, layout: Layout, rng: np.random.Generator | None = None) -> Face:
        """The layout's average face, varied per subject when `rng` is given.

        The variation scales the face by 0.95-1.05 about the reference square and moves every
        non-rigid marker by about 0.8 mm (placement error); the reference square is a rigid plate
        of known size and stays exact.
        """
        neutral = np.array(layout.xyz_mm, dtype=np.float64)
        scale = 1.0
        if rng is not None:
            scale = float(rng.uniform(0.95, 1.05))
            soft = ~layout.rigid
            centre = neutral[layout.rigid].mean(axis=0) if layout.rigid.any() else np.zeros(3)
            neutral[soft] = centre + (neutral[soft] - centre) * scale
            neutral[soft] += rng.normal(0.0, 0.8, size=(int(soft.sum()), 3))
        mw0 = _mouth_width_mm(layout, neutral)
        fapu = FapuProfile(
            es0_mm=64.0 * scale,
            ens0_mm=45.0 * scale,
            mns0_mm=17.0 * scale,
            mw0_mm=55.0 * scale if mw0 is None else mw0,
        )
        return cls(
            layout,
            neutral,
            np.array(layout.normals),
            _basis(layout),
            _jaw_weight(layout),
            fapu,
            scale=scale,
        )

    @classmethod
    def from_subject(cls, layout: Layout, subject: Subject) -> Face:
        """The face of population `subject` (`facecap.synth.subject.draw_subject`).

        Its expressions move as far as the average face's times its scale; its FAPU are its own:
        MW0 the lip corners' distance, MNS0 the nose's bottom over the mouth's middle (from the
        nose tip, `NOSE_TIP_OVER_BOTTOM_MM` higher), ES0 and ENS0 the average face's times its
        scale.
        """
        s = subject.scale
        mw0 = _mouth_width_mm(layout, subject.neutral_mm)
        mns0 = _nose_to_mouth_mm(layout, subject.neutral_mm, s)
        fapu = FapuProfile(
            es0_mm=64.0 * s,
            ens0_mm=45.0 * s,
            mns0_mm=17.0 * s if mns0 is None else mns0,
            mw0_mm=55.0 * s if mw0 is None else mw0,
        )
        return cls(
            layout,
            np.array(subject.neutral_mm, dtype=np.float64),
            np.array(subject.normals, dtype=np.float64),
            _basis(layout) * s,
            _jaw_weight(layout),
            fapu,
            scale=s,
            anatomy=subject.anatomy,
            subject=subject,
        )

    @property
    def reference_size_mm(self) -> tuple[float, float]:
        """(x, y) sides of this face's reference plate, mm."""
        if self.subject is not None:
            return self.subject.plate_size_mm
        return (self.layout.reference_size_mm, self.layout.reference_size_mm)

    def info(self) -> dict[str, Any]:
        """What subject this is, JSON-ready (the ground truth's ``meta["subject"]``).

        Always ``kind`` ("default" or "population"), ``id`` (the population number, or None),
        ``scale``, ``reference_size_x_mm``, ``reference_size_y_mm``, ``reference_slope_deg``;
        a population subject adds its draws (`Subject.to_dict`).
        """
        if self.subject is not None:
            return self.subject.to_dict()
        x, y = self.reference_size_mm
        return {
            "kind": "default",
            "id": None,
            "scale": self.scale,
            "reference_size_x_mm": x,
            "reference_size_y_mm": y,
            "reference_slope_deg": 0.0,
        }

    def as_layout(self) -> Layout:
        """This subject as a layout: the layout's markers at this face's neutral positions.

        Names, sections, feature points and flags are the layout's; ``xyz_mm`` and ``normal``
        this face's; ``reference_size_mm`` the mean side of its plate (``info()`` has both).
        """
        markers = tuple(
            replace(
                m,
                xyz_mm=(float(p[0]), float(p[1]), float(p[2])),
                normal=(float(n[0]), float(n[1]), float(n[2])),
            )
            for m, p, n in zip(self.layout.markers, self.neutral_mm, self.normals, strict=True)
        )
        info = self.info()
        who = (
            f"population subject {info['id']}"
            if info["kind"] == "population"
            else "the default synthetic subject"
        )
        return replace(
            self.layout,
            markers=markers,
            reference_size_mm=float(np.mean(self.reference_size_mm)),
            description=f"{self.layout.description} — {who}".lstrip(" —"),
        )

    def positions(self, actions: Mapping[str, np.ndarray], count: int = 1) -> np.ndarray:
        """Marker positions for action weights.

        Parameters
        ----------
        actions : mapping of action name to (count,) float arrays
            Missing actions are 0; weights are clipped to the action's range.
        count : int
            Number of instants t.

        Returns
        -------
        (t, n, 3) float64 positions in head coordinates, mm.
        """
        w = np.zeros((count, len(ACTIONS)))
        for a, (name, (lo, hi)) in enumerate(ACTIONS.items()):
            if name in actions:
                w[:, a] = np.clip(np.asarray(actions[name], dtype=np.float64), lo, hi)
        p = self.neutral_mm[None] + np.einsum("ta,anc->tnc", w, self.basis)
        theta = np.radians(JAW_MAX_DEG) * w[:, list(ACTIONS).index("jaw")]
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        y0, z0 = self.anatomy.jaw_pivot_yz_mm
        y, z = p[..., 1] - y0, p[..., 2] - z0
        jw = self.jaw_weight[None]
        p[..., 1] += jw * (c * y - s * z - y)
        p[..., 2] += jw * (s * y + c * z - z)
        return p
