"""The ``facecap`` command line: thin commands over the library.

Each command parses options, builds parameter objects, calls one library function and prints a
one-line summary. A user mistake (FacecapError) ends in one line on stderr and exit code 1; a bad
option is a usage error, exit code 2. The group and what the commands share are in `app`; the
commands, by what they work on, in `synthetic`, `sessions`, `recording`, `processing` and
`layouts`.
"""

from facecap.cli import layouts, processing, recording, sessions, synthetic
from facecap.cli.app import main

# Importing the command modules registers their commands on `main`.
__all__ = ["layouts", "main", "processing", "recording", "sessions", "synthetic"]
