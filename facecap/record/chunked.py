"""An MCAP writer whose zstd chunks are compressed at a chosen level.

mcap's Python Writer compresses every chunk at zstd's default level (3) and has no option for
another; the recorder wants level 1, fast enough for real time. :class:`ZstdChunkWriter` is the
small part of a writer the recorder needs (schemas, channels, messages, metadata), built from
mcap's public record classes (:mod:`mcap.records`, :class:`mcap.data_stream.RecordBuilder`) in
the layout of the MCAP spec (https://mcap.dev/spec) and of mcap's own Writer: schemas and
channels in the chunks with the messages, a message index per channel after each chunk,
metadata between chunks, and a summary of schemas, channels, statistics, chunk, attachment and
metadata indexes with summary offsets. Chunk and summary CRCs are written; the data section CRC
is 0 (not computed), as mcap's Writer writes it by default.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC

__all__ = ["ZstdChunkWriter"]


class ZstdChunkWriter:
    """Write an indexed MCAP file with zstd chunks at ``zstd_level``.

    The methods are mcap's :class:`mcap.writer.Writer`'s, as :class:`facecap.session.
    SessionWriter` and ``mcap_protobuf.schema.register_schema`` call them.

    Parameters
    ----------
    output : binary stream
        Written from its current position; must have ``tell``. Not closed by :meth:`finish`.
    chunk_size : int
        Uncompressed size in bytes beyond which a chunk is closed and compressed.
    zstd_level : int
        zstd level, 1 (fastest standard level) to 22.
    """

    def __init__(self, output: IO[bytes], *, chunk_size: int = 1 << 20, zstd_level: int) -> None:
        self._stream = output
        self._chunk_size = chunk_size
        # One context for all chunks (zstandard.compress, mcap's call, makes one per chunk).
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._statistics = Statistics(
            attachment_count=0,
            channel_count=0,
            channel_message_counts={},
            chunk_count=0,
            message_count=0,
            metadata_count=0,
            message_start_time=0,
            message_end_time=0,
            schema_count=0,
        )
        # The open chunk: its records, a message index per channel, its messages' time span.
        self._chunk = RecordBuilder()
        self._message_indexes: dict[int, MessageIndex] = {}
        self._chunk_messages = 0
        self._chunk_start_time = self._chunk_end_time = 0

    def start(self, profile: str = "", library: str = LIBRARY_IDENTIFIER) -> None:
        """Write the magic and the header record."""
        self._stream.write(MCAP0_MAGIC)
        self._write(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema (to the open chunk); return its id, from 1."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._statistics.schema_count += 1
        schema.write(self._chunk)
        self._maybe_finish_chunk()
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Add a channel (to the open chunk); return its id, from 1."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._statistics.channel_count += 1
        channel.write(self._chunk)
        self._maybe_finish_chunk()
        return channel.id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Add a message to the open chunk; compress and write the chunk once it is full."""
        stats = self._statistics
        if stats.message_count == 0:
            stats.message_start_time = log_time
        stats.message_start_time = min(stats.message_start_time, log_time)
        stats.message_end_time = max(stats.message_end_time, log_time)
        counts = stats.channel_message_counts
        counts[channel_id] = counts.get(channel_id, 0) + 1
        stats.message_count += 1
        if self._chunk_messages == 0:
            self._chunk_start_time = log_time
        self._chunk_start_time = min(self._chunk_start_time, log_time)
        self._chunk_end_time = max(self._chunk_end_time, log_time)
        index = self._message_indexes.setdefault(channel_id, MessageIndex(channel_id, []))
        index.records.append((log_time, self._chunk.count))
        self._chunk_messages += 1
        Message(
            channel_id=channel_id,
            log_time=log_time,
            data=data,
            publish_time=publish_time,
            sequence=sequence,
        ).write(self._chunk)
        self._maybe_finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record now (outside any chunk) and index it."""
        offset = self._stream.tell()
        length = self._write(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._statistics.metadata_count += 1

    def flush(self) -> None:
        """Write the open chunk, if it has messages, and flush the stream (no fsync)."""
        self._finish_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Write the open chunk, the data end, the summary, the footer and the closing magic."""
        self._finish_chunk()
        self._write(DataEnd(data_section_crc=0))
        summary_start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []
        groups: list[tuple[Opcode, list]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, []),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        for opcode, records in groups:
            group_start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=summary.count - group_start,
                )
            )
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        # The summary CRC covers the summary and the footer's fields before the CRC itself.
        footer_head = struct.pack(
            "<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start
        )
        summary_crc = zlib.crc32(footer_head, zlib.crc32(data))
        self._stream.write(data)
        self._write(Footer(summary_start, summary_offset_start, summary_crc))
        self._stream.write(MCAP0_MAGIC)

    def _write(self, record: Header | Metadata | DataEnd | Footer) -> int:
        """Write one record outside any chunk; return its length in bytes."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._stream.write(data)
        return len(data)

    def _maybe_finish_chunk(self) -> None:
        if self._chunk.count > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Compress and write the open chunk and its message indexes, if it has messages."""
        if self._chunk_messages == 0:
            return  # schemas and channels stay in the chunk, as in mcap's Writer
        raw = self._chunk.end()
        chunk = Chunk(
            compression="zstd",
            data=self._compressor.compress(raw),
            message_start_time=self._chunk_start_time,
            message_end_time=self._chunk_end_time,
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        chunk_start = self._stream.tell()
        out = RecordBuilder()
        chunk.write(out)
        chunk_length = out.count
        index_offsets: dict[int, int] = {}
        for channel_id, index in self._message_indexes.items():
            index_offsets[channel_id] = chunk_start + out.count
            index.write(out)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=out.count - chunk_length,
                compression=chunk.compression,
                compressed_size=len(chunk.data),
                uncompressed_size=chunk.uncompressed_size,
            )
        )
        self._stream.write(out.end())
        self._statistics.chunk_count += 1
        self._message_indexes = {}
        self._chunk_messages = 0
        self._chunk_start_time = self._chunk_end_time = 0
