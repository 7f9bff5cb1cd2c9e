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

Modules: :mod:`~facecap.session.meta` (names, :class:`SessionMeta`),
:mod:`~facecap.session.writer`, :mod:`~facecap.session.reader`, :mod:`~facecap.session.chunks`
(opening files, reading records), :mod:`~facecap.session.decode` (messages to gray arrays),
:mod:`~facecap.session.summary` (``inspect``) and :mod:`~facecap.session.repair`.
"""

from facecap.session.chunks import MAX_FRAME_PIXELS, ChunkDamage, ReadLimits
from facecap.session.decode import _decode_raw_image as _decode_raw_image  # tests use it
from facecap.session.meta import (
    AUDIO_TOPIC,
    COMPRESSED_IMAGE,
    FORMAT_VERSION,
    IMAGE_TOPIC,
    METADATA_NAME,
    RAW_AUDIO,
    RAW_IMAGE,
    STATS_TOPIC,
    Compression,
    SessionMeta,
)
from facecap.session.reader import AudioBlock, Frame, SessionReader, open_session
from facecap.session.repair import RepairResult, repair
from facecap.session.summary import SessionSummary
from facecap.session.writer import McapWriter, SessionWriter, create_file

__all__ = [
    "AUDIO_TOPIC",
    "COMPRESSED_IMAGE",
    "FORMAT_VERSION",
    "IMAGE_TOPIC",
    "MAX_FRAME_PIXELS",
    "METADATA_NAME",
    "RAW_AUDIO",
    "RAW_IMAGE",
    "STATS_TOPIC",
    "AudioBlock",
    "ChunkDamage",
    "Compression",
    "Frame",
    "McapWriter",
    "ReadLimits",
    "RepairResult",
    "SessionMeta",
    "SessionReader",
    "SessionSummary",
    "SessionWriter",
    "create_file",
    "open_session",
    "repair",
]
