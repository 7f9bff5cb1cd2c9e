"""Writing a session: :class:`SessionWriter` (frames, audio, stats and metadata in capture
order, flushed so that a crash loses at most a second) and the file creation it shares with the
recorder."""

import dataclasses
import errno
import io
import json
import os
import struct
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Protocol, Self

import numpy as np
from foxglove_schemas_protobuf.RawAudio_pb2 import RawAudio
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.records import (
    DataEnd,
    Footer,
)
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from facecap import __version__
from facecap.errors import ParameterError, SessionError, StorageError
from facecap.session.meta import (
    AUDIO_TOPIC,
    IMAGE_TOPIC,
    METADATA_NAME,
    STATS_TOPIC,
    Compression,
    SessionMeta,
    sign_record,
)


class McapWriter(Protocol):
    """What :class:`SessionWriter` calls on its MCAP writer: :class:`mcap.writer.Writer`'s
    methods (also :class:`facecap.record.chunked.ZstdChunkWriter`'s)."""

    def start(self, profile: str = ..., library: str = ...) -> Any: ...
    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...
    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int: ...
    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = ...
    ) -> Any: ...
    def add_metadata(self, name: str, data: dict[str, str]) -> Any: ...
    def flush(self) -> Any: ...
    def finish(self) -> Any: ...


def _protobuf_schema(writer: McapWriter, message_class: Any) -> int:
    """Register ``message_class``'s protobuf schema, as ``mcap_protobuf.schema.register_schema``."""
    descriptor = build_file_descriptor_set(message_class=message_class)
    return writer.register_schema(
        message_class.DESCRIPTOR.full_name, "protobuf", descriptor.SerializeToString()
    )


_STATS_SCHEMA = json.dumps(
    {
        "title": "facecap.Stats",
        "description": "Recorder health, about once a second: frames, dropped, period error, "
        "queue depth, audio overruns",
        "type": "object",
        "additionalProperties": {"type": ["number", "string"]},
    }
).encode()


class SessionWriter:
    """Write a session MCAP: frames, audio blocks and stats, in capture order.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; its folder must exist.
    meta : SessionMeta
        Session description, written as the first record. ``created`` is filled with the current
        UTC time if empty; the written value is :attr:`meta`.
    chunk_size_bytes : int
        Uncompressed size at which a chunk is closed and compressed. Small chunks bound the
        stall in :meth:`write_frame` (MCAP.md: 1 MiB zstd about 10 ms).
    compression : Compression
        Chunk compression.
    flush_interval_ns : int
        Media time between flushes: after writing a message whose time is at least this much
        later than the last flush, :meth:`flush` is called, so a crash loses at most this much.
    fsync : bool
        Also ``os.fsync`` on every flush (survives power loss, costs a disk sync).
    overwrite : bool
        Replace an existing file instead of refusing.
    opener : callable, optional
        ``opener(path, overwrite)`` returns the binary stream to write; by default the file is
        created (refusing an existing one unless ``overwrite``). A seam for tests that need a
        disk that fills up.
    mcap_writer : callable
        Makes the MCAP writer (``mcap.writer.Writer`` or one with its methods), called as
        ``mcap_writer(stream, chunk_size=..., compression=...)``: a seam for a writer that
        compresses chunks at another zstd level (the recorder's,
        :func:`facecap.record.storage.mcap_writer`).

    Attributes
    ----------
    meta : SessionMeta
        The metadata as written.
    frames_written : int
        Frames written so far.
    failed : StorageError or None
        The write error that broke this writer, if one did.

    Raises
    ------
    SessionError
        The file exists (and not ``overwrite``), or its folder is missing or not writable.
    StorageError
        The operating system refused a write (disk full, I/O error): then and on every later
        write. :meth:`close` then ends the file after its last complete record, so it stays
        readable (without an index: `repair` adds one).
    ParameterError
        ``chunk_size_bytes`` or ``flush_interval_ns`` is not > 0.

    Notes
    -----
    Not thread-safe: feed it from one writer thread (MCAP.md: a capture callback puts frames
    on a bounded queue, a writer thread drains it).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        meta: SessionMeta,
        *,
        chunk_size_bytes: int = 1 << 20,
        compression: Compression = Compression.ZSTD,
        flush_interval_ns: int = 1_000_000_000,
        fsync: bool = False,
        overwrite: bool = False,
        opener: Callable[[Path, bool], IO[bytes]] | None = None,
        mcap_writer: Callable[..., McapWriter] = Writer,
    ) -> None:
        if chunk_size_bytes <= 0:
            raise ParameterError(f"chunk_size_bytes must be > 0, got {chunk_size_bytes}")
        if flush_interval_ns <= 0:
            raise ParameterError(f"flush_interval_ns must be > 0, got {flush_interval_ns}")
        self.path = Path(path)
        self.meta = meta if meta.created else dataclasses.replace(meta, created=_utc_now())
        self.frames_written = 0
        self._flush_interval_ns = flush_interval_ns
        self._fsync = fsync
        self._last_flush_ns: int | None = None
        self._closed = False
        self._final_size = 0
        self.failed: StorageError | None = None
        self._flushed_offset = 0  # file offset after the last flush: a record boundary
        self._file = (opener or _create)(self.path, overwrite)
        try:
            with self._guard():
                self._mcap = mcap_writer(
                    self._file,
                    chunk_size=chunk_size_bytes,
                    compression=CompressionType[compression.name],
                )
                self._mcap.start(library=f"facecap/{__version__}; {LIBRARY_IDENTIFIER}")
                self._image_channel = self._mcap.register_channel(
                    IMAGE_TOPIC, "protobuf", _protobuf_schema(self._mcap, RawImage)
                )
                self._audio_channel = (
                    self._mcap.register_channel(
                        AUDIO_TOPIC, "protobuf", _protobuf_schema(self._mcap, RawAudio)
                    )
                    if self.meta.audio_channels
                    else None
                )
                stats_schema = self._mcap.register_schema(
                    "facecap.Stats", "jsonschema", _STATS_SCHEMA
                )
                self._stats_channel = self._mcap.register_channel(STATS_TOPIC, "json", stats_schema)
                self._mcap.add_metadata(
                    METADATA_NAME, sign_record(METADATA_NAME, self.meta.to_record())
                )
                self.flush()  # header and metadata on disk now, before the first frame
        except StorageError:
            # Not even the header fits: leave no half-written file behind.
            _close_quietly(self._file)
            self.path.unlink(missing_ok=True)
            raise

    @property
    def bytes_written(self) -> int:
        """File size in bytes so far (including what the OS has not yet put on disk)."""
        return self._final_size if self._closed else self._file.tell()

    def write_frame(self, image: np.ndarray, time_ns: int, sequence: int) -> None:
        """Write one camera frame.

        Parameters
        ----------
        image : np.ndarray, shape (height, width), uint8 or uint16
            Gray frame; uint8 is stored as ``mono8``, uint16 as ``mono16`` (little-endian).
            Not modified.
        time_ns : int
            Capture time in ns, >= 0; becomes the message's timestamp, log and publish time.
        sequence : int
            Frame counter from 0, 0 to 2**32 - 1; a gap marks dropped frames.

        Raises
        ------
        ParameterError
            Wrong shape or dtype, a negative time or an out-of-range sequence.
        SessionError
            The writer is closed.
        """
        self._check_writable(time_ns)
        if not (0 <= sequence < 1 << 32):
            raise ParameterError(f"frame sequence must be in 0..2**32-1, got {sequence}")
        shape = (self.meta.height, self.meta.width)
        if not isinstance(image, np.ndarray) or image.shape != shape:
            got = image.shape if isinstance(image, np.ndarray) else type(image).__name__
            raise ParameterError(
                f"frame {sequence} has shape {got}, the session's is {shape} (height, width); "
                "pass frames of the size given in SessionMeta"
            )
        if image.dtype.kind != "u" or image.itemsize not in (1, 2):
            raise ParameterError(
                f"frame {sequence} has dtype {image.dtype}; pass uint8 (mono8) or uint16 (mono16)"
            )
        bpp = image.itemsize
        message = RawImage(
            frame_id="camera",
            width=self.meta.width,
            height=self.meta.height,
            encoding="mono8" if bpp == 1 else "mono16",
            step=self.meta.width * bpp,
            data=image.astype("<u2" if bpp == 2 else np.uint8, copy=False).tobytes(),
        )
        message.timestamp.FromNanoseconds(time_ns)
        with self._guard():
            self._mcap.add_message(
                self._image_channel, time_ns, message.SerializeToString(), time_ns, sequence
            )
            self.frames_written += 1
            self._maybe_flush(time_ns)

    def write_audio(self, samples: np.ndarray, time_ns: int) -> None:
        """Write one block of audio.

        Parameters
        ----------
        samples : np.ndarray, shape (n, audio_channels), int16
            Samples, n >= 1; stored interleaved little-endian ``pcm-s16``.
        time_ns : int
            Time of the block's first sample in ns, >= 0.

        Raises
        ------
        ParameterError
            The session has no audio, or wrong shape or dtype, or a negative time.
        SessionError
            The writer is closed.
        """
        self._check_writable(time_ns)
        if self._audio_channel is None:
            raise ParameterError(
                "this session has no audio; set SessionMeta.audio_sample_rate_hz and "
                "audio_channels to write some"
            )
        channels = self.meta.audio_channels
        if (
            not isinstance(samples, np.ndarray)
            or samples.dtype != np.int16
            or samples.ndim != 2
            or samples.shape[1] != channels
            or len(samples) == 0
        ):
            got = (samples.shape, samples.dtype) if isinstance(samples, np.ndarray) else samples
            raise ParameterError(
                f"audio block must be int16 of shape (n >= 1, {channels}), got {got}"
            )
        message = RawAudio(
            data=samples.astype("<i2", copy=False).tobytes(),
            format="pcm-s16",
            sample_rate=self.meta.audio_sample_rate_hz,
            number_of_channels=channels,
        )
        message.timestamp.FromNanoseconds(time_ns)
        with self._guard():
            self._mcap.add_message(
                self._audio_channel, time_ns, message.SerializeToString(), time_ns
            )
            self._maybe_flush(time_ns)

    def write_stats(self, time_ns: int, stats: Mapping[str, float | int | str]) -> None:
        """Write one recorder-health message (JSON object) on ``/facecap/stats``.

        Raises
        ------
        ParameterError
            A value is not a finite number or a string, or a negative time.
        SessionError
            The writer is closed.
        """
        self._check_writable(time_ns)
        try:
            data = json.dumps(dict(stats), allow_nan=False).encode()
        except (TypeError, ValueError) as error:
            raise ParameterError(
                f"stats must map names to finite numbers or strings ({error})"
            ) from None
        with self._guard():
            self._mcap.add_message(self._stats_channel, time_ns, data, time_ns)
            self._maybe_flush(time_ns)

    def write_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write one more metadata record (e.g. how a recording ended).

        Raises
        ------
        ParameterError
            ``name`` is the session record's (written once, first) or a value is not a string.
        SessionError
            The writer is closed.
        """
        self._check_writable(0)
        if name == METADATA_NAME:
            raise ParameterError(f"the {METADATA_NAME} record is written once, at the start")
        record = dict(values)
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in record.items()):
            raise ParameterError(f"metadata {name!r} must map str to str")
        with self._guard():
            self._mcap.add_metadata(name, sign_record(name, record))

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (and the disk, if ``fsync``)."""
        with self._guard():
            self._mcap.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
            self._flushed_offset = self._file.tell()

    def close(self) -> None:
        """Write the index and summary and close the file; a second call does nothing.

        After a write error (:attr:`failed`) the file is instead cut after its last complete
        record and ended with an empty summary, so every complete chunk stays readable; if even
        that cannot be written, it is left cut at a record boundary (read as truncated).
        """
        if self._closed:
            return
        self._closed = True
        already_failed = self.failed is not None
        if not already_failed:
            try:
                with self._guard():
                    self._mcap.finish()
                    self._file.flush()
                    if self._fsync:
                        os.fsync(self._file.fileno())
                    self._final_size = self._file.tell()
            except StorageError:
                pass  # the disk filled while finishing: seal what is there, then say so
            else:
                return
            finally:
                if self.failed is None:
                    self._file.close()
        _close_quietly(self._file)
        _seal(self.path, self._flushed_offset)
        self._final_size = self.path.stat().st_size
        if not already_failed and self.failed is not None:
            raise self.failed

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _check_writable(self, time_ns: int) -> None:
        if self._closed:
            raise SessionError(f"{self.path} is closed; open a new SessionWriter to write more")
        if self.failed is not None:
            raise StorageError(str(self.failed), self.failed.errno)
        if time_ns < 0:
            raise ParameterError(f"time_ns must be >= 0, got {time_ns}")

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """Turn an OS write error into a StorageError and remember it: the MCAP writer's state
        is unknown after a failed write, so nothing more may be written."""
        try:
            yield
        except OSError as error:
            if error.errno == errno.ENOSPC:
                message = f"disk full writing {self.path}; free space or write to another disk"
            else:
                message = f"cannot write {self.path} ({error.strerror or error})"
            self.failed = StorageError(message, error.errno)
            raise self.failed from None

    def _maybe_flush(self, time_ns: int) -> None:
        if self._last_flush_ns is None:
            self._last_flush_ns = time_ns
        elif time_ns >= self._last_flush_ns + self._flush_interval_ns:
            self.flush()
            self._last_flush_ns = time_ns


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def create_file(path: str | os.PathLike[str], overwrite: bool = False) -> IO[bytes]:
    """Create a session file for writing, as :class:`SessionWriter` does by default.

    A recorder calls it before opening its camera, so that a bad output path fails at once; it
    then hands the stream to the writer (``opener=lambda path, overwrite: stream``).

    Raises
    ------
    SessionError
        The file exists (and not ``overwrite``), is a folder, or its folder is missing or not
        writable.
    """
    return _create(Path(path), overwrite)


def _create(path: Path, overwrite: bool) -> io.BufferedWriter:
    """Open ``path`` for writing, refusing an existing file unless ``overwrite``."""
    if not path.parent.is_dir():
        raise SessionError(
            f"output folder {path.parent} does not exist; create it or choose another path"
        )
    try:
        if path.is_dir():
            raise SessionError(f"{path} is a folder; choose a file name such as take.mcap")
        return open(path, "wb" if overwrite else "xb")  # x: refuse atomically
    except FileExistsError:
        raise SessionError(f"{path} exists; pass --overwrite or choose another name") from None
    except OSError as error:
        raise SessionError(
            f"cannot create {path.name} in folder {path.parent} ({error.strerror}); "
            "choose a writable folder and a valid name"
        ) from None


def _close_quietly(f: IO[bytes]) -> None:
    """Close a stream whose last write failed; its unwritten buffer is lost either way."""
    try:
        f.close()
    except OSError:
        pass


def _seal(path: Path, offset: int) -> bool:
    """End a file whose writer failed: cut it after its last complete record at or after
    ``offset`` (a record boundary) and append an empty summary, so that it reads as a finished,
    unindexed MCAP. Returns False if even that could not be written; the file is then left cut
    at the record boundary, which readers take as truncated."""
    try:
        with open(path, "r+b") as f:
            f.seek(offset)
            end = offset
            try:
                for record in StreamReader(f, skip_magic=True, emit_chunks=True).records:
                    if isinstance(record, DataEnd | Footer):
                        break
                    end = f.tell()
            except (McapError, struct.error):
                pass  # the record the failed write left unfinished
            f.truncate(end)
            f.seek(end)
            tail = RecordBuilder()
            DataEnd(data_section_crc=0).write(tail)
            Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(tail)
            try:
                f.write(tail.end() + MCAP0_MAGIC)
                f.flush()
                os.fsync(f.fileno())
            except OSError:
                f.truncate(end)
                return False
    except OSError:
        return False
    return True
