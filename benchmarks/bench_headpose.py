"""Head pose and head-motion removal on faces unlike the layout's average (issue 12).

    python benchmarks/bench_headpose.py [--seconds 10] [--seed 3]

Every take runs end to end (synth → facecap process; outputs read back from OUT/). Per take:
head pose error RMS (yaw/pitch/roll, degrees) against the truth; "excursions": frames whose pose
is more than 0.3° or 1 mm off; the rectified (neutral-view) error RMS of the moving markers by
the frame's head angle (mm); on still takes, what head-motion removal adds to the tracking error
(RMS, mm). Faces and the layout file they are processed with:

- ``default``: the built-in face, its own layout;
- ``sloped``: a 44 × 34 mm plate sloping back 10°, brows 8 mm lower — with its exact layout,
  and with a flat-plate layout (right size, slope not measured);
- ``mild``: a 34 × 31 mm plate sloping 5° — with the default layout (30 × 30, flat);
- ``sloped --subject``: a second take (seed + 1) of the sloped face, flat layout, processed with
  the subject file of the first (where the code has ``--subject``), after the same take without.

The layouts are written here with a small writer of this script's own, so the script measures
older code the same way.
"""

from __future__ import annotations

import argparse
import tempfile
import tomllib
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import FacecapError
from facecap.layout import load_layout
from facecap.process.pipeline import ProcessParams, process_session
from facecap.synth import GroundTruth, SynthParams, synthesize
from facecap.synth.evaluate import (
    ANGLE_BINS_DEG,
    binned_rms,
    head_angle_deg,
    neutral_error_mm,
    read_track_arrays,
)


def face_data(width: float, height: float, slope_deg: float, brow_drop: float, flat: bool) -> dict:
    """The default layout's data with another forehead plate (centred 65 mm up) and brows."""
    d = tomllib.loads(resources.files("facecap.layouts").joinpath("default.toml").read_text())
    s, c = np.sin(np.radians(slope_deg)), np.cos(np.radians(slope_deg))
    for m in d["markers"]:
        if m.get("rigid"):
            up = 1.0 if "top" in m["name"] else -1.0
            side = 1.0 if "_l_" in m["name"] else -1.0
            z = 0.0 if flat else -up * height / 2 * s
            m["xyz_mm"] = [side * width / 2, 65.0 + up * height / 2 * c, z]
            m["normal"] = [0.0, s, c]
        elif m["section"] == "eyebrow":
            m["xyz_mm"][1] -= brow_drop
    d["name"] = f"{width:g}x{height:g}-{slope_deg:g}deg{'-flat' if flat else ''}"
    return d


def toml_text(d: dict) -> str:
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v))

    lines = [
        f"{k} = {val(v)}"
        for k, v in d.items()
        if not isinstance(v, (dict, list)) or k == "sections"
    ]
    for m in d["markers"]:
        lines += ["", "[[markers]]"] + [f"{k} = {val(v)}" for k, v in m.items()]
    lines += ["", "[derived_points]"] + [
        f'"{k}" = {val(v)}' for k, v in d["derived_points"].items()
    ]
    return "\n".join(lines) + "\n"


def score(res: Any, truth: GroundTruth, rigid: np.ndarray) -> dict[str, Any]:
    head_path = Path(res.tracks_path).with_name(
        Path(res.tracks_path).name.replace(".tracks.csv", ".head.csv")
    )
    head = np.genfromtxt(head_path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    fr = head["frame"].astype(int)
    ypr = np.stack([head["yaw"], head["pitch"], head["roll"]], axis=1).astype(float)
    shift = np.stack([head["tx"], head["ty"], head["tz"]], axis=1).astype(float)
    e = ypr - truth.head_ypr_deg[fr]
    es = shift - (truth.head_t_mm[fr] - truth.head_t_mm[fr[0]])
    off = (np.nanmax(np.abs(e), axis=1) > 0.3) | (np.linalg.norm(es, axis=1) > 1.0)
    frames, n = truth.visible.shape
    arrays = read_track_arrays(res.tracks_path, frames, n)
    err = neutral_error_mm(arrays["rxy"], truth)[:, ~rigid]
    mm_px = truth.xyz_cam_mm[0, ~rigid, 2] / truth.camera_matrix[0, 0]
    track = np.hypot(*(arrays["xy"] - truth.image_xy_px).transpose(2, 0, 1))[:, ~rigid] * mm_px
    flagged = (
        int(np.sum(head["quality"].astype(str) != "ok")) if "quality" in head.dtype.names else None
    )
    return {
        "pose": np.sqrt(np.nanmean(e**2, axis=0)),
        "shift": float(np.sqrt(np.nanmean(np.sum(es**2, axis=1)))),
        "excursions": int(off.sum()),
        "frames": len(fr),
        "flagged": flagged,
        "bins": binned_rms(err, head_angle_deg(truth.head_ypr_deg)),
        "rms": float(np.sqrt(np.nanmean(err**2))),
        "excess": float(np.sqrt(max(np.nanmean(err**2) - np.nanmean(track**2), 0.0))),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    faces = {
        "default": None,
        "sloped": face_data(44.0, 34.0, 10.0, 8.0, flat=False),
        "sloped-flat": face_data(44.0, 34.0, 10.0, 8.0, flat=True),
        "mild": face_data(34.0, 31.0, 5.0, 0.0, flat=False),
    }
    # (name, face rendered, layout processed with, scenario)
    runs = [
        ("default", "default", "default", "speech"),
        ("default", "default", "default", "turn30"),
        ("sloped, exact layout", "sloped", "sloped", "still"),
        ("sloped, exact layout", "sloped", "sloped", "turn30"),
        ("sloped, flat layout", "sloped", "sloped-flat", "still"),
        ("sloped, flat layout", "sloped", "sloped-flat", "turn30"),
        ("mild, default layout", "mild", "default", "still"),
        ("mild, default layout", "mild", "default", "turn30"),
    ]
    has_subject = "subject_path" in {f.name for f in fields(ProcessParams)}
    print(
        f"### Head pose and head-motion removal ({args.seconds:g} s takes, seed {args.seed}; "
        "still takes 12 s)"
    )
    print()
    bins = "".join(f" rectified mm {lo:g}–{min(hi, 45):g}° |" for lo, hi in ANGLE_BINS_DEG)
    print(
        "| face, layout | take | pose RMS y/p/r ° | shift RMS mm | excursions | flagged |"
        + bins
        + " still: added mm |"
    )
    print("|---|---|---|---|---|---|" + "---|" * len(ANGLE_BINS_DEG) + "---|")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        paths = {}
        for key, data in faces.items():
            if data is not None:
                paths[key] = root / f"{key}.toml"
                paths[key].write_text(toml_text(data))
        runs.append(("sloped, flat layout", "sloped", "sloped-flat", "turn30^"))
        if has_subject:
            runs.append(("sloped, flat, --subject", "sloped", "sloped-flat", "turn30+"))
        for name, face, lay, scen in runs:
            # ^: the next seed; +: the next seed with the first take's subject file.
            second = scen.endswith("+")
            seed = args.seed + (1 if scen[-1] in "+^" else 0)
            scen = scen.rstrip("+^")
            layout = load_layout(paths.get(face))
            seconds = 12.0 if scen == "still" else args.seconds
            tag = f"{face}-{scen}-{seed}"
            session = root / f"{tag}.mcap"
            if not session.exists():
                synthesize(scen, session, SynthParams(seconds=seconds, seed=seed), layout=layout)
            truth = GroundTruth.load(root / f"{tag}.truth.npz")
            p = ProcessParams(layout_path=None if lay == "default" else str(paths[lay]))
            if second:
                from dataclasses import replace

                subject = (
                    root
                    / f"out-{lay}-{face}-{scen}-{args.seed}"
                    / f"{face}-{scen}-{args.seed}.subject.toml"
                )
                p = replace(p, subject_path=str(subject))  # type: ignore[call-arg]
            try:
                res = process_session(session, root / f"out-{lay}-{tag}", p)
            except FacecapError as error:
                print(f"| {name} | {scen} | failed: {str(error)[:80]} |")
                continue
            s = score(res, truth, np.array(truth.meta["rigid"]))
            pose = "/".join(f"{v:.3f}" for v in s["pose"])
            b = " | ".join("" if not np.isfinite(v) else f"{v:.3f}" for v in s["bins"])
            still = f"{s['excess']:.3f}" if scen == "still" else ""
            flagged = "" if s["flagged"] is None else str(s["flagged"])
            print(
                f"| {name} | {scen} s{seed} | {pose} | {s['shift']:.2f} | "
                f"{s['excursions']}/{s['frames']} | {flagged} | {b} | {still} |"
            )


if __name__ == "__main__":
    main()
