"""``X.faps.csv``: the unrounded FAPs of every tracked video frame.

Header ``frame,time,`` then one column per FAP, ``<number>_<name>`` (``3_open_jaw``), in FAPU
(head rotation 48-50 in AU), before the ``.fap`` file's resampling and rounding; empty where
the FAP was not measured (a marker it needs lost or hidden).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facecap.fap import FAP_NAMES
from facecap.outputs import TakeResults, Writer, register
from facecap.process.export import _fmt


def column_names(numbers: list[int]) -> list[str]:
    return [f"{n}_{FAP_NAMES[n]}" for n in numbers]


def write(result: TakeResults, path: Path) -> None:
    cols = [np.asarray(result.frame).astype(str), np.char.mod("%.6f", result.time_s)]
    cols += [_fmt(result.fap_values[:, i], 4) for i in range(result.fap_values.shape[1])]
    lines = cols[0]
    for c in cols[1:]:
        lines = np.char.add(np.char.add(lines, ","), c)
    header = ",".join(["frame", "time", *column_names(result.fap_numbers)])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(header + "\n" + "\n".join(lines.tolist()) + "\n")


register(Writer("faps", ".faps.csv", write))
