"""A recording's frames as a Lab Streaming Layer outlet, so LabRecorder aligns facecap with the lab.

One sample per frame written to the session, pushed as it is written: channels ``sequence``
(the session's frame counter, a gap = a dropped frame) and ``facecap_time_s`` (the frame's
session time: the recorder's monotonic clock, ns / 1e9), stamped with the same instant on LSL's
clock. The stream's type is ``VideoFrames``, its nominal rate the camera's, its ``source_id``
``facecap:`` and the session's file name, and its description names the session and the clock
(``clock_origin_ns``: add it to a facecap time in ns for Unix time).

The clock mapping: ``lsl_time = facecap_time_s + offset_s``, with ``offset_s`` measured once when
the outlet opens, as the tightest of a few readings of ``pylsl.local_clock()`` bracketed by two of
the recorder's clock. On Linux both are CLOCK_MONOTONIC (offset about 0); both are monotonic
clocks that do not drift against each other on one machine. Every sample carries its facecap
time, so any part of the take that LabRecorder caught maps the whole session file onto the XDF's
clock. Needs pylsl (the ``lsl`` extra; its Linux, macOS and Windows wheels carry liblsl).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from facecap.errors import SourceError
from facecap.record.take import RecordObserver

if TYPE_CHECKING:
    import numpy as np

    from facecap.session import SessionMeta

__all__ = ["CHANNELS", "STREAM_TYPE", "FrameOutlet", "LslObserver", "measure_offset_s"]

STREAM_TYPE = "VideoFrames"
CHANNELS = ("sequence", "facecap_time_s")


def _pylsl() -> Any:
    try:
        import pylsl
    except ImportError:
        raise SourceError(
            "record --lsl needs pylsl: pip install 'facecap[lsl]' (or pip install pylsl)"
        ) from None
    return pylsl


def measure_offset_s(local_clock: Any, readings: int = 9) -> float:
    """LSL's clock minus facecap's (``time.monotonic_ns``), in seconds.

    Each reading of `local_clock` is bracketed by two of facecap's clock; the tightest bracket's
    middle is taken (the error is under half its width, a few µs).
    """
    brackets = []
    for _ in range(max(readings, 1)):
        before = time.monotonic_ns()
        lsl_s = float(local_clock())
        after = time.monotonic_ns()
        brackets.append((after - before, lsl_s - (before + after) / 2e9))
    return min(brackets)[1]


@dataclass
class FrameOutlet:
    """An open LSL outlet publishing each frame's sequence and facecap time.

    Use :meth:`open`; call :meth:`frame` for each frame written, :meth:`close` at the end.

    Attributes
    ----------
    name : str
        The stream's name (what LabRecorder lists).
    offset_s : float
        LSL clock minus facecap clock, s: a frame's LSL timestamp is ``time_ns / 1e9 + offset_s``.
    """

    name: str
    offset_s: float
    _outlet: Any
    frames: int = 0

    @classmethod
    def open(
        cls, name: str, fps: float, session_path: str | Path, *, clock_origin_ns: int = 0
    ) -> FrameOutlet:
        """Open the outlet (LabRecorder sees it from now on).

        Raises
        ------
        SourceError
            pylsl is not installed, or liblsl cannot open an outlet.
        """
        pylsl = _pylsl()
        session = Path(session_path).name
        info = pylsl.StreamInfo(
            name, STREAM_TYPE, len(CHANNELS), float(fps), pylsl.cf_double64, f"facecap:{session}"
        )
        desc = info.desc()
        channels = desc.append_child("channels")
        for label, unit in zip(CHANNELS, ("count", "seconds"), strict=True):
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", unit)
        desc.append_child_value("session", session)
        desc.append_child_value("clock", "facecap_time_s: CLOCK_MONOTONIC ns / 1e9 of the session")
        desc.append_child_value("clock_origin_ns", str(clock_origin_ns))
        try:
            outlet = pylsl.StreamOutlet(info)
        except RuntimeError as error:
            raise SourceError(f"cannot open the LSL outlet {name!r}: {error}") from None
        return cls(name, measure_offset_s(pylsl.local_clock), outlet)

    def wait_for_consumers(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` for a consumer (LabRecorder) to connect; True if one did."""
        return bool(self._outlet.wait_for_consumers(timeout_s))

    def frame(self, sequence: int, time_ns: int) -> None:
        """Publish one frame, stamped with its time on LSL's clock."""
        t_s = time_ns / 1e9
        self._outlet.push_sample([float(sequence), t_s], t_s + self.offset_s)
        self.frames += 1

    def close(self) -> None:
        """Close the outlet (consumers see the stream end)."""
        self._outlet = None


class LslObserver(RecordObserver):
    """The recorder's hook for ``record --lsl``: opens a `FrameOutlet` named `name` when the
    take starts (waiting up to `wait_s` for a consumer), publishes each frame written."""

    def __init__(self, name: str, session_path: str | Path, wait_s: float = 0.0):
        self.name, self.session_path, self.wait_s = name, Path(session_path), float(wait_s)
        self.outlet: FrameOutlet | None = None
        self.notes: list[str] = []

    def start(self, meta: SessionMeta) -> None:
        self.outlet = FrameOutlet.open(
            self.name, meta.fps, self.session_path, clock_origin_ns=meta.clock_origin_ns
        )
        if self.wait_s > 0 and not self.outlet.wait_for_consumers(self.wait_s):
            self.notes.append(
                f"no LSL consumer connected within {self.wait_s:g} s; recording anyway"
            )

    def frame(self, sequence: int, time_ns: int, image: np.ndarray) -> None:
        if self.outlet is not None:
            self.outlet.frame(sequence, time_ns)

    def close(self) -> None:
        if self.outlet is not None:
            self.outlet.close()
