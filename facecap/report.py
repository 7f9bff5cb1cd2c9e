"""``facecap report``: plots and an overlay video of a processed take, for a person to look at.

Library API (what ``facecap report`` and ``facecap demo`` call)::

    from facecap.report import write_report
    paths = write_report(out_dir, stem, session_path=None, video=True)  # -> list[Path]

reads ``OUT/X.report.json``, ``X.fap``, ``X.wav``, ``X.head.csv`` and ``X.tracks.csv`` (and the
session the report names, or `session_path`, for the video) and writes, each under a temporary
name renamed when complete:

- ``OUT/X.faps.png`` — FAP curves over the audio waveform;
- ``OUT/X.tracking.png`` — tracked share per marker, and markers lost per frame;
- ``OUT/X.head.png`` — head pose over time (when the take has ``X.head.csv``);
- ``OUT/X.overlay.mp4`` — the session's video with a circle and the name of every marker, lost
  markers marked at their last position (``video=False`` skips it).
"""

from __future__ import annotations

from pathlib import Path


def write_report(
    out_dir: str | Path, stem: str, *, session_path: str | Path | None = None, video: bool = True
) -> list[Path]:
    """Write the plots (and the overlay video) of take `stem` processed into `out_dir`.

    Returns the paths written. Raises ``FacecapError`` subclasses naming the missing file.
    """
    raise NotImplementedError("facecap.report.write_report: in progress")
