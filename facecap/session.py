"""Session files: write and read the MCAP a recording session lives in.

A session (DESIGN.md, "Session MCAP, format 1") holds the camera's frames on ``/camera/image``
(``foxglove.RawImage``, protobuf), the microphone's samples on ``/audio`` (``foxglove.RawAudio``,
``pcm-s16``), recorder health on ``/facecap/stats`` (JSON) and a ``facecap.session`` metadata
record written first, so that even a file cut short by a crash says what it is.

:class:`SessionWriter` writes one; :func:`open_session` reads it back, or any MCAP whose image
channel is ``foxglove.RawImage`` (protobuf or JSON) or ``foxglove.CompressedImage`` (png, jpeg),
including truncated files left by a killed recorder. All times are integer nanoseconds of one
clock (the recorder's monotonic clock; ``SessionMeta.clock_origin_ns`` maps it to Unix time), and
the MCAP ``log_time`` of a message is its capture time.
"""

import base64
import dataclasses
import enum
import errno
import io
import itertools
import json
import math
import operator
import os
import struct
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace, TracebackType
from typing import IO, Any, NamedTuple, Protocol, Self, cast

import cv2
import numpy as np
from foxglove_schemas_protobuf.RawAudio_pb2 import RawAudio
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import DecodeError
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.reader import FOOTER_SIZE, NonSeekingReader, SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from facecap import __version__
from facecap.errors import FacecapWarning, ParameterError, SessionError, StorageError

try:
    from zstandard import ZstdError
except ImportError:  # mcap reads zstd chunks only with it
    ZstdError = McapError  # type: ignore[misc,assignment]
#: MCAP record opcodes `SessionReader._chunk_messages` parses.
_CHUNK_OPCODE, _MESSAGE_OPCODE = 0x06, 0x05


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


def _zstd_decompressor() -> Any:
    import zstandard

    return zstandard.ZstdDecompressor()


def _lz4_decompress(data: bytes) -> bytes:
    import lz4.frame

    return bytes(lz4.frame.decompress(data))


#: What reading a damaged chunk raises: a bad record, a CRC, zstd, or lz4 (RuntimeError).
_DAMAGED = (McapError, struct.error, ZstdError, RuntimeError)

__all__ = [
    "AUDIO_TOPIC",
    "FORMAT_VERSION",
    "IMAGE_TOPIC",
    "METADATA_NAME",
    "STATS_TOPIC",
    "AudioBlock",
    "Compression",
    "Frame",
    "McapWriter",
    "RepairResult",
    "SessionMeta",
    "SessionReader",
    "SessionSummary",
    "SessionWriter",
    "create_file",
    "open_session",
    "repair",
]

FORMAT_VERSION = 1
IMAGE_TOPIC = "/camera/image"
AUDIO_TOPIC = "/audio"
STATS_TOPIC = "/facecap/stats"
METADATA_NAME = "facecap.session"

RAW_IMAGE = "foxglove.RawImage"
COMPRESSED_IMAGE = "foxglove.CompressedImage"
RAW_AUDIO = "foxglove.RawAudio"

# RawImage encoding -> (pixel dtype as stored, channels, cv2 conversion to gray or None).
# The aliases are the ROS names the Foxglove schema documents for the same layouts.
_RAW_ENCODINGS: dict[str, tuple[np.dtype[Any], int, int | None]] = {
    "mono8": (np.dtype(np.uint8), 1, None),
    "8UC1": (np.dtype(np.uint8), 1, None),
    "mono16": (np.dtype("<u2"), 1, None),
    "16UC1": (np.dtype("<u2"), 1, None),
    "rgb8": (np.dtype(np.uint8), 3, cv2.COLOR_RGB2GRAY),
    "bgr8": (np.dtype(np.uint8), 3, cv2.COLOR_BGR2GRAY),
    "8UC3": (np.dtype(np.uint8), 3, cv2.COLOR_BGR2GRAY),
}
_COMPRESSED_FORMATS = ("png", "jpeg", "jpg")
_SUPPORTED_IMAGES = "mono8, mono16, rgb8, bgr8 (RawImage); png, jpeg (CompressedImage)"


class _Kind(NamedTuple):
    """A kind of channel a reader looks for, and how to choose one."""

    name: str
    schemas: tuple[str, ...]
    default_topic: str
    option: str


_IMAGE = _Kind("image", (RAW_IMAGE, COMPRESSED_IMAGE), IMAGE_TOPIC, "--image-topic")
_AUDIO = _Kind("audio", (RAW_AUDIO,), AUDIO_TOPIC, "--audio-topic")

_STATS_SCHEMA = json.dumps(
    {
        "title": "facecap.Stats",
        "description": "Recorder health, about once a second: frames, dropped, period error, "
        "queue depth, audio overruns",
        "type": "object",
        "additionalProperties": {"type": ["number", "string"]},
    }
).encode()


class Compression(enum.Enum):
    """Compression of MCAP chunks."""

    ZSTD = "zstd"
    LZ4 = "lz4"
    NONE = "none"


# SessionMeta fields stored as numbers; every other field is a string.
_META_PARSERS: dict[str, Callable[[str], int | float]] = {
    "width": int,
    "height": int,
    "fps": float,
    "pixel_floor": int,
    "audio_sample_rate_hz": int,
    "audio_channels": int,
    "clock_origin_ns": int,
    "format": int,
}
_META_REQUIRED = ("width", "height", "fps")


@dataclass(frozen=True)
class SessionMeta:
    """What a session is: the ``facecap.session`` metadata record.

    Parameters
    ----------
    width, height : int
        Frame size in pixels, > 0.
    fps : float
        Nominal frame rate in frames per second, > 0.
    video_source, audio_source : str
        Device or file the frames and the audio came from.
    pixel_floor : int
        Pixels below this value were zeroed before writing (0 = none), 0 to 65535.
    audio_sample_rate_hz, audio_channels : int
        Audio format; both 0 when the session has no audio.
    subject, notes : str
        Free text.
    clock_origin_ns : int
        Unix-epoch ns minus the monotonic clock's ns, measured once at start: add it to a
        message time to get Unix time.
    created : str
        UTC ISO 8601 time of creation; :class:`SessionWriter` fills it with now if empty.
    software_version : str
        facecap version that wrote the session.
    format : int
        Session format version (:data:`FORMAT_VERSION`).
    extra : Mapping[str, str]
        Any further keys (e.g. ``"roi"``, ``"synth.seed"``), stored alongside the fields.

    Raises
    ------
    ParameterError
        A value is out of range or of the wrong type; the message names the field.
    """

    width: int
    height: int
    fps: float
    video_source: str = ""
    audio_source: str = ""
    pixel_floor: int = 0
    audio_sample_rate_hz: int = 0
    audio_channels: int = 0
    subject: str = ""
    notes: str = ""
    clock_origin_ns: int = 0
    created: str = ""
    software_version: str = __version__
    format: int = FORMAT_VERSION
    extra: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Normalise numpy scalars to Python numbers, so that to_record/from_record round-trip.
        for name, parse in _META_PARSERS.items():
            value = getattr(self, name)
            try:
                value = float(value) if parse is float else operator.index(value)
            except (TypeError, ValueError):
                raise ParameterError(
                    f"SessionMeta.{name} must be {'a number' if parse is float else 'an integer'}"
                    f", got {value!r}"
                ) from None
            object.__setattr__(self, name, value)
        for name in ("width", "height"):
            if getattr(self, name) <= 0:
                raise ParameterError(f"SessionMeta.{name} must be > 0, got {getattr(self, name)}")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ParameterError(f"SessionMeta.fps must be a finite number > 0, got {self.fps}")
        if not 0 <= self.pixel_floor <= 65535:
            raise ParameterError(
                f"SessionMeta.pixel_floor must be in 0..65535, got {self.pixel_floor}"
            )
        if self.audio_channels < 0 or self.audio_sample_rate_hz < 0:
            raise ParameterError("SessionMeta.audio_channels and audio_sample_rate_hz must be >= 0")
        if (self.audio_channels == 0) != (self.audio_sample_rate_hz == 0):
            raise ParameterError(
                "SessionMeta.audio_channels and audio_sample_rate_hz must both be 0 (no audio) or "
                f"both > 0, got {self.audio_channels} and {self.audio_sample_rate_hz}"
            )
        names = {f.name for f in dataclasses.fields(self)}
        for key, value in self.extra.items():
            if not (isinstance(key, str) and isinstance(value, str)):
                raise ParameterError(
                    f"SessionMeta.extra must map str to str, got {key!r}: {value!r}"
                )
            if key in names:
                raise ParameterError(f"SessionMeta.extra key {key!r} is a field; set the field")
        # A private copy: a caller's later change to its dict must not change the session.
        object.__setattr__(self, "extra", dict(self.extra))

    def to_record(self) -> dict[str, str]:
        """Flatten to the ``str -> str`` map of the MCAP metadata record.

        Returns
        -------
        dict[str, str]
            One key per field, then ``extra``. ``str`` of a float parses back exactly.
        """
        record = {
            f.name: str(getattr(self, f.name))
            for f in dataclasses.fields(self)
            if f.name != "extra"
        }
        return record | dict(self.extra)

    @classmethod
    def from_record(cls, rec: Mapping[str, str]) -> "SessionMeta":
        """Inverse of :meth:`to_record`; keys that are not fields go to ``extra``.

        Raises
        ------
        ParameterError
            A required key (width, height, fps) is missing, or a value does not parse or is out
            of range.
        """
        names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        for key in _META_REQUIRED:
            if key not in rec:
                raise ParameterError(f"{METADATA_NAME} record has no {key!r}")
        values: dict[str, Any] = {}
        for key in names & rec.keys():
            parse = _META_PARSERS.get(key, str)
            try:
                values[key] = parse(rec[key])
            except ValueError:
                raise ParameterError(
                    f"{METADATA_NAME} record has {key} = {rec[key]!r}, not a number"
                ) from None
        extra = {key: value for key, value in rec.items() if key not in names}
        return cls(**values, extra=extra)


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
                self._mcap.add_metadata(METADATA_NAME, self.meta.to_record())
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
            self._mcap.add_metadata(name, record)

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


@dataclass(frozen=True, eq=False)
class Frame:
    """One video frame read from a session.

    Attributes
    ----------
    index : int
        0-based position among the file's video frames.
    sequence : int
        The MCAP message sequence (facecap: the recorder's frame counter).
    time_ns : int
        The message's log time in ns (facecap: capture time).
    image : np.ndarray, shape (height, width), uint8 or uint16
        Gray image (uint16 only for mono16 and 16-bit png).
    """

    index: int
    sequence: int
    time_ns: int
    image: np.ndarray


@dataclass(frozen=True, eq=False)
class AudioBlock:
    """One block of audio read from a session.

    Attributes
    ----------
    time_ns : int
        Log time of the block (facecap: time of its first sample) in ns.
    samples : np.ndarray, shape (n, channels), int16
    sample_rate_hz : int
    """

    time_ns: int
    samples: np.ndarray
    sample_rate_hz: int


@dataclass(frozen=True)
class SessionSummary:
    """Counts and timing of a session, as ``facecap inspect`` shows them.

    Times are MCAP log times in ns; a sequence gap ``(s, k)`` means the frame after sequence
    ``s`` has sequence ``s + k + 1``: k frames were dropped. ``av_offset_ms`` is the first audio
    block's time minus the first frame's; None without audio or frames.
    """

    path: str
    frames: int
    first_time_ns: int | None
    last_time_ns: int | None
    duration_s: float
    measured_fps: float
    nominal_fps: float | None
    width: int | None
    height: int | None
    encoding: str
    image_topic: str
    sequence_gaps: tuple[tuple[int, int], ...]
    dropped_frames: int
    audio_topic: str | None
    audio_samples: int
    audio_sample_rate_hz: int
    audio_channels: int
    audio_duration_s: float
    av_offset_ms: float | None
    truncated: bool
    metadata: dict[str, dict[str, str]]

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a JSON-serialisable dict (gaps as lists of pairs)."""
        out = dataclasses.asdict(self)
        out["sequence_gaps"] = [list(gap) for gap in self.sequence_gaps]
        return out

    def to_text(self) -> str:
        """Return a short multi-line report for a terminal."""
        lines = [
            f"{self.path}"
            + ("  (truncated: no index; `facecap repair` rewrites it)" if self.truncated else "")
        ]
        size = f"{self.width}x{self.height}" if self.width is not None else "size unknown"
        nominal = f", {self.nominal_fps:g} nominal" if self.nominal_fps is not None else ""
        lines.append(
            f"video    {self.image_topic}  {self.encoding or '-'} {size}  {self.frames} frames  "
            f"{self.duration_s:.2f} s  {self.measured_fps:.2f} fps measured{nominal}"
        )
        if self.sequence_gaps:
            gaps = "; ".join(f"after {seq}: {n}" for seq, n in self.sequence_gaps[:5])
            more = f"; ... ({len(self.sequence_gaps)} gaps)" if len(self.sequence_gaps) > 5 else ""
            lines.append(f"         dropped {self.dropped_frames} frames ({gaps}{more})")
        if self.audio_topic is None:
            lines.append("audio    none")
        else:
            offset = (
                f"  A/V offset {self.av_offset_ms:+.2f} ms" if self.av_offset_ms is not None else ""
            )
            rate = f"{self.audio_sample_rate_hz} Hz x{self.audio_channels}"
            lines.append(
                f"audio    {self.audio_topic}  {rate}  {self.audio_samples} samples  "
                f"{self.audio_duration_s:.2f} s{offset}"
            )
        session = self.metadata.get(METADATA_NAME)
        if session is None:
            lines.append(f"session  no {METADATA_NAME} record (not written by facecap record)")
        else:
            keys = ("format", "created", "software_version", "subject")
            lines.append(
                "session  " + "  ".join(f"{k} {session[k]}" for k in keys if session.get(k))
            )
        return "\n".join(lines)


def open_session(
    path: str | os.PathLike[str],
    *,
    image_topic: str | None = None,
    audio_topic: str | None = None,
) -> "SessionReader":
    """Open a session (or any MCAP with Foxglove images) for reading; see :class:`SessionReader`."""
    return SessionReader(path, image_topic=image_topic, audio_topic=audio_topic)


class SessionReader:
    """Stream frames and audio out of an MCAP file.

    Reads facecap sessions and other producers' files whose image channel is
    ``foxglove.RawImage`` (protobuf or JSON; mono8, mono16, rgb8, bgr8) or
    ``foxglove.CompressedImage`` (png, jpeg), with optional ``foxglove.RawAudio`` (pcm-s16).
    A file without an index (a recorder killed before finishing) is read up to its last
    complete chunk, with one :class:`~facecap.errors.FacecapWarning`.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file.
    image_topic, audio_topic : str, optional
        Channels to read. By default the only image (audio) channel, else ``/camera/image``
        (``/audio``) if it is one of several.

    Attributes
    ----------
    path : Path
    meta : SessionMeta or None
        The ``facecap.session`` record, None in a file facecap did not write.
    metadata : dict[str, dict[str, str]]
        Every metadata record, by name.
    image_topic : str
    image_schema : str
        ``"foxglove.RawImage"`` or ``"foxglove.CompressedImage"``.
    audio_topic : str or None
        None when the file has no audio channel.
    truncated : bool
        The file has no summary and ends inside a record.
    frame_count : int or None
        Video frames in the file, from its index; None in a file without one.

    Raises
    ------
    SessionError
        The file is missing, a directory, not an MCAP file, truncated before anything readable,
        has no (or an ambiguous, or a missing chosen) image or audio channel, or an unsupported
        message encoding.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        image_topic: str | None = None,
        audio_topic: str | None = None,
    ) -> None:
        self.path = Path(path)
        self._file = _open_mcap(self.path)
        self._protobuf = DecoderFactory()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        try:
            self._init(image_topic, audio_topic)
        except BaseException:
            self._file.close()
            raise

    def _init(self, image_topic: str | None, audio_topic: str | None) -> None:
        indexed = _indexed_reader(self._file)
        summary = indexed.get_summary() if indexed is not None else None
        # Iterate through the index only when it has chunks: without, mcap falls back to
        # streaming on the shared file handle, which interleaved iterators would disturb.
        self._indexed = indexed if summary is not None and summary.chunk_indexes else None
        # Chunks that follow one another in time are read by `_chunk_messages`.
        self._chunk_index = sorted(
            summary.chunk_indexes if self._indexed is not None and summary else [],
            key=lambda c: c.chunk_start_offset,
        )
        self._in_order = bool(self._chunk_index) and all(
            a.message_end_time <= b.message_start_time
            for a, b in itertools.pairwise(self._chunk_index)
        )
        self._channels = summary.channels if summary is not None else {}
        if indexed is not None and summary is not None:
            schemas, channels = summary.schemas, summary.channels
            records = list(indexed.iter_metadata())
            self.truncated = False
        else:
            schemas, channels, records, self.truncated = _scan(self._file)
            if self.truncated and not (channels or records):
                raise SessionError(
                    f"{self.path} is truncated inside its header: nothing can be read from it"
                )
        self._schemas = schemas
        self.metadata = {record.name: dict(record.metadata) for record in records}
        self.meta = None
        if METADATA_NAME in self.metadata:
            try:
                self.meta = SessionMeta.from_record(self.metadata[METADATA_NAME])
            except ParameterError as error:
                raise SessionError(
                    f"{self.path} has a bad {METADATA_NAME} record: {error}"
                ) from None
        if self.truncated:
            warnings.warn(
                f"{self.path} is truncated (no index; a recorder was killed?): reading up to the "
                "last complete chunk; `facecap repair` rewrites it",
                FacecapWarning,
                stacklevel=3,
            )

        listed = list(channels.values())
        image = self._choose(listed, image_topic, _IMAGE)
        audio = self._choose(listed, audio_topic, _AUDIO)
        if image is not None:
            self.image_topic, self.image_schema = image.topic, self._schema_name(image)
        elif self.truncated and self.meta is not None and not listed:
            # A recorder killed before its first chunk: a facecap session with no frames yet.
            self.image_topic, self.image_schema = IMAGE_TOPIC, RAW_IMAGE
        else:
            raise SessionError(
                f"no image channel in {self.path} (channels: {_topics(listed)}); pass a session "
                "recorded by facecap record, or --image-topic"
            )
        self.audio_topic = audio.topic if audio is not None else None
        counts = summary.statistics.channel_message_counts if summary and summary.statistics else {}
        self.frame_count = counts.get(image.id) if image is not None else None
        for channel in (image, audio):
            if channel is not None:
                self._decoder(channel)  # unsupported encodings fail now, not at frame 1

    def frames(self, *, start_ns: int | None = None, stop_ns: int | None = None) -> Iterator[Frame]:
        """Yield the video frames in time order (file order if truncated), decoded to gray.

        Parameters
        ----------
        start_ns, stop_ns : int, optional
            Yield only frames with ``start_ns <= time_ns < stop_ns``. Frames before ``start_ns``
            are still read (not decoded) to number them.

        Yields
        ------
        Frame
            ``image`` is (height, width) uint8, or uint16 for mono16 / 16-bit png.

        Raises
        ------
        SessionError
            A frame has an unsupported encoding or damaged data; the message names its index.
        """
        for index, (channel, message) in enumerate(
            self._messages([self.image_topic], stop_ns=stop_ns)
        ):
            if start_ns is not None and message.log_time < start_ns:
                continue
            where = f"frame {index} in {self.path}"
            decoded = self._decode(channel, message, where)
            yield Frame(
                index,
                message.sequence,
                message.log_time,
                _to_gray(decoded, self.image_schema, where),
            )

    def audio_blocks(
        self, *, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[AudioBlock]:
        """Yield the audio blocks in time order (nothing if the file has no audio).

        Parameters
        ----------
        start_ns, stop_ns : int, optional
            Yield only blocks with ``start_ns <= time_ns < stop_ns`` (time of the first sample).

        Raises
        ------
        SessionError
            A block is not pcm-s16 or its data is damaged.
        """
        if self.audio_topic is None:
            return
        for channel, message in self._messages(
            [self.audio_topic], start_ns=start_ns, stop_ns=stop_ns
        ):
            yield self._audio_block(channel, message)

    def summary(self) -> SessionSummary:
        """Count frames, gaps and audio in one pass, decoding only the first frame.

        Frame times and sequences come from the MCAP message records; only the small audio
        messages are decoded, for their sample counts.
        """
        topics = [self.image_topic] + ([self.audio_topic] if self.audio_topic else [])
        frames, first_ns, last_ns, previous = 0, None, None, None
        gaps: list[tuple[int, int]] = []
        first_frame: tuple[Channel, Message] | None = None
        audio_samples, audio_rate, audio_channels, audio_first_ns = 0, 0, 0, None
        for channel, message in self._messages(topics):
            if channel.topic == self.image_topic:
                if first_frame is None:
                    first_frame, first_ns = (channel, message), message.log_time
                if previous is not None and message.sequence > previous + 1:
                    gaps.append((previous, message.sequence - previous - 1))
                previous, last_ns = message.sequence, message.log_time
                frames += 1
            else:
                block = self._audio_block(channel, message)
                if audio_first_ns is None:
                    audio_first_ns = block.time_ns
                    audio_rate, audio_channels = block.sample_rate_hz, block.samples.shape[1]
                audio_samples += len(block.samples)
        width = height = None
        encoding = ""
        if first_frame is not None:
            where = f"frame 0 in {self.path}"
            decoded = self._decode(*first_frame, where)
            encoding = decoded.encoding if self.image_schema == RAW_IMAGE else decoded.format
            height, width = _to_gray(decoded, self.image_schema, where).shape
        elif self.meta is not None:
            width, height = self.meta.width, self.meta.height
        span_s = (last_ns - first_ns) / 1e9 if first_ns is not None and last_ns is not None else 0.0
        return SessionSummary(
            path=str(self.path),
            frames=frames,
            first_time_ns=first_ns,
            last_time_ns=last_ns,
            duration_s=span_s,
            measured_fps=(frames - 1) / span_s if span_s > 0 else 0.0,
            nominal_fps=self.meta.fps if self.meta is not None else None,
            width=width,
            height=height,
            encoding=encoding,
            image_topic=self.image_topic,
            sequence_gaps=tuple(gaps),
            dropped_frames=sum(n for _, n in gaps),
            audio_topic=self.audio_topic,
            audio_samples=audio_samples,
            audio_sample_rate_hz=audio_rate,
            audio_channels=audio_channels,
            audio_duration_s=audio_samples / audio_rate if audio_rate else 0.0,
            av_offset_ms=(audio_first_ns - first_ns) / 1e6
            if audio_first_ns is not None and first_ns is not None
            else None,
            truncated=self.truncated,
            metadata={name: dict(values) for name, values in self.metadata.items()},
        )

    def close(self) -> None:
        """Close the file; iterators already started from a truncated file keep their own."""
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _messages(
        self, topics: list[str], *, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[tuple[Channel, Message]]:
        """Yield the raw messages of ``topics``: in log-time order through the index, else in
        file order (the same for any recorder that writes in capture order)."""
        if self._indexed is not None and self._in_order:
            try:
                yield from self._chunk_messages(topics, start_ns, stop_ns)
            except _DAMAGED as e:
                raise self._damaged(e) from None
            return
        if self._indexed is not None:
            # log_time_order=False would read every chunk before yielding anything (mcap 1.6
            # queues all chunk indexes ahead of their messages); time order streams.
            try:
                for _, channel, message in self._indexed.iter_messages(
                    topics, log_time_order=True, starting_at=start_ns, ending_before=stop_ns
                ):
                    yield channel, message
            except _DAMAGED as e:
                raise self._damaged(e) from None
            return
        # Streaming: a handle of our own, so that several iterators can run side by side.
        with open(self.path, "rb") as f:
            stream = NonSeekingReader(f).iter_messages(
                topics, log_time_order=False, starting_at=start_ns, ending_before=stop_ns
            )
            try:
                for _, channel, message in stream:
                    yield channel, message
            except (McapError, struct.error):
                return  # the cut: every complete chunk has been yielded (warned at open)

    def _damaged(self, error: Exception) -> SessionError:
        return SessionError(
            f"{self.path} is damaged: a chunk cannot be read ({type(error).__name__}: {error}); "
            "copy the file again from where it was recorded"
        )

    def _chunk_messages(
        self, topics: list[str], start_ns: int | None, stop_ns: int | None
    ) -> Iterator[tuple[Channel, Message]]:
        """`_messages` through the index when its chunks follow one another in time (what
        every recorder that writes in capture order makes): each chunk read, decompressed and
        its message records parsed here, in log-time order — what mcap's reader yields, at a
        third of its cost per frame (it merges the chunks in a heap and parses record by
        record through a stream)."""
        wanted = {i: c for i, c in self._channels.items() if c.topic in topics}
        zstd = None
        for chunk in self._chunk_index:
            if not wanted.keys() & chunk.message_index_offsets.keys():
                continue
            if stop_ns is not None and chunk.message_start_time >= stop_ns:
                break
            if start_ns is not None and chunk.message_end_time < start_ns:
                continue
            self._file.seek(chunk.chunk_start_offset)
            record = self._file.read(chunk.chunk_length)
            if len(record) < chunk.chunk_length or record[0] != _CHUNK_OPCODE:
                raise McapError(f"no chunk record at offset {chunk.chunk_start_offset}")
            size = struct.unpack_from("<Q", record, 25)[0]
            name_length = struct.unpack_from("<I", record, 37)[0]
            compression = record[41 : 41 + name_length].decode()
            at = 41 + name_length
            (length,) = struct.unpack_from("<Q", record, at)
            body = record[at + 8 : at + 8 + length]
            if compression == "zstd":
                zstd = zstd or _zstd_decompressor()
                data = zstd.decompress(body, max_output_size=size)
            elif compression == "lz4":
                data = _lz4_decompress(body)
            elif compression == "":
                data = body
            else:
                raise McapError(f"unknown chunk compression {compression!r}")
            found = []
            view = memoryview(data)  # payloads are views: a frame's pixels are not copied
            i, end = 0, len(data)
            while i + 9 <= end:
                opcode = data[i]
                (length,) = struct.unpack_from("<Q", data, i + 1)
                if opcode == _MESSAGE_OPCODE:
                    channel_id, sequence, log_time, publish_time = struct.unpack_from(
                        "<HIQQ", data, i + 9
                    )
                    channel = wanted.get(channel_id)
                    if (
                        channel is not None
                        and (start_ns is None or log_time >= start_ns)
                        and (stop_ns is None or log_time < stop_ns)
                    ):
                        payload = view[i + 31 : i + 9 + length]
                        message = Message(
                            channel_id=channel_id,
                            sequence=sequence,
                            log_time=log_time,
                            publish_time=publish_time,
                            # A view, not bytes: `_decode`'s readers all take the buffer.
                            data=cast(bytes, payload),
                        )
                        found.append((log_time, channel, message))
                i += 9 + length
            if i != end:
                raise McapError(f"the chunk at offset {chunk.chunk_start_offset} is cut short")
            if any(a[0] > b[0] for a, b in itertools.pairwise(found)):
                found.sort(key=lambda m: m[0])  # stable: ties keep the file's order
            for _, channel, message in found:
                yield channel, message

    def _choose(self, channels: list[Channel], topic: str | None, kind: _Kind) -> Channel | None:
        """Pick the channel to read: the chosen topic, the only candidate, or the default."""
        if topic is not None:
            chosen = next((c for c in channels if c.topic == topic), None)
            if chosen is None:
                raise SessionError(
                    f"no topic {topic} in {self.path} (channels: {_topics(channels)}); "
                    f"pass one of them to {kind.option}"
                )
            if self._schema_name(chosen) not in kind.schemas:
                raise SessionError(
                    f"{topic} in {self.path} carries {self._schema_name(chosen) or 'schemaless'} "
                    f"messages, not {' or '.join(kind.schemas)}; pass {kind.option} an "
                    f"{kind.name} topic"
                )
            return chosen
        candidates = [c for c in channels if self._schema_name(c) in kind.schemas]
        if len(candidates) <= 1:
            return candidates[0] if candidates else None
        preferred = [c for c in candidates if c.topic == kind.default_topic]
        if not preferred:
            raise SessionError(
                f"several {kind.name} channels in {self.path} ({_topics(candidates)}); "
                f"pass {kind.option} to choose one"
            )
        return preferred[0]

    def _schema_name(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def _decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        decoder = self._decoders.get(channel.id)
        if decoder is not None:
            return decoder
        if channel.message_encoding == "json":
            decoder = _decode_json
        elif channel.message_encoding == "protobuf" and self._schema_name(channel) == RAW_IMAGE:
            decoder = _decode_raw_image
        else:
            try:
                decoder = self._protobuf.decoder_for(
                    channel.message_encoding, self._schemas.get(channel.schema_id)
                )
            except (McapError, DecodeError) as error:
                raise SessionError(
                    f"{channel.topic} in {self.path} has a broken protobuf schema ({error})"
                ) from None
            if decoder is None:
                raise SessionError(
                    f"{channel.topic} in {self.path} is encoded as {channel.message_encoding!r}; "
                    "supported: protobuf, json"
                )
        self._decoders[channel.id] = decoder
        return decoder

    def _decode(self, channel: Channel, message: Message, where: str) -> Any:
        try:
            return self._decoder(channel)(message.data)
        except (DecodeError, ValueError) as error:  # json and base64 errors are ValueErrors
            raise SessionError(
                f"{where} cannot be decoded ({error}); the file is damaged"
            ) from None

    def _audio_block(self, channel: Channel, message: Message) -> AudioBlock:
        where = f"audio block at {message.log_time} ns in {self.path}"
        decoded = self._decode(channel, message, where)
        if decoded.format != "pcm-s16":
            raise SessionError(f"{where} has format {decoded.format!r}; only pcm-s16 is supported")
        channels, data = decoded.number_of_channels, decoded.data
        if channels < 1 or len(data) % (2 * channels):
            raise SessionError(
                f"{where} has {len(data)} bytes for {channels} channels of pcm-s16; "
                "the file is damaged"
            )
        samples = np.frombuffer(data, "<i2").reshape(-1, channels).astype(np.int16)
        return AudioBlock(message.log_time, samples, decoded.sample_rate)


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


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair` wrote.

    Attributes
    ----------
    path : Path
        The repaired, indexed file.
    source : Path
        The file it was read from (never modified).
    messages : dict[str, int]
        Messages copied, per topic.
    metadata : int
        Metadata records copied (the ``facecap.repair`` record added is not counted).
    source_truncated : bool
        The source ended before its footer (a recorder killed mid-take).
    bytes_dropped : int
        Bytes of the source after its last complete record: the unfinished chunk, lost.
    """

    path: Path
    source: Path
    messages: dict[str, int]
    metadata: int
    source_truncated: bool
    bytes_dropped: int


def repair(
    source: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    chunk_size_bytes: int = 1 << 20,
    compression: Compression = Compression.ZSTD,
) -> RepairResult:
    """Rewrite every intact record of an MCAP file into a new, complete, indexed file.

    For a session cut short (a recorder killed, a disk that filled): schemas, channels,
    metadata, attachments and every message of every complete chunk are copied in file order;
    the unfinished chunk at the cut is lost. A ``facecap.repair`` metadata record says what was
    done. A complete file is simply rewritten (re-indexed).

    Parameters
    ----------
    source : str or os.PathLike
        The file to repair; only read.
    output : str or os.PathLike
        The file to write; must differ from ``source``.
    overwrite : bool
        Replace an existing ``output``.
    chunk_size_bytes, compression
        Chunking of the new file, as for :class:`SessionWriter`.

    Raises
    ------
    SessionError
        ``source`` is missing, not MCAP or cut inside its header; ``output`` is ``source``,
        exists (without ``overwrite``) or cannot be created.
    StorageError
        Writing ``output`` failed (disk full, I/O error); the partial output is removed.
    """
    src, dst = Path(source), Path(output)
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        raise SessionError(
            f"repair writes a new file: pass an output other than {src} (-o take.repaired.mcap)"
        )
    f = _open_mcap(src)
    with f:
        records = StreamReader(f, skip_magic=True).records
        try:
            header = next(records)
        except (McapError, struct.error, StopIteration):
            header = None
        if not isinstance(header, Header):
            raise SessionError(f"{src} is truncated inside its header: nothing can be read from it")
        out = _create(dst, overwrite)
        try:
            result = _copy_records(src, dst, f, header, records, out, chunk_size_bytes, compression)
        except OSError as error:
            _close_quietly(out)
            dst.unlink(missing_ok=True)
            raise StorageError(
                f"cannot write {dst} ({error.strerror or error}); free space or choose another "
                "folder",
                error.errno,
            ) from None
        except BaseException:
            _close_quietly(out)
            dst.unlink(missing_ok=True)
            raise
    return result


def _copy_records(
    src: Path,
    dst: Path,
    f: IO[bytes],
    header: Header,
    records: Iterator[Any],
    out: IO[bytes],
    chunk_size_bytes: int,
    compression: Compression,
) -> RepairResult:
    """The body of :func:`repair`: copy ``records`` (after the header) into ``out``."""
    writer = Writer(out, chunk_size=chunk_size_bytes, compression=CompressionType[compression.name])
    writer.start(profile=header.profile, library=f"facecap/{__version__} repair; {header.library}")
    schema_ids: dict[int, int] = {}
    channels: dict[int, tuple[int, str]] = {}  # source channel id -> (new id, topic)
    counts: dict[str, int] = {}
    metadata = 0
    good_end = f.tell()
    truncated = True
    try:
        for record in records:
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel) and record.id not in channels:
                new_id = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids.get(record.schema_id, 0),
                    dict(record.metadata),
                )
                channels[record.id] = (new_id, record.topic)
            elif isinstance(record, Message):
                if record.channel_id not in channels:
                    continue  # a message whose channel record was lost: nothing can read it
                new_id, topic = channels[record.channel_id]
                writer.add_message(
                    new_id, record.log_time, record.data, record.publish_time, record.sequence
                )
                counts[topic] = counts.get(topic, 0) + 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                metadata += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(
                    record.create_time,
                    record.log_time,
                    record.name,
                    record.media_type,
                    record.data,
                )
            elif isinstance(record, DataEnd | Footer):
                truncated = False  # the summary after it repeats what was copied
                break
            good_end = f.tell()
    except (McapError, struct.error):
        pass  # the cut: every complete record before it is copied
    size = f.seek(0, io.SEEK_END)
    dropped = 0 if not truncated else size - good_end
    writer.add_metadata(
        "facecap.repair",
        {
            "source": src.name,
            "created": _utc_now(),
            "messages": str(sum(counts.values())),
            "source_truncated": str(truncated).lower(),
            "bytes_dropped": str(dropped),
            "software_version": __version__,
        },
    )
    writer.finish()
    out.close()
    return RepairResult(dst, src, counts, metadata, truncated, dropped)


def _open_mcap(path: Path) -> io.BufferedReader:
    """Open ``path`` and check it starts like an MCAP file."""
    try:
        if path.is_dir():
            raise SessionError(f"{path} is a folder, not a session file; pass the .mcap file")
        f = open(path, "rb")
    except FileNotFoundError:
        raise SessionError(f"{path} does not exist; check the name and folder") from None
    except OSError as error:
        raise SessionError(f"cannot open {path} ({error.strerror})") from None
    head = f.read(MAGIC_SIZE)
    if head != MCAP0_MAGIC:
        f.close()
        if MCAP0_MAGIC.startswith(head):
            raise SessionError(
                f"{path} is truncated inside its header: nothing can be read from it"
            )
        raise SessionError(
            f"{path} is not an MCAP file (it starts with {head!r}); pass a session recorded by "
            "facecap record"
        )
    return f


def _indexed_reader(f: io.BufferedReader) -> SeekingReader | None:
    """A reader over the summary section of a finished file; None if it has none or ends short."""
    size = f.seek(0, io.SEEK_END)
    if size < 2 * MAGIC_SIZE + FOOTER_SIZE:
        return None
    f.seek(-MAGIC_SIZE, io.SEEK_END)
    if f.read(MAGIC_SIZE) != MCAP0_MAGIC:  # a cut file ends in the middle of a record
        return None
    f.seek(0)
    reader = SeekingReader(f)
    try:
        return reader if reader.get_summary() is not None else None
    except (McapError, struct.error):
        return None


def _scan(
    f: io.BufferedReader,
) -> tuple[dict[int, Schema], dict[int, Channel], list[Metadata], bool]:
    """Read schemas, channels and metadata from the records themselves, start to end.

    Returns them and whether the file is truncated (ends before its footer). Used for files
    without a summary; every chunk is decompressed, since a channel may be declared in any.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    f.seek(0)
    try:
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                metadata.append(record)
            elif isinstance(record, Footer):
                return schemas, channels, metadata, False
    except (McapError, struct.error):
        pass  # the cut
    return schemas, channels, metadata, True


def _topics(channels: Sequence[Channel]) -> str:
    return ", ".join(sorted({c.topic for c in channels})) or "none"


# JSON-encoded Foxglove messages omit fields at their default (proto3 JSON mapping).
_JSON_DEFAULTS: dict[str, Any] = {
    "width": 0,
    "height": 0,
    "step": 0,
    "encoding": "",
    "format": "",
    "sample_rate": 0,
    "number_of_channels": 0,
}


#: The foxglove.RawImage fields `_to_gray` reads, by protobuf field number.
_RAW_IMAGE_FIELDS = {2: "width", 3: "height", 4: "encoding", 5: "step", 6: "data"}


def _varint(data: bytes, i: int) -> tuple[int, int]:
    """The protobuf varint at data[i:], and the offset after it."""
    value = shift = 0
    while True:
        if i >= len(data):
            raise ValueError("a varint runs past the end of the message")
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ValueError("a varint is longer than 10 bytes")


def _decode_raw_image(data: bytes) -> SimpleNamespace:
    """A protobuf foxglove.RawImage read straight off its wire format: the fields `_to_gray`
    needs, the pixels a view of the message's bytes. The generated parser copies the pixels
    and took a tenth of a tracked frame's time; this takes a hundredth. Integer fields are
    taken as fixed32 (the schema's) or varint, unknown fields skipped; damage is a ValueError."""
    view = memoryview(data)
    fields: dict[str, Any] = {"width": 0, "height": 0, "step": 0, "encoding": "", "data": b""}
    i, end = 0, len(data)
    while i < end:
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        value: Any
        if wire == 0:
            value, i = _varint(data, i)
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value = int.from_bytes(data[i : i + size], "little")
            i += size
        elif wire == 2:
            size, i = _varint(data, i)
            value = view[i : i + size]
            i += size
        else:
            raise ValueError(f"protobuf wire type {wire} of field {number}")
        if i > end:
            raise ValueError(f"field {number} runs past the end of the message")
        name = _RAW_IMAGE_FIELDS.get(number)
        if name is None:
            continue
        if (wire == 2) != (name in ("encoding", "data")):
            raise ValueError(f"RawImage field {name} has protobuf wire type {wire}")
        fields[name] = bytes(value).decode() if name == "encoding" else value
    return SimpleNamespace(**fields)


def _decode_json(data: bytes) -> SimpleNamespace:
    """Decode a JSON Foxglove message; ``data`` (base64 in JSON) becomes bytes."""
    message = json.loads(bytes(data))
    if not isinstance(message, dict):
        raise ValueError("not a JSON object")
    fields = _JSON_DEFAULTS | message
    fields["data"] = base64.b64decode(fields.get("data", ""))
    return SimpleNamespace(**fields)


def _to_gray(message: Any, schema: str, where: str) -> np.ndarray:
    """Turn a decoded RawImage or CompressedImage into a (height, width) gray array."""
    if schema == COMPRESSED_IMAGE:
        fmt = message.format.lower()
        if fmt not in _COMPRESSED_FORMATS:
            raise SessionError(
                f"{where} has encoding {message.format!r}; supported: {_SUPPORTED_IMAGES}"
            )
        data = message.data
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
        if image is None:
            raise SessionError(f"{where}: its {fmt} data cannot be decoded; the file is damaged")
        if image.ndim == 3:
            alpha = image.shape[2] == 4
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if alpha else cv2.COLOR_BGR2GRAY)
        return np.asarray(image)
    spec = _RAW_ENCODINGS.get(message.encoding)
    if spec is None:
        raise SessionError(
            f"{where} has encoding {message.encoding!r}; supported: {_SUPPORTED_IMAGES}"
        )
    dtype, channels, code = spec
    width, height, data = message.width, message.height, message.data
    row = width * channels * dtype.itemsize
    step = message.step or row
    if width < 1 or height < 1 or step < row or len(data) < step * (height - 1) + row:
        raise SessionError(
            f"{where}: {len(data)} bytes do not hold a {width}x{height} {message.encoding} image "
            f"with step {step}; the file is damaged"
        )
    if code is None and step == row and (dtype.itemsize == 1 or dtype.isnative):
        # Unpadded gray rows in the machine's byte order: the message's bytes are the frame
        # (read-only; nothing is copied).
        return np.frombuffer(data, dtype, count=width * height).reshape(height, width)
    # Rows may be padded to `step` bytes: view them in place, then copy out the pixels.
    rows = np.ndarray((height, row), np.uint8, buffer=data, strides=(step, 1))
    pixels = rows.view(dtype).reshape(height, width, channels)
    if code is None:
        return pixels[:, :, 0].astype(dtype.newbyteorder("="))
    return np.asarray(cv2.cvtColor(np.ascontiguousarray(pixels), code))
