"""Real facial motion capture driving the synthetic face (``facecap synth --motion FILE``).

The file is an ``.npz`` with ``xyz_mm`` (frames, markers, 3) in head-like axes (+x subject's left,
+y up, +z toward the camera), ``marker_names`` and ``rate_hz`` — the AnimFace recording in
examples/data/animface/ is in this form. The capture's own head motion is removed by a rigid fit
(Kabsch) of its skull-fixed markers to its first frame; what is left, each facecap marker's
displacement from that frame, is added to the synthetic face after its neutral start, while the
scenario still moves the head. Frames are interpolated to any instant; after the last one the face
holds still.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facecap.errors import ParameterError
from facecap.layout import Layout

#: facecap marker → marker name in the AnimFace capture.
ANIMFACE_NAMES: dict[str, str] = {
    "brow_l_inner": "Leyebrow_Inside",
    "brow_l_middle": "Leyebrow_M",
    "brow_l_outer": "Leyebrow_Outside",
    "brow_r_inner": "Reyebrow_Inside",
    "brow_r_middle": "Reyebrow_M",
    "brow_r_outer": "Reyebrow_Outside",
    "cheek_l": "Lcheek_Down",
    "cheek_r": "Rcheek_Down",
    "nose_tip": "NoseHead",
    "lip_upper_mid": "Mouth_Up",
    "lip_lower_mid": "Mouth_Down",
    "lip_upper_l": "Mouth_UpL1",
    "lip_upper_r": "Mouth_UpR1",
    "lip_lower_l": "Mouth_DownL",
    "lip_lower_r": "Mouth_DownR",
    "lip_corner_l": "Mouth_Lend",
    "lip_corner_r": "Mouth_Rend",
    "chin_l": "Chin_L1",
    "chin_r": "Chin_R1",
}
#: Capture markers that move only with the skull.
ANIMFACE_RIGID = ("ForeHead_M", "ForeHead_L", "ForeHead_R", "NoseTop", "Leye_Inside", "Reye_Inside")


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation R (3, 3) and translation t (3,) with dst ≈ R · src + t (Kabsch)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cd - r @ cs


@dataclass(frozen=True)
class MocapMotion:
    """Per-marker displacements (frames, n, 3) mm at `rate_hz`, starting at take time `start_s`."""

    disp_mm: np.ndarray
    rate_hz: float
    start_s: float
    source: str

    @classmethod
    def load(cls, path: str | Path, layout: Layout, start_s: float) -> MocapMotion:
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                xyz = np.asarray(z["xyz_mm"], dtype=np.float64)
                names = [str(n) for n in z["marker_names"]]
                rate = float(z["rate_hz"])
        except FileNotFoundError:
            raise ParameterError(f"--motion file {p} not found") from None
        except (OSError, ValueError, KeyError) as e:
            raise ParameterError(
                f"--motion file {p} is not a motion capture .npz with xyz_mm, marker_names and "
                f"rate_hz ({e})"
            ) from None
        rigid = [names.index(n) for n in ANIMFACE_RIGID if n in names]
        if len(rigid) < 3:
            raise ParameterError(
                f"--motion file {p}: needs at least 3 of the skull markers {ANIMFACE_RIGID}"
            )
        # Take the capture's head motion out: every frame back onto frame 0's skull.
        steady = np.empty_like(xyz)
        for k in range(len(xyz)):
            r, t = rigid_fit(xyz[k, rigid], xyz[0, rigid])
            steady[k] = xyz[k] @ r.T + t
        disp = np.zeros((len(xyz), len(layout), 3))
        for i, name in enumerate(layout.names):
            src = ANIMFACE_NAMES.get(name)
            if src in names:
                disp[:, i] = steady[:, names.index(src)] - steady[0, names.index(src)]
        return cls(disp, rate, start_s, p.name)

    def displacement(self, t_s: np.ndarray) -> np.ndarray:
        """(t, n, 3) displacement at take times `t_s`: 0 before `start_s`, held after the end."""
        u = np.clip(
            (np.asarray(t_s, dtype=np.float64) - self.start_s) * self.rate_hz,
            0.0,
            len(self.disp_mm) - 1.0,
        )
        k = np.minimum(np.floor(u).astype(np.int64), len(self.disp_mm) - 2)
        f = (u - k)[:, None, None]
        return self.disp_mm[k] * (1.0 - f) + self.disp_mm[k + 1] * f


#: The AnimFace performer's markers that stand in for facecap's where a rule-keeping choice
#: differs from the motion mapping: their upper cheek markers lie wholly above the lips (the
#: lower ones, which follow the smile best, do not).
ANIMFACE_GEOMETRY_NAMES = ANIMFACE_NAMES | {"cheek_l": "Lcheek_Up", "cheek_r": "Rcheek_up"}
#: The reference plate put on the performer's forehead: side (mm) and slope back (degrees).
ANIMFACE_PLATE_MM = 30.0
ANIMFACE_PLATE_SLOPE_DEG = 12.0


def animface_layout(path: str | Path, base: Layout) -> Layout:
    """A real person's marker geometry as a layout: the AnimFace performer's first frame.

    Each of `base`'s markers sits where its AnimFace counterpart was (`ANIMFACE_GEOMETRY_NAMES`);
    the capture has no reference plate, so a flat 30 mm square is put on the forehead, centred
    on ``ForeHead_M`` and sloping back like the forehead there. Nobody chose these proportions:
    the brows lie 19 mm below the plate, the mouth is 74 mm wide, the face asymmetric.
    Head axes as facecap's: the plate's centre at (0, 65, 0), like the default layout's.
    """
    from dataclasses import replace

    with np.load(Path(path), allow_pickle=False) as z:
        xyz = np.asarray(z["xyz_mm"][0], dtype=np.float64)
        names = [str(n) for n in z["marker_names"]]
    centre = xyz[names.index("ForeHead_M")]
    slope = np.radians(ANIMFACE_PLATE_SLOPE_DEG)
    plate_rows = base.xyz_mm[base.rigid]
    plate_mid = plate_rows.mean(axis=0)
    half = 0.5 * ANIMFACE_PLATE_MM
    markers = []
    for m, p in zip(base.markers, base.xyz_mm, strict=True):
        if m.rigid:
            u = np.sign(p[:2] - plate_mid[:2]) * half  # the corner's side, in the plate
            corner = np.array([u[0], u[1] * np.cos(slope), -u[1] * np.sin(slope)])
            normal = (0.0, float(np.sin(slope)), float(np.cos(slope)))
            markers.append(replace(m, xyz_mm=_mm(corner), normal=normal))
        else:
            at = xyz[names.index(ANIMFACE_GEOMETRY_NAMES[m.name])]
            markers.append(replace(m, xyz_mm=_mm(at - centre)))
    return replace(base, name="animface-performer", markers=tuple(markers))


def _mm(v: np.ndarray) -> tuple[float, float, float]:
    """Relative to the plate's centre → head coordinates with the plate centre at (0, 65, 0)."""
    return (float(v[0]), float(v[1]) + 65.0, float(v[2]))
