"""facecap: low-cost facial motion capture for speech research.

One camera films retro-reflective markers on a speaker's face while a microphone records speech;
``facecap record`` writes both to an MCAP session, ``facecap process`` turns a session into MPEG-4
Facial Animation Parameters, point tracks, aligned audio and a report.

The flat public API (imported on first use, so that ``import facecap`` stays light):
``facecap.process_session(session, out_dir)`` writes a take's outputs;
``facecap.compute_take(session)`` returns them in memory (`facecap.outputs.TakeResults`)
without writing (``facecap.process`` is the processing stages' package); ``facecap.load(stem)``
reads a processed take's files back (`facecap.load.Take`).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import Any

try:
    __version__ = version("facecap")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

_API = {
    "process_session": ("facecap.process.pipeline", "process_session"),
    "compute_take": ("facecap.process.pipeline", "compute_take"),
    "ProcessParams": ("facecap.process.pipeline", "ProcessParams"),
    "load": ("facecap.load", "load"),
    "Take": ("facecap.load", "Take"),
    "LoadError": ("facecap.load", "LoadError"),
}

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    if name in _API:
        module, attr = _API[name]
        return getattr(import_module(module), attr)
    raise AttributeError(f"module 'facecap' has no attribute {name!r}")
