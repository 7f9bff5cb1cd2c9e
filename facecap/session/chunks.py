"""Opening MCAP files and reading their records: the magic check, the summary section, a scan of
a file without one, and the decompressors a chunk needs."""

import io
import struct
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import FOOTER_SIZE, SeekingReader
from mcap.records import (
    Channel,
    Footer,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap.writer import MCAP0_MAGIC

from facecap.errors import SessionError

try:
    from zstandard import ZstdError
except ImportError:  # mcap reads zstd chunks only with it
    ZstdError = McapError  # type: ignore[misc,assignment]
#: MCAP record opcodes `SessionReader._chunk_messages` parses.
_CHUNK_OPCODE, _MESSAGE_OPCODE = 0x06, 0x05


def _zstd_decompressor() -> Any:
    import zstandard

    return zstandard.ZstdDecompressor()


def _lz4_decompress(data: bytes) -> bytes:
    import lz4.frame

    return bytes(lz4.frame.decompress(data))


#: What reading a damaged chunk raises: a bad record, a CRC, zstd, or lz4 (RuntimeError).
_DAMAGED = (McapError, struct.error, ZstdError, RuntimeError)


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
