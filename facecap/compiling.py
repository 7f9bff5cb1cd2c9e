"""Saying so while numba compiles facecap's kernels, so that a first run is not a silent minute.

facecap's per-frame loops are numba functions cached on disk (``cache=True``): the first run
after installing or updating facecap compiles them (about 20 s on a quiet machine, minutes under
load); every later process loads them from the cache in well under a second. Loading from the
cache raises no compile event, so :func:`compile_notices` says nothing on a warm cache and, on a
cold one, one line when compiling starts, a line every `period_s` while it goes on, and one when
the command ends. It listens through numba's event API (`numba.core.event`, ``numba:compile``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from numba.core import event

__all__ = ["STARTING", "CompileCounter", "compile_notices"]

log = logging.getLogger(__name__)

#: The first line, when a kernel is compiled rather than loaded from the cache.
STARTING = (
    "compiling facecap's kernels (first run after installing or updating facecap: about a "
    "minute, once; later runs load them from the cache)…"
)


class CompileCounter(event.Listener):
    """Counts kernels compiled (outermost compiles only: a kernel's callees are part of it) and
    reports them through `say` (see :func:`compile_notices`)."""

    def __init__(self, say: Callable[[str], None], period_s: float) -> None:
        self.say = say
        self.period_s = period_s
        self.depth = 0
        self.compiled = 0
        self.first: float | None = None
        self.kernel_started = 0.0
        self.reported = 0.0

    def on_start(self, ev: Any) -> None:
        if self.depth == 0:
            now = time.perf_counter()
            self.kernel_started = now
            if self.first is None:
                self.first = self.reported = now
                self.say(STARTING)
        self.depth += 1

    def on_end(self, ev: Any) -> None:
        self.depth -= 1
        if self.depth:
            return
        self.compiled += 1
        now = time.perf_counter()
        function = ev.data["dispatcher"].py_func
        log.info(
            "compiled %s.%s in %.1f s",
            function.__module__,
            function.__qualname__,
            now - self.kernel_started,
        )
        if self.first is not None and now - self.reported >= self.period_s:
            self.reported = now
            self.say(f"… {_kernels(self.compiled)} compiled in {now - self.first:.0f} s")

    def finish(self) -> None:
        """The closing line, if anything was compiled."""
        if self.first is not None:
            took = f"{time.perf_counter() - self.first:.0f} s"
            self.say(f"compiled {_kernels(self.compiled)} in {took}; cached for later runs")


def _kernels(n: int) -> str:
    return f"{n} kernel" + ("" if n == 1 else "s")


@contextmanager
def compile_notices(say: Callable[[str], None], period_s: float = 10.0) -> Iterator[CompileCounter]:
    """While the block runs, report numba compiling facecap's kernels through `say`.

    Parameters
    ----------
    say : callable
        Gets each line (:data:`STARTING` first); nothing when every kernel comes from the cache.
    period_s : float
        Least time between progress lines.
    """
    counter = CompileCounter(say, period_s)
    with event.install_listener("numba:compile", counter):
        try:
            yield counter
        finally:
            counter.finish()
