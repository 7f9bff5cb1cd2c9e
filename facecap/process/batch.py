"""``facecap process`` over many takes: local worker processes or a Dask cluster, one summary.

Each take runs :func:`~facecap.process.pipeline.process_session` on its own. A take whose outputs
are current — its ``X.report.json`` names the same input hash, effective parameters and software
version, and every output it lists is there — is skipped. A take that fails (a corrupt file, a
layout not found, a worker killed) is recorded in ``OUT/summary.csv`` with the reason; the others
go on. Outputs are the same whichever way the batch runs: in-process, local workers or Dask.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import io
import json
import logging
import multiprocessing
import os
import signal
import time
import traceback
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from facecap import __version__
from facecap.errors import FacecapError, FacecapWarning, ParameterError
from facecap.jsonout import to_json_value
from facecap.outputs import REPORT_SUFFIX, writers
from facecap.paths import (
    check_not_inputs,
    check_writable,
    file_identity,
    printable,
    remove_abandoned,
)
from facecap.process.fapfile import ExportError, atomic_output
from facecap.process.outcomes import (
    SUMMARY_COLUMNS,
    SUMMARY_NAME,
    BatchEvent,
    BatchInterrupted,
    BatchResult,
    EventKind,
    ProgressCallback,
    Take,
    TakeOutcome,
    TakeStatus,
)
from facecap.process.pipeline import (
    ProcessParams,
    _file_hash,
    _params_dict,
    process_session,
)
from facecap.process.sync import sync_files

__all__ = [
    "OUTPUT_SUFFIXES",
    "SUMMARY_COLUMNS",
    "BatchEvent",
    "BatchInterrupted",
    "BatchResult",
    "EventKind",
    "Take",
    "TakeOutcome",
    "TakeStatus",
    "find_takes",
    "output_digests",
    "process_batch",
    "run_take",
    "stale_reason",
]

log = logging.getLogger(__name__)

#: What process_session may write for take X besides X.report.json (written last).
OUTPUT_SUFFIXES = tuple(w.suffix for w in writers())

#: How long to try to reach a Dask scheduler (s).
DASK_CONNECT_TIMEOUT_S = 10.0

#: Per-take frame progress is passed on at most this often (s).
FRAME_EVENT_PERIOD_S = 0.25


# --- what to process ---------------------------------------------------------------------------


def _is_session(p: Path, out_dir: Path) -> bool:
    """A *.mcap found in a folder: not hidden, not a results file, not in the output folder."""
    return (
        p.is_file()
        and not p.name.startswith(".")
        and not p.name.endswith(".results.mcap")
        and out_dir not in p.resolve().parents
    )


def output_digests(out_dir: str | Path) -> dict[str, str]:
    """sha256 of every output below `out_dir`, by path relative to it (summary.csv left out),
    reports without their timings, which differ run to run: what is the same whenever the
    same takes are processed with the same parameters — in one process, in workers, on Dask."""
    root = Path(out_dir)
    digests = {}
    for f in sorted(root.rglob("*")):
        if f.name == SUMMARY_NAME or not f.is_file():
            continue
        data = f.read_bytes()
        if f.name.endswith(REPORT_SUFFIX):
            report = json.loads(data)
            del report["timings_s"]
            data = json.dumps(report, sort_keys=True).encode()
        digests[f.relative_to(root).as_posix()] = hashlib.sha256(data).hexdigest()
    return digests


def find_takes(inputs: Sequence[str | Path], out_dir: str | Path) -> list[Take]:
    """Expand files, folders and glob patterns into takes, in the order given.

    A folder stands for every ``*.mcap`` below it (recursively; hidden files, ``*.results.mcap``
    and anything inside `out_dir` left out), whose outputs mirror its subfolders in `out_dir`.
    Files and glob matches write straight into `out_dir`. A file named twice is taken once.

    Raises
    ------
    ParameterError
        An input that does not exist, a folder without sessions, a pattern matching nothing,
        or two takes whose outputs would have the same name.
    """
    out = Path(out_dir).resolve()
    found: list[tuple[Path, str, str]] = []  # (file, label, output relative to out)
    for item in inputs:
        text = str(item)
        p = Path(text).expanduser()
        if p.is_dir():
            files = sorted(f for f in p.rglob("*.mcap") if _is_session(f, out))
            if not files:
                raise ParameterError(f"no *.mcap session in folder {text}")
            for f in files:
                found.append((f, str(f), f.relative_to(p).with_suffix("").as_posix()))
        elif p.is_file():
            found.append((p, text, p.stem))
        elif glob.has_magic(text):
            matches = sorted(Path(m) for m in glob.glob(text, recursive=True))
            files = [m for m in matches if _is_session(m, out)]
            if not files:
                raise ParameterError(f"no session file matches {text}")
            found += [(f, str(f), f.stem) for f in files]
        else:
            raise ParameterError(f"{text} not found; give session files, folders or patterns")
    takes: list[Take] = []
    seen: set[Path] = set()
    names: dict[str, str] = {}
    for f, label, name in found:
        path = f.resolve()
        if path in seen:
            continue
        seen.add(path)
        if name in names:
            raise ParameterError(
                f"{names[name]} and {label} would both write {out / name}.*; rename one, or "
                "give their folder so outputs mirror its subfolders"
            )
        names[name] = label
        takes.append(Take(path, (out / name).parent, label, name))
    return takes


def batch_outputs(takes: Sequence[Take], out_dir: str | Path) -> list[Path]:
    """Every file a batch of `takes` into `out_dir` may write: each take's outputs and report,
    and the summary."""
    names = [*OUTPUT_SUFFIXES, REPORT_SUFFIX]
    return [t.out_dir / f"{t.path.stem}{s}" for t in takes for s in names] + [
        Path(out_dir) / SUMMARY_NAME
    ]


# --- one take ----------------------------------------------------------------------------------


def stale_reason(take: Take, params: ProcessParams, input_sha256: str) -> str | None:
    """Why `take`'s outputs must be (re)made, or None when they are current for `params`."""
    try:
        report = json.loads(take.report_path.read_text("utf-8"))
    except FileNotFoundError:
        return "no report"
    except (OSError, ValueError):
        return "unreadable report"
    if not isinstance(report, dict):
        return "unreadable report"
    if report.get("software_version") != __version__:
        return f"made by facecap {report.get('software_version')}"
    if (report.get("input") or {}).get("sha256") != input_sha256:
        return "input changed"
    # Through JSON, as the report stores them (tuples become lists).
    if report.get("parameters") != to_json_value(_params_dict(params)):
        return "parameters changed"
    made_with = (report.get("sync") or {}).get("files_sha256", {})
    if made_with != sync_files(take.path, params.sync_path):
        return "sync file changed"
    outputs = report.get("outputs")
    if not isinstance(outputs, list):
        return "report lists no outputs"
    for name in outputs:
        if not (take.out_dir / str(name)).is_file():
            return f"{name} missing"
    return None


def _from_report(take: Take, status: TakeStatus, report: dict[str, Any]) -> TakeOutcome:
    return TakeOutcome(
        take.label,
        take.output,
        status,
        frames=report.get("frames"),
        neutral_frame=report.get("neutral_frame"),
        tracked_share=report.get("tracked_share_all"),
        lost_frames=report.get("lost_frames"),
        rescans=report.get("rescans"),
        fap_frames=(report.get("faps") or {}).get("frames"),
    )


def _remove_unfinished(take: Take, keep: Sequence[Path] = ()) -> None:
    """After a failure: remove the outputs of a take that has no report (an unfinished set),
    except those this run wrote completely (`keep`, named in the take's error)."""
    if take.report_path.exists():
        return
    kept = {file_identity(k) for k in keep}
    for suffix in OUTPUT_SUFFIXES:
        path = take.out_dir / f"{take.path.stem}{suffix}"
        if file_identity(path) in kept:
            continue
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass  # a read-only folder: nothing of this run's is in it to remove


def _clear_partials(take: Take) -> None:
    """Remove temporary files a killed run of this take left (they never look finished); those
    of another run still writing are kept."""
    stem = glob.escape(take.path.stem)
    for pattern in (f".{stem}.*.tmp", f"{stem}.*.part"):
        remove_abandoned(take.out_dir.glob(pattern))


def run_take(
    take: Take,
    params: ProcessParams,
    *,
    force: bool = False,
    progress: Callable[[int, int | None], None] | None = None,
) -> TakeOutcome:
    """Process one take unless its outputs are current; never raises for a bad take.

    This is what a worker runs. `progress` gets ``(frames_read, frames_total)`` at most every
    :data:`FRAME_EVENT_PERIOD_S` and once at the end of tracking.
    """
    started = time.perf_counter()
    last = [0.0]

    def frames(done: int, total: int | None) -> None:
        now = time.perf_counter()
        if progress is not None and (now - last[0] >= FRAME_EVENT_PERIOD_S or done == total):
            last[0] = now
            progress(done, total)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FacecapWarning)
        try:
            try:
                digest = _file_hash(take.path)
            except OSError as e:
                raise FacecapError(f"cannot read {take.path}: {e.strerror or e}") from None
            if not force and stale_reason(take, params, digest) is None:
                report = json.loads(take.report_path.read_text("utf-8"))
                outcome = _from_report(take, TakeStatus.SKIPPED, report)
            else:
                _clear_partials(take)
                try:
                    result = process_session(take.path, take.out_dir, params, progress=frames)
                except ExportError as e:
                    _remove_unfinished(take, e.written)
                    raise
                except BaseException:
                    _remove_unfinished(take)
                    raise
                outcome = _from_report(take, TakeStatus.OK, result.report)
        except FacecapError as e:
            outcome = TakeOutcome(take.label, take.output, TakeStatus.FAILED, error=str(e))
        except Exception as e:  # a bug met on one take must not stop a batch over an archive
            log.debug("%s", traceback.format_exc())
            outcome = TakeOutcome(
                take.label,
                take.output,
                TakeStatus.FAILED,
                error=f"internal error {type(e).__name__}: {e} (please report it)",
            )
    notes = tuple(str(w.message) for w in caught if issubclass(w.category, FacecapWarning))
    return _finish(outcome, started, notes)


def _finish(outcome: TakeOutcome, started: float, notes: tuple[str, ...] = ()) -> TakeOutcome:
    return replace(outcome, seconds=time.perf_counter() - started, warnings=notes)


# --- runners -----------------------------------------------------------------------------------


@dataclass
class _Batch:
    """Bookkeeping shared by the runners: outcomes by take index, and the progress callback."""

    takes: list[Take]
    progress: ProgressCallback | None
    outcomes: dict[int, TakeOutcome] = field(default_factory=dict)

    def emit(self, event: BatchEvent) -> None:
        if self.progress is not None:
            self.progress(event)

    def finished(self, i: int, outcome: TakeOutcome) -> None:
        self.outcomes[i] = outcome
        self.emit(
            BatchEvent(
                EventKind.TAKE,
                take=outcome.take,
                done=len(self.outcomes),
                total=len(self.takes),
                outcome=outcome,
            )
        )


def _run_here(batch: _Batch, params: ProcessParams, force: bool) -> None:
    for i, take in enumerate(batch.takes):
        batch.emit(BatchEvent(EventKind.START, take=take.label, pid=os.getpid()))

        def frames(done: int, total: int | None, label: str = take.label) -> None:
            batch.emit(BatchEvent(EventKind.FRAMES, take=label, done=done, total=total))

        batch.finished(i, run_take(take, params, force=force, progress=frames))


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _worker(conn: Connection, params: ProcessParams, force: bool) -> None:
    """A worker process: takes from `conn`, one at a time, until None; progress and outcomes
    go back over it."""
    # The batch decides what Ctrl-C means (a terminal sends it to the workers too); SIGTERM
    # (the batch stopping) unwinds like Ctrl-C, so temporary files are removed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _interrupt)
    from facecap.compiling import compile_notices

    try:
        while (take := conn.recv()) is not None:
            with compile_notices(lambda line: conn.send(("note", line))):
                outcome = run_take(
                    take,
                    params,
                    force=force,
                    progress=lambda done, total: conn.send(("frames", done, total)),
                )
            conn.send(("outcome", outcome))
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass  # stopped, or the batch is gone
    finally:
        conn.close()


#: Loaded once by the fork server, so that no worker pays for them (scipy.signal takes ~1 s).
_PRELOAD = ("facecap.process.batch", "facecap.process.audio", "scipy.signal")


def _context() -> multiprocessing.context.BaseContext:
    """Fork from a server that has facecap loaded: cheap, and safe in a threaded parent."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(_PRELOAD))
        return ctx
    return multiprocessing.get_context("spawn")


def _died(take: Take, exitcode: int | None, started: float) -> TakeOutcome:
    if exitcode is not None and exitcode < 0:
        how = f"killed by {signal.Signals(-exitcode).name}"
        if -exitcode == signal.SIGKILL:
            how += " (out of memory, or killed by hand?)"
    else:
        how = f"exited with code {exitcode}"
    error = f"its worker process was {how} before the take finished; re-run to retry it"
    return _finish(TakeOutcome(take.label, take.output, TakeStatus.FAILED, error=error), started)


def _longest_first(takes: list[Take]) -> list[int]:
    """Take indices, largest session first: no long take is left to run alone at the end."""

    def size(i: int) -> int:
        try:
            return takes[i].path.stat().st_size
        except OSError:
            return 0

    return sorted(range(len(takes)), key=lambda i: -size(i))


@dataclass
class _Worker:
    proc: Any  # multiprocessing Process
    conn: Connection
    task: int | None = None  # the take it runs
    started: float = 0.0
    finishing: bool = False  # told to exit


def _run_local(batch: _Batch, params: ProcessParams, force: bool, jobs: int) -> None:
    """`jobs` worker processes, each given the next take when it is free; a worker that dies
    fails its take and is replaced."""
    ctx = _context()
    queue = deque(_longest_first(batch.takes))
    workers: dict[Connection, _Worker] = {}

    def start() -> None:
        conn, theirs = ctx.Pipe()
        proc = ctx.Process(  # type: ignore[attr-defined]
            target=_worker, args=(theirs, params, force), daemon=True
        )
        proc.start()
        theirs.close()  # the worker holds its end: its exit is our EOF
        workers[conn] = _Worker(proc, conn)

    try:
        for _ in range(min(jobs, len(queue))):
            start()
        while workers:
            for w in workers.values():
                if w.task is None and queue:
                    w.task, w.started = queue.popleft(), time.perf_counter()
                    w.conn.send(batch.takes[w.task])
                    label = batch.takes[w.task].label
                    batch.emit(BatchEvent(EventKind.START, take=label, pid=w.proc.pid))
                elif w.task is None and not w.finishing:
                    w.conn.send(None)  # nothing left: finish
                    w.finishing = True
            for conn in wait(list(workers)):
                assert isinstance(conn, Connection)
                w = workers[conn]
                try:
                    message = conn.recv()
                except EOFError:
                    w.proc.join()
                    conn.close()
                    del workers[conn]
                    if w.task is not None:
                        batch.finished(
                            w.task, _died(batch.takes[w.task], w.proc.exitcode, w.started)
                        )
                        if queue:
                            start()
                    continue
                if w.task is None:
                    continue
                if message[0] == "frames":
                    label = batch.takes[w.task].label
                    batch.emit(
                        BatchEvent(EventKind.FRAMES, take=label, done=message[1], total=message[2])
                    )
                elif message[0] == "note":
                    label = batch.takes[w.task].label
                    batch.emit(BatchEvent(EventKind.NOTE, take=label, message=message[1]))
                else:
                    batch.finished(w.task, message[1])
                    w.task = None
    finally:
        # Interrupted (or a bug here): stop the workers; each removes its temporary files.
        for w in workers.values():
            w.proc.terminate()
        for w in workers.values():
            w.proc.join(10)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()


def _run_dask(batch: _Batch, params: ProcessParams, force: bool, scheduler: str) -> None:
    """Each take a task on the Dask cluster at `scheduler`; workers must see the same paths."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise FacecapError(
            "--scheduler needs the dask extra: pip install 'facecap[dask]'"
        ) from None
    try:
        address = scheduler if "://" in scheduler else f"tcp://{scheduler}"
        url = urlsplit(address)
        if not url.hostname or url.port is None:
            raise ValueError
    except ValueError:
        raise ParameterError(
            f"--scheduler {scheduler}: give the scheduler's address, tcp://HOST:PORT"
        ) from None
    try:
        client = Client(address, timeout=DASK_CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise FacecapError(
            f"cannot reach the Dask scheduler at {scheduler} ({e}); start one with "
            "`dask scheduler` and workers with `dask worker ADDRESS`, or check the address"
        ) from None
    with client:
        futures = {
            client.submit(run_take, batch.takes[i], params, force=force, pure=False): i
            for i in _longest_first(batch.takes)
        }
        try:
            for future in as_completed(list(futures), loop=client.loop):
                i = futures[future]
                take = batch.takes[i]
                try:
                    outcome = future.result()
                except Exception as e:  # KilledWorker, a worker without facecap, ...
                    outcome = TakeOutcome(
                        take.label,
                        take.output,
                        TakeStatus.FAILED,
                        error=f"on the Dask cluster: {type(e).__name__}: {e}",
                    )
                batch.finished(i, outcome)
        finally:
            client.cancel([f for f in futures if not f.done()])


def default_jobs() -> int:
    """All the cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def process_batch(
    inputs: Sequence[str | Path],
    out_dir: str | Path,
    params: ProcessParams | None = None,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: ProgressCallback | None = None,
) -> BatchResult:
    """Process every take of `inputs` into `out_dir` and write ``out_dir/summary.csv``.

    Parameters
    ----------
    inputs : sequence of str or Path
        Session files, folders and glob patterns (see :func:`find_takes`).
    params : ProcessParams, optional
        The same for every take.
    jobs : int, optional
        Local worker processes (default: every core); 1 runs the takes one after another in
        this process.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask distributed scheduler to run the takes on instead (the
        ``dask`` extra; its workers must see `inputs` and `out_dir` at the same paths).
    force : bool
        Process takes even when their outputs are current.
    progress : callable, optional
        Called with each :class:`BatchEvent`, in this process.

    Returns
    -------
    BatchResult
        A failed take does not raise: it is a row with status ``failed`` and its error.

    Raises
    ------
    ParameterError
        Bad inputs (see :func:`find_takes`) or `jobs` < 1.
    FacecapError
        The output folder cannot be made; `scheduler` given without the dask extra, or not
        reachable.
    BatchInterrupted
        Ctrl-C or SIGTERM: running takes are stopped (their temporary files removed, earlier
        reports of theirs gone), the summary is written with them as failed, and re-raised.
    """
    started, wall_start = time.perf_counter(), time.time()
    p = params or ProcessParams()
    if jobs is not None and jobs < 1:
        raise ParameterError(f"--jobs {jobs}: give at least 1 worker")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FacecapError(f"cannot create output folder {out}: {e.strerror or e}") from None
    check_writable(out)
    takes = find_takes(inputs, out)
    check_not_inputs(batch_outputs(takes, out), [t.path for t in takes])
    batch = _Batch(takes, progress)
    batch.emit(BatchEvent(EventKind.BATCH, total=len(takes)))
    workers = min(jobs or default_jobs(), len(takes))
    interrupted = False
    previous = signal.getsignal(signal.SIGTERM)
    try:
        if _main_thread():
            signal.signal(signal.SIGTERM, _interrupt)
        if scheduler is not None:
            _run_dask(batch, p, force, scheduler)
        elif workers <= 1:
            _run_here(batch, p, force)
        else:
            _run_local(batch, p, force, workers)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if _main_thread():
            signal.signal(signal.SIGTERM, previous)
    outcomes = [batch.outcomes.get(i) or _unfinished(t, wall_start) for i, t in enumerate(takes)]
    if interrupted:  # the workers have stopped: what they were writing is abandoned
        for take, outcome in zip(takes, outcomes, strict=True):
            if outcome.status is TakeStatus.FAILED:
                _clear_partials(take)
    summary = out / SUMMARY_NAME
    write_summary(outcomes, summary)
    result = BatchResult(outcomes, summary, time.perf_counter() - started, interrupted)
    batch.emit(BatchEvent(EventKind.DONE, result=result))
    if interrupted:
        raise BatchInterrupted(result)
    return result


def _unfinished(take: Take, since: float) -> TakeOutcome:
    """A take without an outcome when the batch was interrupted."""
    try:
        if take.report_path.stat().st_mtime >= since:  # it finished as the batch stopped
            report = json.loads(take.report_path.read_text("utf-8"))
            return _from_report(take, TakeStatus.OK, report)
    except (OSError, ValueError):
        pass
    error = "interrupted before it finished; re-run to finish it"
    return TakeOutcome(take.label, take.output, TakeStatus.FAILED, error=error)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def write_summary(outcomes: Sequence[TakeOutcome], path: str | Path) -> None:
    """Write ``summary.csv``: :data:`SUMMARY_COLUMNS`, one row per take (temporary, renamed)."""
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    w.writeheader()
    for o in outcomes:
        w.writerow(o.row())
    with atomic_output(path) as tmp:
        tmp.write_text(printable(text.getvalue()), encoding="utf-8")
