"""``facecap repair``: rewrite every intact record of an MCAP file into a new, indexed file."""

import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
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
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from facecap import __version__
from facecap.errors import SessionError, StorageError
from facecap.session.chunks import _open_mcap
from facecap.session.meta import Compression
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
