"""``X.wav``: the session's audio from the first video frame on (`facecap.process.audio`), the
A/V offset (`facecap.process.sync`) removed."""

from __future__ import annotations

from pathlib import Path

from facecap.outputs import TakeResults, Writer, register


def write(result: TakeResults, path: Path) -> None:
    from facecap.process.audio import export_wav

    result.audio = export_wav(result.session_path, path, first_frame_ns=result.audio_start_ns)


register(Writer("wav", ".wav", write, own_temp=True))
