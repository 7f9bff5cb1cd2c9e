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
from facecap.process.export import NAN_FIELD


def column_names(numbers: list[int]) -> list[str]:
    return [f"{n}_{FAP_NAMES[n]}" for n in numbers]


def write(result: TakeResults, path: Path) -> None:
    k = result.fap_values.shape[1]
    # One %-format per row, NaN fields emptied after (as `facecap.process.export` does).
    row = "%d,%.6f" + ",%.4f" * k
    lines = "\n".join(
        [
            row % (f, t, *v)
            for f, t, v in zip(
                np.asarray(result.frame).tolist(),
                np.asarray(result.time_s).tolist(),
                result.fap_values.tolist(),
                strict=True,
            )
        ]
    )
    header = ",".join(["frame", "time", *column_names(result.fap_numbers)])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(header + "\n" + NAN_FIELD.sub("", lines) + "\n")


register(Writer("faps", ".faps.csv", write))
