"""MPEG-4 FAP text files (``.fap``): write, resample to an engine's rate, and read strictly.

The file layout and its rules are those of ../shared/FAP.md, collected from the parsers of
Xface, Greta, VREng and the visage|SDK encoder; a file :func:`write_fap` writes plays in each::

    2.1 <name> <fps> <nframes>      version, one-token name, integer fps, frame count
    m1 m2 ... m68                   mask: 68 entries 0/1, the same for every frame
    <frame> v v ...                 frame number from 0, one integer per masked FAP in FAP order

(a mask line and a value line for every frame 0..N-1, no blank lines, no comments). Version
``2.1`` because VREng divides ``2.0`` values by 20; FAPs 1 (viseme) and 2 (expression) are never
masked in, since Greta and VREng read one number for each where Xface reads 4 and 6.
"""

from __future__ import annotations

import math
import operator
import os
import re
import secrets
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from numbers import Real
from pathlib import Path

import numpy as np

from facecap.errors import FacecapError, ParameterError
from facecap.paths import claim

__all__ = [
    "FAP_VERSION",
    "INNER_OUTER_LIP_PAIRS",
    "UNIDIRECTIONAL_FAPS",
    "ExportError",
    "FapFile",
    "FapFileError",
    "atomic_output",
    "read_fap",
    "resample_faps",
    "write_fap",
]

N_FAPS = 68
FAP_VERSION = "2.1"
#: Unidirectional FAPs, never negative (open_jaw, thrust_jaw, lift_l/r_cheek, roll_tongue):
#: written clipped at 0.
UNIDIRECTIONAL_FAPS = frozenset({3, 14, 41, 42, 47})
#: Inner-lip FAP n and its outer-lip twin n + 47 (4-13 with 51-60): Xface copies one into the
#: other when it is 0, so a file carries both or neither.
INNER_OUTER_LIP_PAIRS: tuple[tuple[int, int], ...] = tuple((n, n + 47) for n in range(4, 14))
#: Xface reads the name into a 255-byte buffer.
_MAX_NAME_BYTES = 254
_INT32 = 2**31 - 1
_INT = re.compile(r"[-+]?\d+\Z")


class FapFileError(FacecapError, ValueError):
    """A ``.fap`` file breaks a rule of FAP.md; the message names the file and the line."""


class ExportError(FacecapError):
    """An output file cannot be written (missing folder, no permission, disk full).

    Attributes
    ----------
    written : tuple of Path
        The outputs of the same take written completely before the failure (kept).
    """

    def __init__(self, message: str, written: Sequence[Path] = ()) -> None:
        super().__init__(message)
        self.written = tuple(written)


@dataclass(frozen=True, eq=False)
class FapFile:
    """A FAP file as read by :func:`read_fap`.

    Attributes
    ----------
    version : str
        Always ``"2.1"`` (other versions are refused).
    name : str
        The header's name token.
    fps : int
        Frame rate in the header, frames per second.
    numbers : (K,) int64
        The masked-in FAP numbers, ascending (3..68).
    values : (N, K) int64
        Frame values, in FAPU (AU for 48-50); row k is frame k.
    mask : (68,) bool
        The mask, entry i for FAP i + 1.
    """

    version: str
    name: str
    fps: int
    numbers: np.ndarray
    values: np.ndarray
    mask: np.ndarray


@contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path``, else delete it.

    A reader (or a crash) never sees a half-written output.

    Raises
    ------
    ExportError
        The folder is missing or the file cannot be written (an OSError inside the block).
    """
    final = Path(path)
    # Not tempfile.mkstemp: its files are private (0600); this one gets the umask's mode.
    tmp = final.with_name(f".{final.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    except OSError as error:
        raise ExportError(
            f"cannot write {final} ({error.strerror or error}); check the output folder"
        ) from None
    if not claim(fd):  # another run's clean-up leaves it alone while this one writes it
        os.close(fd)
        fd = -1
    try:
        yield tmp
        os.replace(tmp, final)
    except OSError as error:
        _discard(tmp)
        raise ExportError(
            f"cannot write {final} ({error.strerror or error}); free space or choose another "
            "output folder"
        ) from None
    except BaseException:
        _discard(tmp)
        raise
    finally:
        if fd >= 0:
            os.close(fd)


def _discard(tmp: Path) -> None:
    """Remove a temporary file after a failure; one that cannot be removed is left to the next
    run's clean-up (the failure that brought us here is what to report)."""
    try:
        tmp.unlink(missing_ok=True)
    except OSError:
        pass


def _header_name(name: str) -> str:
    """One printable-ASCII token: whitespace runs and other characters become ``_``."""
    token = re.sub(r"[^!-~]+", "_", name.strip())[:_MAX_NAME_BYTES]
    if not token:
        raise ParameterError(f"FAP file name {name!r} is empty; pass a name such as the take's")
    return token


def _hold_nan(values: np.ndarray) -> np.ndarray:
    """Replace each NaN by the last finite value above it in its column (0 before any)."""
    valid = ~np.isnan(values)
    rows = np.where(valid, np.arange(len(values))[:, None], -1)
    last = np.maximum.accumulate(rows, axis=0)
    held = np.take_along_axis(values, np.maximum(last, 0), axis=0)
    return np.where(last >= 0, held, 0.0)


def _round_half_away(values: np.ndarray) -> np.ndarray:
    """Round to integers, halves away from zero (np.round rounds halves to even)."""
    whole = np.trunc(values)
    return whole + np.sign(values) * (np.abs(values - whole) >= 0.5)


def _check_numbers(numbers: Sequence[int], k: int) -> np.ndarray:
    nums = np.asarray(numbers)
    if nums.ndim != 1 or len(nums) != k or (k and nums.dtype.kind not in "iu"):
        raise ParameterError(f"numbers must be {k} integer FAP numbers (one per values column)")
    if k == 0:
        raise ParameterError("no FAPs to write: pass at least one FAP number and its column")
    if np.any((nums == 1) | (nums == 2)):
        raise ParameterError(
            "FAPs 1 (viseme) and 2 (expression) cannot be written: Greta and VREng read one "
            "number for each and lose their place (FAP.md rule 4); leave them out"
        )
    bad = nums[(nums < 1) | (nums > N_FAPS)]
    if len(bad):
        raise ParameterError(f"FAP numbers must be 3..{N_FAPS}, got {bad.tolist()}")
    if len(np.unique(nums)) != k:
        raise ParameterError(f"FAP numbers repeat: {sorted(nums.tolist())}")
    given = set(nums.tolist())
    for inner, outer in INNER_OUTER_LIP_PAIRS:
        if (inner in given) != (outer in given):
            have, missing = (inner, outer) if inner in given else (outer, inner)
            raise ParameterError(
                f"FAP {have} is given without FAP {missing}: Xface copies one into the other "
                f"when it is 0, so write both (FAP.md rule 6); pass FAP {missing} too"
            )
    return nums.astype(np.int64)


def _check_fps(fps: object) -> int:
    """The fps as an int: integers, and floats with an integer value, > 0."""
    if isinstance(fps, float) and fps.is_integer():
        fps = int(fps)
    try:
        value = operator.index(fps)  # type: ignore[arg-type]
    except TypeError:
        value = 0
    if isinstance(fps, bool) or value <= 0:
        raise ParameterError(
            f"fps must be a positive integer, got {fps!r}; resample with resample_faps first"
        )
    return value


def write_fap(
    path: str | os.PathLike[str],
    name: str,
    fps: int,
    numbers: Sequence[int],
    values: np.ndarray,
) -> None:
    """Write an MPEG-4 FAP text file that every engine of FAP.md reads.

    Parameters
    ----------
    path : str or os.PathLike
        Output file, written under a temporary name and renamed when complete.
    name : str
        Header name; whitespace and non-printable or non-ASCII characters become ``_`` (one
        token), cut to 254 bytes (Xface's buffer).
    fps : int
        Frame rate, frames per second, a positive integer (see :func:`resample_faps` for 25).
    numbers : sequence of int
        The FAP number of each column of ``values``, any order, each once, in 3..68. Inner-lip
        FAPs 4-13 and their outer-lip twins 51-60 come together or not at all.
    values : (N, K) float array
        N >= 1 frames of K FAP values in FAPU (AU for 48-50). NaN marks a lost value: it is
        written as the last valid value of its column (0 before the first), so an engine holds
        the face still rather than snapping it to neutral. Not modified.

    Notes
    -----
    Values are rounded to integers, halves away from zero; unidirectional FAPs (3, 14, 41, 42,
    47) are clipped at 0. The mask is the same on every frame; lines end with ``\\n``.

    Raises
    ------
    ParameterError
        FAP 1 or 2 asked for, a number repeated or out of range, a lone inner/outer lip FAP,
        a shape mismatch, no frames, fps not a positive integer, an infinite value or one
        beyond 32-bit integers.
    ExportError
        The file cannot be written.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ParameterError(f"values must be (frames, FAPs), got shape {v.shape}")
    nums = _check_numbers(numbers, v.shape[1])
    if len(v) == 0:
        raise ParameterError("values has no frames; a FAP file needs at least one")
    fps_int = _check_fps(fps)
    if np.any(np.isinf(v)):
        frame, col = np.argwhere(np.isinf(v))[0]
        raise ParameterError(f"FAP {nums[col]} is infinite at frame {frame}")
    order = np.argsort(nums)
    nums, ints = nums[order], _round_half_away(_hold_nan(v[:, order]))
    uni = np.isin(nums, list(UNIDIRECTIONAL_FAPS))
    ints[:, uni] = np.maximum(ints[:, uni], 0.0)
    if np.any(np.abs(ints) > _INT32):
        frame, col = np.argwhere(np.abs(ints) > _INT32)[0]
        raise ParameterError(
            f"FAP {nums[col]} = {ints[frame, col]:g} at frame {frame} is beyond 32-bit integers "
            "(visage reads %d, Greta parseInt); check the FAPU"
        )
    mask = np.zeros(N_FAPS, dtype=np.int64)
    mask[nums - 1] = 1
    header = f"{FAP_VERSION} {_header_name(name)} {fps_int} {len(ints)}\n"
    mask_line = " ".join(map(str, mask)) + "\n"
    from facecap.fixedfmt import RowTemplate  # numba: not for every importer of this module

    # Each frame: the mask line, then the frame number and its values.
    rows = RowTemplate(mask_line + "%d" + " %d" * ints.shape[1] + "\n")
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        for start in range(0, len(ints), 4096):  # format a block of frames at a time
            block = ints[start : start + 4096]
            frames = np.arange(start, start + len(block), dtype=np.float64)[:, None]
            f.write(rows.text(np.hstack([frames, block])))


def resample_faps(
    values: np.ndarray, times_s: np.ndarray, fps_out: float
) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolate FAP tracks onto a uniform grid (e.g. 25 fps for Greta).

    Parameters
    ----------
    values : (F, K) float array
        FAP values at ``times_s``; NaN where unknown. Not modified.
    times_s : (F,) float array
        Strictly increasing sample times, s (e.g. the video frames' times, jitter and all).
    fps_out : float
        Output rate, frames per second, > 0.

    Returns
    -------
    values : (F', K) float64
        Values at ``times``. Between two input samples: linear interpolation if both are valid,
        the valid one if only one is, NaN if neither is (a lost stretch stays lost, for
        :func:`write_fap` to hold, rather than being bridged by a straight line).
    times : (F',) float64
        ``times_s[0] + k / fps_out`` for every k that falls within ``times_s[0]..times_s[-1]``.

    Raises
    ------
    ParameterError
        Shapes disagree, times are not strictly increasing and finite, or fps_out is not > 0.
    """
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    if v.ndim != 2 or t.shape != (len(v),) or len(v) == 0:
        raise ParameterError(
            f"values (F, K) and times_s (F,) must match and F >= 1, got {v.shape} and {t.shape}"
        )
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ParameterError("times_s must be finite and strictly increasing")
    rate = float(fps_out) if isinstance(fps_out, Real) else math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise ParameterError(f"fps_out must be a number > 0, got {fps_out!r}")
    n_out = math.floor((t[-1] - t[0]) * rate + 1e-9) + 1
    grid = t[0] + np.arange(n_out) / rate
    left = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
    right = np.minimum(left + 1, len(t) - 1)
    span = t[right] - t[left]
    w = np.divide(grid - t[left], span, out=np.zeros_like(grid), where=span > 0)[:, None]
    a, b = v[left], v[right]
    out = (1.0 - w) * a + w * b
    out = np.where(np.isnan(a), b, np.where(np.isnan(b), a, out))
    return out, grid


def read_fap(path: str | os.PathLike[str]) -> FapFile:
    """Read a FAP file, refusing anything that breaks a rule of FAP.md.

    Lines may end with ``\\r\\n`` and carry trailing spaces (as Xface's own files do); tokens
    are separated by whitespace. Everything else is checked: version ``2.1``, a one-token name,
    integer fps and frame count (> 0), a 68-entry 0/1 mask that never changes and leaves FAPs 1
    and 2 out, frames 0..N-1 in order each with one integer per masked FAP, no comments, no
    blank lines.

    Two writer's rules are not enforced, because files engines play break them: negative
    values of unidirectional FAPs (Xface's own ``joy.fap`` has FAP 3 = -6) and an inner-lip FAP
    without its outer-lip twin (Xface fills it in).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.fap`` file.

    Returns
    -------
    FapFile

    Raises
    ------
    FapFileError
        The file is missing, unreadable or breaks a rule; the message names the line.
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("ascii")
    except OSError as error:
        raise FapFileError(f"cannot read {p} ({error.strerror or error})") from None
    except UnicodeDecodeError as error:
        raise FapFileError(f"{p} is not an ASCII FAP file (byte {error.start})") from None
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()  # the newline that ends the last line

    def fail(line: int, what: str) -> FapFileError:
        return FapFileError(f"{p}, line {line}: {what}")

    rows = [line.rstrip("\r").split() for line in lines]
    for i, (raw, tokens) in enumerate(zip(lines, rows, strict=True), start=1):
        if not tokens:
            raise fail(i, "blank line (Greta pairs lines and loses its place)")
        if raw.lstrip().startswith("#"):
            raise fail(i, "comment line (Greta takes any first line as the header; no comments)")
    if not rows:
        raise FapFileError(f"{p} is empty")
    header = rows[0]
    if len(header) != 4:
        raise fail(1, f"header must be '2.1 <name> <fps> <nframes>', got {len(header)} tokens")
    version, name, fps_text, n_text = header
    if version != FAP_VERSION:
        raise fail(1, f"version {version!r}; only {FAP_VERSION} is read (VREng divides 2.0 by 20)")
    if not (_INT.match(fps_text) and int(fps_text) > 0):
        raise fail(1, f"fps {fps_text!r} must be a positive integer")
    if not (_INT.match(n_text) and int(n_text) > 0):
        raise fail(1, f"frame count {n_text!r} must be an integer > 0")
    n_frames = int(n_text)
    if len(rows) != 1 + 2 * n_frames:
        raise fail(
            len(lines),
            f"the header says {n_frames} frames ({1 + 2 * n_frames} lines), the file has "
            f"{len(rows)} lines",
        )
    mask_tokens: list[str] | None = None
    values = np.empty((n_frames, 0), dtype=np.int64)
    numbers = np.empty(0, dtype=np.int64)
    for frame in range(n_frames):
        at = 2 + 2 * frame  # line number of this frame's mask
        mask_row, value_row = rows[at - 1], rows[at]
        if mask_tokens is None:
            if len(mask_row) != N_FAPS:
                raise fail(at, f"mask has {len(mask_row)} entries, must have {N_FAPS}")
            if any(m not in ("0", "1") for m in mask_row):
                raise fail(at, "mask entries must be 0 or 1")
            if mask_row[0] == "1" or mask_row[1] == "1":
                raise fail(at, "FAP 1 or 2 masked in (Greta and VREng misread them)")
            mask_tokens = mask_row
            numbers = np.flatnonzero(np.array(mask_row) == "1").astype(np.int64) + 1
            values = np.empty((n_frames, len(numbers)), dtype=np.int64)
        elif mask_row != mask_tokens:
            raise fail(at, "mask differs from frame 0's (one constant mask per file)")
        if len(value_row) != 1 + len(numbers):
            raise fail(
                at + 1,
                f"frame {frame} has {len(value_row) - 1} values for {len(numbers)} masked FAPs",
            )
        if value_row[0] != str(frame):
            raise fail(at + 1, f"frame number {value_row[0]!r}, expected {frame}")
        bad = next((tok for tok in value_row[1:] if not _INT.match(tok)), None)
        if bad is not None:
            raise fail(at + 1, f"value {bad!r} is not an integer (visage reads %d)")
        ints = [int(tok) for tok in value_row[1:]]
        if any(abs(x) > _INT32 for x in ints):
            raise fail(at + 1, "a value is beyond 32-bit integers")
        values[frame] = ints
    mask = np.zeros(N_FAPS, dtype=bool)
    mask[numbers - 1] = True
    return FapFile(FAP_VERSION, name, int(fps_text), numbers, values, mask)
