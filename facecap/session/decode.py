"""Decoding image and audio messages: foxglove.RawImage (protobuf wire format, read in place),
JSON-encoded Foxglove messages and foxglove.CompressedImage, to gray arrays."""

import base64
import json
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np

from facecap.errors import SessionError
from facecap.session.meta import COMPRESSED_IMAGE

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
