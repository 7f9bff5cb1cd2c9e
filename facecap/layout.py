"""Marker layouts: which markers a face wears, in which sections, standing for which MPEG-4 points.

A layout is data (TOML, see ``facecap/layouts/default.toml``), so a lab can describe its own marker
set, e.g. more reference markers for a least-squares rectification. Head coordinates are millimetres
on MPEG-4 axes: +x toward the subject's left, +y up, +z toward the camera.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import LayoutError
from facecap.paths import read_text_file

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


def _number(value: Any) -> bool:
    """A finite int or float (TOML's true and false are not numbers here)."""
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _vec3(value: Any, where: str) -> tuple[float, float, float]:
    if not (
        isinstance(value, Sequence)
        and not isinstance(value, str)
        and len(value) == 3
        and all(_number(v) for v in value)
    ):
        raise LayoutError(f"{where}: expected a list of 3 finite numbers, got {value!r}")
    x, y, z = (float(v) for v in value)
    return (x, y, z)


def _get(table: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """``table[key]`` checked to be of `kind`, in a message naming `where`."""
    value = table[key]
    want = {str: "text", bool: "true or false", list: "a list", dict: "a table"}
    if not isinstance(value, kind):
        kinds = kind if isinstance(kind, tuple) else (kind,)
        raise LayoutError(f"{where}{key} = {value!r} must be {' or '.join(want[k] for k in kinds)}")
    return value


def parse_layout(data: Mapping[str, Any], source: str) -> Layout:
    """Build a Layout from parsed TOML `data`; `source` names the file in error messages.

    Raises
    ------
    LayoutError
        A key missing or of the wrong type, a coordinate not finite; the message names the
        file, the marker and the key.
    """
    for key in ("sections", "markers"):
        if key not in data:
            raise LayoutError(f"{source}: missing key {key!r}")
    sections = tuple(_get(data, "sections", list, f"{source}: "))
    if not all(isinstance(s, str) for s in sections):
        raise LayoutError(f"{source}: sections = {list(sections)!r} must be a list of names")
    raw_markers = _get(data, "markers", list, f"{source}: ")
    markers = []
    for i, raw in enumerate(raw_markers):
        where = f"{source}: markers[{i}]"
        if not isinstance(raw, dict):
            raise LayoutError(f"{where} must be a table ([[markers]] with name, section, xyz_mm)")
        if "name" not in raw or "section" not in raw or "xyz_mm" not in raw:
            raise LayoutError(f"{where}: every marker needs name, section and xyz_mm")
        at = f"{where}."
        m: dict[str, Any] = {"fp": "", "rigid": False, "jaw": False, "follows_jaw": False} | raw
        for key in ("name", "section", "fp"):
            _get(m, key, str, at)
        for key in ("rigid", "jaw", "follows_jaw"):
            _get(m, key, bool, at)
        n = np.asarray(_vec3(m.get("normal", [0.0, 0.0, 1.0]), f"{where}.normal"))
        norm = float(np.linalg.norm(n))
        if not 0 < norm < math.inf:
            raise LayoutError(f"{where}.normal: must be a non-zero direction")
        if abs(norm - 1.0) < 1e-12:
            norm = 1.0  # already unit (a written layout): keep it bit for bit
        markers.append(
            Marker(
                name=m["name"],
                section=m["section"],
                fp=m["fp"],
                rigid=m["rigid"],
                xyz_mm=_vec3(m["xyz_mm"], f"{where}.xyz_mm"),
                normal=(n[0] / norm, n[1] / norm, n[2] / norm),
                jaw=m["jaw"],
                follows_jaw=m["follows_jaw"],
            )
        )
    derived_raw = _get({"derived_points": {}} | dict(data), "derived_points", dict, f"{source}: ")
    derived = {}
    for k, v in derived_raw.items():
        if not (isinstance(v, list) and all(isinstance(n, str) for n in v)):
            raise LayoutError(
                f"{source}: derived_points.{k} = {v!r} must be a list of marker names"
            )
        derived[str(k)] = tuple(v)
    size = data.get("reference_size_mm", 30.0)
    if not _number(size):
        raise LayoutError(f"{source}: reference_size_mm = {size!r} must be a number of mm > 0")
    top = {"name": source, "description": ""} | dict(data)
    return Layout(
        name=_get(top, "name", str, f"{source}: "),
        markers=tuple(markers),
        sections=sections,
        reference_size_mm=float(size),
        description=_get(top, "description", str, f"{source}: "),
        derived_points=derived,
    )


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_LAYOUT_KEYS = ("name", "description", "reference_size_mm", "sections", "markers", "derived_points")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key)


def _toml_value(value: Any, where: str) -> str:
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))  # shortest text that reads back to the same float
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are all TOML basic-string escapes
    if isinstance(value, Sequence | np.ndarray):
        return "[" + ", ".join(_toml_value(v, where) for v in value) + "]"
    raise LayoutError(f"{where}: cannot write {type(value).__name__} {value!r} as TOML")


def _toml_table(name: str, table: Mapping[str, Any]) -> list[str]:
    """`table` as ``[name]`` and its key = value lines, then its sub-tables."""
    plain = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
    nested = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    lines = ["", f"[{name}]"] if plain or not nested else []
    lines += [f"{_toml_key(k)} = {_toml_value(v, f'{name}.{k}')}" for k, v in plain.items()]
    for k, v in nested.items():
        lines += _toml_table(f"{name}.{_toml_key(k)}", v)
    return lines


def layout_toml(layout: Layout, extra: Mapping[str, Any] | None = None) -> str:
    """`layout` as layout-file TOML, the inverse of `parse_layout`.

    ``parse_layout(tomllib.loads(layout_toml(layout)), ...) == layout``: floats are written in
    full, a marker's defaults (``fp = ""``, ``rigid``, ``jaw``, ``follows_jaw`` false) are left
    out as in ``default.toml``.

    Parameters
    ----------
    layout : Layout
    extra : mapping, optional
        More top-level keys to write (str, int, float, bool, lists of them, and mappings, which
        become tables), e.g. a subject's FAPU distances; `parse_layout` ignores them.

    Raises
    ------
    LayoutError
        An `extra` key is one of the layout's own, or a value TOML cannot hold.
    """
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(_LAYOUT_KEYS))
    if clash:
        raise LayoutError(f"layout_toml: extra keys {clash} are the layout's own")
    lines = [
        f"name = {_toml_value(layout.name, 'name')}",
        f"description = {_toml_value(layout.description, 'description')}",
        f"reference_size_mm = {_toml_value(float(layout.reference_size_mm), 'reference_size_mm')}",
        f"sections = {_toml_value(list(layout.sections), 'sections')}",
    ]
    lines += [
        f"{_toml_key(k)} = {_toml_value(v, k)}"
        for k, v in extra.items()
        if not isinstance(v, Mapping)
    ]
    for m in layout.markers:
        lines += ["", "[[markers]]", f"name = {_toml_value(m.name, 'name')}"]
        lines.append(f"section = {_toml_value(m.section, m.name)}")
        if m.fp:
            lines.append(f"fp = {_toml_value(m.fp, m.name)}")
        for flag in ("rigid", "jaw", "follows_jaw"):
            if getattr(m, flag):
                lines.append(f"{flag} = true")
        lines.append(f"xyz_mm = {_toml_value([float(v) for v in m.xyz_mm], m.name)}")
        lines.append(f"normal = {_toml_value([float(v) for v in m.normal], m.name)}")
    if layout.derived_points:
        lines += _toml_table(
            "derived_points", {k: list(v) for k, v in layout.derived_points.items()}
        )
    for k, v in extra.items():
        if isinstance(v, Mapping):
            lines += _toml_table(_toml_key(k), v)
    return "\n".join(lines) + "\n"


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
    return parse_layout(read_layout_toml(p, "layout file", "--layout"), str(p))


def read_layout_toml(path: Path, what: str, option: str) -> dict[str, Any]:
    """The TOML of a layout-schema file (a layout, a subject file); LayoutError naming `what`
    and the `option` to check when it is missing or not TOML."""
    text = read_text_file(path, what, option, LayoutError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise LayoutError(f"{what} {path} is not valid TOML: {e}") from None
