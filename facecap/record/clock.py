"""The recorder's one clock, and a pacer that ticks on it without drift.

Every time in a session is an integer nanosecond of one monotonic clock (``time.monotonic_ns``,
CLOCK_MONOTONIC on Linux: shared by every process on the machine, never set back). Its offset to
Unix time is measured once, at start, and stored as the session's ``clock_origin_ns``.

A :class:`Pacer` wakes at absolute deadlines ``t0 + k·period``: it sleeps until shortly before
each one, then spins (yielding the GIL) to it. A late wake-up delays only its own tick, never the
schedule, so ticks cannot drift however long the take.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from facecap.errors import ParameterError

__all__ = ["Clock", "Pacer", "Tick"]

#: Sleep until this long before a deadline, then spin: Linux oversleeps by 0.1-0.5 ms.
DEFAULT_SPIN_NS = 1_000_000


class Clock:
    """Monotonic nanoseconds, and their offset to the Unix epoch measured once.

    Attributes
    ----------
    origin_ns : int
        Unix-epoch ns minus monotonic ns at construction (the session's ``clock_origin_ns``):
        ``now_ns() + origin_ns`` is Unix time.
    """

    def __init__(self) -> None:
        # Bracket a wall-clock reading between two monotonic ones; keep the tightest of a few.
        readings = []
        for _ in range(5):
            before = time.monotonic_ns()
            unix = time.time_ns()
            after = time.monotonic_ns()
            readings.append((after - before, unix - (before + after) // 2))
        self.origin_ns = min(readings)[1]

    @staticmethod
    def now_ns() -> int:
        """The clock's current time in ns."""
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int, *, spin_ns: int = DEFAULT_SPIN_NS) -> int:
        """Return at ``deadline_ns`` or just after; returns the time woken.

        Sleeps until ``spin_ns`` before the deadline, then polls the clock, yielding the GIL
        between polls so other threads run. ``spin_ns=0`` only sleeps (cheaper, less precise).
        """
        remaining = deadline_ns - spin_ns - self.now_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)
        now = self.now_ns()
        while now < deadline_ns:
            time.sleep(0)
            now = self.now_ns()
        return now


@dataclass(frozen=True)
class Tick:
    """One tick of a :class:`Pacer`.

    Attributes
    ----------
    index : int
        Tick number from 0 (``deadline_ns = t0 + index·period``).
    deadline_ns : int
        When it was due.
    woke_ns : int
        When the pacer returned it (>= ``deadline_ns``).
    skipped : int
        Ticks passed over because the caller came back later than the pacer's ``buffer``
        allows.
    """

    index: int
    deadline_ns: int
    woke_ns: int
    skipped: int = 0

    @property
    def late_ns(self) -> int:
        """How long after its deadline the tick was delivered."""
        return self.woke_ns - self.deadline_ns


class Pacer:
    """Ticks at ``t0_ns + k·period_ns`` on a :class:`Clock`.

    Parameters
    ----------
    clock : Clock
    period_ns : float
        Tick period in ns, > 0; fractional periods (1e9 / 30) are kept exact by rounding each
        deadline, not each period.
    t0_ns : int
        Deadline of tick 0.
    buffer : int or None
        How many ticks that are already due the pacer keeps for a caller that comes back late:
        those are delivered at once, in order; older ones are skipped and reported. A camera
        driver queues a few frames (V4L2: 4), so a late reader gets them and only loses what
        overflows; ``1`` is a camera without a queue (only the latest due tick is delivered).
        None keeps every tick (a sound card: its samples are all buffered).
    spin_ns : int
        See :meth:`Clock.sleep_until`.

    Raises
    ------
    ParameterError
        ``period_ns`` is not a finite number > 0.
    """

    def __init__(
        self,
        clock: Clock,
        period_ns: float,
        t0_ns: int,
        *,
        buffer: int | None = 1,
        spin_ns: int = DEFAULT_SPIN_NS,
    ) -> None:
        if not (math.isfinite(period_ns) and period_ns > 0):
            raise ParameterError(f"pacer period must be a finite number of ns > 0, got {period_ns}")
        self.clock = clock
        self.period_ns = period_ns
        self.t0_ns = t0_ns
        if buffer is not None and buffer < 1:
            raise ParameterError(f"pacer buffer must be >= 1 tick or None, got {buffer}")
        self.buffer = buffer
        self.spin_ns = spin_ns
        self._next = 0

    def deadline_ns(self, index: int) -> int:
        """Deadline of tick ``index``."""
        return self.t0_ns + round(index * self.period_ns)

    def wait(self) -> Tick:
        """Wait for the next tick and return it."""
        index = self._next
        skipped = 0
        now = self.clock.now_ns()
        if self.buffer is not None and now >= self.deadline_ns(index + self.buffer):
            due = int((now - self.t0_ns) // self.period_ns)  # the latest tick already due
            while self.deadline_ns(due) > now:  # float rounding at the boundary
                due -= 1
            while self.deadline_ns(due + 1) <= now:
                due += 1
            oldest_kept = due - self.buffer + 1
            skipped, index = oldest_kept - index, oldest_kept
        deadline = self.deadline_ns(index)
        woke = now if now >= deadline else self.clock.sleep_until(deadline, spin_ns=self.spin_ns)
        self._next = index + 1
        return Tick(index, deadline, woke, skipped)
