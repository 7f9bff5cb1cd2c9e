"""Plain CSV tables read fast: one compiled loop (numba, as `facecap.process.kernels`) splits the
text into fields, NumPy matches the text columns against their few words; a number is the
correctly rounded value of its text (as ``float``). `facecap.load` reads a take's tables with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from facecap.errors import LoadError

__all__ = ["Csv"]


#: Exact powers of ten (10**22 is the last a float64 holds exactly).
_POW10 = 10.0 ** np.arange(23)


@njit(cache=True, nogil=True)
def _tokenize(
    buf: np.ndarray, slots: np.ndarray, rows: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Split `buf` (uint8: `rows` lines, each but the last ending with ``\\n``) into C =
    len(slots) comma-separated fields; column j is text if slots[j] ≥ 0 (its index among the
    T text columns), else a number.

    Returns values (rows, C) float64 (NaN for empty and text fields), odd (rows, C) bool (a
    number not of the form ``[-+]digits[.digits]`` with at most 15 digits: the caller parses
    it), spans (rows, T, 2) int64, each text field's [start, end), line starts (rows + 1,),
    and the first line with too few or too many fields (-1 if none).
    """
    ncols, n = len(slots), len(buf)
    values = np.full((rows, ncols), np.nan)
    odd = np.zeros((rows, ncols), np.bool_)
    spans = np.zeros((rows, max(slots.max() + 1, 0), 2), np.int64)
    starts = np.zeros(rows + 1, np.int64)
    starts[rows] = n + 1
    row, col, start = 0, 0, 0
    for i in range(n + 1):
        c = buf[i] if i < n else 10  # the buffer's end ends its last line
        if c != 44 and c != 10:  # neither ',' nor '\n'
            continue
        end = i - 1 if c == 10 and i > start and buf[i - 1] == 13 else i  # '\r\n'
        if col >= ncols:
            return values, odd, spans, starts, row
        if slots[col] >= 0:
            spans[row, slots[col], 0] = start
            spans[row, slots[col], 1] = end
        elif end > start:
            j, negative = start, False
            if buf[j] == 45 or buf[j] == 43:  # '-', '+'
                negative = buf[j] == 45
                j += 1
            mantissa, digits, decimals, dot, plain = 0, 0, 0, False, True
            while j < end:
                d = buf[j]
                if 48 <= d <= 57:
                    mantissa = mantissa * 10 + (d - 48)
                    digits += 1
                    if dot:
                        decimals += 1
                elif d == 46 and not dot:
                    dot = True
                else:
                    plain = False
                    break
                j += 1
            if plain and 0 < digits <= 15:
                # An integer below 2**53 divided by an exact power of ten: correctly rounded.
                v = mantissa / _POW10[decimals]
                values[row, col] = -v if negative else v
            else:
                odd[row, col] = True
        col += 1
        start = i + 1
        if c == 10:
            if col != ncols:
                return values, odd, spans, starts, row
            row += 1
            col = 0
            if row < rows:
                starts[row] = start
    return values, odd, spans, starts, -1


@njit(cache=True, nogil=True)
def _match(
    buf: np.ndarray, spans: np.ndarray, words: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """(R,) the index in `words` ((V, W) uint8, zero-padded; `lengths` (V,)) of each text field
    (`spans` (R, 2) into `buf`), -1 for none."""
    out = np.full(len(spans), -1, np.int64)
    for r in range(len(spans)):
        a, length = spans[r, 0], spans[r, 1] - spans[r, 0]
        for v in range(len(words)):
            if lengths[v] != length:
                continue
            k = 0
            while k < length and buf[a + k] == words[v, k]:
                k += 1
            if k == length:
                out[r] = v
                break
    return out


@dataclass(frozen=True, eq=False)
class Csv:
    """A plain CSV file (a header line, comma-separated fields, no quotes) read column-wise.

    Row r is data line r (line r + 2 of the file)."""

    path: Path
    columns: list[str]
    numbers: dict[str, np.ndarray]  # each numeric column (R,), NaN where empty
    body: np.ndarray  # uint8 view of the file after its header line
    spans: dict[str, np.ndarray]  # each text column's (R, 2) [start, end) in body
    starts: np.ndarray  # (R + 1,) each line's start in body

    @classmethod
    def read(cls, path: Path, *, text: Sequence[str] = ()) -> Csv:
        """Read `path`; columns named in `text` are kept as text, every other one a number.

        Raises
        ------
        LoadError : unreadable, empty, quoted, a line with too few or too many fields, or a
            field that is not a number.
        """
        try:
            data = path.read_bytes()
        except OSError as e:
            raise LoadError(f"cannot read {path} ({e.strerror or e})") from None
        newline = data.find(b"\n")
        head = data if newline < 0 else data[:newline]
        if not head.strip():
            raise LoadError(f"{path} is empty (no header line); process the take again")
        try:
            columns = head.decode("utf-8").rstrip("\r").split(",")
        except UnicodeDecodeError:
            raise LoadError(f"{path} is not a text (CSV) file; process the take again") from None
        offset = len(data) if newline < 0 else newline + 1
        end = len(data)
        while end > offset and data[end - 1] in (10, 13):  # blank lines at the end left out
            end -= 1
        quote = data.find(b'"', offset, end)
        if quote >= 0:
            line = data.count(b"\n", 0, quote) + 1
            raise LoadError(
                f"{path}, line {line}: quoted fields; facecap reads "
                f"the plain CSV it writes (a file re-saved by another program may not be): "
                f"process the take again"
            )
        rows = data.count(b"\n", offset, end) + 1 if end > offset else 0
        body = np.frombuffer(data, np.uint8, count=end - offset, offset=offset)
        text_columns = [c for c in columns if c in text]
        slots = np.array([text_columns.index(c) if c in text else -1 for c in columns], np.int64)
        values, odd, spans, starts, bad = _tokenize(body, slots, rows)
        table = cls(path, columns, {}, body, {}, starts)
        if bad >= 0:
            fields = table.line(bad).count(",") + 1
            raise LoadError(
                f"{path}, line {bad + 2}: {fields} fields where the header has {len(columns)} "
                f"(a truncated or edited file); process the take again"
            )
        for r, c in np.argwhere(odd):
            values[r, c] = table._float(int(r), int(c))
        for j, name in enumerate(columns):
            if slots[j] >= 0:
                table.spans[name] = spans[:, slots[j]]
            else:
                table.numbers[name] = values[:, j]
        return table

    def line(self, row: int) -> str:
        """Data row `row`'s text."""
        start = int(self.starts[row])
        text = self.body[start : start + (1 << 16)].tobytes().partition(b"\n")[0]
        return text.decode("utf-8", "replace").rstrip("\r")

    def _float(self, row: int, col: int) -> float:
        text = self.line(row).split(",")[col]
        try:
            return float(text)
        except ValueError:
            raise LoadError(
                f"{self.path}, line {row + 2}: {self.columns[col]} = {text!r} is not a number; "
                f"process the take again"
            ) from None

    def integers(self, name: str) -> np.ndarray:
        """Column `name` as int64 (every value must be a whole number)."""
        v = self.numbers[name]
        bad = np.flatnonzero(~np.isfinite(v) | (v != np.round(v)))
        if len(bad):
            r = int(bad[0])
            text = self.line(r).split(",")[self.columns.index(name)]
            raise LoadError(
                f"{self.path}, line {r + 2}: {name} = {text!r} is not a whole number; process "
                f"the take again"
            )
        return v.astype(np.int64)

    def words(self, name: str, vocabulary: Sequence[str]) -> np.ndarray:
        """(R,) each row's index in `vocabulary` of its text in column `name`.

        Raises
        ------
        LoadError : a row's text is not in `vocabulary` (names the line).
        """
        encoded = [w.encode("utf-8") for w in vocabulary]
        words = np.zeros((len(encoded), max(map(len, encoded), default=0)), np.uint8)
        for v, w in enumerate(encoded):
            words[v, : len(w)] = np.frombuffer(w, np.uint8)
        lengths = np.array([len(w) for w in encoded], np.int64)
        index = _match(self.body, self.spans[name], words, lengths)
        if (index < 0).any():
            r = int(np.flatnonzero(index < 0)[0])
            text = self.line(r).split(",")[self.columns.index(name)]
            raise LoadError(
                f"{self.path}, line {r + 2}: {name} {text!r} is not one of "
                f"{', '.join(vocabulary)}; process the take again"
            )
        return index

    def first_words(self, name: str, *, key: str) -> tuple[str, ...]:
        """The texts of column `name` in the rows whose `key` is the first row's, in order
        (a tracks file's marker names, from its first frame).

        Raises
        ------
        LoadError : no rows, or a text repeated among them.
        """
        k = self.numbers[key]
        if not len(k):
            raise LoadError(f"{self.path} has no rows; process the take again")
        rows = np.flatnonzero(k == k[0])
        texts = tuple(
            self.body[a:b].tobytes().decode("utf-8", "replace")
            for a, b in self.spans[name][rows].tolist()
        )
        if len(set(texts)) < len(texts):
            raise LoadError(
                f"{self.path}: {key} {k[0]:g} names a {name} twice; process the take again"
            )
        return texts
