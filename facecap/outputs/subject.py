"""``X.subject.toml``: the subject's geometry and FAPU as this take measured them."""

from __future__ import annotations

from pathlib import Path

from facecap.outputs import TakeResults, Writer, register


def write(result: TakeResults, path: Path) -> None:
    from facecap.process.subject import write_subject

    if result.subject is not None:
        write_subject(path, result.subject)


register(Writer("subject", ".subject.toml", write, pose3d_only=True))
