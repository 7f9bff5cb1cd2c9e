"""The progress line of one long job: drawn in place on a terminal, throttled, else silent."""

from __future__ import annotations

import io

from facecap.progress import FrameProgress


def test_drawn_on_a_terminal_at_most_once_a_period_and_at_the_end() -> None:
    err = io.StringIO()
    line = FrameProgress("processing t1.mcap", err=err, tty=True, period_s=3600.0)
    for done in range(301):
        line(done, 300)
    line.close()
    drawn = err.getvalue().split("\r")
    assert drawn[1] == "processing t1.mcap [------------] 0/300 frames\x1b[K"
    assert drawn[2] == "processing t1.mcap [############] 300/300 frames\x1b[K"
    assert drawn[3:] == ["\x1b[K"] and len(drawn) == 4  # the first, the last, then cleared


def test_an_unknown_total_counts_frames() -> None:
    err = io.StringIO()
    FrameProgress("overlay", err=err, tty=True)(42, None)
    assert err.getvalue() == "\roverlay [------------] 42 frames\x1b[K"


def test_silent_off_a_terminal_and_when_quiet() -> None:
    for kwargs in ({"tty": False}, {"tty": True, "quiet": True}):
        err = io.StringIO()
        line = FrameProgress("processing", err=err, **kwargs)
        line(1, 2)
        line(2, 2)
        line.close()
        assert err.getvalue() == ""
