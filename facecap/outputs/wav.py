"""``X.wav``: the session's audio from the first video frame on (`facecap.process.audio`), the
A/V offset (`facecap.process.sync`) removed."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from facecap.outputs import TakeResults, Writer, register

if TYPE_CHECKING:
    from facecap.process.audio import AudioExport


def export(result: TakeResults, path: Path) -> AudioExport | None:
    """Write the take's WAV at `path`: from the audio tracking kept, else read from the session."""
    from facecap.process.audio import export_wav

    kept = result.take.audio
    if kept is not None and kept.source == result.session_path:
        return kept.write_wav(path, result.audio_start_ns)
    return export_wav(result.session_path, path, first_frame_ns=result.audio_start_ns)


def write(result: TakeResults, path: Path) -> None:
    result.audio = export(result, path)


register(Writer("wav", ".wav", write, own_temp=True))
