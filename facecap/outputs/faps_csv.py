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


def column_names(numbers: list[int]) -> list[str]:
    return [f"{n}_{FAP_NAMES[n]}" for n in numbers]


def write(result: TakeResults, path: Path) -> None:
    from facecap.fixedfmt import RowTemplate

    k = result.fap_values.shape[1]
    values = np.column_stack([result.frame, result.time_s, result.fap_values]).astype(np.float64)
    rows = RowTemplate("%d,%.6f" + ",%.4f" * k + "\n").text(values) if len(values) else b"\n"
    header = ",".join(["frame", "time", *column_names(result.fap_numbers)])
    with open(path, "wb") as fh:
        fh.write((header + "\n").encode() + rows)


register(Writer("faps", ".faps.csv", write))
