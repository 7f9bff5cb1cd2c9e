"""Check a lab's marker layout against what processing needs of it, before a take is recorded.

`facecap.layout.load_layout` already refuses a file that is not a layout (duplicate names, a
marker in an undeclared section, a missing key). :func:`check_layout` looks at a layout that
loads for what would make processing fail or guess on the face it describes, seen head-on:

- errors: no reference plate (fewer than 4 ``rigid`` markers, or all on one line); a declared
  section without markers; sections that do not lie wholly below one another (identification
  sorts markers into sections by height); two markers so close that their spots, at the marker
  size given, run together; two markers of one section almost but not exactly one above the other
  (identification reads equal template x as a column and otherwise orders by x); a marker facing
  away from the camera; ``follows_jaw`` markers without a ``jaw`` marker; a feature point that is
  not MPEG-4's ``group.index`` or that two markers claim.
- warnings: MPEG-4 feature points that no marker carries (their FAPs are not written), no lip
  corners (MW0 then comes from the default profile), a ``reference_size_mm`` that does not match
  the plate's marker spacing.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum
from itertools import pairwise

import numpy as np

from facecap.fap import FAP_TABLE
from facecap.layout import Layout

__all__ = ["DEFAULT_MARKER_MM", "Problem", "Severity", "check_layout"]

#: Marker diameter assumed when none is given (the usual 3-5 mm retro-reflective dots).
DEFAULT_MARKER_MM = 4.0
#: Spots are told apart when their centres are this many diameters apart (blur and the dim second
#: reflection widen a spot by about half a diameter each side).
SEPARATION_DIAMETERS = 2.5
#: Each section's lowest marker must be this far (mm) above the next section's highest.
SECTION_GAP_MM = 3.0
#: Markers of one section whose template x differ by less than this (but are not equal) are
#: neither a column nor clearly left and right of each other.
COLUMN_MM = 3.0
_FP = re.compile(r"(\d{1,2})\.(\d{1,2})")


class Severity(Enum):
    ERROR = "error"  # processing fails or may mislabel markers
    WARNING = "warning"  # processing runs, with less output or a default in place of a measure


@dataclass(frozen=True)
class Problem:
    """One finding of :func:`check_layout`: what is wrong, which markers, and what to do."""

    severity: Severity
    message: str

    def line(self) -> str:
        return f"{self.severity.value}: {self.message}"


def check_layout(layout: Layout, marker_mm: float = DEFAULT_MARKER_MM) -> list[Problem]:
    """Everything about `layout` that processing would fail on or have to guess, errors first.

    Parameters
    ----------
    layout : Layout
        A loaded layout (`facecap.layout.load_layout`).
    marker_mm : float
        The markers' diameter, mm: markers closer than 2.5 diameters head-on are reported.

    Returns
    -------
    list of Problem
        Empty when the layout is fit to use.
    """
    problems = [
        *_plate(layout),
        *_sections(layout),
        *_spacing(layout, marker_mm),
        *_columns(layout),
        *_facing(layout),
        *_jaw(layout),
        *_feature_points(layout),
    ]
    return sorted(problems, key=lambda p: p.severity is not Severity.ERROR)


def _error(message: str) -> Problem:
    return Problem(Severity.ERROR, message)


def _warning(message: str) -> Problem:
    return Problem(Severity.WARNING, message)


def _plate(layout: Layout) -> list[Problem]:
    rigid = layout.xyz_mm[layout.rigid]
    n = len(rigid)
    if n < 4:
        return [
            _error(
                f"reference plate: {n} rigid markers; the head pose needs at least 4 on a rigid "
                "plate (mark them rigid = true)"
            )
        ]
    spread = np.linalg.svd(rigid[:, :2] - rigid[:, :2].mean(axis=0), compute_uv=False)
    if spread[1] < 0.1 * spread[0]:
        return [_error("reference plate: the rigid markers lie on one line; spread them in 2-D")]
    gaps = np.linalg.norm(rigid[:, None] - rigid[None], axis=2)
    np.fill_diagonal(gaps, np.inf)
    spacing = float(np.median(gaps.min(axis=1)))
    if abs(spacing - layout.reference_size_mm) > 0.1 * layout.reference_size_mm:
        return [
            _warning(
                f"reference_size_mm = {layout.reference_size_mm:g}, but the rigid markers are "
                f"{spacing:.1f} mm apart: write the plate's measured size in both"
            )
        ]
    return []


def _sections(layout: Layout) -> list[Problem]:
    found = []
    ys = layout.xyz_mm[:, 1]
    filled = [s for s in layout.sections if any(m.section == s for m in layout.markers)]
    for s in layout.sections:
        if s not in filled:
            found.append(_error(f"section {s!r} has no markers; remove it from sections"))
    for upper, lower in pairwise(filled):
        low = ys[[m.section == upper for m in layout.markers]].min()
        high = ys[[m.section == lower for m in layout.markers]].max()
        if high > low - SECTION_GAP_MM:
            found.append(
                _error(
                    f"sections {upper!r} and {lower!r} overlap in height ({lower!r} reaches "
                    f"y = {high:g} mm, {upper!r} comes down to {low:g}): each section must lie "
                    f"wholly below the one before, {SECTION_GAP_MM:g} mm clear"
                )
            )
    return found


def _spacing(layout: Layout, marker_mm: float) -> list[Problem]:
    xy = layout.xyz_mm[:, :2]
    least = SEPARATION_DIAMETERS * marker_mm
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    found = []
    for i, j in zip(*np.nonzero(np.triu(d < least, k=1)), strict=True):
        a, b = layout.markers[i].name, layout.markers[j].name
        found.append(
            _error(
                f"markers {a} and {b} are {d[i, j]:.1f} mm apart head-on; {marker_mm:g} mm "
                f"markers need {least:g} mm ({SEPARATION_DIAMETERS:g} diameters) to be told apart"
            )
        )
    return found


def _columns(layout: Layout) -> list[Problem]:
    found = []
    for s in layout.sections:
        members = [m for m in layout.markers if m.section == s]
        for k, a in enumerate(members):
            for b in members[k + 1 :]:
                dx = abs(a.xyz_mm[0] - b.xyz_mm[0])
                if 0 < dx < COLUMN_MM:
                    found.append(
                        _error(
                            f"markers {a.name} and {b.name} (section {s!r}) are {dx:.1f} mm apart "
                            "in x: give them the same x (one above the other, a column) or "
                            f"place them at least {COLUMN_MM:g} mm apart in x"
                        )
                    )
    return found


def _facing(layout: Layout) -> list[Problem]:
    return [
        _error(f"marker {m.name}'s normal {m.normal} faces away from the camera (z ≤ 0)")
        for m in layout.markers
        if m.normal[2] <= 0
    ]


def _jaw(layout: Layout) -> list[Problem]:
    if layout.follows_jaw.any() and not layout.jaw.any():
        riders = ", ".join(m.name for m in layout.markers if m.follows_jaw)
        return [_error(f"{riders} follow the jaw, but no marker is on it (mark one jaw = true)")]
    return []


def _feature_points(layout: Layout) -> list[Problem]:
    found = []
    claimed: dict[str, list[str]] = {}
    for m in layout.markers:
        if not m.fp:
            continue
        if not _FP.fullmatch(m.fp):
            found.append(_error(f"marker {m.name}: fp {m.fp!r} is not an MPEG-4 point like 8.3"))
        claimed.setdefault(m.fp, []).append(m.name)
    for fp, names in claimed.items():
        if len(names) > 1:
            found.append(
                _error(f"feature point {fp} is claimed by {', '.join(names)}; one marker each")
            )
    uncovered: dict[str, list[int]] = {}
    for f in FAP_TABLE:
        if layout.feature_point_weights(f.fp) is None:
            uncovered.setdefault(f.fp, []).append(f.number)
    for fp, numbers in uncovered.items():
        faps = ", ".join(str(n) for n in numbers)
        found.append(_warning(f"no marker carries feature point {fp}: FAPs {faps} are not written"))
    if "8.3" in uncovered or "8.4" in uncovered:
        found.append(
            _warning("no lip corners (8.3, 8.4): MW0 is not measured, the profile's is used")
        )
    return found
