"""Rows of numbers as text, written exactly as Python's %-format writes them, in one compiled loop.

The CSV and JSON writers of `facecap.outputs` format about a million numbers a minute of video;
Python's ``"%.3f" % v`` costs a few hundred ns each. A `RowTemplate` is a row's text with slots:
``%.Nf`` (N decimals, correctly rounded from the binary value, ties to even — what ``%`` and
f-strings do), ``%d`` (an integral value) and ``%s`` (one of a few words, by index). A NaN
number is written as the template's `nan_text` (empty in a CSV, ``null`` in JSON). Numbers the
compiled loop does not write exactly as ``%`` would — ±inf, and magnitudes of 2**52 / 10**N and
more — are written by ``%`` itself (the row's ``nan`` then replaced as the writers always did).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["RowTemplate"]

#: A slot of a template: ``%d``, ``%s`` or ``%.Nf`` with N of 0-9.
_SLOT = re.compile(r"%(d|s|\.[0-9]f)")
#: Slot kinds in `RowTemplate.kinds` besides N ≥ 0 (decimals of ``%.Nf``).
_INTEGER, _WORD = -1, -2
_POW10 = 10.0 ** np.arange(10)
#: Veltkamp's splitting constant for float64 (2**27 + 1).
_SPLIT = 134217729.0
#: Below this, a scaled value, its integer part and the half between integers are exact.
_EXACT = 2.0**52
#: Scratch text of one call of the compiled loop, at most (bytes).
_BLOCK_BYTES = 16 << 20


@njit(cache=True, nogil=True, inline="always")
def _product_error(a: float, b: float, p: float) -> float:
    """a·b − p exactly, for p = fl(a·b) (Dekker's two-product; no fused multiply-add needed)."""
    t = _SPLIT * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLIT * b
    bh = t - (t - b)
    bl = b - bh
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl


@njit(cache=True, nogil=True, inline="always")
def _put_int(out: np.ndarray, at: int, n: int) -> int:
    """Write the decimal digits of n ≥ 0 at out[at:]; return the end."""
    k = 1
    while k * 10 <= n:
        k *= 10
    while k > 0:
        out[at] = 48 + n // k
        n %= k
        k //= 10
        at += 1
    return at


@njit(cache=True, nogil=True)
def _render(
    values: np.ndarray,
    literals: np.ndarray,
    literal_starts: np.ndarray,
    kinds: np.ndarray,
    nan_text: np.ndarray,
    words: np.ndarray,
    word_lengths: np.ndarray,
    row_bytes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every row of `values` (R, S) through the template (see `RowTemplate`).

    Returns the text (uint8), each row's end in it (R,) and (R,) bool, rows to write with ``%``
    instead (their text here is empty).
    """
    rows, slots = values.shape
    out = np.empty(rows * row_bytes, np.uint8)
    ends = np.empty(rows, np.int64)
    redo = np.zeros(rows, np.bool_)
    at = 0
    for r in range(rows):
        start = at
        for s in range(slots + 1):
            for i in range(literal_starts[s], literal_starts[s + 1]):
                out[at] = literals[i]
                at += 1
            if s == slots:
                break
            v = values[r, s]
            kind = kinds[s]
            if kind == _WORD:
                w = int(v)
                for i in range(word_lengths[w]):
                    out[at] = words[w, i]
                    at += 1
                continue
            if np.isnan(v):
                for i in range(len(nan_text)):
                    out[at] = nan_text[i]
                    at += 1
                continue
            a = abs(v)
            if kind == _INTEGER:
                if not a < _EXACT:
                    redo[r] = True
                    break
                if v < 0 and a >= 1.0:
                    out[at] = 45  # '-'
                    at += 1
                at = _put_int(out, at, int(a))
                continue
            scale = _POW10[kind]
            p = a * scale
            if not p < _EXACT:  # also ±inf
                redo[r] = True
                break
            n = np.floor(p)
            half = n + 0.5
            if p > half:
                n += 1.0
            elif p == half:
                e = _product_error(a, scale, p)  # where the exact value lies about the tie
                if e > 0.0 or (e == 0.0 and n % 2.0 == 1.0):
                    n += 1.0
            if v < 0.0 or (v == 0.0 and np.copysign(1.0, v) < 0.0):
                out[at] = 45  # '-', also before a value that rounds to zero
                at += 1
            m = int(n)
            unit = int(scale)
            at = _put_int(out, at, m // unit)
            if kind > 0:
                out[at] = 46  # '.'
                at += 1
                frac = m % unit
                k = unit // 10
                while k > 0:
                    out[at] = 48 + frac // k
                    frac %= k
                    k //= 10
                    at += 1
        if redo[r]:
            at = start
        ends[r] = at
    return out[:at], ends, redo


@dataclass(frozen=True)
class _Compiled:
    """A template as `_render` takes it: the literal texts one after another (uint8) and where
    each starts (S + 2,), each slot's kind (S,: decimals, `_INTEGER` or `_WORD`), the NaN text,
    the words ((V, W) uint8, zero-padded) and their lengths (V,), and the most bytes a row
    can take."""

    literals: np.ndarray
    literal_starts: np.ndarray
    kinds: np.ndarray
    nan_text: np.ndarray
    words: np.ndarray
    word_lengths: np.ndarray
    row_bytes: int


class RowTemplate:
    """A row's text with slots, compiled once (see the module notes).

    Parameters
    ----------
    template : str
        ``%d``, ``%s`` and ``%.Nf`` slots (N ≤ 9) in literal text (no other ``%``).
    nan_text : str
        What a NaN number is written as.
    words : sequence of str
        The words ``%s`` slots choose from (by index).

    Raises
    ------
    ValueError
        The template has another kind of ``%``.
    """

    def __init__(self, template: str, nan_text: str = "", words: Sequence[str] = ()) -> None:
        self.template, self.nan_text, self.words = template, nan_text, list(words)
        parts = _SLOT.split(template)  # literal, slot, literal, …, literal
        literals = [p.encode("utf-8") for p in parts[0::2]]
        if any(b"%" in lit for lit in literals):
            raise ValueError(f"template {template!r}: only %d, %s and %.Nf slots")
        kinds = [_INTEGER if g == "d" else (_WORD if g == "s" else int(g[1])) for g in parts[1::2]]
        encoded = [w.encode("utf-8") for w in self.words]
        width = max((len(w) for w in encoded), default=0)
        table = np.zeros((max(len(encoded), 1), max(width, 1)), np.uint8)
        for i, w in enumerate(encoded):
            table[i, : len(w)] = np.frombuffer(w, np.uint8)
        nan = nan_text.encode("utf-8")
        starts = np.cumsum([0] + [len(x) for x in literals])
        # A slot's longest text: sign, 16 integer digits (< 2**52), point, 9 decimals; or a word.
        longest = max(width, len(nan), 27)
        self._compiled = _Compiled(
            literals=np.frombuffer(b"".join(literals), np.uint8).copy(),
            literal_starts=starts.astype(np.int64),
            kinds=np.asarray(kinds, np.int64),
            nan_text=np.frombuffer(nan, np.uint8).copy(),
            words=table,
            word_lengths=np.asarray([len(w) for w in encoded] or [0], np.int64),
            row_bytes=int(starts[-1]) + len(kinds) * longest,
        )

    @property
    def slots(self) -> int:
        return len(self._compiled.kinds)

    def _python(self, row: Sequence[float]) -> str:
        """One row as ``%`` writes it (`nan` fields then replaced)."""
        args = [
            self.words[int(v)] if k == _WORD else (int(v) if k == _INTEGER else v)
            for v, k in zip(row, self._compiled.kinds.tolist(), strict=True)
        ]
        return _NAN_WORD.sub(self.nan_text, self.template % tuple(args))

    def rows(self, values: np.ndarray) -> tuple[bytes, np.ndarray]:
        """The text of every row of `values` ((R, slots) float64: numbers, and a ``%s`` slot's
        word index), and each row's end (R,) in it."""
        v = np.ascontiguousarray(values, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != self.slots:
            raise ValueError(f"values of shape {v.shape}; the template has {self.slots} slots")
        block = max(_BLOCK_BYTES // self._compiled.row_bytes, 1)  # bounded scratch memory
        texts, ends, at = [], [], 0
        for a in range(0, len(v), block):
            text, end = self._block(v[a : a + block])
            texts.append(text)
            ends.append(end + at)
            at += len(text)
        return b"".join(texts), (np.concatenate(ends) if ends else np.empty(0, np.int64))

    def _block(self, v: np.ndarray) -> tuple[bytes, np.ndarray]:
        c = self._compiled
        text, ends, redo = _render(
            v,
            c.literals,
            c.literal_starts,
            c.kinds,
            c.nan_text,
            c.words,
            c.word_lengths,
            c.row_bytes,
        )
        if not redo.any():
            return text.tobytes(), ends
        pieces, starts = [], [0, *ends[:-1].tolist()]
        for r in range(len(v)):
            row = text[starts[r] : ends[r]].tobytes()
            pieces.append(self._python(v[r].tolist()).encode("utf-8") if redo[r] else row)
        return b"".join(pieces), np.cumsum([len(p) for p in pieces]).astype(np.int64)

    def text(self, values: np.ndarray) -> bytes:
        """All rows of `values`, one after another."""
        return self.rows(values)[0]


#: ``nan`` as ``%`` writes a NaN, where it is a whole value (after a comma, colon or line).
_NAN_WORD = re.compile(r"(?<![^,:\n{\[])nan(?=[,}\]\n]|$)")
