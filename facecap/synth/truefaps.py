"""The synthetic truth's FAP values, worked out a second, deliberately plain way.

Processing computes FAPs with `facecap.fap`. If the truth came from the same code, a wrong sign,
unit or feature point there would agree with itself and pass every test; so the truth is computed
here from its own table, written out from ../shared/FAP.md (the MPEG-4 FAP and FAPU definitions),
one FAP at a time, and nothing is taken from `facecap.fap`.

The rules, restated from FAP.md:

- Head axes: +x toward the subject's own left, +y up, +z forward (toward the camera).
- A displacement FAP is its feature point's displacement from the neutral face along the FAP's
  axis, counted positive in the FAP's positive direction, divided by its FAP unit.
- A FAP unit (FAPU) is a neutral-face distance / 1024: ES0 eye separation, ENS0 eye to nose,
  MNS0 mouth to nose, MW0 mouth width (the x of the left outer lip corner 8.3 minus that of the
  right one 8.4).
- Unidirectional FAPs (3, 41, 42 here) are never negative.
- Head rotation FAPs 48 (pitch, + nodding down), 49 (yaw, + turning toward the subject's left),
  50 (roll, + tilting toward the subject's right) are angles in AU = 1e-5 rad.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from facecap.layout import Layout

#: A FAPU is a neutral-face distance divided by this.
FAPU_DIVISOR = 1024.0
#: Head rotation FAPs count angles in AU; one radian is this many.
AU_PER_RAD = 1e5

#: The distance behind each FAPU, by its key in a subject profile (``meta["fapu_mm"]``).
FAPU_DISTANCE = {"ES": "es0_mm", "ENS": "ens0_mm", "MNS": "mns0_mm", "MW": "mw0_mm"}

#: A FAP's positive direction as (head axis, sign): x is 0, y is 1; "left" is the subject's.
DIRECTION = {"up": (1, 1.0), "down": (1, -1.0), "left": (0, 1.0), "right": (0, -1.0)}


class TrueFap(NamedTuple):
    """One row of the table: a FAP and how the markers drive it."""

    number: int
    name: str
    unit: str  # key of FAPU_DISTANCE
    positive: str  # key of DIRECTION
    point: str  # the MPEG-4 feature point the FAP moves
    marker_point: str  # the feature point whose markers give its displacement
    unidirectional: bool = False


# Markers sit on the outer lip contour, so the inner-lip FAPs 4-13 (points 2.2-2.9) are given the
# outer-lip points' displacements (8.1-8.8): equal to FAPs 51-60, and both are written (FAP.md,
# rule 6). Cheek lift 41/42 moves the cheekbones 5.3/5.4; a marker face carries the cheeks
# 5.1/5.2, which stand in. Every other FAP is driven by its own point.
#
#        number  name                     unit   positive  point  marker_point
TABLE: tuple[TrueFap, ...] = (
    TrueFap(3, "open_jaw", "MNS", "down", "2.1", "2.1", unidirectional=True),
    TrueFap(4, "lower_t_midlip", "MNS", "down", "2.2", "8.1"),
    TrueFap(5, "raise_b_midlip", "MNS", "up", "2.3", "8.2"),
    TrueFap(6, "stretch_l_cornerlip", "MW", "left", "2.4", "8.3"),
    TrueFap(7, "stretch_r_cornerlip", "MW", "right", "2.5", "8.4"),
    TrueFap(8, "lower_t_lip_lm", "MNS", "down", "2.6", "8.5"),
    TrueFap(9, "lower_t_lip_rm", "MNS", "down", "2.7", "8.6"),
    TrueFap(10, "raise_b_lip_lm", "MNS", "up", "2.8", "8.7"),
    TrueFap(11, "raise_b_lip_rm", "MNS", "up", "2.9", "8.8"),
    TrueFap(12, "raise_l_cornerlip", "MNS", "up", "2.4", "8.3"),
    TrueFap(13, "raise_r_cornerlip", "MNS", "up", "2.5", "8.4"),
    TrueFap(15, "shift_jaw", "MW", "right", "2.1", "2.1"),
    TrueFap(18, "depress_chin", "MNS", "up", "2.10", "2.10"),
    TrueFap(31, "raise_l_i_eyebrow", "ENS", "up", "4.1", "4.1"),
    TrueFap(32, "raise_r_i_eyebrow", "ENS", "up", "4.2", "4.2"),
    TrueFap(33, "raise_l_m_eyebrow", "ENS", "up", "4.3", "4.3"),
    TrueFap(34, "raise_r_m_eyebrow", "ENS", "up", "4.4", "4.4"),
    TrueFap(35, "raise_l_o_eyebrow", "ENS", "up", "4.5", "4.5"),
    TrueFap(36, "raise_r_o_eyebrow", "ENS", "up", "4.6", "4.6"),
    TrueFap(37, "squeeze_l_eyebrow", "ES", "right", "4.1", "4.1"),
    TrueFap(38, "squeeze_r_eyebrow", "ES", "left", "4.2", "4.2"),
    TrueFap(39, "puff_l_cheek", "ES", "left", "5.1", "5.1"),
    TrueFap(40, "puff_r_cheek", "ES", "right", "5.2", "5.2"),
    TrueFap(41, "lift_l_cheek", "ENS", "up", "5.3", "5.1", unidirectional=True),
    TrueFap(42, "lift_r_cheek", "ENS", "up", "5.4", "5.2", unidirectional=True),
    TrueFap(51, "lower_t_midlip_o", "MNS", "down", "8.1", "8.1"),
    TrueFap(52, "raise_b_midlip_o", "MNS", "up", "8.2", "8.2"),
    TrueFap(53, "stretch_l_cornerlip_o", "MW", "left", "8.3", "8.3"),
    TrueFap(54, "stretch_r_cornerlip_o", "MW", "right", "8.4", "8.4"),
    TrueFap(55, "lower_t_lip_lm_o", "MNS", "down", "8.5", "8.5"),
    TrueFap(56, "lower_t_lip_rm_o", "MNS", "down", "8.6", "8.6"),
    TrueFap(57, "raise_b_lip_lm_o", "MNS", "up", "8.7", "8.7"),
    TrueFap(58, "raise_b_lip_rm_o", "MNS", "up", "8.8", "8.8"),
    TrueFap(59, "raise_l_cornerlip_o", "MNS", "up", "8.3", "8.3"),
    TrueFap(60, "raise_r_cornerlip_o", "MNS", "up", "8.4", "8.4"),
    TrueFap(61, "stretch_l_nose", "ENS", "left", "9.1", "9.1"),
    TrueFap(62, "stretch_r_nose", "ENS", "right", "9.2", "9.2"),
    TrueFap(63, "raise_nose", "ENS", "up", "9.3", "9.3"),
    TrueFap(64, "bend_nose", "ENS", "right", "9.3", "9.3"),
)

#: The head rotation FAPs, in the order `head_rotation_faps` returns them.
HEAD_ROTATION = ((48, "head_pitch"), (49, "head_yaw"), (50, "head_roll"))


def point_displacement(disp_mm: np.ndarray, layout: Layout, point: str) -> np.ndarray | None:
    """(F, 3) displacement of feature point `point`, or None when `layout` does not carry it.

    A layout carries a point as the mean of the markers its ``[derived_points]`` name for it
    (the chin bottom 2.1 as the middle of the two chin markers), or else as the marker whose
    ``fp`` it is (the first one, should several claim it).
    """
    if point in layout.derived_points:
        members = [layout.names.index(name) for name in layout.derived_points[point]]
        return disp_mm[:, members, :].mean(axis=1)
    for i, marker in enumerate(layout.markers):
        if marker.fp == point:
            return disp_mm[:, i, :]
    return None


def mouth_width_mm(layout: Layout, neutral_mm: np.ndarray) -> float | None:
    """MW0, the neutral mouth width: x of the left outer lip corner 8.3 minus the right's 8.4.

    `neutral_mm` is (n, 2 or 3) neutral marker positions in head coordinates. None when the
    layout lacks either corner.
    """
    left = point_displacement(np.asarray(neutral_mm)[None], layout, "8.3")
    right = point_displacement(np.asarray(neutral_mm)[None], layout, "8.4")
    if left is None or right is None:
        return None
    return float(left[0, 0] - right[0, 0])


def displacement_faps(
    disp_mm: np.ndarray, layout: Layout, fapu_mm: Mapping[str, float]
) -> tuple[list[int], np.ndarray]:
    """The displacement FAPs of `TABLE` whose marker point `layout` carries.

    Parameters
    ----------
    disp_mm : (F, n, 3) or (F, n, 2) float array
        Each marker's displacement from the neutral face, head coordinates, mm.
    layout : Layout
        The n markers' layout.
    fapu_mm : mapping
        The subject's neutral-face distances in mm under the keys of `FAPU_DISTANCE`
        (``es0_mm``, ``ens0_mm``, ``mns0_mm``, ``mw0_mm``).

    Returns
    -------
    numbers : list of int, in `TABLE` order (ascending)
    values : (F, len(numbers)) float64, in FAPU, not rounded
    """
    disp = np.asarray(disp_mm, dtype=np.float64)
    if disp.ndim != 3 or disp.shape[1] != len(layout) or disp.shape[2] not in (2, 3):
        raise ValueError(f"disp_mm must be (frames, {len(layout)}, 2|3), got {disp.shape}")
    numbers, columns = [], []
    for fap in TABLE:
        d = point_displacement(disp, layout, fap.marker_point)
        if d is None:
            continue
        axis, sign = DIRECTION[fap.positive]
        one_fapu_mm = fapu_mm[FAPU_DISTANCE[fap.unit]] / FAPU_DIVISOR
        value = sign * d[:, axis] / one_fapu_mm
        if fap.unidirectional:
            value = np.where(value < 0.0, 0.0, value)
        numbers.append(fap.number)
        columns.append(value)
    return numbers, np.stack(columns, axis=1) if columns else np.empty((len(disp), 0))


def _turn_about_y(angle_rad: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations about +y that turn the forward axis +z toward +x by `angle_rad`."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    r = np.zeros((len(c), 3, 3))
    r[:, 0, 0], r[:, 0, 2] = c, s
    r[:, 1, 1] = 1.0
    r[:, 2, 0], r[:, 2, 2] = -s, c
    return r


def _turn_about_x(angle_rad: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations about +x that turn the forward axis +z down (toward -y)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    r = np.zeros((len(c), 3, 3))
    r[:, 0, 0] = 1.0
    r[:, 1, 1], r[:, 1, 2] = c, -s
    r[:, 2, 1], r[:, 2, 2] = s, c
    return r


def head_rotation_faps(head_r_cam: np.ndarray, neutral_r_cam: np.ndarray) -> np.ndarray:
    """FAPs 48, 49, 50 (pitch, yaw, roll) in AU from the head's rotation since the neutral face.

    Parameters
    ----------
    head_r_cam : (F, 3, 3) float array
        Head → camera rotation at each frame (X_cam = R · X_head + t).
    neutral_r_cam : (3, 3) float array
        The same for the neutral, head-on face.

    Returns
    -------
    (F, 3) float64: pitch, yaw, roll in AU, in that order (FAP order).

    Notes
    -----
    ``neutral_r_cam.T @ head_r_cam`` is the head's rotation in the neutral head's axes: its
    columns are where the head's own x, y, z axes now point. The head turns by yaw, then pitch,
    then roll about its own forward axis (R = R_yaw · R_pitch · R_roll), so:

    - yaw: how far the face (the head's +z) has swung toward the subject's left (+x);
    - pitch: how far the face has dipped below the horizontal (toward -y);
    - roll: with yaw and pitch undone, how far the top of the head (+y) leans toward the
      subject's right (-x).
    """
    rel = np.einsum("ji,fjk->fik", np.asarray(neutral_r_cam), np.asarray(head_r_cam))
    face = rel[:, :, 2]  # where the face points
    yaw = np.arctan2(face[:, 0], face[:, 2])
    pitch = np.arctan2(-face[:, 1], np.hypot(face[:, 0], face[:, 2]))
    undo = np.swapaxes(_turn_about_y(yaw) @ _turn_about_x(pitch), 1, 2)
    top = (undo @ rel)[:, :, 1]  # where the top of the head points, yaw and pitch undone
    roll = np.arctan2(-top[:, 0], top[:, 1])
    return np.stack([pitch, yaw, roll], axis=1) * AU_PER_RAD


def true_faps(
    disp_mm: np.ndarray,
    layout: Layout,
    fapu_mm: Mapping[str, float],
    head_r_cam: np.ndarray,
    neutral_r_cam: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Every FAP of the synthetic truth: the displacement FAPs and the head rotation's.

    See `displacement_faps` and `head_rotation_faps` for the arguments.

    Returns
    -------
    numbers : (K,) int64, ascending
    values : (F, K) float64, FAPU (AU for 48-50), not rounded
    """
    numbers, values = displacement_faps(disp_mm, layout, fapu_mm)
    numbers += [n for n, _ in HEAD_ROTATION]
    values = np.concatenate([values, head_rotation_faps(head_r_cam, neutral_r_cam)], axis=1)
    order = np.argsort(numbers, kind="stable")
    return np.array(numbers, dtype=np.int64)[order], values[:, order]
