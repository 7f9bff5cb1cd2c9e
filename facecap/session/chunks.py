"""Opening MCAP files and reading their records, trusting nothing in them.

Every chunk is checked before use: its header fields against the record's length, its claimed
uncompressed size against :class:`ReadLimits` and against the zstd or lz4 frame header (before
anything is allocated), its decompressed size against its claim, and its CRC. A chunk that fails
raises :class:`ChunkDamage`, naming its byte offset and time span. :func:`scan_records` walks a
file record by record without trusting its index, and after a broken record finds the next
intact chunk (or the end) by searching for one, at the speed of ``bytes.find`` — a zero tail
left by a crash costs what reading it costs.
"""

import heapq
import io
import os
import struct
import zlib
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any, cast

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import FOOTER_SIZE, SeekingReader
from mcap.records import Channel, ChunkIndex, Message, Metadata, Schema
from mcap.stream_reader import MAGIC_SIZE
from mcap.writer import MCAP0_MAGIC

from facecap.errors import ParameterError, SessionError

__all__ = [
    "MAX_FRAME_PIXELS",
    "ChunkDamage",
    "ReadLimits",
]

#: The largest frame a reader accepts by default, in pixels (4096 x 4096): an 8-bit frame of
#: this size and its copies in processing stay well within 1 GB.
MAX_FRAME_PIXELS = 4096 * 4096
#: The environment variable that raises (or lowers) :data:`MAX_FRAME_PIXELS` for every command.
MAX_FRAME_PIXELS_VARIABLE = "FACECAP_MAX_FRAME_PIXELS"
#: Message times must fit an int64 of ns (year 2262), as every consumer stores them.
MAX_TIME_NS = (1 << 63) - 1

_HEADER_OPCODE, _FOOTER_OPCODE, _SCHEMA_OPCODE, _CHANNEL_OPCODE = 0x01, 0x02, 0x03, 0x04
_MESSAGE_OPCODE, _CHUNK_OPCODE, _METADATA_OPCODE, _DATA_END_OPCODE = 0x05, 0x06, 0x0C, 0x0F
#: Opcodes the MCAP spec defines (0x01..0x0F); anything else at a record start is damage.
_KNOWN_OPCODES = frozenset(range(0x01, 0x10))
#: What mcap's record parsers raise on damaged bytes.
_BAD_RECORD = (McapError, struct.error, UnicodeDecodeError, ValueError, EOFError, IndexError)
#: A chunk record's fixed part: start and end time, uncompressed size, CRC, name length.
_CHUNK_HEAD = struct.Struct("<QQQII")
_BLOCK = 1 << 22  # bytes read at a time while searching for the next chunk


@dataclass(frozen=True)
class ReadLimits:
    """How large a frame and a chunk a reader accepts, checked before anything is allocated.

    Parameters
    ----------
    max_frame_pixels : int
        Largest frame, width x height, > 0. The default is :data:`MAX_FRAME_PIXELS`, or the
        environment variable ``FACECAP_MAX_FRAME_PIXELS`` when set.

    Attributes
    ----------
    max_chunk_bytes : int
        Largest uncompressed chunk: 128 MiB, or room for two frames of four bytes a pixel if
        that is more (a chunk holds at least one frame).

    Raises
    ------
    ParameterError
        ``max_frame_pixels`` is not a positive integer.
    """

    max_frame_pixels: int = -1

    def __post_init__(self) -> None:
        value = self.max_frame_pixels
        if value == -1:
            value = _frame_pixels_from_environment()
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ParameterError(f"max_frame_pixels must be an integer > 0, got {value!r}")
        object.__setattr__(self, "max_frame_pixels", value)

    @property
    def max_chunk_bytes(self) -> int:
        return max(128 << 20, 8 * self.max_frame_pixels)

    def check_frame(self, width: int, height: int, where: str) -> None:
        """Refuse a frame larger than :attr:`max_frame_pixels`, naming ``where``.

        Raises
        ------
        SessionError
            ``width * height`` exceeds the limit.
        """
        if width * height > self.max_frame_pixels:
            raise SessionError(
                f"{where} is {width}x{height} pixels, more than the {self.max_frame_pixels} "
                f"allowed; if the camera really makes such frames, set "
                f"{MAX_FRAME_PIXELS_VARIABLE} to at least {width * height}"
            )


def _frame_pixels_from_environment() -> int:
    text = os.environ.get(MAX_FRAME_PIXELS_VARIABLE)
    if text is None:
        return MAX_FRAME_PIXELS
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise ParameterError(
            f"{MAX_FRAME_PIXELS_VARIABLE}={text!r} must be a whole number of pixels > 0 "
            f"(default {MAX_FRAME_PIXELS})"
        )
    return value


class ChunkDamage(SessionError):
    """A chunk (or, in a file read without its index, a stretch of records) cannot be trusted.

    Attributes
    ----------
    offset : int
        Byte offset of the chunk record (or of the first unreadable byte).
    start_ns, end_ns : int or None
        The message times the chunk claims to span, when known (from the index).
    reason : str
        What failed, e.g. ``"fails its CRC"``.
    """

    def __init__(
        self,
        offset: int,
        reason: str,
        start_ns: int | None = None,
        end_ns: int | None = None,
        *,
        what: str = "chunk",
    ) -> None:
        super().__init__(f"the {what} at byte {offset} {reason}")
        self.offset, self.reason, self.start_ns, self.end_ns = offset, reason, start_ns, end_ns


@dataclass(frozen=True)
class RawRecord:
    """One top-level record of a file: its opcode, byte offset and body (after the length)."""

    opcode: int
    offset: int
    body: bytes


def decompress_chunk(body: bytes, offset: int, limits: ReadLimits) -> bytes:
    """Check and decompress the body of a chunk record (the bytes after opcode and length).

    Returns
    -------
    bytes
        The chunk's records, exactly its claimed uncompressed size, CRC checked (when the
        writer stored one; 0 means none).

    Raises
    ------
    ChunkDamage
        A field does not fit the record, the size is over the limit or not what the
        compressed frame says, decompression fails, or the CRC differs.
    """
    if len(body) < _CHUNK_HEAD.size:
        raise ChunkDamage(offset, "is cut short")
    start, end, size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
    at = _CHUNK_HEAD.size + name_length
    if at + 8 > len(body):
        raise ChunkDamage(offset, "has a compression name longer than the chunk", start, end)
    try:
        compression = bytes(body[_CHUNK_HEAD.size : at]).decode()
    except UnicodeDecodeError:
        compression = "?"
    (length,) = struct.unpack_from("<Q", body, at)
    if at + 8 + length != len(body):
        raise ChunkDamage(offset, "has a records length that does not fit the chunk", start, end)
    if size > limits.max_chunk_bytes:
        raise ChunkDamage(
            offset,
            f"claims {size} bytes uncompressed, more than the {limits.max_chunk_bytes} allowed "
            f"(frames up to {limits.max_frame_pixels} pixels; {MAX_FRAME_PIXELS_VARIABLE} "
            "raises it)",
            start,
            end,
        )
    compressed = memoryview(body)[at + 8 :]
    if compression == "zstd":
        data = _zstd(compressed, size, offset, start, end)
    elif compression == "lz4":
        data = _lz4(compressed, size, offset, start, end)
    elif compression == "":
        data = bytes(compressed)
    else:
        raise ChunkDamage(offset, f"has unknown compression {compression!r}", start, end)
    if len(data) != size:
        raise ChunkDamage(offset, f"holds {len(data)} bytes, not the {size} it claims", start, end)
    if crc != 0 and not _crc_ok(data, crc):
        raise ChunkDamage(offset, "fails its CRC (its bytes changed since writing)", start, end)
    return data


def _crc_ok(data: bytes, crc: int) -> bool:
    """Whether ``data`` has CRC-32 ``crc`` (one function: benchmarks/bench_integrity.py times
    reading with and without it)."""
    return zlib.crc32(data) == crc


def _zstd(data: memoryview, size: int, offset: int, start: int, end: int) -> bytes:
    import zstandard

    try:
        claimed = zstandard.frame_content_size(data)
        if claimed > size:
            raise ChunkDamage(
                offset, f"has a zstd frame claiming {claimed} bytes, not {size}", start, end
            )
        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    except zstandard.ZstdError as error:
        raise ChunkDamage(offset, f"cannot be decompressed (zstd: {error})", start, end) from None


def _lz4(data: memoryview, size: int, offset: int, start: int, end: int) -> bytes:
    import lz4.frame

    try:
        claimed = lz4.frame.get_frame_info(data)["content_size"]
        if claimed > size:
            raise ChunkDamage(
                offset, f"has an lz4 frame claiming {claimed} bytes, not {size}", start, end
            )
        # A bounded output: lz4 would otherwise allocate what a damaged header claims.
        decompressor = lz4.frame.LZ4FrameDecompressor()
        out = decompressor.decompress(data, max_length=size)
        if not decompressor.eof and len(out) >= size:
            raise ChunkDamage(offset, f"decompresses to more than its {size} bytes", start, end)
        return bytes(out)
    except RuntimeError as error:  # lz4's error for a damaged frame
        raise ChunkDamage(offset, f"cannot be decompressed (lz4: {error})", start, end) from None


def iter_inner(data: bytes, offset: int) -> Iterator[tuple[int, int, int]]:
    """Yield ``(opcode, start, end)`` of each record in a decompressed chunk: the body is
    ``data[start:end]``.

    Raises
    ------
    ChunkDamage
        A record runs past the chunk's end (named by the chunk's ``offset``).
    """
    i, n = 0, len(data)
    while i < n:
        if i + 9 > n:
            raise ChunkDamage(offset, "ends inside a record")
        opcode = data[i]
        (length,) = struct.unpack_from("<Q", data, i + 1)
        if length > n - i - 9:
            raise ChunkDamage(offset, "holds a record longer than the chunk")
        yield opcode, i + 9, i + 9 + length
        i += 9 + length


def chunk_messages(
    data: bytes,
    offset: int,
    wanted: Mapping[int, Channel],
    start_ns: int | None,
    stop_ns: int | None,
) -> list[tuple[int, Channel, Message]]:
    """The messages of ``wanted`` channels in a decompressed chunk, sorted by log time (stable).

    Payloads are views into ``data``: a frame's pixels are not copied.

    Raises
    ------
    ChunkDamage
        The records do not fit, or a message is too short or has a time past 2**63 ns.
    """
    view = memoryview(data)
    found = []
    for opcode, start, end in iter_inner(data, offset):
        if opcode != _MESSAGE_OPCODE:
            continue
        if end - start < 22:
            raise ChunkDamage(offset, "holds a message record too short for its header")
        channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", data, start)
        channel = wanted.get(channel_id)
        if channel is None:
            continue
        if log_time > MAX_TIME_NS:
            raise ChunkDamage(
                offset, f"holds a message at {log_time} ns, past the 2**63 ns a time can be"
            )
        if (start_ns is None or log_time >= start_ns) and (stop_ns is None or log_time < stop_ns):
            message = Message(
                channel_id=channel_id,
                sequence=sequence,
                log_time=log_time,
                publish_time=publish_time,
                data=view[start + 22 : end],  # type: ignore[arg-type]  # decoders take buffers
            )
            found.append((log_time, channel, message))
    found.sort(key=lambda m: m[0])
    return found


def indexed_messages(
    f: io.BufferedReader,
    chunk_indexes: list[ChunkIndex],
    wanted: Mapping[int, Channel],
    limits: ReadLimits,
    start_ns: int | None = None,
    stop_ns: int | None = None,
    on_damage: Callable[[ChunkDamage], None] | None = None,
) -> Iterator[tuple[Channel, Message]]:
    """Yield the messages of ``wanted`` channels in log-time order, chunk by chunk through the
    index: each chunk read, checked (:func:`decompress_chunk`) and parsed here.

    Chunks whose times overlap are merged: a chunk is parsed only when its start time is
    reached, so at most the overlapping chunks (and the ``READ_AHEAD_CHUNKS`` read ahead) are in
    memory at once.

    Parameters
    ----------
    on_damage : callable, optional
        Called with each damaged chunk, whose messages are then skipped; by default the
        :class:`ChunkDamage` is raised.
    """
    chunks = sorted(
        (c for c in chunk_indexes if wanted.keys() & c.message_index_offsets.keys()),
        key=lambda c: (c.message_start_time, c.chunk_start_offset),
    )
    # Sorted by start time: the chunks from the first that starts at or after `stop_ns` are
    # all past it.
    todo = [
        c
        for c in chunks
        if (stop_ns is None or c.message_start_time < stop_ns)
        and (start_ns is None or c.message_end_time >= start_ns)
    ]
    heap: list[tuple[int, int, Channel, Message]] = []
    order = 0
    for chunk, read in _read_ahead(f, todo, limits):
        while heap and heap[0][0] < chunk.message_start_time:
            _, _, channel, message = heapq.heappop(heap)
            yield channel, message
        try:
            data = read.result()
            found = chunk_messages(data, chunk.chunk_start_offset, wanted, start_ns, stop_ns)
        except ChunkDamage as damage:
            damage.start_ns = chunk.message_start_time
            damage.end_ns = chunk.message_end_time
            if on_damage is None:
                raise
            on_damage(damage)
            continue
        for log_time, channel, message in found:
            heapq.heappush(heap, (log_time, order, channel, message))
            order += 1
    while heap:
        _, _, channel, message = heapq.heappop(heap)
        yield channel, message


#: Chunks read, decompressed and checked ahead of the one being parsed (`_read_ahead`).
READ_AHEAD_CHUNKS = 2


def _read_ahead(
    f: io.BufferedReader, chunks: list[ChunkIndex], limits: ReadLimits
) -> Iterator[tuple[ChunkIndex, "Future[bytes]"]]:
    """Each of `chunks` with its checked, decompressed records (`_read_indexed_chunk`) to come:
    read by a thread of its own up to ``READ_AHEAD_CHUNKS`` ahead. Reading, zstd and the CRC
    hold no GIL, so they overlap with whatever the caller does with the chunk before (parsing
    messages stays with the caller: in the thread it would only contend for the GIL). `f` is
    the thread's alone while this runs; a damaged chunk's ChunkDamage is raised by `result()`.
    """
    if not chunks:
        return
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="facecap-read")
    try:
        ahead: deque[tuple[ChunkIndex, Future[bytes]]] = deque()
        upcoming = iter(chunks)
        while True:
            for chunk in islice(upcoming, READ_AHEAD_CHUNKS + 1 - len(ahead)):
                ahead.append((chunk, pool.submit(_read_indexed_chunk, f, chunk, limits)))
            if not ahead:
                return
            yield ahead.popleft()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _read_indexed_chunk(f: io.BufferedReader, chunk: ChunkIndex, limits: ReadLimits) -> bytes:
    offset = chunk.chunk_start_offset
    f.seek(offset)
    record = f.read(min(chunk.chunk_length, limits.max_chunk_bytes + (1 << 20)))
    if len(record) < 9 or record[0] != _CHUNK_OPCODE:
        raise ChunkDamage(offset, "is not where the index says (no chunk record there)")
    (length,) = struct.unpack_from("<Q", record, 1)
    if 9 + length != chunk.chunk_length or len(record) != chunk.chunk_length:
        raise ChunkDamage(offset, "has a length other than the index says")
    return decompress_chunk(memoryview(record)[9:], offset, limits)  # type: ignore[arg-type]


def parse_record(record: RawRecord) -> Schema | Channel | Metadata | Message | None:
    """Parse a Schema, Channel, Metadata or Message record's body; None for other opcodes.

    Raises
    ------
    ChunkDamage
        The body does not parse (a length or a string is damaged).
    """
    kinds: dict[int, Any] = {
        _SCHEMA_OPCODE: Schema,
        _CHANNEL_OPCODE: Channel,
        _METADATA_OPCODE: Metadata,
        _MESSAGE_OPCODE: Message,
    }
    kind = kinds.get(record.opcode)
    if kind is None:
        return None
    stream = ReadDataStream(io.BytesIO(record.body))
    what = f"{kind.__name__.lower()} record"
    try:
        parsed = kind.read(stream) if kind is not Message else kind.read(stream, len(record.body))
    except _BAD_RECORD as error:
        raise ChunkDamage(
            record.offset, f"does not parse ({error or type(error).__name__})", what=what
        ) from None
    if stream.count != len(record.body) and kind is not Message:
        raise ChunkDamage(record.offset, "has a damaged length", what=what)
    if isinstance(parsed, Message) and parsed.log_time > MAX_TIME_NS:
        raise ChunkDamage(
            record.offset,
            f"holds a message at {parsed.log_time} ns, past the 2**63 ns a time can be",
        )
    return parsed


def scan_records(
    f: io.BufferedReader, limits: ReadLimits, on_skip: Callable[[int, int | None], None]
) -> Iterator[RawRecord]:
    """Yield the top-level records after the magic, in file order, up to and with the footer.

    Nothing is taken on trust: a record with an unknown opcode or a length past the end (or
    past the limits) starts a stretch that cannot be read; the next intact-looking chunk (or
    data end) is searched for, and ``on_skip(offset, resumed_at)`` says what was skipped —
    ``resumed_at`` is None when nothing readable follows (a file cut short, or a zero tail).
    """
    size = f.seek(0, io.SEEK_END)
    pos = MAGIC_SIZE
    limit = limits.max_chunk_bytes + (1 << 20)
    while pos < size:
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            on_skip(pos, None)
            return
        opcode, length = head[0], struct.unpack_from("<Q", head, 1)[0]
        if opcode not in _KNOWN_OPCODES or length > size - pos - 9 or length > limit:
            resumed = _find_record(f, pos + 1, size)
            on_skip(pos, resumed)
            if resumed is None:
                return
            pos = resumed
            continue
        body = f.read(length)
        yield RawRecord(opcode, pos, body)
        if opcode == _FOOTER_OPCODE:
            return
        pos += 9 + length


def _find_record(f: io.BufferedReader, start: int, size: int) -> int | None:
    """The offset of the first plausible chunk or data-end record at or after ``start``."""
    overlap = 64
    at = start
    while at < size:
        f.seek(at)
        block = f.read(_BLOCK + overlap)
        if not block:
            return None
        found = [q for q in (_find_chunk(block, at, size), _find_data_end(block)) if q is not None]
        if found:
            return at + min(found)
        at += _BLOCK
    return None


_DATA_END_HEAD = bytes([_DATA_END_OPCODE]) + struct.pack("<Q", 4)
_FOOTER_HEAD = bytes([_FOOTER_OPCODE]) + struct.pack("<Q", 20)


def _find_data_end(block: bytes) -> int | None:
    i = block.find(_DATA_END_HEAD)
    while i >= 0:
        if len(block) <= i + 13 or block[i + 13] in _KNOWN_OPCODES:  # the summary follows
            return i
        i = block.find(_DATA_END_HEAD, i + 1)
    return None


def _find_chunk(block: bytes, at: int, size: int) -> int | None:
    """The first offset in ``block`` (which starts at file offset ``at``) where a chunk record's
    fields agree with each other: its length fits the file and is exactly its header plus its
    records, and its compression is one MCAP names."""
    i = block.find(b"\x06")
    while 0 <= i <= len(block) - 9 - _CHUNK_HEAD.size - 8:
        (length,) = struct.unpack_from("<Q", block, i + 1)
        name_length = struct.unpack_from("<I", block, i + 9 + 24 + 4)[0]
        if name_length <= 4 and at + i + 9 + length <= size:
            name = block[i + 9 + _CHUNK_HEAD.size : i + 9 + _CHUNK_HEAD.size + name_length]
            tail = i + 9 + _CHUNK_HEAD.size + name_length
            if name in (b"zstd", b"lz4", b"") and tail + 8 <= len(block):
                (records,) = struct.unpack_from("<Q", block, tail)
                if length == _CHUNK_HEAD.size + name_length + 8 + records:
                    return i
        i = block.find(b"\x06", i + 1)
    return None


def open_mcap(path: Path) -> io.BufferedReader:
    """Open ``path`` and check it starts like an MCAP file.

    Raises
    ------
    SessionError
        Missing, a folder, unreadable, or not MCAP (or cut inside its magic).
    """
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


def indexed_reader(f: io.BufferedReader) -> tuple[SeekingReader | None, bool]:
    """A reader over the summary section of a finished file, and whether a summary was there
    but failed its CRC (then the reader is None: the index cannot be trusted).

    The reader is None too for a file without a summary or one that ends short.
    """
    size = f.seek(0, io.SEEK_END)
    if size < 2 * MAGIC_SIZE + FOOTER_SIZE:
        return None, False
    f.seek(-(MAGIC_SIZE + FOOTER_SIZE), io.SEEK_END)
    tail = f.read(FOOTER_SIZE + MAGIC_SIZE)
    if tail[-MAGIC_SIZE:] != MCAP0_MAGIC or tail[:9] != _FOOTER_HEAD:
        return None, False  # a cut file ends in the middle of a record
    summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, 9)
    if summary_start == 0:
        return None, False
    crc_end = size - MAGIC_SIZE - 4
    if not MAGIC_SIZE <= summary_start < crc_end:
        return None, True
    if summary_crc != 0:
        f.seek(summary_start)
        crc, left = 0, crc_end - summary_start
        while left > 0:
            block = f.read(min(left, _BLOCK))
            crc, left = zlib.crc32(block, crc), left - len(block)
        if crc != summary_crc:
            return None, True
    f.seek(0)
    reader = SeekingReader(f)
    try:
        return (reader, False) if reader.get_summary() is not None else (None, False)
    except _BAD_RECORD:
        return None, True


@dataclass
class Scan:
    """What :func:`scan_file` found: the declarations and metadata of a file read without its
    index, whether it ended before its footer, and the damage met on the way."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    metadata: list[Metadata]
    truncated: bool
    damage: list[ChunkDamage]


def scan_file(f: io.BufferedReader, limits: ReadLimits) -> Scan:
    """Read schemas, channels and metadata from the records themselves, start to end.

    Every chunk is decompressed (checked), since a channel may be declared in any; a damaged
    chunk or record is listed in :attr:`Scan.damage` and skipped — except the last stretch of
    a file cut short (nothing readable after it), which is the expected loss at the cut.
    """
    scan = Scan({}, {}, [], True, [])
    size = f.seek(0, io.SEEK_END)

    def skipped(offset: int, resumed: int | None) -> None:
        if resumed is not None:
            scan.damage.append(ChunkDamage(offset, f"begins {resumed - offset} unreadable bytes"))

    for record in scan_records(f, limits, skipped):
        try:
            if record.opcode == _CHUNK_OPCODE:
                data = decompress_chunk(record.body, record.offset, limits)
                for opcode, start, end in iter_inner(data, record.offset):
                    if opcode in (_SCHEMA_OPCODE, _CHANNEL_OPCODE):
                        _declare(
                            scan, parse_record(RawRecord(opcode, record.offset, data[start:end]))
                        )
            elif record.opcode in (_DATA_END_OPCODE, _FOOTER_OPCODE):
                # The summary after the data end is the index, not trusted here; the file is
                # whole if it ends in a footer and the magic.
                f.seek(max(0, size - FOOTER_SIZE - MAGIC_SIZE))
                tail = f.read()
                scan.truncated = not (tail.endswith(MCAP0_MAGIC) and tail.startswith(_FOOTER_HEAD))
                break
            else:
                parsed = parse_record(record)
                _declare(scan, parsed)
                if isinstance(parsed, Metadata):
                    scan.metadata.append(parsed)
        except ChunkDamage as damage:
            if not (record.offset + 9 + len(record.body) >= size or _is_cut(f, record, size)):
                scan.damage.append(damage)
    return scan


def _declare(scan: Scan, record: Any) -> None:
    if isinstance(record, Schema):
        scan.schemas.setdefault(record.id, record)
    elif isinstance(record, Channel):
        scan.channels.setdefault(record.id, record)


def _is_cut(f: io.BufferedReader, record: RawRecord, size: int) -> bool:
    """Whether nothing readable follows ``record``: it was being written at the cut."""
    return is_cut(f, record.offset + 9 + len(record.body), size)


def is_cut(f: io.BufferedReader, end: int, size: int) -> bool:
    """Whether no chunk or data end follows byte ``end`` of a file of ``size`` bytes."""
    return _find_record(f, end, size) is None


def stream_messages(
    f: io.BufferedReader,
    wanted: Mapping[int, Channel],
    limits: ReadLimits,
    start_ns: int | None = None,
    stop_ns: int | None = None,
    on_damage: Callable[[ChunkDamage], None] | None = None,
) -> Iterator[tuple[Channel, Message]]:
    """Yield the messages of ``wanted`` channels in file order, reading every record (a file
    without an index, or whose index is damaged). A damaged stretch followed by intact records
    is damage (raised, or passed to ``on_damage`` and skipped); one that nothing readable
    follows is the cut of a file that was never finished, and ends the messages."""
    size = f.seek(0, io.SEEK_END)

    def report(damage: ChunkDamage) -> None:
        if on_damage is None:
            raise damage
        on_damage(damage)

    def skipped(offset: int, resumed: int | None) -> None:
        if resumed is not None:
            report(ChunkDamage(offset, f"begins {resumed - offset} unreadable bytes"))

    for record in scan_records(f, limits, skipped):
        if record.opcode in (_DATA_END_OPCODE, _FOOTER_OPCODE):
            return
        if record.opcode == _CHUNK_OPCODE:
            try:
                data = decompress_chunk(record.body, record.offset, limits)
                found = chunk_messages(data, record.offset, wanted, start_ns, stop_ns)
            except ChunkDamage as damage:
                if _is_cut(f, record, size):
                    return
                report(damage)
                continue
            for _, channel, message in found:
                yield channel, message
        elif record.opcode == _MESSAGE_OPCODE:
            try:
                message = cast(Message, parse_record(record))
            except ChunkDamage as damage:
                report(damage)
                continue
            listed = wanted.get(message.channel_id)
            if (
                listed is not None
                and (start_ns is None or message.log_time >= start_ns)
                and (stop_ns is None or message.log_time < stop_ns)
            ):
                yield listed, message


def frames_in_chunk(f: io.BufferedReader, chunk: ChunkIndex, channel_id: int) -> int | None:
    """How many messages of ``channel_id`` a chunk holds, from its message index record (which
    follows the chunk, outside it); None if that record is missing or damaged."""
    offset = chunk.message_index_offsets.get(channel_id)
    if offset is None:
        return 0
    f.seek(offset)
    head = f.read(15)
    if len(head) < 15 or head[0] != 0x07:
        return None
    length, record_channel, records_length = struct.unpack_from("<QHI", head, 1)
    if record_channel != channel_id or records_length != length - 6 or records_length % 16:
        return None
    return records_length // 16
