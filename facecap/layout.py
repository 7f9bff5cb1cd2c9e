"""Marker layouts: which markers a face wears, in which sections, standing for which MPEG-4 points.

A layout is data (TOML, see ``facecap/layouts/default.toml``), so a lab can describe its own marker
set, e.g. more reference markers for a least-squares rectification. Head coordinates are millimetres
on MPEG-4 axes: +x toward the subject's left, +y up, +z toward the camera.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import LayoutError

DEFAULT_LAYOUT = "default"


@dataclass(frozen=True)
class Marker:
    """One marker of a layout.

    Attributes
    ----------
    name : str
        Unique name, e.g. ``"lip_corner_l"``.
    section : str
        The layout section it belongs to (sections are stacked top to bottom).
    fp : str
        MPEG-4 feature point it stands for (``"8.3"``), or ``""``.
    rigid : bool
        Moves only with the skull; rigid markers define the head pose.
    xyz_mm : tuple of float
        Neutral position in head coordinates, millimetres.
    normal : tuple of float
        Outward unit skin normal in head coordinates.
    jaw : bool
        On the jaw bone (the chin): its motion in a frame is the jaw's.
    follows_jaw : bool
        Rides on the jaw (the lower lip): tracking predicts it from the jaw markers' motion in
        the same frame, which is most of its own when the mouth opens fast.
    """

    name: str
    section: str
    fp: str
    rigid: bool
    xyz_mm: tuple[float, float, float]
    normal: tuple[float, float, float]
    jaw: bool = False
    follows_jaw: bool = False


@dataclass(frozen=True)
class Layout:
    """An ordered set of markers, grouped in sections listed from the top of the face down."""

    name: str
    markers: tuple[Marker, ...]
    sections: tuple[str, ...]
    reference_size_mm: float
    description: str = ""
    derived_points: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = [m.name for m in self.markers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise LayoutError(f"layout {self.name!r}: marker names repeat: {', '.join(dup)}")
        for m in self.markers:
            if m.section not in self.sections:
                raise LayoutError(
                    f"layout {self.name!r}: marker {m.name!r} is in section {m.section!r}, "
                    f"which is not in sections = {list(self.sections)}"
                )
        for fp, members in self.derived_points.items():
            missing = [n for n in members if n not in names]
            if missing or not members:
                raise LayoutError(
                    f"layout {self.name!r}: derived point {fp!r} names unknown markers {missing}"
                )
        if not self.reference_size_mm > 0:
            raise LayoutError(f"layout {self.name!r}: reference_size_mm must be > 0")

    def __len__(self) -> int:
        return len(self.markers)

    @cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    def index(self, name: str) -> int:
        """Position of the marker called `name`; LayoutError if the layout has none."""
        try:
            return self.names.index(name)
        except ValueError:
            raise LayoutError(f"layout {self.name!r} has no marker {name!r}") from None

    @cached_property
    def xyz_mm(self) -> np.ndarray:
        """(n, 3) float64 neutral marker positions in head coordinates, mm."""
        a = np.array([m.xyz_mm for m in self.markers], dtype=np.float64)
        a.setflags(write=False)
        return a

    @cached_property
    def normals(self) -> np.ndarray:
        """(n, 3) float64 outward unit normals in head coordinates."""
        a = np.array([m.normal for m in self.markers], dtype=np.float64)
        a.setflags(write=False)
        return a

    @cached_property
    def rigid(self) -> np.ndarray:
        """(n,) bool, True for markers that move only with the skull."""
        a = np.array([m.rigid for m in self.markers], dtype=bool)
        a.setflags(write=False)
        return a

    @cached_property
    def jaw(self) -> np.ndarray:
        """(n,) bool, True for markers on the jaw bone."""
        a = np.array([m.jaw for m in self.markers], dtype=bool)
        a.setflags(write=False)
        return a

    @cached_property
    def follows_jaw(self) -> np.ndarray:
        """(n,) bool, True for markers that ride on the jaw."""
        a = np.array([m.follows_jaw for m in self.markers], dtype=bool)
        a.setflags(write=False)
        return a

    @cached_property
    def section_index(self) -> np.ndarray:
        """(n,) int, each marker's section as an index into `sections`."""
        a = np.array([self.sections.index(m.section) for m in self.markers], dtype=np.int64)
        a.setflags(write=False)
        return a

    def feature_point_weights(self, fp: str) -> np.ndarray | None:
        """Weights (n,) that average the markers standing for MPEG-4 point `fp`, or None.

        A point is carried by one marker (its ``fp``) or derived as the mean of several
        (``[derived_points]``).
        """
        w = np.zeros(len(self.markers))
        if fp in self.derived_points:
            for n in self.derived_points[fp]:
                w[self.index(n)] = 1.0 / len(self.derived_points[fp])
            return w
        for i, m in enumerate(self.markers):
            if m.fp == fp:
                w[i] = 1.0
                return w
        return None


def _vec3(value: Any, where: str) -> tuple[float, float, float]:
    if not (isinstance(value, Sequence) and len(value) == 3):
        raise LayoutError(f"{where}: expected a list of 3 numbers, got {value!r}")
    try:
        x, y, z = (float(v) for v in value)
    except (TypeError, ValueError):
        raise LayoutError(f"{where}: expected a list of 3 numbers, got {value!r}") from None
    return (x, y, z)


def parse_layout(data: Mapping[str, Any], source: str) -> Layout:
    """Build a Layout from parsed TOML `data`; `source` names the file in error messages."""
    try:
        sections = tuple(str(s) for s in data["sections"])
        raw_markers = data["markers"]
    except KeyError as e:
        raise LayoutError(f"{source}: missing key {e.args[0]!r}") from None
    markers = []
    for i, m in enumerate(raw_markers):
        where = f"{source}: markers[{i}]"
        if "name" not in m or "section" not in m or "xyz_mm" not in m:
            raise LayoutError(f"{where}: every marker needs name, section and xyz_mm")
        n = np.asarray(_vec3(m.get("normal", [0.0, 0.0, 1.0]), f"{where}.normal"))
        norm = float(np.linalg.norm(n))
        if norm == 0:
            raise LayoutError(f"{where}.normal: must not be zero")
        markers.append(
            Marker(
                name=str(m["name"]),
                section=str(m["section"]),
                fp=str(m.get("fp", "")),
                rigid=bool(m.get("rigid", False)),
                xyz_mm=_vec3(m["xyz_mm"], f"{where}.xyz_mm"),
                normal=(n[0] / norm, n[1] / norm, n[2] / norm),
                jaw=bool(m.get("jaw", False)),
                follows_jaw=bool(m.get("follows_jaw", False)),
            )
        )
    derived = {str(k): tuple(str(n) for n in v) for k, v in data.get("derived_points", {}).items()}
    return Layout(
        name=str(data.get("name", source)),
        markers=tuple(markers),
        sections=sections,
        reference_size_mm=float(data.get("reference_size_mm", 30.0)),
        description=str(data.get("description", "")),
        derived_points=derived,
    )


def load_layout(path: str | Path | None = None) -> Layout:
    """Load a layout TOML file, or the built-in default layout when `path` is None.

    Raises
    ------
    LayoutError
        The file is missing, not TOML, or not a valid layout.
    """
    if path is None:
        text = resources.files("facecap.layouts").joinpath("default.toml").read_text("utf-8")
        return parse_layout(tomllib.loads(text), "default layout")
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text("utf-8"))
    except FileNotFoundError:
        raise LayoutError(f"layout file {p} not found; check the --layout path") from None
    except tomllib.TOMLDecodeError as e:
        raise LayoutError(f"layout file {p} is not valid TOML: {e}") from None
    return parse_layout(data, str(p))
