"""Synthetic subjects whose faces differ from the default layout's, for head-pose tests.

The synthetic renderer wears whatever layout it is given; a layout file of the same face is
what a lab would write for that subject. ``sloped_face`` is the face of issue 12: a forehead
plate of 44 × 34 mm sloping back 10°, brows 20 mm below it.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from facecap.layout import Layout, layout_toml, load_layout
from facecap.process.subject import subject_layout


def sloped_face(
    width_mm: float = 44.0, height_mm: float = 34.0, slope_deg: float = 10.0, flat: bool = False
) -> Layout:
    """The default layout's markers on a face with a `width_mm` × `height_mm` plate centred
    65 mm up, its top `slope_deg` further back than its bottom (`flat`: the same plate at z = 0,
    the depths a lab that did not measure the slope would write), brows 8 mm lower."""
    base = load_layout()
    s, c = np.sin(np.radians(slope_deg)), np.cos(np.radians(slope_deg))
    xyz, normals = np.array(base.xyz_mm), np.array(base.normals)
    for i, m in enumerate(base.markers):
        if m.rigid:
            up = 1.0 if "top" in m.name else -1.0
            side = 1.0 if "_l_" in m.name else -1.0
            xyz[i] = [side * width_mm / 2, 65.0 + up * height_mm / 2 * c, -up * height_mm / 2 * s]
            normals[i] = [0.0, s, c]
            if flat:
                xyz[i, 2] = 0.0
        elif m.section == "eyebrow":
            xyz[i, 1] -= 8.0
    return replace(subject_layout(base, xyz, normals), name=f"sloped-{width_mm:g}x{height_mm:g}")


def write_layout(layout: Layout, path: Path) -> Path:
    path.write_text(layout_toml(layout), encoding="utf-8")
    return path
