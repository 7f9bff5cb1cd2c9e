"""Real-time capture of a camera and a microphone (or their stand-ins) into a session file.

Threads, as in python-sounddevice's ``rec_unlimited.py``:

- a **video capture** thread reads frames from the :class:`~facecap.record.sources.VideoSource`
  (which paces itself: a camera by its shutter, a file or the synthetic face on an absolute
  schedule) and puts them on a bounded queue. When the queue is full the frame is dropped and
  counted, never waited for: capture never waits for the disk. The frame counter becomes the
  message ``sequence``, so a gap shows every frame lost, here or in the source;
- an **audio capture** thread reads chunks from the
  :class:`~facecap.record.sources.AudioSource` and stamps them from the sample count: block i
  starts at ``start + samples_before_i / rate``, where ``start`` is the earliest-consistent
  estimate over the first half second (arrival can only be late, never early). The same
  estimates, fitted against the sample count over the whole take, measure the drift of the
  sound card's clock against the recorder's (``drift_ppm``: positive when the card's clock runs
  fast); it is reported, not corrected;
- a **writer** thread drains the queue into a :class:`~facecap.session.SessionWriter`: region
  of interest, pixel floor, chunk compression (zstd at its fastest level, 1, by default), a
  flush at least once a second; once a second
  it also writes ``/facecap/stats``, the preview image and the status the caller shows;
- the calling thread waits, watches for a stalled source, a duration reached, Ctrl-C or
  SIGTERM, then stops capture and lets the writer finish the file.

Stopping. ``duration_s``, Ctrl-C (SIGINT), SIGTERM and the caller's ``stop`` event all end in a
finished, indexed file with a ``facecap.session.end`` record saying why. A second Ctrl-C while
the file is being finished only prints a reminder: finishing takes well under a second and is
never cut short (SIGKILL still can be: the file then reads up to its last flush, and
:func:`facecap.session.repair` indexes it). A fault (disk full, a camera or microphone that
stops) also finishes the file, then raises :class:`~facecap.errors.RecordError` saying how much
was kept.
"""

from __future__ import annotations

import contextlib
import errno
import math
import queue
import shutil
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from facecap.errors import (
    RecordError,
    SessionError,
    SourceError,
    StorageError,
)
from facecap.paths import check_not_inputs
from facecap.record.clock import Clock
from facecap.record.monitor import Delivered, DriftFit, Monitor
from facecap.record.sources import (
    AudioChunk,
    AudioKind,
    AudioSource,
    AudioSpec,
    SourceParams,
    Sources,
    VideoKind,
    VideoSource,
    VideoSpec,
    open_sources,
    source_info,
)
from facecap.record.storage import (
    apply_floor,
    mcap_writer,
    write_preview,
)
from facecap.record.take import (
    RecordObserver,
    RecordParams,
    RecordResult,
    RecordStatus,
    StopReason,
)
from facecap.session import Compression, SessionMeta, SessionWriter, create_file, open_session

__all__ = [
    "END_METADATA_NAME",
    "RecordObserver",
    "RecordParams",
    "RecordResult",
    "RecordStatus",
    "StopReason",
]

END_METADATA_NAME = "facecap.session.end"
#: The audio start is estimated over this much audio before the first block is stamped.
AUDIO_SETTLE_S = 0.5
#: Frames before the start of the take (a camera warming up) are discarded; the sources
#: start this long before it.
START_LEAD_S = 0.1
SECOND_NS = 1_000_000_000
#: Media time between flushes. The stats message every second keeps media time moving when the
#: sources are silent, so a flush comes at least once a second: a kill loses at most that.
FLUSH_INTERVAL_NS = 900_000_000


def record(
    params: RecordParams,
    *,
    sources: Sources | None = None,
    on_status: Callable[[RecordStatus], None] | None = None,
    on_event: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
    opener: Callable[[Path, bool], IO[bytes]] | None = None,
    observers: Sequence[RecordObserver] = (),
) -> RecordResult:
    """Record until the duration, a stop signal, the end of a source or a fault.

    Parameters
    ----------
    params : RecordParams
    sources : Sources, optional
        Already-open sources (tests pass fakes); default: open ``params.sources``. They are
        closed at the end either way.
    on_status : callable, optional
        Called with a :class:`RecordStatus` about once a second, from the calling thread.
    on_event : callable, optional
        Called with a line for the user: the start, notes, a second Ctrl-C.
    stop : threading.Event, optional
        Set it (from any thread) to stop the recording as Ctrl-C would.
    opener : callable, optional
        ``opener(path, overwrite)`` returns the stream to write (default
        :func:`facecap.session.create_file`); a seam for tests of a full disk.
    observers : sequence of RecordObserver
        Watch every frame, audio block and status as written (see :class:`RecordObserver`).

    Returns
    -------
    RecordResult

    Raises
    ------
    SessionError
        The output exists (without ``overwrite``) or its folder is missing or not writable;
        nothing was recorded.
    SourceError
        A source cannot be opened; the message says what can.
    ParameterError
        The region of interest does not fit the frames.
    StorageError
        Less free space than ``min_free_mb`` before starting.
    RecordError
        A fault stopped the take early (disk full, a source stopped): the file is finished,
        the message says how much it keeps, ``error.result`` is the :class:`RecordResult`.

    Notes
    -----
    Ctrl-C and SIGTERM are handled (and the previous handlers restored after) only when called
    from the main thread; elsewhere, use ``stop``.
    """
    main_cpu_start = time.thread_time()
    if params.live is not None:
        from facecap.record.live import LiveView  # only with --live: it needs foxglove-sdk

        observers = (*observers, LiveView(params.live))
    if params.lsl_name is not None:
        from facecap.record.lsl import LslObserver  # only with --lsl: it needs pylsl

        observers = (*observers, LslObserver(params.lsl_name, params.output, params.lsl_wait_s))
    # The output first: a bad path fails before a camera is opened; never a file it reads.
    check_not_inputs([params.output], _input_files(params.sources))
    stream = (opener or create_file)(params.output, params.overwrite)
    try:
        if sources is None:
            source_params = params.sources
            if source_params.take_s is None and params.duration_s is not None:
                source_params = replace(source_params, take_s=params.duration_s + 1.0)
            sources = open_sources(source_params)
    except BaseException:
        _discard(stream, params.output)
        raise
    closed = False
    try:
        try:
            recording = _Recording(
                params, sources, stream, on_event or (lambda line: None), tuple(observers)
            )
        except BaseException:
            _discard(stream, params.output)
            raise
        # Ctrl-C is the take's until the sources are closed too: a second one while they
        # close only reminds that the file is complete (not exit 130 after a finished take).
        with recording._signals():
            try:
                result = recording.run(on_status, stop, main_cpu_start)
            finally:
                closed = True
                _close(sources)
    finally:
        for observer in observers:
            observer.close()
        if not closed:
            _close(sources)
    if result.stop_reason.is_fault:
        sealed = recording.writer.failed is not None
        raise RecordError(f"{result.stop_detail}; {_kept(result.path, sealed)}", result)
    return result


def _input_files(sources: SourceParams) -> list[str]:
    """The files a take reads: a video or WAV source's."""
    video, audio = sources.video, sources.audio  # parsed by SourceParams
    files = []
    if isinstance(video, VideoSpec) and video.kind is VideoKind.FILE:
        files.append(video.target)
    if isinstance(audio, AudioSpec) and audio.kind is AudioKind.FILE:
        files.append(audio.target)
    return files


def _close(sources: Sources) -> None:
    """Release the devices or files."""
    sources.video.close()
    if sources.audio is not None:
        sources.audio.close()


def _discard(stream: IO[bytes], path: Path) -> None:
    """Remove an output that never got a session into it."""
    stream.close()
    path.unlink(missing_ok=True)


def _kept(path: Path, sealed: bool) -> str:
    """How much of a take cut short its file keeps, counted from the file itself."""
    try:
        with warnings.catch_warnings(record=True), open_session(path) as session:
            summary = session.summary()
    except SessionError as error:
        return f"{path} cannot be read back ({error})"
    audio = f" and {summary.audio_duration_s:.1f} s of audio" if summary.audio_samples else ""
    # A writer that failed ends the file without an index (there was no room for one).
    index = "; `facecap repair` indexes it once there is space" if sealed else ""
    return (
        f"recording stopped, {path} keeps {summary.frames} frames "
        f"({summary.duration_s:.1f} s){audio}{index}"
    )


class _Recording:
    """One take: the threads, the queue and the counters they share."""

    def __init__(
        self,
        params: RecordParams,
        sources: Sources,
        stream: IO[bytes],
        on_event: Callable[[str], None],
        observers: tuple[RecordObserver, ...] = (),
    ) -> None:
        self.params = params
        self.observers = observers
        self.video: VideoSource = sources.video
        self.audio: AudioSource | None = sources.audio
        self.on_event = on_event
        self.clock = Clock()
        self.notes = tuple(getattr(self.video, "notes", ())) + tuple(
            getattr(self.audio, "notes", ())
        )
        roi = params.roi
        if roi is not None:
            roi.check_inside(self.video.width, self.video.height, self.video.spec)
        self.width = roi.width if roi else self.video.width
        self.height = roi.height if roi else self.video.height
        self.video_cap = max(4, math.ceil(params.queue_s * self.video.fps))
        audio_cap = math.ceil(params.queue_s * 60) + 50 if self.audio is not None else 0
        self.queue: queue.Queue[Any] = queue.Queue(maxsize=self.video_cap + audio_cap)
        self.preview = params.preview
        problem = self._free_space_problem()
        if problem is not None:
            raise StorageError(f"{problem}; free space, record to another disk or lower it")
        meta = self._meta()
        for observer in observers:
            observer.start(meta)
            self.notes += tuple(getattr(observer, "notes", ()))  # e.g. where to watch it
        self.writer = SessionWriter(
            params.output,
            meta,
            chunk_size_bytes=params.chunk_size_bytes,
            compression=params.compression,
            flush_interval_ns=FLUSH_INTERVAL_NS,
            fsync=params.fsync,
            opener=lambda path, overwrite: stream,
            mcap_writer=mcap_writer(params.zstd_level),
        )
        # Shared state. Each counter is written by one thread only; the GIL makes reads safe.
        self.reason: StopReason | None = None
        self.detail = ""
        self.stopping = threading.Event()  # capture loops: stop now
        self._reason_lock = threading.Lock()
        self.t0_ns = 0
        self.end_ns: int | None = None
        self.dropped = self.missed = 0
        self.first_index: int | None = None
        self.last_frame_ns = 0
        self.video_done = False  # the video loop ended as it should (not by an exception)
        self.audio_start_ns: int | None = None
        self.audio_overruns = 0
        self.audio_ended = False
        self.drift = DriftFit()
        self.av_lag_ms = 0.0
        self.status: RecordStatus | None = None
        self.cpu_s: dict[str, float] = {}
        self.frames_written = self.audio_written = 0
        self.video_span: tuple[int, int] | None = None  # first, last frame time
        self.delivered = Delivered()  # frames the source gave during the take

    # --- set-up ------------------------------------------------------------------------------

    def _meta(self) -> SessionMeta:
        p, video, audio = self.params, self.video, self.audio
        extra = {
            **source_info(video),
            **source_info(audio),
            "timestamp": "middle of exposure (a camera's: when its frame was grabbed)",
            "compression": p.compression.value,
            "recorder": "facecap record",
        }
        if p.compression is Compression.ZSTD:
            extra["compression_level"] = str(p.zstd_level)
        if p.roi is not None:
            extra |= {
                "roi": str(p.roi),
                "source_width": str(video.width),
                "source_height": str(video.height),
            }
        return SessionMeta(
            width=self.width,
            height=self.height,
            fps=video.fps,
            video_source=video.spec,
            audio_source=audio.spec if audio is not None else "none",
            pixel_floor=p.pixel_floor,
            audio_sample_rate_hz=audio.sample_rate_hz if audio is not None else 0,
            audio_channels=audio.channels if audio is not None else 0,
            subject=p.subject,
            notes=p.notes,
            clock_origin_ns=self.clock.origin_ns,
            extra=extra,
        )

    def _free_space_problem(self) -> str | None:
        free_mb = shutil.disk_usage(self.params.output.parent).free / 1e6
        if free_mb >= self.params.min_free_mb:
            return None
        return (
            f"only {free_mb:.0f} MB free on the disk of {self.params.output} "
            f"(--min-free {self.params.min_free_mb:g} MB)"
        )

    # --- the take ----------------------------------------------------------------------------

    def run(
        self,
        on_status: Callable[[RecordStatus], None] | None,
        stop: threading.Event | None,
        main_cpu_start: float,
    ) -> RecordResult:
        for note in self.notes:
            self.on_event(f"note: {note}")
        self.t0_ns = self.clock.now_ns() + round(START_LEAD_S * SECOND_NS)
        if self.params.duration_s is not None:
            self.end_ns = self.t0_ns + round(self.params.duration_s * SECOND_NS)
        self.last_frame_ns = self.t0_ns
        threads = [threading.Thread(target=self._capture_video, name="facecap-video", daemon=True)]
        if self.audio is not None:
            threads.append(
                threading.Thread(target=self._capture_audio, name="facecap-audio", daemon=True)
            )
        writer = threading.Thread(target=self._write, name="facecap-writer", daemon=True)
        with self._signals():
            self.video.start(self.clock, self.t0_ns)
            if self.audio is not None:
                self.audio.start(self.clock, self.t0_ns)
            writer.start()
            for thread in threads:
                thread.start()
            audio = (
                f" + {self.audio.spec} {self.audio.sample_rate_hz} Hz x{self.audio.channels}"
                if self.audio is not None
                else ""
            )
            self.on_event(
                f"recording {self.video.spec} {self.width}x{self.height} at "
                f"{self.video.fps:g} fps{audio} to {self.params.output}; "
                + ("Ctrl-C to stop" if self.end_ns is None else f"{self.params.duration_s:g} s")
            )
            self._watch(threads, writer, on_status, stop)
            for thread in threads:
                # A source silent for the stall timeout is stuck in read(): leave it behind.
                thread.join(timeout=self.params.stall_timeout_s)
            self._put_final(writer)
            writer.join()
        self.cpu_s["main"] = time.thread_time() - main_cpu_start
        measured = self.delivered.fps()
        if measured is not None and abs(measured - self.video.fps) > 0.05 * self.video.fps:
            note = (
                f"{self.video.spec} delivered {measured:.1f} frames a second over the take, not "
                f"the {self.video.fps:g} it states (an exposure longer than the frame period, or "
                "a busy USB bus, slows a camera)"
            )
            self.on_event(f"note: {note}")
            self.notes += (note,)
        emulation = getattr(self.video, "emulation_cpu_s", 0.0) + getattr(
            self.audio, "emulation_cpu_s", 0.0
        )
        first, last = self.video_span or (0, 0)
        assert self.reason is not None
        return RecordResult(
            path=self.params.output,
            frames=self.frames_written,
            dropped=self.dropped,
            missed=self.missed,
            audio_samples=self.audio_written,
            audio_overruns=self.audio_overruns,
            audio_rate_hz=self.audio.sample_rate_hz if self.audio is not None else 0,
            audio_channels=self.audio.channels if self.audio is not None else 0,
            video_s=(last - first) / 1e9 + 1 / self.video.fps if self.frames_written else 0.0,
            drift_ppm=self.drift.ppm(),
            stop_reason=self.reason,
            stop_detail=self.detail,
            bytes_written=self.writer.bytes_written,
            cpu_s=dict(self.cpu_s),
            emulation_cpu_s=emulation,
            notes=self.notes,
            measured_fps=self.delivered.fps(),
        )

    def _watch(
        self,
        threads: list[threading.Thread],
        writer: threading.Thread,
        on_status: Callable[[RecordStatus], None] | None,
        stop: threading.Event | None,
    ) -> None:
        """Wait in the calling thread until every capture thread is done or a stop comes."""
        shown: RecordStatus | None = None
        stall_ns = round(self.params.stall_timeout_s * SECOND_NS)
        while not self.stopping.wait(0.05):
            now = self.clock.now_ns()
            overdue = self.end_ns is not None and now > self.end_ns + 2 * SECOND_NS
            if stop is not None and stop.is_set():
                self._stop(StopReason.REQUESTED, "stop requested")
            elif not writer.is_alive():  # a bug: its traceback is on stderr
                self._stop(StopReason.WRITE_FAILED, "the writer thread stopped unexpectedly")
            elif not threads[0].is_alive() and not self.video_done:
                self._stop(
                    StopReason.SOURCE_FAILED,
                    f"capture from {self.video.spec} stopped unexpectedly",
                )
            elif overdue or not any(t.is_alive() for t in threads):
                self._stop(StopReason.DURATION, f"{self.params.duration_s:g} s recorded")
            elif now - self.last_frame_ns > stall_ns and threads[0].is_alive():
                self._stop(
                    StopReason.SOURCE_FAILED,
                    f"no frame from {self.video.spec} for {self.params.stall_timeout_s:g} s "
                    "(unplugged?)",
                )
            if on_status is not None and self.status is not shown and self.status is not None:
                shown = self.status
                on_status(shown)

    def _stop(self, reason: StopReason, detail: str) -> None:
        """Keep the first reason to stop, and tell capture to stop at once."""
        with self._reason_lock:
            if self.reason is None:
                self.reason, self.detail = reason, detail
        self.stopping.set()

    def _put_final(self, writer: threading.Thread) -> None:
        """Hand the writer its end-of-take marker (the queue may be full for a moment)."""
        while writer.is_alive():
            try:
                self.queue.put(_FINAL, timeout=0.1)
                return
            except queue.Full:
                continue

    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        """Ctrl-C and SIGTERM stop the take; later ones only remind (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handle(signum: int, frame: Any) -> None:
            if self.reason is None:
                if signum == signal.SIGINT:
                    self._stop(StopReason.INTERRUPTED, "Ctrl-C")
                else:
                    self._stop(StopReason.TERMINATED, "SIGTERM")
                self.on_event(f"{self.detail}: stopping, finishing the file")
            else:
                self.on_event("already stopping: the file is being finished and will be complete")

        previous = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    # --- capture -----------------------------------------------------------------------------

    def _capture_video(self) -> None:
        last_index: int | None = None
        try:
            while not self.stopping.is_set():
                try:
                    frame = self.video.read()
                except SourceError as error:
                    self._stop(StopReason.SOURCE_FAILED, str(error))
                    break
                if frame is None:
                    self._stop(StopReason.SOURCE_ENDED, f"{self.video.spec} ended")
                    break
                if frame.time_ns < self.t0_ns:
                    continue  # a camera warming up
                if self.end_ns is not None and frame.time_ns >= self.end_ns:
                    break
                self.last_frame_ns = self.clock.now_ns()
                self.delivered = self.delivered.add(frame.time_ns)
                if self.first_index is None:
                    self.first_index = frame.index
                elif last_index is not None:
                    self.missed += max(0, frame.index - last_index - 1)
                last_index = frame.index
                if frame.image.shape != (self.video.height, self.video.width):
                    self.dropped += 1  # a camera that changed its format: keep the take going
                    continue
                image = self.params.roi.crop(frame.image) if self.params.roi else frame.image
                if self.queue.qsize() >= self.video_cap:
                    self.dropped += 1  # the writer is behind: drop, never wait
                    continue
                self.queue.put_nowait(
                    (_VIDEO, frame.index - self.first_index, frame.time_ns, image)
                )
            self.video_done = True
        finally:
            self.cpu_s["video"] = time.thread_time()

    def _capture_audio(self) -> None:
        assert self.audio is not None
        rate = self.audio.sample_rate_hz
        pending: list[tuple[AudioChunk, int]] = []  # chunks not yet stamped, samples before
        samples = 0  # per channel, received so far
        start_estimate = math.inf
        try:
            while not self.stopping.is_set():
                try:
                    chunk = self.audio.read()
                except SourceError as error:
                    self._stop(StopReason.SOURCE_FAILED, str(error))
                    break
                if chunk is None:
                    self.audio_ended = True
                    self.on_event(f"note: {self.audio.spec} ended; video goes on")
                    break
                if chunk.overrun or chunk.lost_samples:
                    self.audio_overruns += 1
                samples += chunk.lost_samples  # a gap in the file; later times hold
                pending.append((chunk, samples))
                samples += len(chunk.samples)
                if self.audio_start_ns is None:
                    # Where the start would be if this chunk were on time; arrival is never
                    # early, so the earliest estimate is the best.
                    start_estimate = min(
                        start_estimate,
                        chunk.first_sample_ns - round(pending[-1][1] * 1e9 / rate),
                    )
                    if samples < AUDIO_SETTLE_S * rate:
                        continue
                    self.audio_start_ns = int(start_estimate)
                else:
                    stamp_ns = self.audio_start_ns + round(pending[-1][1] * 1e9 / rate)
                    lag_s = (chunk.first_sample_ns - stamp_ns) / 1e9
                    self.drift.add((chunk.first_sample_ns - self.audio_start_ns) / 1e9, lag_s)
                    self.av_lag_ms = lag_s * 1e3
                if not self._put_audio(pending):
                    break
            if self.audio_start_ns is None and pending:  # stopped within the first half second
                self.audio_start_ns = int(start_estimate)
                self._put_audio(pending)
        finally:
            self.cpu_s["audio"] = time.thread_time()

    def _stamp(self, samples_before: int) -> int:
        """Time of the sample after ``samples_before`` samples: it follows the count."""
        assert self.audio is not None and self.audio_start_ns is not None
        return self.audio_start_ns + round(samples_before * 1e9 / self.audio.sample_rate_hz)

    def _put_audio(self, pending: list[tuple[AudioChunk, int]]) -> bool:
        """Stamp chunks from the sample count and queue them; False once past the end.

        Samples before the start of the take are left out, as frames are, so audio and video
        begin together."""
        assert self.audio is not None
        rate = self.audio.sample_rate_hz
        for chunk, samples_before in pending:
            block, first = chunk.samples, samples_before
            early = math.ceil((self.t0_ns - self._stamp(first)) * rate / 1e9)
            if early > 0:
                block, first = block[early:], first + early
            ended = False
            if self.end_ns is not None:
                keep = math.ceil((self.end_ns - self._stamp(first)) * rate / 1e9)
                ended = keep < len(block)
                block = block[: max(keep, 0)]
            if len(block):
                try:
                    self.queue.put_nowait((_AUDIO, self._stamp(first), block))
                except queue.Full:
                    self.audio_overruns += 1  # the writer is stalled: lost, later times hold
            if ended:
                return False
        pending.clear()
        return True

    # --- writing -----------------------------------------------------------------------------

    def _write(self) -> None:
        monitor = Monitor(self)
        try:
            while True:
                try:
                    item = self.queue.get(timeout=0.1)
                except queue.Empty:
                    item = None
                if item is _FINAL:
                    break
                if item is not None and self.writer.failed is None:
                    self._write_item(item, monitor)
                if self.clock.now_ns() >= monitor.next_ns and self.writer.failed is None:
                    self._once_a_second(monitor)
            if self.writer.failed is None:
                self._once_a_second(monitor)
                self.writer.write_metadata(END_METADATA_NAME, self._end_record())
        except StorageError as error:
            self._stop(
                StopReason.DISK_FULL if _is_disk_full(error) else StopReason.WRITE_FAILED,
                str(error),
            )
            self._drain()
        finally:
            try:
                self.writer.close()
            except StorageError as error:  # the disk filled while finishing
                self._stop(StopReason.DISK_FULL, str(error))
            self.cpu_s["writer"] = time.thread_time()

    def _drain(self) -> None:
        """After a write failure: discard what capture still sends, until the end marker."""
        while self.queue.get() is not _FINAL:
            pass

    def _write_item(self, item: tuple[Any, ...], monitor: Monitor) -> None:
        if item[0] is _VIDEO:
            _, sequence, time_ns, image = item
            stored = apply_floor(image, self.params.pixel_floor)
            self.writer.write_frame(stored, time_ns, sequence)
            self.frames_written += 1
            first = self.video_span[0] if self.video_span else time_ns
            self.video_span = (first, time_ns)
            monitor.frame(sequence, time_ns, stored)
            for observer in self.observers:
                observer.frame(sequence, time_ns, stored)
        else:
            _, time_ns, block = item
            self.writer.write_audio(block, time_ns)
            self.audio_written += len(block)
            monitor.audio(block)
            for observer in self.observers:
                observer.audio(time_ns, block)

    def _once_a_second(self, monitor: Monitor) -> None:
        """Stats (whose message also triggers the writer's flush), preview, free space."""
        now = self.clock.now_ns()
        self.status = monitor.status(now)
        self.writer.write_stats(now, self.status.to_stats())
        for observer in self.observers:
            observer.status(self.status)
        if self.preview is not None and monitor.last_image is not None:
            try:
                write_preview(self.preview, monitor.last_image, monitor.spots)
            except OSError as error:
                self.on_event(f"note: cannot write the preview ({error}); recording goes on")
                self.preview = None  # say it once
        problem = self._free_space_problem()
        if problem is not None:
            self._stop(StopReason.DISK_FULL, f"disk nearly full: {problem}")

    def _end_record(self) -> dict[str, str]:
        drift = self.drift.ppm()
        first, last = self.video_span or (0, 0)
        return {
            "frames": str(self.frames_written),
            "dropped": str(self.dropped),
            "missed": str(self.missed),
            "first_frame_ns": str(first),
            "last_frame_ns": str(last),
            "audio_samples": str(self.audio_written),
            "audio_overruns": str(self.audio_overruns),
            "audio_start_ns": str(self.audio_start_ns or 0),
            "audio_drift_ppm": f"{drift:.3f}" if drift is not None else "",
            "audio_ended_early": str(self.audio_ended).lower(),
            "video_measured_fps": f"{fps:.3f}" if (fps := self.delivered.fps()) else "",
            "stop_reason": self.reason.value if self.reason else "",
            "stop_detail": self.detail,
            "ended": datetime.now(UTC).isoformat(timespec="milliseconds"),
        }


_VIDEO, _AUDIO, _FINAL = object(), object(), object()


def _is_disk_full(error: StorageError) -> bool:
    return error.errno == errno.ENOSPC
