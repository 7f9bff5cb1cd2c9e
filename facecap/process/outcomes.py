"""What a batch of takes is and reports: each `Take` (a session and where its outputs go), its
`TakeOutcome` (a row of ``OUT/summary.csv``), the `BatchResult`, and the `BatchEvent` stream a
caller shows progress from (`facecap.process.batch` runs the batch).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from facecap.outputs import REPORT_SUFFIX

__all__ = [
    "SUMMARY_COLUMNS",
    "SUMMARY_NAME",
    "BatchEvent",
    "BatchInterrupted",
    "BatchResult",
    "EventKind",
    "ProgressCallback",
    "Take",
    "TakeOutcome",
    "TakeStatus",
]

#: The batch's summary, ``OUT/summary.csv``, and its header.
SUMMARY_NAME = "summary.csv"
SUMMARY_COLUMNS = (
    "take",
    "output",
    "status",
    "frames",
    "neutral_frame",
    "tracked_share",
    "lost_frames",
    "rescans",
    "fap_frames",
    "seconds",
    "warnings",
    "error",
)


class TakeStatus(Enum):
    OK = "ok"
    FAILED = "failed"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class Take:
    """One session to process and where its outputs go.

    Attributes
    ----------
    path : Path
        The session file, absolute (workers may run in another folder).
    out_dir : Path
        Folder for its outputs, absolute.
    label : str
        The input as the user named it (the summary's ``take`` column).
    output : str
        Its outputs' path relative to the batch folder, without extension (``day1/take3``).
    """

    path: Path
    out_dir: Path
    label: str
    output: str

    @property
    def report_path(self) -> Path:
        return self.out_dir / f"{self.path.stem}{REPORT_SUFFIX}"


@dataclass(frozen=True)
class TakeOutcome:
    """What became of one take: a row of ``summary.csv``.

    Quality figures (None for a failed take) come from the take's report: ``frames`` tracked
    (those before the neutral one backwards from it), ``tracked_share`` of marker·frames,
    ``lost_frames`` with at least one marker lost, whole-frame ``rescans``, ``fap_frames`` in
    the .fap file.
    ``seconds`` is the time spent on the take in this run (checking only, when skipped).
    """

    take: str
    output: str
    status: TakeStatus
    frames: int | None = None
    neutral_frame: int | None = None
    tracked_share: float | None = None
    lost_frames: int | None = None
    rescans: int | None = None
    fap_frames: int | None = None
    seconds: float = 0.0
    warnings: tuple[str, ...] = ()
    error: str = ""

    def row(self) -> dict[str, str]:
        """The summary.csv row, as text."""

        def text(v: Any) -> str:
            if v is None:
                return ""
            return f"{v:.6f}" if isinstance(v, float) else str(v)

        values = {
            "take": self.take,
            "output": self.output,
            "status": self.status.value,
            "frames": text(self.frames),
            "neutral_frame": text(self.neutral_frame),
            "tracked_share": text(self.tracked_share),
            "lost_frames": text(self.lost_frames),
            "rescans": text(self.rescans),
            "fap_frames": text(self.fap_frames),
            "seconds": f"{self.seconds:.2f}",
            "warnings": " | ".join(self.warnings),
            "error": self.error,
        }
        return {c: values[c] for c in SUMMARY_COLUMNS}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: numbers as numbers, status as text."""
        return {
            "take": self.take,
            "output": self.output,
            "status": self.status.value,
            "frames": self.frames,
            "neutral_frame": self.neutral_frame,
            "tracked_share": self.tracked_share,
            "lost_frames": self.lost_frames,
            "rescans": self.rescans,
            "fap_frames": self.fap_frames,
            "seconds": round(self.seconds, 3),
            "warnings": list(self.warnings),
            "error": self.error,
        }


@dataclass(frozen=True)
class BatchResult:
    """All takes' outcomes, in input order, and the summary written."""

    outcomes: list[TakeOutcome]
    summary_path: Path
    seconds: float
    interrupted: bool = False

    def count(self, status: TakeStatus) -> int:
        return sum(o.status is status for o in self.outcomes)

    @property
    def failed(self) -> list[TakeOutcome]:
        return [o for o in self.outcomes if o.status is TakeStatus.FAILED]

    def line(self) -> str:
        """One line: how many were processed, skipped and failed."""
        n = len(self.outcomes)
        ok, skipped = self.count(TakeStatus.OK), self.count(TakeStatus.SKIPPED)
        return (
            f"{n} take{'s' * (n != 1)}: {ok} processed, {skipped} skipped (outputs current), "
            f"{len(self.failed)} failed in {self.seconds:.1f} s → {self.summary_path}"
        )


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM stopped a batch; `result` holds what was finished."""

    def __init__(self, result: BatchResult) -> None:
        super().__init__("batch interrupted")
        self.result = result


class EventKind(Enum):
    BATCH = "batch"  # total: takes in the batch
    START = "start"  # a take started (pid: its worker process, None on Dask)
    FRAMES = "frames"  # done of total frames read (total None without a file index)
    NOTE = "note"  # a line for the user from a worker (numba compiling the kernels): message
    TAKE = "take"  # a take finished: outcome; done of total takes
    DONE = "done"  # result


@dataclass(frozen=True)
class BatchEvent:
    """One progress report of :func:`process_batch`."""

    kind: EventKind
    take: str | None = None
    done: int = 0
    total: int | None = None
    pid: int | None = None
    outcome: TakeOutcome | None = None
    result: BatchResult | None = None
    message: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """One JSON object per event, as ``facecap process --json`` prints it."""
        d: dict[str, Any] = {"event": self.kind.value}
        if self.kind is EventKind.BATCH:
            d["takes"] = self.total
        elif self.kind is EventKind.START:
            d.update(take=self.take, pid=self.pid)
        elif self.kind is EventKind.FRAMES:
            d.update(take=self.take, frames=self.done, frames_total=self.total)
        elif self.kind is EventKind.NOTE:
            d.update(take=self.take, message=self.message)
        elif self.kind is EventKind.TAKE and self.outcome is not None:
            d.update(self.outcome.to_dict(), done=self.done, takes=self.total)
        elif self.result is not None:
            r = self.result
            d.update(
                takes=len(r.outcomes),
                ok=r.count(TakeStatus.OK),
                skipped=r.count(TakeStatus.SKIPPED),
                failed=len(r.failed),
                interrupted=r.interrupted,
                seconds=round(r.seconds, 3),
                summary=str(r.summary_path),
            )
        return d


ProgressCallback = Callable[[BatchEvent], None]
