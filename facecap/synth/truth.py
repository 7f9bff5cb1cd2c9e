"""The ground-truth file written beside a synthetic session: ``take.truth.npz``.

A NumPy ``.npz`` archive (``numpy.load``), format 1. Arrays, for F video frames and n markers in
layout order (pixel centres at integer coordinates; head coordinates mm, +x subject's left, +y up,
+z toward the camera; camera coordinates mm, OpenCV's x right, y down, z forward):

==================  ==============  =========================================================
``time_ns``         (F,) int64      each frame's timestamp in the session (mid-exposure)
``image_xy_px``     (F, n, 2)       where the frame shows each marker (also when hidden): through
                                    the lens (``dist_coeffs``) and, under a rolling shutter, at
                                    its row's exposure time
``visible``         (F, n) bool     the marker faces the camera, lies inside the image, and
                                    nothing covers it (the nose, a nearer marker, a hand) nor
                                    has it fallen off
``neutral_xy_px``   (F, n, 2)       the marker in the neutral (frame 0) view: head motion removed
``xyz_head_mm``     (F, n, 3)       marker positions in head coordinates
``disp_mm``         (F, n, 3)       displacement from the neutral face, head coordinates
``xyz_cam_mm``      (F, n, 3)       marker positions in camera coordinates
``head_ypr_deg``    (F, 3)          head yaw, pitch, roll (MPEG-4 signs: + left, down, right)
``head_shift_mm``   (F, 3)          head translation, head axes
``head_R``          (F, 3, 3)       head → camera rotation: X_cam = R · X_head + t
``head_t_mm``       (F, 3)          head → camera translation
``camera_matrix``   (3, 3)          intrinsics K (the lens: ``meta["dist_coeffs"]``)
``neutral_mm``      (n, 3)          this subject's neutral marker positions
``fap_numbers``     (K,) int        FAPs given in ``fap_values``, ascending
``fap_values``      (F, K) float    true FAP values (FAPU; AU for 48-50), not rounded, from
                                    `facecap.synth.truefaps` (not processing's code)
``meta_json``       str             JSON: format, scenario, seed, fps, width, height, frames,
                                    marker_names, sections, rigid, fapu_mm, subject,
                                    flash_frame, flash_time_ns, click_time_ns, click_sample,
                                    audio_start_ns, audio_rate_hz, neutral_s, params,
                                    artefacts (`synth.artefacts.Rig.info`: the names
                                    shown and each one's drawn setting), dist_coeffs
                                    (OpenCV's k1 k2 p1 p2 k3; [] for none)
==================  ==============  =========================================================

``subject`` (added within format 1; older files lack it) is who the face is, its true geometry
beside ``neutral_mm``: ``kind`` ``"default"`` (the face the processing was tuned on) or
``"population"`` (``facecap.synth.subject``), ``id`` (the population number, null for the
default), ``scale`` (face size against the layout's average face), ``reference_size_x_mm`` and
``reference_size_y_mm`` (the rigid plate's sides), ``reference_slope_deg`` (how far its plane
slopes back). A population subject adds ``sections`` (per section its ``width``, ``height`` and
``gap`` factors, on top of ``scale``; the plate's section only ``gap``), ``reference_shift_mm``
([x, y] of the plate against its average place), ``asymmetry`` (``left``/``right``: ``width``
factor and ``dy_mm``) and ``draws`` (draws until the layout's rule held). ``fapu_mm`` is that
subject's: for a population subject MW0 is its lip-corner distance, MNS0 its nose tip's height
over the mean of the mid-lip markers, ES0 and ENS0 the average face's times ``scale``. The
subject as a layout file: ``SynthTake.subject_layout()`` and ``facecap.layout.layout_toml``.

The truth of a take recorded from the synthetic camera (``facecap demo``) has the same arrays
for the frames the session holds, matched by timestamp (row i is the session's frame i, its
``time_ns`` the session's); ``click_sample`` is null there.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import SessionError

TRUTH_FORMAT = 1
TRUTH_SUFFIX = ".truth.npz"
#: Arrays of the whole take; every other array has one row per frame.
PER_TAKE = ("camera_matrix", "neutral_mm", "fap_numbers")


def truth_path(session_path: str | Path) -> Path:
    """Where the ground truth of `session_path` lives: ``take.mcap`` → ``take.truth.npz``."""
    p = Path(session_path)
    return p.with_name(p.stem + TRUTH_SUFFIX)


@dataclass(frozen=True)
class GroundTruth:
    time_ns: np.ndarray
    image_xy_px: np.ndarray
    visible: np.ndarray
    neutral_xy_px: np.ndarray
    xyz_head_mm: np.ndarray
    disp_mm: np.ndarray
    xyz_cam_mm: np.ndarray
    head_ypr_deg: np.ndarray
    head_shift_mm: np.ndarray
    head_R: np.ndarray
    head_t_mm: np.ndarray
    camera_matrix: np.ndarray
    neutral_mm: np.ndarray
    fap_numbers: np.ndarray
    fap_values: np.ndarray
    meta: dict[str, Any]

    def save(self, path: str | Path) -> None:
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "meta"}
        with open(path, "wb") as fh:
            np.savez_compressed(fh, meta_json=np.array(json.dumps(self.meta)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> GroundTruth:
        """Read a ground-truth file; SessionError if it is missing or not one."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise SessionError(
                f"ground truth {p} not found; synthesize the take with facecap synth"
            ) from None
        except (OSError, ValueError) as e:
            raise SessionError(f"{p} is not a facecap ground-truth file ({e})") from None
        names = [f.name for f in fields(cls) if f.name != "meta"]
        missing = [n for n in [*names, "meta_json"] if n not in data]
        if missing:
            raise SessionError(f"{p} is not a facecap ground-truth file (missing {missing})")
        meta = json.loads(str(data["meta_json"]))
        return cls(**{n: data[n] for n in names}, meta=meta)

    def at_frames(self, rows: np.ndarray, time_ns: np.ndarray, **meta: Any) -> GroundTruth:
        """The truth of some of this take's frames, as another session holds them.

        Parameters
        ----------
        rows : (F',) int
            This truth's frame numbers, one per frame of the other session, in its order.
        time_ns : (F',) int64
            Those frames' timestamps in the other session.
        **meta
            Keys of ``meta`` to replace or add (``frames`` is set to F').
        """
        rows = np.asarray(rows, dtype=np.intp)
        per_frame = {
            f.name: getattr(self, f.name)[rows]
            for f in fields(self)
            if f.name not in ("meta", "time_ns", *PER_TAKE)
        }
        return GroundTruth(
            time_ns=np.asarray(time_ns, dtype=np.int64),
            **per_frame,
            **{name: getattr(self, name) for name in PER_TAKE},
            meta=self.meta | {"frames": len(rows)} | meta,
        )

    def fap(self, number: int) -> np.ndarray:
        """(F,) true values of FAP `number`."""
        (j,) = np.flatnonzero(self.fap_numbers == number)
        return self.fap_values[:, j]
