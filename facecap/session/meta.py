"""The session format's names and its ``facecap.session`` metadata record (DESIGN.md,
"Session MCAP, format 1"): topics, schema names, chunk compression and :class:`SessionMeta`."""

import dataclasses
import enum
import json
import math
import operator
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from facecap import __version__
from facecap.errors import ParameterError

FORMAT_VERSION = 1
IMAGE_TOPIC = "/camera/image"
AUDIO_TOPIC = "/audio"
STATS_TOPIC = "/facecap/stats"
METADATA_NAME = "facecap.session"

RAW_IMAGE = "foxglove.RawImage"
COMPRESSED_IMAGE = "foxglove.CompressedImage"
RAW_AUDIO = "foxglove.RawAudio"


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
        """Inverse of :meth:`to_record`; keys that are not fields go to ``extra`` (except the
        record's CRC, :data:`METADATA_CRC_KEY`, checked by the reader).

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
        extra = {
            key: value for key, value in rec.items() if key not in names and key != METADATA_CRC_KEY
        }
        return cls(**values, extra=extra)


#: The key of the CRC facecap adds to every metadata record it writes: MCAP guards chunks and
#: the index with CRCs but not metadata records, which say what a session is (its frame rate).
METADATA_CRC_KEY = "facecap.crc32"


def _record_crc(name: str, values: Mapping[str, str]) -> str:
    text = json.dumps([name, sorted(values.items())], ensure_ascii=False)
    return f"{zlib.crc32(text.encode()):08x}"


def sign_record(name: str, values: Mapping[str, str]) -> dict[str, str]:
    """``values`` with :data:`METADATA_CRC_KEY` added: the CRC of the name, keys and values."""
    return dict(values) | {METADATA_CRC_KEY: _record_crc(name, values)}


def check_record(name: str, values: Mapping[str, str]) -> dict[str, str] | None:
    """``values`` without their CRC key if it matches (or there is none: other writers);
    None if the record's name, keys or values changed since it was written."""
    rest = {k: v for k, v in values.items() if k != METADATA_CRC_KEY}
    if METADATA_CRC_KEY in values and values[METADATA_CRC_KEY] != _record_crc(name, rest):
        return None
    return rest
