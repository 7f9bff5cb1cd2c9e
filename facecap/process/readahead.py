"""Reading ahead: an iterator's items produced by a thread of their own, a few in advance.

Decoding a session's frames (decompressing its chunks, mostly) releases the GIL, so a reader
thread keeps the next frames ready while the caller tracks the current one: on two cores the
reading is then almost free. Items come in the same order, and an error raised while reading
is raised to the caller at the item where it happened.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from types import TracebackType
from typing import Generic, TypeVar

T = TypeVar("T")

#: Items read ahead of the caller: frames of 640×480 are 0.3 MB each.
DEPTH = 8
_POLL_S = 0.1


class _End:
    """The reader's last message: the items ended, or reading raised `error`."""

    def __init__(self, error: BaseException | None = None):
        self.error = error


class ReadAhead(Generic[T]):
    """Iterate `items` in a reader thread, `depth` items ahead of the caller.

    Use as a context manager (or call `close`): leaving it stops the reader and waits for it,
    so whatever `items` reads from (an open session) can be closed next. `items` is closed by
    the reader (a generator's ``finally`` runs there).
    """

    def __init__(self, items: Iterator[T], depth: int = DEPTH):
        self._queue: queue.Queue[T | _End] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(
            target=self._read, args=(items,), name="facecap-readahead", daemon=True
        )
        self._thread.start()

    def _put(self, item: T | _End) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _read(self, items: Iterator[T]) -> None:
        try:
            for item in items:
                if not self._put(item):
                    return
            self._put(_End())
        except BaseException as error:  # handed to the caller, raised there
            self._put(_End(error))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    def __iter__(self) -> ReadAhead[T]:
        return self

    def __next__(self) -> T:
        if self._done:
            raise StopIteration
        item = self._queue.get()
        if isinstance(item, _End):
            self._done = True
            self._thread.join()
            if item.error is not None:
                raise item.error
            raise StopIteration
        return item

    def close(self) -> None:
        """Stop reading ahead and wait for the reader to finish."""
        self._done = True
        self._stop.set()
        while self._thread.is_alive():
            try:
                self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                continue
        self._thread.join()

    def __enter__(self) -> ReadAhead[T]:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
