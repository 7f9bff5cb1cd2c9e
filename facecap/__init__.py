"""facecap: low-cost facial motion capture for speech research.

One camera films retro-reflective markers on a speaker's face while a microphone records speech;
``facecap record`` writes both to an MCAP session, ``facecap process`` turns a session into MPEG-4
Facial Animation Parameters, point tracks, aligned audio and a report.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facecap")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
