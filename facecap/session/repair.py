"""``facecap repair``: rewrite every intact record of an MCAP file into a new, indexed file."""

import io
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import (
    Attachment,
    Channel,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE
from mcap.writer import CompressionType, Writer

from facecap import __version__
from facecap.errors import SessionError, StorageError
from facecap.session.chunks import (
    ChunkDamage,
    RawRecord,
    ReadLimits,
    decompress_chunk,
    frames_in_chunk,
    indexed_reader,
    is_cut,
    iter_inner,
    open_mcap,
    parse_record,
    scan_records,
)
from facecap.session.decode import check_frame_message
from facecap.session.meta import COMPRESSED_IMAGE, IMAGE_TOPIC, RAW_IMAGE, Compression, check_record
from facecap.session.writer import _close_quietly, _create, _utc_now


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
        Bytes of the source after its last readable record: the unfinished chunk at the cut
        and any zeros after it, lost.
    lost : tuple of str
        What else could not be copied, one line each: a damaged chunk (which frames it held,
        when the source's index says), an unreadable stretch, a damaged record. Empty for a
        file that was only cut short (or not at all).
    """

    path: Path
    source: Path
    messages: dict[str, int]
    metadata: int
    source_truncated: bool
    bytes_dropped: int
    lost: tuple[str, ...] = ()


def repair(
    source: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    chunk_size_bytes: int = 1 << 20,
    compression: Compression = Compression.ZSTD,
    limits: ReadLimits | None = None,
) -> RepairResult:
    """Rewrite every intact record of an MCAP file into a new, complete, indexed file.

    For a session cut short (a recorder killed, a disk that filled) or damaged (bytes changed
    in copying): schemas, channels, metadata, attachments and every message of every intact
    chunk are copied in file order. The file's index is not trusted: its records are read one
    by one, each chunk checked as :class:`~facecap.session.SessionReader` checks it; a damaged
    chunk or record is skipped and listed in :attr:`RepairResult.lost`, and after an unreadable
    stretch the next intact chunk is searched for. The unfinished chunk at a cut, and a zero
    tail after it, are lost. A ``facecap.repair`` metadata record says what was done.

    Parameters
    ----------
    source : str or os.PathLike
        The file to repair; only read.
    output : str or os.PathLike
        The file to write; must be another file than ``source`` (not a link to it).
    overwrite : bool
        Replace an existing ``output``.
    chunk_size_bytes, compression
        Chunking of the new file, as for :class:`SessionWriter`.
    limits : ReadLimits, optional
        Largest chunk accepted (see :class:`~facecap.session.chunks.ReadLimits`).

    Raises
    ------
    SessionError
        ``source`` is missing, not MCAP or cut inside its header; ``output`` is ``source``,
        exists (without ``overwrite``) or cannot be created.
    StorageError
        Writing ``output`` failed (disk full, I/O error); the partial output is removed.
    """
    src, dst = Path(source), Path(output)
    if src.exists() and dst.exists() and os.path.samefile(src, dst):
        raise SessionError(
            f"repair writes a new file: pass an output other than {src} (-o take.repaired.mcap)"
        )
    f = open_mcap(src)
    with f:
        records = scan_records(f, limits or ReadLimits(), lambda offset, resumed: None)
        first = next(records, None)
        if first is None or first.opcode != 0x01:
            raise SessionError(f"{src} is truncated inside its header: nothing can be read from it")
        try:
            header = Header.read(ReadDataStream(io.BytesIO(first.body)))
        except (McapError, struct.error, UnicodeDecodeError, ValueError):
            header = Header(profile="", library="")
        out = _create(dst, overwrite)
        try:
            copier = _Copier(src, f, out, limits or ReadLimits(), chunk_size_bytes, compression)
            result = copier.run(dst, header)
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


class _Copier:
    """The body of :func:`repair`: every readable record of ``f`` into a new writer."""

    def __init__(
        self,
        src: Path,
        f: io.BufferedReader,
        out: IO[bytes],
        limits: ReadLimits,
        chunk_size_bytes: int,
        compression: Compression,
    ) -> None:
        self.src, self.f, self.out, self.limits = src, f, out, limits
        self.writer = Writer(
            out, chunk_size=chunk_size_bytes, compression=CompressionType[compression.name]
        )
        self.schema_ids: dict[int, int] = {}
        self.schemas: dict[int, str] = {}  # source schema id -> name
        self.images: dict[int, tuple[str, str]] = {}  # image channel -> (schema, encoding)
        self.channels: dict[int, tuple[int, str]] = {}  # source channel id -> (new id, topic)
        self.counts: dict[str, int] = {}
        self.metadata = 0
        self.lost: list[str] = []
        self.orphans = 0
        # The source's index, if intact, only to say which frames a damaged chunk held.
        index, _ = indexed_reader(f)
        summary = index.get_summary() if index is not None else None
        self.index = {c.chunk_start_offset: c for c in summary.chunk_indexes} if summary else {}
        self.image_ids = (
            {c.id for c in summary.channels.values() if c.topic == IMAGE_TOPIC}
            if summary
            else set()
        )

    def run(self, dst: Path, header: Header) -> RepairResult:
        size = self.f.seek(0, io.SEEK_END)
        self.writer.start(
            profile=header.profile, library=f"facecap/{__version__} repair; {header.library}"
        )
        truncated, good_end = True, MAGIC_SIZE

        def skipped(offset: int, resumed: int | None) -> None:
            if resumed is not None:
                self.lost.append(f"bytes {offset}-{resumed - 1} are not records (skipped)")

        for record in scan_records(self.f, self.limits, skipped):
            end = record.offset + 9 + len(record.body)
            if record.opcode in (0x0F, 0x02):  # data end, footer: what follows is the index
                truncated = False
                good_end = size
                break
            try:
                if record.opcode == 0x06:
                    self._chunk(record)
                else:
                    self._copy(parse_record(record), record)
            except ChunkDamage as damage:
                if record.opcode == 0x06 and is_cut(self.f, end, size):
                    break  # the chunk being written at the cut: expected loss, in bytes_dropped
                self.lost.append(self._describe(damage))
            good_end = end
        if self.orphans:
            self.lost.append(f"{self.orphans} messages whose channel record was lost")
        dropped = size - good_end if truncated else 0
        self.writer.add_metadata(
            "facecap.repair",
            {
                "source": self.src.name,
                "created": _utc_now(),
                "messages": str(sum(self.counts.values())),
                "source_truncated": str(truncated).lower(),
                "bytes_dropped": str(dropped),
                "lost": "; ".join(self.lost[:50]) + ("; ..." if len(self.lost) > 50 else ""),
                "software_version": __version__,
            },
        )
        self.writer.finish()
        self.out.close()
        return RepairResult(
            dst, self.src, self.counts, self.metadata, truncated, dropped, tuple(self.lost)
        )

    def _chunk(self, record: RawRecord) -> None:
        data = decompress_chunk(record.body, record.offset, self.limits)
        inner = [
            RawRecord(opcode, record.offset, data[start:end])
            for opcode, start, end in iter_inner(data, record.offset)
        ]
        for item in inner:
            try:
                self._copy(parse_record(item), item)
            except ChunkDamage as damage:
                self.lost.append(f"a record in the chunk at byte {record.offset} {damage.reason}")

    def _copy(self, parsed: Any, record: RawRecord) -> None:
        w = self.writer
        if isinstance(parsed, Schema) and parsed.id not in self.schema_ids:
            self.schema_ids[parsed.id] = w.register_schema(
                parsed.name, parsed.encoding, parsed.data
            )
            self.schemas[parsed.id] = parsed.name
        elif isinstance(parsed, Channel) and parsed.id not in self.channels:
            new_id = w.register_channel(
                parsed.topic,
                parsed.message_encoding,
                self.schema_ids.get(parsed.schema_id, 0),
                dict(parsed.metadata),
            )
            self.channels[parsed.id] = (new_id, parsed.topic)
            schema = self.schemas.get(parsed.schema_id)
            if schema in (RAW_IMAGE, COMPRESSED_IMAGE):
                self.images[parsed.id] = (schema, parsed.message_encoding)
        elif isinstance(parsed, Message):
            if parsed.channel_id not in self.channels:
                self.orphans += 1  # nothing could read it
                return
            new_id, topic = self.channels[parsed.channel_id]
            kind = self.images.get(parsed.channel_id)
            if kind is not None:
                where = f"the frame at {parsed.log_time} ns on {topic} (byte {record.offset})"
                try:
                    check_frame_message(parsed.data, kind[0], kind[1], self.limits, where)
                except SessionError as error:
                    self.lost.append(str(error))
                    return
            w.add_message(
                new_id, parsed.log_time, parsed.data, parsed.publish_time, parsed.sequence
            )
            self.counts[topic] = self.counts.get(topic, 0) + 1
        elif isinstance(parsed, Metadata):
            if check_record(parsed.name, parsed.metadata) is None:
                self.lost.append(
                    f"the metadata record {parsed.name!r} at byte {record.offset} fails its CRC"
                )
                return
            w.add_metadata(parsed.name, dict(parsed.metadata))
            self.metadata += 1
        elif record.opcode == 0x09:  # attachment
            try:
                a = Attachment.read(ReadDataStream(io.BytesIO(record.body)))
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as error:
                raise ChunkDamage(
                    record.offset, f"(an attachment) does not parse ({error})"
                ) from None
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)

    def _describe(self, damage: ChunkDamage) -> str:
        chunk = self.index.get(damage.offset)
        if chunk is None:
            return str(damage)
        frames = [frames_in_chunk(self.f, chunk, i) for i in self.image_ids]
        count = sum(n or 0 for n in frames) if frames and None not in frames else None
        held = f"{count} frames" if count is not None else "its frames"
        t0 = min(c.message_start_time for c in self.index.values())
        span = (chunk.message_start_time - t0) / 1e9, (chunk.message_end_time - t0) / 1e9
        return f"{damage}, {held} at {span[0]:.3f}-{span[1]:.3f} s lost"
