"""A second process that writes some of a take's outputs while this one works on the rest.

`facecap process` is mostly Python holding the GIL, so threads cannot share its work between
cores; a helper process can. `Helper.start` launches it (a fresh interpreter running this
module, started at the beginning so its imports cost the other core, not the wait); it then
writes the WAV while the take is tracked (the WAV needs only the session) and, once the take
is computed, some of the output files while this process writes the others. The files are the
same as when written in turn: each writer writes the whole file from the same `TakeResults`.

Messages are pickled over the helper's stdin and stdout. A user error raised in the helper
(`FacecapError`) is raised again here; warnings it gave are given again here. If the helper
cannot start, or dies, its jobs are done here instead (`None` from `Helper.start`, or the
caller's fallback).

By default (`worthwhile`) only where it has a core to itself: more than one CPU, a load
average that leaves one free, and not inside a batch's worker process (the batch keeps every
core busy with a take each). On a busy machine its start, about 1.5 s of CPU (an interpreter
and the pipeline's imports, which unpickling a `TakeResults` needs), only slows the take.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

import facecap
from facecap.errors import FacecapError

if TYPE_CHECKING:
    from facecap.outputs import TakeResults
    from facecap.process.audio import AudioExport

__all__ = ["Helper", "HelperGone", "OutputJobs", "worthwhile"]


class HelperGone(Exception):
    """The helper process ended before answering: do its job here."""


@dataclass(frozen=True)
class _Reply:
    value: Any
    warnings: list[tuple[str, type[Warning]]]
    error: BaseException | None = None


def worthwhile() -> bool:
    """A helper would have a core to itself: more than one CPU is ours, the machine's load
    leaves one free, and this is not a batch's worker (whose siblings use the other cores).
    On a busy machine the helper's start (about 1.5 s of CPU: an interpreter and the
    pipeline's imports) would only add to the work."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # not measurable here
        load = 0.0
    return cpus > 1 and load <= cpus - 1 and multiprocessing.parent_process() is None


class Helper:
    """The helper process; use as a context manager (it is stopped on leaving)."""

    def __init__(self, proc: subprocess.Popen[bytes]):
        self._proc = proc
        assert proc.stdin is not None and proc.stdout is not None
        self._send: IO[bytes] = proc.stdin
        self._pending = 0
        self._sender: threading.Thread | None = None
        # Replies are read as they come, so `ready` can tell without waiting.
        self._replies: queue.Queue[_Reply | None] = queue.Queue()
        self._reader = threading.Thread(
            target=self._read, args=(proc.stdout,), name="facecap-helper-replies", daemon=True
        )
        self._reader.start()

    def _read(self, stream: IO[bytes]) -> None:
        try:
            while True:
                self._replies.put(pickle.load(stream))
        except (EOFError, OSError, pickle.UnpicklingError):
            self._replies.put(None)  # the helper is gone
        finally:
            stream.close()

    def ready(self) -> bool:
        """The oldest job's answer is in (or the helper is gone): taking it will not wait."""
        return not self._replies.empty()

    @classmethod
    def start(cls) -> Helper | None:
        """Launch the helper running this facecap; None when it cannot start (then the work
        is done here, as without one)."""
        root = str(Path(facecap.__file__).resolve().parent.parent)
        path = os.environ.get("PYTHONPATH")
        env = dict(os.environ, PYTHONPATH=root if not path else root + os.pathsep + path)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "facecap.process.helper"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
            )
        except OSError:
            return None
        return cls(proc)

    def _submit(self, job: str, *args: Any) -> None:
        data = pickle.dumps((job, args), protocol=pickle.HIGHEST_PROTOCOL)
        if self._sender is not None:
            self._sender.join()
        if self._proc.poll() is not None:
            raise HelperGone(job)
        # Sent by a thread: the pipe takes 64 KB at a time, as fast as the helper reads.
        self._sender = threading.Thread(target=self._send_bytes, args=(data,), daemon=True)
        self._sender.start()
        self._pending += 1

    def _send_bytes(self, data: bytes) -> None:
        try:
            self._send.write(data)
            self._send.flush()
        except OSError:  # the helper is gone: the reply reader says so
            pass

    def _result(self) -> Any:
        """The oldest job's answer (its warnings given again here, its error raised)."""
        reply = self._replies.get()
        self._pending -= 1
        if reply is None:
            self._replies.put(None)  # and for any later job
            raise HelperGone("no answer")
        for message, category in reply.warnings:
            warnings.warn(message, category, stacklevel=3)
        if reply.error is not None:
            raise reply.error
        return reply.value

    def export_wav(self, session: Path, out_path: Path) -> None:
        """Start writing the session's audio as `out_path` (`facecap.process.audio.export_wav`,
        sample 0 at the first video frame); `wav` gives the result."""
        self._submit("wav", session, out_path)

    def load(self) -> None:
        """Start loading the pipeline's modules, and nothing else; `wav` gives its answer."""
        self._submit("load")

    def wav(self) -> AudioExport | None:
        """The `export_wav` (or `load`) job's result (raises what it raised; HelperGone)."""
        return self._result()

    def write(self, result: TakeResults, out_dir: Path, names: list[str]) -> None:
        """Start writing the formats `names` of `result` into `out_dir`, as `write_outputs`
        does; `written` gives the paths."""
        self._submit("write", result, out_dir, names)

    def written(self) -> dict[str, Path]:
        """The `write` job's paths by format name (raises what it raised; HelperGone)."""
        return self._result()

    def close(self) -> None:
        """Stop the helper: it ends once its stdin closes (a job still running is abandoned:
        it removes its temporary files)."""
        if self._pending:
            self._proc.terminate()  # the helper removes its temporary files and ends
        if self._sender is not None:
            self._sender.join()
        try:
            self._send.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join()

    def __enter__(self) -> Helper:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


#: Formats the helper writes once the take is computed (the rest are written here meanwhile):
#: together about as long as the others.
HELPER_FORMATS = ("results", "c3d")


class OutputJobs:
    """A take's outputs, written with a helper when one is `worthwhile` (or as `helper`
    says): the WAV from the start (while the take is computed), then `HELPER_FORMATS` there
    and the rest here. A helper not ready when the take is computed is not waited for,
    unless asked for (`helper` True).

    Use as a context manager around computing the take and `write`; leaving it stops the
    helper and removes a WAV not used.
    """

    def __init__(
        self, session: Path, out_dir: Path, formats: list[str], *, helper: bool | None = None
    ):
        self._out, self._formats = out_dir, formats
        use = worthwhile() if helper is None else helper
        self._wait = helper is True  # asked for: waited for, however long it takes to start
        self._helper = Helper.start() if use else None
        self._staged: Path | None = None
        if self._helper is not None:
            if "wav" in formats:
                self._staged = out_dir / f".{session.stem}.wav.{os.getpid()}.staged"
                self._helper.export_wav(session, self._staged)
            else:
                self._helper.load()

    def _helper_ready(self) -> bool:
        """The helper answered its first job (and has the pipeline loaded), or is to be waited
        for; if not (a short take, or a busy machine), it is stopped and everything is written
        here rather than waited for."""
        if self._helper is not None and not self._wait and not self._helper.ready():
            self._helper.close()
            self._helper = None
        return self._helper is not None

    def _staged_wav(self, result: TakeResults) -> bool:
        """Put the helper's WAV in place if it is the one `result` needs; False: write it
        here (the helper failed, or began the audio elsewhere)."""
        from facecap.outputs import output_paths

        if self._staged is None or not self._helper_ready():
            return False
        try:
            audio = self._helper.wav()  # type: ignore[union-attr]
        except HelperGone:
            self._helper = None
            return False
        except FacecapError:
            return False  # written here again: the error, if real, is raised there
        if audio is None:
            # No audio in the session: written here, that finds it again (and writes nothing).
            return False
        if audio.start_ns != result.first_ns:
            return False
        final = output_paths(self._out, result.stem, ["wav"])["wav"]
        os.replace(self._staged, final)
        self._staged = None
        result.audio = replace(audio, path=final)
        result.written["wav"] = final
        return True

    def write(self, result: TakeResults) -> list[Path]:
        """Write the chosen formats of `result` (as `facecap.outputs.write_outputs`); the
        paths written, in the writers' order."""
        from facecap.outputs import write_outputs, writers

        here = list(self._formats)
        if self._staged_wav(result):
            here.remove("wav")
        elif self._staged is None and self._helper_ready():
            try:
                self._helper.wav()  # type: ignore[union-attr]  # the `load` job's answer
            except HelperGone:
                self._helper = None
        there = [f for f in HELPER_FORMATS if f in here] if self._helper is not None else []
        if there:
            try:
                self._helper.write(result, self._out, there)  # type: ignore[union-attr]
            except HelperGone:
                there = []
        write_outputs(result, self._out, [f for f in here if f not in there])
        if there:
            try:
                result.written.update(self._helper.written())  # type: ignore[union-attr]
            except HelperGone:
                write_outputs(result, self._out, there)
        chosen = set(self._formats)
        return [result.written[w.name] for w in writers() if w.name in chosen & set(result.written)]

    def close(self) -> None:
        if self._helper is not None:
            self._helper.close()
        if self._staged is not None:
            self._staged.unlink(missing_ok=True)

    def __enter__(self) -> OutputJobs:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# --- the helper's side --------------------------------------------------------------------------


def _do(job: str, args: tuple[Any, ...]) -> Any:
    if job == "load":
        return None  # `serve` preloads after the first job
    if job == "wav":
        from facecap.process.audio import export_wav

        session, out_path = args
        return export_wav(session, out_path)
    if job == "write":
        from facecap.outputs import write_outputs

        result, out_dir, names = args
        write_outputs(result, out_dir, names)
        return dict(result.written)
    raise ValueError(f"unknown helper job {job!r}")


def _preload() -> None:
    """Import what a `TakeResults` refers to (the pipeline's modules) and writing the
    `HELPER_FORMATS` needs, while the caller is still busy."""
    import importlib

    from facecap.outputs import writers

    writers()
    for module in ("facecap.process.pipeline", "facecap.process.results"):
        importlib.import_module(module)


def serve(requests: IO[bytes], replies: IO[bytes]) -> None:
    """Answer jobs from `requests` until it ends. A user error goes back to the caller; any
    other exception ends the helper (with its traceback), and the caller does the job."""
    loaded = False
    while True:
        try:
            job, args = pickle.load(requests)
        except EOFError:
            return
        error: FacecapError | None = None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                value = _do(job, args)
            except FacecapError as e:
                value, error = None, e
            if not loaded:  # before answering: an answer means ready for the next job
                _preload()
                loaded = True
        said = [(str(w.message), w.category) for w in caught]
        replies.write(pickle.dumps(_Reply(value, said, error), protocol=pickle.HIGHEST_PROTOCOL))
        replies.flush()


def _stop(signum: int, frame: object) -> None:
    raise SystemExit(1)  # unwinds: a file being written is removed (`atomic_output`)


def main() -> None:
    signal.signal(signal.SIGTERM, _stop)
    # Replies go on the real stdout; anything printed goes to stderr instead.
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    try:
        serve(sys.stdin.buffer, replies)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: the caller decides
        pass
    replies.close()
    os._exit(0)  # nothing left to clean up: no waiting for the interpreter's teardown


if __name__ == "__main__":
    # Run as the package's module, not as __main__, so the replies' classes unpickle.
    from facecap.process.helper import main as helper_main

    helper_main()
