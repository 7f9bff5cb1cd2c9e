"""The compiled row formatter writes exactly what Python's %-format writes."""

import re

import numpy as np
import pytest

from facecap.fixedfmt import RowTemplate

NAN = re.compile(r"(?<![^,\n])nan(?=[,\n]|$)")


def awkward(rng: np.random.Generator, n: int) -> np.ndarray:
    """Values at and about rounding ties, tiny, signed zeros, huge, NaN and infinities."""
    kind = rng.integers(0, 7, n)
    v = rng.normal(0, 300, n)
    v = np.where(kind == 1, rng.integers(-4000, 4000, n) / 16.0, v)  # exact binary ties
    v = np.where(kind == 2, rng.integers(-40000, 40000, n) / 2.0 ** rng.integers(1, 14, n), v)
    near = np.round(rng.normal(0, 50, n), 3) + 5e-4  # the double nearest a decimal tie ...
    v = np.where(kind == 3, near, v)
    v = np.where(kind == 4, np.nextafter(near, rng.choice([-np.inf, np.inf], n)), v)  # ... beside
    special = [np.nan, -0.0, 0.0, -1e-9, 1e-9, 1e15, -1e15, np.inf, -np.inf, 4.5e15, 2.0**53]
    v = np.where(kind == 5, rng.choice(special, n), v)
    return np.where(kind == 6, rng.normal(0, 1e-3, n), v)


def test_rows_are_what_percent_format_writes():
    rng = np.random.default_rng(1234)
    template = "%d,%.6f,%s,%.3f,%.3f,%.0f,%.1f,%.4f,%.9f\n"
    words = ["tracked", "lost", "ü"]
    n = 20000
    values = np.stack(
        [
            rng.integers(-5, 10**7, n).astype(float),
            rng.uniform(0, 4000, n),
            rng.integers(0, 3, n).astype(float),
            *(awkward(rng, n) for _ in range(6)),
        ],
        axis=1,
    )
    expected = "".join(
        NAN.sub("", template % (int(r[0]), r[1], words[int(r[2])], *r[3:])) for r in values.tolist()
    )
    text, ends = RowTemplate(template, "", words).rows(values)
    assert text.decode() == expected
    lines = expected.splitlines(keepends=True)
    assert ends.tolist() == np.cumsum([len(x.encode()) for x in lines]).tolist()


def test_nan_text_and_json_like_templates():
    rows = RowTemplate('{"frame":%d,"a":%.2f}', "null").rows(np.array([[3, np.nan], [4, -0.004]]))
    assert rows[0] == b'{"frame":3,"a":null}{"frame":4,"a":-0.00}'
    assert rows[1].tolist() == [20, 41]


def test_a_template_with_other_slots_is_refused():
    with pytest.raises(ValueError, match=r"only %d, %s and %\.Nf"):
        RowTemplate("%5.2f,%d")
    with pytest.raises(ValueError, match="slots"):
        RowTemplate("%d,%d").rows(np.zeros((2, 3)))


def test_rows_written_in_blocks_are_the_same(monkeypatch):
    import facecap.fixedfmt as fixedfmt

    rng = np.random.default_rng(7)
    values = rng.normal(0, 100, (1000, 3))
    values[[5, 500, 999], 1] = [np.inf, np.nan, -np.inf]  # rows left to %
    template = RowTemplate("%.3f,%.4f,%d\n")
    whole = template.rows(values)
    monkeypatch.setattr(fixedfmt, "_BLOCK_BYTES", 1000)  # a dozen rows a block
    text, ends = template.rows(values)
    assert text == whole[0] and ends.tolist() == whole[1].tolist()
    assert b"inf" in text
    empty, no_ends = template.rows(np.empty((0, 3)))
    assert empty == b"" and len(no_ends) == 0
