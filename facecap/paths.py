"""Paths a user gives: small text files read safely, and outputs that never replace an input.

Two rules every command follows:

- A parameter, layout or profile file is a regular file of at most :data:`MAX_TEXT_BYTES` in
  UTF-8; a folder, a device (``/dev/zero``), a huge or undecodable file is refused in one line.
- An output is compared with the inputs by identity (same device and inode, as
  :func:`os.path.samefile`), not by spelling, so that ``./x``, a symbolic link or a hard link
  of an input is refused as an output too.

A run's temporary output files are its own: each is locked (``flock``) while its run writes it,
so the start-up clean-up of another run (:func:`remove_abandoned`) takes only those whose run
is gone.
"""

from __future__ import annotations

import os
import re
import stat
import time
from collections.abc import Iterable
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: an open file cannot be removed there anyway
    fcntl = None  # type: ignore[assignment]

from facecap.errors import FacecapError, ParameterError

__all__ = [
    "MAX_TEXT_BYTES",
    "check_not_inputs",
    "check_writable",
    "claim",
    "file_identity",
    "printable",
    "read_text_file",
    "remove_abandoned",
]

#: A leftover temporary file younger than this is left alone (its run may be starting), s.
FRESH_S = 10.0
#: A temporary output's name ends with the writing process's pid and a random tag.
_TMP_PID = re.compile(r"\.(\d+)-[0-9a-f]+\.tmp$")

#: The largest parameter, layout or profile file read (a layout of 23 markers is ~5 KB).
MAX_TEXT_BYTES = 16 << 20


def read_text_file(
    path: str | os.PathLike[str],
    what: str,
    option: str,
    error: type[FacecapError] = ParameterError,
) -> str:
    """The UTF-8 text of a small regular file; `error` naming `what` and `option` otherwise.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the message (``"layout file"``).
    option : str
        The option or key that named it, for the message (``"--layout"``).
    error : FacecapError subclass
        What to raise.

    Raises
    ------
    error
        The file is missing, a folder or device, larger than :data:`MAX_TEXT_BYTES`, unreadable
        or not UTF-8.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            mode = os.fstat(fh.fileno()).st_mode
            if not stat.S_ISREG(mode):
                kind = "a folder" if stat.S_ISDIR(mode) else "not a regular file"
                raise error(f"{what} {p} is {kind}; check the {option} path")
            data = fh.read(MAX_TEXT_BYTES + 1)
    except FileNotFoundError:
        raise error(f"{what} {p} not found; check the {option} path") from None
    except IsADirectoryError:
        raise error(f"{what} {p} is a folder; check the {option} path") from None
    except OSError as e:
        raise error(
            f"cannot read {what} {p} ({e.strerror or e}); check the {option} path"
        ) from None
    if len(data) > MAX_TEXT_BYTES:
        raise error(
            f"{what} {p} is larger than {MAX_TEXT_BYTES >> 20} MB; is it the right file? "
            f"(check the {option} path)"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise error(
            f"{what} {p} is not UTF-8 text (byte {e.start}, line {line}); save it as UTF-8"
        ) from None


def file_identity(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(device, inode) of the file `path` names (links followed), None when there is none."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return (st.st_dev, st.st_ino)


def check_not_inputs(
    outputs: Iterable[str | os.PathLike[str]],
    inputs: Iterable[str | os.PathLike[str]],
    option: str = "-o",
) -> None:
    """Refuse any of `outputs` that is one of `inputs` (the same file by identity).

    Raises
    ------
    ParameterError
        Naming the output, the input it is and `option` to change.
    """
    known: dict[tuple[int, int], str] = {}
    for i in inputs:
        ident = file_identity(i)
        if ident is not None:
            known.setdefault(ident, os.fspath(i))
    if not known:
        return
    for o in outputs:
        ident = file_identity(o)
        if ident is not None and ident in known:
            same = known[ident]
            how = "is" if Path(same).absolute() == Path(o).absolute() else "is the same file as"
            raise ParameterError(
                f"output {os.fspath(o)} {how} input {same} and would be overwritten; choose "
                f"another output ({option})"
            )


def claim(fd: int) -> bool:
    """Mark the open temporary file `fd` as in use until it is closed (see
    :func:`remove_abandoned`); False where files cannot be locked (then close it at once:
    an open file cannot be renamed there)."""
    if fcntl is None:
        return False
    fcntl.flock(fd, fcntl.LOCK_EX)  # waits only while a clean-up looks at it
    return True


def remove_abandoned(paths: Iterable[Path]) -> list[Path]:
    """Remove the temporary files among `paths` that no running process holds (a killed run's).

    A file claimed by a live run (:func:`claim`), or created in the last :data:`FRESH_S`
    seconds by a process that still runs (the name says which: ``….PID-XXXX.tmp``), is kept; so
    is one that cannot be removed. Returns the paths removed.
    """
    removed = []
    for p in paths:
        try:
            fd = os.open(p, os.O_RDONLY)
        except OSError:
            continue
        try:
            if time.time() - os.fstat(fd).st_mtime < FRESH_S and _writer_may_run(Path(p)):
                continue
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    continue  # a live run holds it
            p.unlink()
            removed.append(p)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


def _writer_may_run(path: Path) -> bool:
    """Whether the process whose pid a temporary file's name carries may still be running (it
    may be between creating and claiming it); True when the name carries none."""
    found = _TMP_PID.search(path.name)
    if found is None:
        return True
    try:
        os.kill(int(found.group(1)), 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # alive, another user's
    return True


def check_writable(folder: str | os.PathLike[str], option: str = "-o") -> None:
    """Refuse a folder no file can be created in (read-only, no permission, full), before any
    work is done for it.

    Raises
    ------
    FacecapError
        Naming the folder, the reason and `option`.
    """
    probe = Path(folder) / f".facecap-write-test.{os.getpid()}-{os.urandom(4).hex()}.tmp"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        probe.unlink()
    except OSError as e:
        raise FacecapError(
            f"cannot write in output folder {os.fspath(folder)} ({e.strerror or e}); make it "
            f"writable or choose another ({option})"
        ) from None


def printable(text: str) -> str:
    """`text` (a file name) with the bytes a non-UTF-8 name holds written as ``\\xff``: what
    a UTF-8 file or terminal can hold."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
