"""Progress for people and machines, without dependencies.

On a terminal a status line on stderr is redrawn in place (``\\r``, at most 10 times a second):
a bar of takes done, and each running take's frames. Finished takes print one line each on
stdout, terminal or not. With ``as_json`` every event is one JSON object per line on stdout
instead, and nothing else is printed.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path
from typing import TextIO

from facecap.jsonout import strict_json
from facecap.paths import printable
from facecap.process.batch import BatchEvent, EventKind, TakeOutcome, TakeStatus

__all__ = ["BatchDisplay", "FrameProgress", "bar", "take_line"]


def bar(done: int, total: int | None, width: int = 20) -> str:
    """``[#######-------------]``: `done` of `total` (empty when the total is unknown)."""
    filled = 0 if not total else min(width, round(width * done / total))
    return "[" + "#" * filled + "-" * (width - filled) + "]"


def take_line(outcome: TakeOutcome, out_dir: str | Path) -> str:
    """One line for a finished take."""
    o = outcome
    if o.status is TakeStatus.FAILED:
        return f"{o.take}: FAILED: {o.error}"
    figures = (
        f"{o.frames} frames from neutral frame {o.neutral_frame}, "
        f"{100 * (o.tracked_share or 0.0):.2f} % tracked"
    )
    if o.status is TakeStatus.SKIPPED:
        return f"{o.take}: skipped, outputs current ({figures})"
    return f"{o.take}: {figures}, {o.seconds:.1f} s → {Path(out_dir) / o.output}.*"


class FrameProgress:
    """A ``progress(done, total)`` callback for one long job over a take's frames: on a terminal,
    ``LABEL [#####-------] 140/300 frames`` redrawn in place on stderr at most `period_s` apart;
    nothing when stderr is not a terminal or `quiet`. :meth:`close` takes the line off.

    Parameters
    ----------
    label : what is being done (``processing t1.mcap``).
    quiet : print nothing.
    err : the stream (default stderr).
    tty : draw (default: whether `err` is a terminal).
    period_s : least time between redraws.
    """

    def __init__(
        self,
        label: str,
        *,
        quiet: bool = False,
        err: TextIO | None = None,
        tty: bool | None = None,
        period_s: float = 0.25,
    ) -> None:
        self.label = label
        self.err = err or sys.stderr
        self.on = not quiet and (self.err.isatty() if tty is None else tty)
        self.period_s = period_s
        self.drawn_at = -float("inf")
        self.shown = False

    def __call__(self, done: int, total: int | None) -> None:
        now = time.monotonic()
        if not self.on or (now - self.drawn_at < self.period_s and done != total):
            return
        of = f"/{total}" if total else ""
        width = shutil.get_terminal_size((100, 20)).columns - 1
        line = f"{self.label} {bar(done, total, 12)} {done}{of} frames"
        self.err.write("\r" + line[:width] + "\x1b[K")
        self.err.flush()
        self.shown, self.drawn_at = True, now

    def close(self) -> None:
        """Take the line off the terminal."""
        if self.shown:
            self.err.write("\r\x1b[K")
            self.err.flush()
            self.shown = False


class BatchDisplay:
    """A :func:`~facecap.process.batch.process_batch` progress callback printing the batch.

    Parameters
    ----------
    out_dir : where the batch writes (named in the take lines).
    quiet : print nothing (JSON lines still, when asked for).
    as_json : print every event as a JSON line on `out`, and nothing else.
    out, err : streams for results and for the status line (default stdout, stderr).
    tty : redraw a status line on `err` (default: whether `err` is a terminal).
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        quiet: bool = False,
        as_json: bool = False,
        out: TextIO | None = None,
        err: TextIO | None = None,
        tty: bool | None = None,
    ) -> None:
        self.out_dir = out_dir
        self.quiet, self.as_json = quiet, as_json
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.tty = self.err.isatty() if tty is None else tty
        self.takes_done, self.takes_total = 0, 0
        self.running: dict[str, tuple[int, int | None]] = {}
        self.shown = False
        self.drawn_at = 0.0

    def __call__(self, event: BatchEvent) -> None:
        if self.as_json:
            self.out.write(printable(strict_json(event.to_dict(), ensure_ascii=False)) + "\n")
            self.out.flush()
            return
        if self.quiet:
            return
        kind = event.kind
        if kind is EventKind.BATCH:
            self.takes_total = event.total or 0
        elif kind is EventKind.START and event.take is not None:
            self.running[event.take] = (0, None)
        elif kind is EventKind.FRAMES and event.take is not None:
            self.running[event.take] = (event.done, event.total)
        elif kind is EventKind.TAKE and event.outcome is not None:
            self.running.pop(event.outcome.take, None)
            self.takes_done = event.done
            self._clear()
            self.out.write(printable(take_line(event.outcome, self.out_dir)) + "\n")
            for w in event.outcome.warnings:
                self.out.write(printable(f"{event.outcome.take}: warning: {w}") + "\n")
            self.out.flush()
        elif kind is EventKind.NOTE:
            self._clear()
            self.err.write(f"{event.take}: {event.message}\n")
            self.err.flush()
        elif kind is EventKind.DONE:
            self.close()
            return
        self._draw(force=kind is not EventKind.FRAMES)

    def status(self) -> str:
        """The status line: takes done of total, and the running takes' frames."""
        done_takes, total_takes = self.takes_done, self.takes_total
        line = f"{bar(done_takes, total_takes)} {done_takes}/{total_takes} takes"
        if len(self.running) == 1:
            ((name, (done, total)),) = self.running.items()
            of = f"/{total}" if total else ""
            line += f" · {Path(name).name} {bar(done, total, 12)} {done}{of} frames"
        else:
            for name, (done, total) in self.running.items():
                line += f" · {Path(name).name} " + (f"{100 * done / total:.0f} %" if total else "…")
        return line

    def _draw(self, force: bool) -> None:
        now = time.monotonic()
        if not self.tty or (not force and now - self.drawn_at < 0.1):
            return
        width = shutil.get_terminal_size((100, 20)).columns - 1
        self.err.write("\r" + printable(self.status()[:width]) + "\x1b[K")
        self.err.flush()
        self.shown, self.drawn_at = True, now

    def _clear(self) -> None:
        if self.shown:
            self.err.write("\r\x1b[K")
            self.err.flush()
            self.shown = False

    def close(self) -> None:
        """Take the status line off the terminal."""
        self._clear()
