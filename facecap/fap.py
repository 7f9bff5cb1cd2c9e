"""MPEG-4 Facial Animation Parameters: the table, the FAPU, and FAPs from marker displacements.

One definition serves both the synthetic ground truth (3-D displacements in head coordinates) and
processing (displacements in the rectified neutral view, in mm). Units, signs and feature points
follow ../shared/FAP.md: +x toward the subject's left, +y up; a FAP value is the displacement along
its axis, signed by its positive direction, divided by its FAPU (a neutral-face distance / 1024).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import Enum
from typing import Any

import numpy as np

from facecap.errors import ParameterError
from facecap.layout import Layout

N_FAPS = 68
#: Angle unit of the head rotation FAPs 48-50, radians.
AU_RAD = 1e-5


class Fapu(Enum):
    ES = "ES"  # eye separation
    ENS = "ENS"  # eye to nose
    MNS = "MNS"  # mouth to nose
    MW = "MW"  # mouth width
    IRISD = "IRISD"  # iris diameter


@dataclass(frozen=True)
class FapDef:
    """A FAP driven by one feature point's displacement along one axis.

    `sign` is +1 when the FAP's positive direction is the head axis' positive direction
    (+x subject's left, +y up), -1 when opposite.
    """

    number: int
    name: str
    fp: str
    axis: int  # 0 = x, 1 = y
    sign: int
    unit: Fapu
    unidirectional: bool = False


_X, _Y = 0, 1
_UP, _DOWN, _LEFT, _RIGHT = (_Y, 1), (_Y, -1), (_X, 1), (_X, -1)


def _f(n: int, name: str, fp: str, d: tuple[int, int], u: Fapu, uni: bool = False) -> FapDef:
    return FapDef(n, name, fp, d[0], d[1], u, uni)


#: Displacement FAPs a marker face can drive. Inner-lip FAPs 4-13 are taken from the outer-lip
#: feature points (8.x), which are what markers can carry; Xface copies them the other way round
#: when one of a pair is 0, so both are written. FAPs 41/42 (lift cheek, points 5.3/5.4) are driven
#: by the cheek markers 5.1/5.2 when a layout has no cheekbone markers.
FAP_TABLE: tuple[FapDef, ...] = (
    _f(3, "open_jaw", "2.1", _DOWN, Fapu.MNS, True),
    _f(4, "lower_t_midlip", "8.1", _DOWN, Fapu.MNS),
    _f(5, "raise_b_midlip", "8.2", _UP, Fapu.MNS),
    _f(6, "stretch_l_cornerlip", "8.3", _LEFT, Fapu.MW),
    _f(7, "stretch_r_cornerlip", "8.4", _RIGHT, Fapu.MW),
    _f(8, "lower_t_lip_lm", "8.5", _DOWN, Fapu.MNS),
    _f(9, "lower_t_lip_rm", "8.6", _DOWN, Fapu.MNS),
    _f(10, "raise_b_lip_lm", "8.7", _UP, Fapu.MNS),
    _f(11, "raise_b_lip_rm", "8.8", _UP, Fapu.MNS),
    _f(12, "raise_l_cornerlip", "8.3", _UP, Fapu.MNS),
    _f(13, "raise_r_cornerlip", "8.4", _UP, Fapu.MNS),
    _f(15, "shift_jaw", "2.1", _RIGHT, Fapu.MW),
    _f(31, "raise_l_i_eyebrow", "4.1", _UP, Fapu.ENS),
    _f(32, "raise_r_i_eyebrow", "4.2", _UP, Fapu.ENS),
    _f(33, "raise_l_m_eyebrow", "4.3", _UP, Fapu.ENS),
    _f(34, "raise_r_m_eyebrow", "4.4", _UP, Fapu.ENS),
    _f(35, "raise_l_o_eyebrow", "4.5", _UP, Fapu.ENS),
    _f(36, "raise_r_o_eyebrow", "4.6", _UP, Fapu.ENS),
    _f(37, "squeeze_l_eyebrow", "4.1", _RIGHT, Fapu.ES),
    _f(38, "squeeze_r_eyebrow", "4.2", _LEFT, Fapu.ES),
    _f(39, "puff_l_cheek", "5.1", _LEFT, Fapu.ES),
    _f(40, "puff_r_cheek", "5.2", _RIGHT, Fapu.ES),
    _f(41, "lift_l_cheek", "5.1", _UP, Fapu.ENS, True),
    _f(42, "lift_r_cheek", "5.2", _UP, Fapu.ENS, True),
    _f(51, "lower_t_midlip_o", "8.1", _DOWN, Fapu.MNS),
    _f(52, "raise_b_midlip_o", "8.2", _UP, Fapu.MNS),
    _f(53, "stretch_l_cornerlip_o", "8.3", _LEFT, Fapu.MW),
    _f(54, "stretch_r_cornerlip_o", "8.4", _RIGHT, Fapu.MW),
    _f(55, "lower_t_lip_lm_o", "8.5", _DOWN, Fapu.MNS),
    _f(56, "lower_t_lip_rm_o", "8.6", _DOWN, Fapu.MNS),
    _f(57, "raise_b_lip_lm_o", "8.7", _UP, Fapu.MNS),
    _f(58, "raise_b_lip_rm_o", "8.8", _UP, Fapu.MNS),
    _f(59, "raise_l_cornerlip_o", "8.3", _UP, Fapu.MNS),
    _f(60, "raise_r_cornerlip_o", "8.4", _UP, Fapu.MNS),
    _f(63, "raise_nose", "9.3", _UP, Fapu.ENS),
    _f(64, "bend_nose", "9.3", _RIGHT, Fapu.ENS),
)

#: Head rotation FAPs (unit AU = 1e-5 rad): pitch + down, yaw + toward the subject's left,
#: roll + toward the subject's right; the same signs as facecap's head pose angles.
HEAD_FAPS: tuple[tuple[int, str], ...] = ((48, "head_pitch"), (49, "head_yaw"), (50, "head_roll"))
#: Every FAP facecap writes, by number: its MPEG-4 name.
FAP_NAMES: dict[int, str] = {f.number: f.name for f in FAP_TABLE} | dict(HEAD_FAPS)


@dataclass(frozen=True)
class FapuProfile:
    """A subject's neutral-face distances in mm; each FAPU is one of them / 1024.

    The defaults are an average adult. MW0 is normally measured from the lip-corner markers.
    """

    es0_mm: float = 64.0  # eye separation (pupils)
    ens0_mm: float = 45.0  # eye line to the bottom of the nose
    mns0_mm: float = 17.0  # bottom of the nose to the mouth's middle line
    mw0_mm: float = 55.0  # mouth width, corner to corner
    irisd0_mm: float = 12.0  # iris diameter

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and 1.0 <= v <= 300.0):
                raise ParameterError(
                    f"FAPU profile: {f.name} = {v!r} must be a distance in mm (1-300)"
                )

    def unit_mm(self, unit: Fapu) -> float:
        """Size of one FAPU of kind `unit`, in mm."""
        d = {
            Fapu.ES: self.es0_mm,
            Fapu.ENS: self.ens0_mm,
            Fapu.MNS: self.mns0_mm,
            Fapu.MW: self.mw0_mm,
            Fapu.IRISD: self.irisd0_mm,
        }[unit]
        return d / 1024.0

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "FAPU profile") -> FapuProfile:
        """The profile of `d`'s distances (the defaults for those left out).

        Raises
        ------
        ParameterError
            An unknown key, or a value that is not a distance in mm (a number 1-300, not true
            or text); the message starts with `source`.
        """
        known = [f.name for f in fields(cls)]
        bad = sorted(set(d) - set(known))
        if bad:
            raise ParameterError(f"{source}: unknown key(s) {bad}; use {known}")
        for k, v in d.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not 1.0 <= v <= 300.0:
                raise ParameterError(f"{source}: {k} = {v!r} must be a distance in mm (1-300)")
        return cls(**{k: float(v) for k, v in d.items()})


def drivable_faps(layout: Layout) -> tuple[FapDef, ...]:
    """The displacement FAPs whose feature point `layout` carries, in FAP order."""
    return tuple(f for f in FAP_TABLE if layout.feature_point_weights(f.fp) is not None)


def faps_from_displacements(
    disp_mm: np.ndarray, layout: Layout, profile: FapuProfile
) -> tuple[tuple[FapDef, ...], np.ndarray]:
    """FAP values from marker displacements.

    Parameters
    ----------
    disp_mm : (frames, n, 2 or 3) float array
        Each marker's displacement from the neutral frame in head coordinates (x toward the
        subject's left, y up), mm. NaN where unknown.
    layout : Layout
        The layout the markers follow (n markers).
    profile : FapuProfile
        The subject's FAPU distances.

    Returns
    -------
    faps : tuple of FapDef
        The FAPs computed, in FAP order (see `drivable_faps`).
    values : (frames, len(faps)) float64
        FAP values in FAPU (not rounded). Unidirectional FAPs are clipped at 0.
    """
    d = np.asarray(disp_mm, dtype=np.float64)
    if d.ndim != 3 or d.shape[1] != len(layout) or d.shape[2] not in (2, 3):
        raise ValueError(f"disp_mm must be (frames, {len(layout)}, 2|3), got {d.shape}")
    faps = drivable_faps(layout)
    out = np.empty((d.shape[0], len(faps)))
    for j, f in enumerate(faps):
        w = layout.feature_point_weights(f.fp)
        assert w is not None  # drivable_faps kept only carried points
        # Only the point's own markers: another marker's NaN (lost) must not reach this FAP.
        own = np.flatnonzero(w)
        v = f.sign * (d[:, own, f.axis] @ w[own]) / profile.unit_mm(f.unit)
        out[:, j] = np.maximum(v, 0.0) if f.unidirectional else v
    return faps, out


def head_faps(yaw_pitch_roll_deg: np.ndarray) -> np.ndarray:
    """FAPs 48, 49, 50 (pitch, yaw, roll) in AU from (frames, 3) yaw, pitch, roll in degrees."""
    a = np.radians(np.asarray(yaw_pitch_roll_deg, dtype=np.float64)) / AU_RAD
    return a[:, [1, 0, 2]]
