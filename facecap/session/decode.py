"""Decoding image and audio messages: foxglove.RawImage (protobuf wire format, read in place),
JSON-encoded Foxglove messages and foxglove.CompressedImage, to gray arrays."""

import base64
import json
import struct
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from google.protobuf.message import DecodeError

from facecap.errors import SessionError
from facecap.session.chunks import ReadLimits
from facecap.session.meta import COMPRESSED_IMAGE, RAW_IMAGE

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


def image_size(data: bytes) -> tuple[int, int] | None:
    """The (width, height) a PNG or JPEG stream's header declares, read without decoding;
    None if the header cannot be read."""
    head = bytes(data[:24])
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        if len(head) < 24 or head[12:16] != b"IHDR":
            return None
        width, height = struct.unpack_from(">II", head, 16)
        return width, height
    if not head.startswith(b"\xff\xd8"):
        return None
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        (length,) = struct.unpack_from(">H", data, i + 2)
        if marker in _JPEG_FRAME_MARKERS:
            if i + 9 > n:
                return None
            height, width = struct.unpack_from(">HH", data, i + 5)
            return width, height
        i += 2 + length
    return None


#: JPEG markers without a length (SOI, TEM, RST0-7), and the start-of-frame markers.
_JPEG_STANDALONE = frozenset({0xD8, 0x01, *range(0xD0, 0xD8)})
_JPEG_FRAME_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _to_gray(message: Any, schema: str, where: str, limits: ReadLimits | None = None) -> np.ndarray:
    """Turn a decoded RawImage or CompressedImage into a (height, width) gray array; a frame
    larger than ``limits`` is refused before its pixels are allocated."""
    limits = limits if limits is not None else ReadLimits()
    if schema == COMPRESSED_IMAGE:
        fmt = message.format.lower()
        if fmt not in _COMPRESSED_FORMATS:
            raise SessionError(
                f"{where} has encoding {message.format!r}; supported: {_SUPPORTED_IMAGES}"
            )
        data = message.data
        size = image_size(data) if data else None
        if size is None or min(size) < 1:
            raise SessionError(f"{where}: its {fmt} data cannot be decoded; the file is damaged")
        limits.check_frame(*size, where)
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
    if width >= 1 and height >= 1:
        limits.check_frame(width, height, where)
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


def check_frame_message(
    data: bytes, schema: str, message_encoding: str, limits: ReadLimits, where: str
) -> None:
    """Check that an image message would decode to a frame within ``limits``, without
    decoding compressed pixels (their header gives the size): what `repair` keeps.

    Raises
    ------
    SessionError
        The message does not parse, has an unsupported encoding, is too large, or its raw
        pixels do not fit its size; the message names ``where``.
    """
    try:
        if message_encoding == "json":
            message: Any = _decode_json(data)
        elif schema == RAW_IMAGE:
            message = _decode_raw_image(data)
        else:
            parsed = CompressedImage.FromString(bytes(data))
            message = SimpleNamespace(format=parsed.format, data=parsed.data)
    except (DecodeError, ValueError) as error:
        raise SessionError(f"{where} cannot be decoded ({error}); the file is damaged") from None
    if schema == RAW_IMAGE:
        _to_gray(message, schema, where, limits)
        return
    fmt = message.format.lower()
    if fmt not in _COMPRESSED_FORMATS:
        raise SessionError(
            f"{where} has encoding {message.format!r}; supported: {_SUPPORTED_IMAGES}"
        )
    size = image_size(message.data) if message.data else None
    if size is None or min(size) < 1:
        raise SessionError(f"{where}: its {fmt} data cannot be decoded; the file is damaged")
    limits.check_frame(*size, where)
