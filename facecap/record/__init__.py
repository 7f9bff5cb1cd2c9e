"""Recording: real-time capture to a session file, import of archived videos, frame export.

``record`` captures a camera (or a video file, or the synthetic face, paced in real time) and a
microphone (or a WAV file, or the synthetic speech) into a session MCAP; ``import_video`` turns
an archived AVI/MP4 (+ WAV) into one at full speed; ``grab_frames`` saves a session's or a
video's frames as images.
"""

from facecap.record.clock import Clock, Pacer, Tick
from facecap.record.recorder import (
    RecordObserver,
    RecordParams,
    RecordResult,
    RecordStatus,
    StopReason,
    record,
)
from facecap.record.sources import (
    AudioChunk,
    AudioSource,
    SourceParams,
    Sources,
    VideoFrame,
    VideoSource,
    open_sources,
)
from facecap.record.storage import Roi

__all__ = [
    "AudioChunk",
    "AudioSource",
    "Clock",
    "Pacer",
    "RecordObserver",
    "RecordParams",
    "RecordResult",
    "RecordStatus",
    "Roi",
    "SourceParams",
    "Sources",
    "StopReason",
    "Tick",
    "VideoFrame",
    "VideoSource",
    "open_sources",
    "record",
]
