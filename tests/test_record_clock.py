"""The recorder's clock and pacer: absolute deadlines, no drift, skipping and catching up."""

import time

import pytest

from facecap.errors import ParameterError
from facecap.record.clock import Clock, Pacer


class FakeClock(Clock):
    """A clock that only moves when slept on (plus a lateness the test sets), or is moved."""

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        super().__init__()
        self.t = start_ns
        self.late_ns = 0
        self.slept: list[int] = []

    def now_ns(self) -> int:  # type: ignore[override]
        return self.t

    def sleep_until(self, deadline_ns: int, *, spin_ns: int = 0) -> int:
        self.slept.append(deadline_ns)
        self.t = max(self.t, deadline_ns) + self.late_ns
        return self.t


PERIOD = 1e9 / 30


def test_deadlines_are_absolute_and_exact_for_fractional_periods():
    clock = FakeClock()
    pacer = Pacer(clock, PERIOD, 5_000)
    assert pacer.deadline_ns(0) == 5_000
    assert pacer.deadline_ns(30) == 5_000 + 1_000_000_000  # 30 periods of 1/30 s: exactly 1 s
    assert pacer.deadline_ns(108_000) == 5_000 + 3600 * 1_000_000_000  # an hour: still exact


def test_a_late_tick_does_not_move_the_next_deadline():
    clock = FakeClock(0)
    pacer = Pacer(clock, PERIOD, 0)
    ticks = []
    for k in range(6):
        clock.late_ns = 12_000_000 if k == 3 else 0  # tick 3 wakes 12 ms late
        ticks.append(pacer.wait())
    assert [t.index for t in ticks] == [0, 1, 2, 3, 4, 5]
    assert [t.deadline_ns for t in ticks] == [round(k * PERIOD) for k in range(6)]
    assert ticks[3].late_ns == 12_000_000
    assert ticks[4].late_ns == 0 and ticks[4].woke_ns == round(4 * PERIOD)


def test_without_a_buffer_a_late_caller_gets_the_latest_due_tick():
    clock = FakeClock(0)
    pacer = Pacer(clock, PERIOD, 0, buffer=1)
    assert pacer.wait().index == 0
    clock.t = round(3.5 * PERIOD)  # the caller comes back 3.5 periods later
    tick = pacer.wait()
    assert (tick.index, tick.skipped) == (3, 2)
    assert tick.deadline_ns == round(3 * PERIOD) and tick.woke_ns == clock.t
    assert pacer.wait().index == 4  # and the schedule goes on
    assert clock.t == round(4 * PERIOD)


def test_a_buffer_of_four_delivers_what_it_holds_and_skips_the_rest():
    clock = FakeClock(0)
    pacer = Pacer(clock, PERIOD, 0, buffer=4)
    pacer.wait()
    clock.t = round(2.5 * PERIOD)  # ticks 1 and 2 are due: both still queued
    assert [(t.index, t.skipped) for t in (pacer.wait(), pacer.wait())] == [(1, 0), (2, 0)]
    assert pacer.wait().woke_ns == round(3 * PERIOD)  # caught up: it waits again
    clock.t = round(9.5 * PERIOD)  # ticks 4..9 are due: the queue keeps the latest four
    ticks = [pacer.wait() for _ in range(4)]
    assert [(t.index, t.skipped) for t in ticks] == [(6, 2), (7, 0), (8, 0), (9, 0)]


def test_without_a_limit_every_tick_is_delivered_late_ones_at_once():
    clock = FakeClock(0)
    pacer = Pacer(clock, PERIOD, 0, buffer=None)
    pacer.wait()
    clock.t = round(3.5 * PERIOD)
    ticks = [pacer.wait() for _ in range(3)]
    assert [(t.index, t.skipped) for t in ticks] == [(1, 0), (2, 0), (3, 0)]
    assert [t.woke_ns for t in ticks] == [clock.t] * 3  # no sleeping: they were all due


def test_exactly_at_the_next_deadline_is_one_skip_not_a_catch_up():
    clock = FakeClock(0)
    pacer = Pacer(clock, 1_000_000, 0)
    pacer.wait()
    clock.t = 2_000_000  # tick 1 passed, tick 2 due right now
    tick = pacer.wait()
    assert (tick.index, tick.skipped) == (2, 1)


@pytest.mark.parametrize("period", [0, -1.0, float("nan"), float("inf")])
def test_bad_period(period):
    with pytest.raises(ParameterError, match="pacer period must be a finite number of ns > 0"):
        Pacer(FakeClock(), period, 0)
    with pytest.raises(ParameterError, match="pacer buffer must be >= 1 tick or None, got 0"):
        Pacer(FakeClock(), 1e6, 0, buffer=0)


def test_clock_origin_maps_the_monotonic_clock_to_unix_time():
    clock = Clock()
    # Loose on purpose: it checks the definition (sign, units), not the precision.
    assert abs(clock.now_ns() + clock.origin_ns - time.time_ns()) < 50_000_000


def test_real_sleep_until_never_returns_early():
    clock = Clock()
    for _ in range(5):
        deadline = clock.now_ns() + 2_000_000
        assert clock.sleep_until(deadline) >= deadline
        assert clock.sleep_until(deadline, spin_ns=0) >= deadline
