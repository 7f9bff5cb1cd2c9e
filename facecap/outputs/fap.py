"""``X.fap``: MPEG-4 FAPs resampled to the file's rate and rounded (`facecap.process.fapfile`)."""

from __future__ import annotations

from pathlib import Path

from facecap.outputs import TakeResults, Writer, register
from facecap.process.fapfile import write_fap


def write(result: TakeResults, path: Path) -> None:
    write_fap(path, result.stem, result.fap_fps, result.fap_numbers, result.fap_grid)


register(Writer("fap", ".fap", write, own_temp=True))
