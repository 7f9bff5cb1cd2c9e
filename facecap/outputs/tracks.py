"""``X.tracks.csv``: every marker in every tracked frame (`facecap.process.export`'s format)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facecap.outputs import TakeResults, Writer, register
from facecap.process.export import write_tracks


def write(result: TakeResults, path: Path) -> None:
    extra = np.concatenate(
        [result.head_mm, result.camera_mm, result.sigma_px[..., None], result.sigma_mm[..., None]],
        axis=2,
    )
    write_tracks(
        path,
        result.names,
        result.frame,
        result.time_s,
        result.xy_px,
        result.rxy_px,
        result.found,
        extra,
    )


register(Writer("tracks", ".tracks.csv", write))
