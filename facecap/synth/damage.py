"""Damaged session files, made on purpose: for the tests and the fuzz campaign of
docs/integrity.md.

:func:`mutate` damages a good file as copying, a crash or a failing disk would (byte flips,
a cut, a cut followed by zeros); :func:`craft` writes small hostile files, one per way of
attacking a reader (:data:`CRAFTED`): a chunk that claims a terabyte, a 40000 x 50000 frame,
a PNG header of 32000 x 32000, damaged metadata, times near 2**64 and so on. Every function
is seeded or deterministic.
"""

import io
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawAudio_pb2 import RawAudio
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import SeekingReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from facecap.session import Compression, SessionMeta, SessionWriter

__all__ = ["CRAFTED", "MUTATIONS", "chunk_offsets", "craft", "mutate", "small_session"]

#: Ways :func:`mutate` damages a file.
MUTATIONS = ("flip", "truncate", "zero_tail")
T0 = 1_000_000_000
PERIOD = 33_333_333


def small_session(
    path: Path,
    *,
    frames: int = 20,
    compression: Compression = Compression.ZSTD,
    size: tuple[int, int] = (32, 24),
) -> Path:
    """A facecap session of ``frames`` gray frames (a moving gradient) and 8 kHz audio, in
    chunks of about four frames, with a ``facecap.session.end`` record after them."""
    width, height = size
    meta = SessionMeta(
        width=width,
        height=height,
        fps=30.0,
        audio_sample_rate_hz=8000,
        audio_channels=1,
        subject="damage test",
    )
    chunk = 4 * width * height + 1000
    with SessionWriter(
        path, meta, chunk_size_bytes=chunk, compression=compression, overwrite=True
    ) as writer:
        ramp = np.add.outer(np.arange(height), np.arange(width))
        for i in range(frames):
            writer.write_frame(((ramp + 7 * i) % 256).astype(np.uint8), T0 + i * PERIOD, i)
            if i % 3 == 0:
                samples = (np.arange(800, dtype=np.int16) * (i + 1)).reshape(-1, 1)
                writer.write_audio(samples, T0 + i * PERIOD)
        writer.write_metadata("facecap.session.end", {"frames": str(frames)})
    return path


def chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """``(offset, length)`` of every chunk record, from the file's (intact) index."""
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def mutate(data: bytes, kind: str, rng: np.random.Generator, *, max_zeros_mib: int = 20) -> bytes:
    """Damage ``data`` (a whole file's bytes) one way of :data:`MUTATIONS`.

    ``flip``: 1 to 8 bytes xor-ed with a random non-zero byte; ``truncate``: cut at a random
    offset; ``zero_tail``: cut, then 1 to ``max_zeros_mib`` MiB of zeros (a crash before the
    blocks were written).
    """
    if kind == "flip":
        out = bytearray(data)
        for at in rng.integers(0, len(data), int(rng.integers(1, 9))):
            out[at] ^= int(rng.integers(1, 256))
        return bytes(out)
    cut = int(rng.integers(16, len(data)))
    if kind == "truncate":
        return data[:cut]
    if kind == "zero_tail":
        return data[:cut] + bytes(int(rng.integers(1, max_zeros_mib + 1)) << 20)
    raise ValueError(f"unknown mutation {kind!r}")


def _patch(path: Path, at: int, new: bytes) -> None:
    with open(path, "r+b") as f:
        f.seek(at)
        f.write(new)


def _chunk_field(path: Path, index: int, field_offset: int, new: bytes) -> None:
    """Overwrite bytes of the ``index``-th chunk record's body, ``field_offset`` into it."""
    offset, _ = chunk_offsets(path)[index]
    _patch(path, offset + 9 + field_offset, new)


def _crc(path: Path) -> None:
    # Uncompressed chunks: one pixel changed, nothing but the CRC can tell.
    small_session(path, compression=Compression.NONE)
    offset, length = chunk_offsets(path)[2]
    with open(path, "rb") as f:
        f.seek(offset + length - 40)
        byte = f.read(1)
    _patch(path, offset + length - 40, bytes([byte[0] ^ 0x10]))


def _claim_tib(path: Path) -> None:
    small_session(path)
    _chunk_field(path, 1, 16, struct.pack("<Q", 1 << 40))


def _zstd_garbage(path: Path) -> None:
    small_session(path)
    offset, length = chunk_offsets(path)[1]
    _patch(path, offset + length - 30, b"\xa5" * 12)


def _with_records(
    path: Path,
    write: Callable[[Writer, int, int], None],
    *,
    compression: CompressionType | None = None,
    chunk_size: int = 1 << 20,
) -> None:
    """An MCAP of other producers' shape: one image channel (RawImage or CompressedImage)."""
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=compression or CompressionType.ZSTD)
        writer.start()
        raw = _schema(writer, RawImage)
        compressed = _schema(writer, CompressedImage)
        write(writer, raw, compressed)
        writer.finish()


def _schema(writer: Writer, message_class: Any) -> int:
    descriptor = build_file_descriptor_set(message_class=message_class)
    return writer.register_schema(
        message_class.DESCRIPTOR.full_name, "protobuf", descriptor.SerializeToString()
    )


def _huge_raw(path: Path) -> None:
    # One frame that says 40000 x 50000 mono8, holding a few bytes.
    def write(writer: Writer, raw: int, _: int) -> None:
        channel = writer.register_channel("/camera/image", "protobuf", raw)
        message = RawImage(width=40000, height=50000, encoding="mono8", step=40000, data=b"x" * 64)
        writer.add_message(channel, T0, message.SerializeToString(), T0)

    _with_records(path, write)


def _image_file(path: Path, data: bytes, fmt: str) -> None:
    def write(writer: Writer, _: int, compressed: int) -> None:
        channel = writer.register_channel("/camera/image", "protobuf", compressed)
        message = CompressedImage(format=fmt, data=data)
        writer.add_message(channel, T0, message.SerializeToString(), T0)

    _with_records(path, write)


def _huge_png(path: Path) -> None:
    _, png = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    data = bytearray(png.tobytes())
    data[16:24] = struct.pack(">II", 32000, 32000)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))  # a valid IHDR
    _image_file(path, bytes(data), "png")


def _huge_jpeg(path: Path) -> None:
    _, jpeg = cv2.imencode(".jpg", np.zeros((8, 8), np.uint8))
    data = bytearray(jpeg.tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", 30000, 30000)
    _image_file(path, bytes(data), "jpeg")


def _lz4_tib(path: Path) -> None:
    # An lz4 chunk whose frame header claims 1 TiB of content.
    small_session(path, compression=Compression.LZ4)
    offset, _ = chunk_offsets(path)[1]
    with open(path, "rb") as f:
        f.seek(offset + 9)
        body = f.read(64)
    name_length = struct.unpack_from("<I", body, 28)[0]
    frame = 9 + 32 + name_length + 8  # file offset of the lz4 frame, from the chunk record
    flags = body[32 + name_length + 8 + 4]
    if not flags & 0x08:
        raise RuntimeError("lz4 frame without a content size")  # lz4.frame stores it
    _patch(path, offset + frame + 6, struct.pack("<Q", 1 << 40))


def _bad_metadata(path: Path) -> None:
    small_session(path)
    data = path.read_bytes()
    at = data.find(b"damage test")  # the subject, in the facecap.session record
    _patch(path, at, b"\xff\xfe")


def _metadata_length(path: Path) -> None:
    small_session(path)
    data = path.read_bytes()
    at = data.find(b"facecap.session") - 4  # the name's length prefix
    _patch(path, at, struct.pack("<I", 0x7FFFFFF0))


def _lz4_claim(path: Path) -> None:
    # An lz4 chunk whose record claims one byte less than its frame holds.
    small_session(path, compression=Compression.LZ4)
    offset, _ = chunk_offsets(path)[1]
    with open(path, "rb") as f:
        f.seek(offset + 9 + 16)
        size = struct.unpack("<Q", f.read(8))[0]
    _chunk_field(path, 1, 16, struct.pack("<Q", size - 1))


def _metadata_value(path: Path) -> None:
    # The frame rate changed from 30 to 90 fps: valid text, a different session.
    small_session(path)
    data = path.read_bytes()
    _patch(path, data.find(b"30.0"), b"90.0")


def _time_2_64(path: Path) -> None:
    def write(writer: Writer, raw: int, _: int) -> None:
        channel = writer.register_channel("/camera/image", "protobuf", raw)
        for i, t in enumerate((T0, T0 + PERIOD, (1 << 64) - 5)):
            image = RawImage(width=4, height=4, encoding="mono8", step=4, data=bytes(16))
            writer.add_message(channel, t, image.SerializeToString(), t, sequence=i)

    _with_records(path, write)


def _zero_tail(path: Path) -> None:
    small_session(path)
    data = path.read_bytes()
    offset, length = chunk_offsets(path)[-1]
    path.write_bytes(data[: offset + length // 2] + bytes(20 << 20))


def _bad_index(path: Path) -> None:
    small_session(path)
    with open(path, "rb") as f:
        f.seek(-8 - 29 + 9, io.SEEK_END)
        summary_start = struct.unpack("<Q", f.read(8))[0]
    _patch(path, summary_start + 12, b"\x99")


def _mixed_rates(path: Path) -> None:
    def write(writer: Writer, raw: int, _: int) -> None:
        images = writer.register_channel("/camera/image", "protobuf", raw)
        audio = writer.register_channel("/audio", "protobuf", _schema(writer, RawAudio))
        for i in range(4):
            t = T0 + i * PERIOD
            image = RawImage(width=4, height=4, encoding="mono8", step=4, data=bytes(16))
            writer.add_message(images, t, image.SerializeToString(), t, sequence=i)
            rate = 8000 if i < 2 else 16000
            block = RawAudio(
                data=bytes(2 * rate // 10), format="pcm-s16", sample_rate=rate, number_of_channels=1
            )
            writer.add_message(audio, t, block.SerializeToString(), t)

    _with_records(path, write)


def _records_length(path: Path) -> None:
    # A chunk's records length off by one: the record no longer fits its chunk.
    small_session(path)
    offset, _ = chunk_offsets(path)[2]
    with open(path, "rb") as f:
        f.seek(offset + 9 + 28)
        name_length = struct.unpack("<I", f.read(4))[0]
        f.seek(offset + 9 + 32 + name_length)
        length = struct.unpack("<Q", f.read(8))[0]
    _patch(path, offset + 9 + 32 + name_length, struct.pack("<Q", length + 1))


def _chunk_length(path: Path) -> None:
    # A chunk record's own length damaged: reading in file order must find the next chunk.
    small_session(path)
    offset, _ = chunk_offsets(path)[1]
    _patch(path, offset + 1, struct.pack("<Q", 1 << 50))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 8])  # and no footer magic: no index to lean on


#: The crafted files: name -> writer of that file.
CRAFTED: dict[str, Callable[[Path], None]] = {
    "crc": _crc,
    "claim_tib": _claim_tib,
    "zstd_garbage": _zstd_garbage,
    "lz4_tib": _lz4_tib,
    "lz4_claim": _lz4_claim,
    "huge_raw": _huge_raw,
    "huge_png": _huge_png,
    "huge_jpeg": _huge_jpeg,
    "bad_metadata": _bad_metadata,
    "metadata_length": _metadata_length,
    "metadata_value": _metadata_value,
    "time_2_64": _time_2_64,
    "zero_tail": _zero_tail,
    "bad_index": _bad_index,
    "mixed_rates": _mixed_rates,
    "records_length": _records_length,
    "chunk_length": _chunk_length,
}


def craft(kind: str, path: Path) -> Path:
    """Write the crafted file ``kind`` (a key of :data:`CRAFTED`) to ``path``."""
    CRAFTED[kind](path)
    return path
