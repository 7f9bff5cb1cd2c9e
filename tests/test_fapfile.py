"""The .fap writer against each engine's parser rules (FAP.md), the strict reader, resampling."""

import re
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facecap.errors import ParameterError
from facecap.process.fapfile import (
    ExportError,
    FapFileError,
    read_fap,
    resample_faps,
    write_fap,
)

SAMPLES = Path("/work/shared/data/fap-samples")
#: What the pipeline writes: jaw, inner and outer lips, brows, cheeks, nose, head; plus the two
#: unidirectional FAPs no marker drives (14, 47), given here to test their clipping.
NUMBERS = [3, *range(4, 14), 14, 15, *range(31, 43), 47, 48, 49, 50, *range(51, 61), 63, 64]
UNIDIRECTIONAL = {3, 14, 41, 42, 47}


class EngineError(Exception):
    """The engine's parser would fail (or crash) on this input."""


class Parsed(NamedTuple):
    version: str
    fps: float
    n_frames: int
    faps: np.ndarray  # (N, 69) float: column i is FAP i (column 0 unused)


# --- test parsers: each applies one engine's rules from FAP.md -----------------------------


def _xface_adjust(f: np.ndarray) -> None:
    """Xface FapFile::adjustFAPs (0-based FAP indexes, as in its code): an inner-lip FAP that is
    0 takes its outer-lip twin's value and the other way round (two of them one way only)."""
    both = [(51, 4), (57, 10), (56, 9), (50, 3), (55, 8), (54, 7), (52, 5), (53, 6)]
    for row in f:
        for a, b in both:
            if row[a + 1] != 0 and row[b + 1] == 0:
                row[b + 1] = row[a + 1]
            if row[b + 1] != 0 and row[a + 1] == 0:
                row[a + 1] = row[b + 1]
        for inner, outer in ((11, 58), (12, 59)):
            if row[inner + 1] != 0 and row[outer + 1] == 0:
                row[outer + 1] = row[inner + 1]


def parse_like_xface(text: str, *, adjust: bool = True) -> Parsed:
    """Xface FapFile::open: whitespace-separated stream reads (``>>``). A line starting with
    ``#`` is skipped only while the stream sits at a line start, i.e. before the header; the
    name goes into a 255-byte buffer; fps is read as float, cast to short; exactly 68 mask ints
    (a 69th is read as the frame number); FAP 1 takes 4 tokens, FAP 2 six, others atof."""
    while text.startswith("#"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    tokens = text.split()
    pos = 0

    def take() -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise EngineError("stream ended inside a record")
        pos += 1
        return tokens[pos - 1]

    def int_(tok: str) -> int:
        if not re.fullmatch(r"[-+]?\d+", tok):  # ``>> int`` stops early, the next read fails
            raise EngineError(f"int read fails on {tok!r}")
        return int(tok)

    version, name = take(), take()
    if len(name.encode()) > 254:
        raise EngineError("name overflows char[255]")
    fps = float(take())
    n = int_(take())
    faps = np.zeros((n, 69))
    while pos < len(tokens):
        mask = [int_(take()) for _ in range(68)]
        row = int_(take())
        if not 0 <= row < n:
            raise EngineError(f"frame {row} out of range: m_FAPs[{row}] crashes")
        for i in range(68):
            if mask[i]:
                count = 4 if i == 0 else 6 if i == 1 else 1
                vals = [take() for _ in range(count)]
                faps[row, i + 1] = float(vals[0]) if i > 1 else 1.0
    if adjust:
        _xface_adjust(faps)
    return Parsed(version, float(int(fps)), n, faps)


def _parse_int_java(tok: str) -> int:
    if not re.fullmatch(r"[-+]?\d+", tok) or not -(2**31) <= int(tok) < 2**31:
        raise EngineError(f"NumberFormatException: {tok!r}")
    return int(tok)


def parse_like_greta(text: str) -> Parsed:
    """Greta AnimationParametersFrameParser: the first line is the header whatever it is (and
    is ignored); then lines are read in pairs, mask and values, by BufferedReader.readLine; every
    token goes through Integer.parseInt, one number per masked FAP, FAPs 1 and 2 included."""
    lines = text.splitlines()
    header, body = lines[0], lines[1:]
    frames: dict[int, np.ndarray] = {}
    for k in range(0, len(body), 2):
        if k + 1 >= len(body):
            raise EngineError("a mask line without its value line (readLine gave null)")
        mask = [_parse_int_java(t) for t in body[k].split()]
        if len(mask) < 68:
            raise EngineError(f"NoSuchElementException: mask has {len(mask)} tokens")
        values = iter(body[k + 1].split())
        try:
            frame = _parse_int_java(next(values))
            row = np.zeros(69)
            for i in range(68):
                if mask[i]:
                    row[i + 1] = _parse_int_java(next(values))
        except StopIteration:
            raise EngineError("NoSuchElementException: too few values") from None
        frames[frame] = row
    n = len(frames)
    if sorted(frames) != list(range(n)):
        raise EngineError(f"frames are not 0..{n - 1}")
    fields = header.split()
    return Parsed(fields[0], 25.0, n, np.array([frames[k] for k in range(n)]))  # 25 fps always


def _atoi(tok: str) -> int:
    m = re.match(r"\s*([-+]?\d+)", tok)
    return int(m.group(1)) if m else 0


def parse_like_vreng(text: str) -> Parsed:
    """VREng Bap::parse: lines split by strtok on spaces only; empty and ``#`` lines skipped; a
    header line's first token picks the type: ``2.0`` divides every value by 20, ``2.1`` by 1;
    then mask lines (68 atoi) and value lines (frame, then one value per masked FAP)."""
    divisor = None
    n = 0
    mask: list[int] | None = None
    frames: list[np.ndarray] = []
    for line in text.split("\n"):
        if line == "" or line.startswith("#"):
            continue
        tokens = [t for t in line.split(" ") if t]
        if tokens[0] in ("2.0", "2.1") and divisor is None:
            divisor = 20.0 if tokens[0] == "2.0" else 1.0
            n = _atoi(tokens[3])
            continue
        if divisor is None:
            raise EngineError("data before the header")
        if mask is None:
            mask = [_atoi(t) for t in tokens[:68]] + [0] * max(0, 68 - len(tokens))
            continue
        row = np.zeros(69)
        values = iter(tokens[1:])
        for i in range(68):
            if mask[i]:
                row[i + 1] = _atoi(next(values, "0")) / divisor
        frames.append(row)
        mask = None
    if divisor is None:
        raise EngineError("no header")
    return Parsed("2.0" if divisor == 20 else "2.1", 0.0, n, np.array(frames))


class _Scanf:
    """fscanf over a text, as the visage|SDK reader does: %d reads an optional sign and digits
    after whitespace and stops at anything else, which the next conversion then meets."""

    def __init__(self, text: str) -> None:
        self.text, self.pos = text, 0

    def _read(self, pattern: str, what: str) -> str:
        m = re.compile(r"\s*(" + pattern + ")").match(self.text, self.pos)
        if not m:
            raise EngineError(f"fscanf {what} fails at {self.text[self.pos : self.pos + 10]!r}")
        self.pos = m.end()
        return m.group(1)

    def d(self) -> int:
        return int(self._read(r"[-+]?\d+", "%d"))

    def s(self) -> str:
        return self._read(r"\S+", "%s")

    def f(self) -> float:
        return float(self._read(r"[-+]?\d+(?:\.\d*)?", "%f"))

    def at_end(self) -> bool:
        return self.text[self.pos :].strip() == ""


def parse_like_visage(text: str) -> Parsed:
    """visage|SDK FBA encoder: ``%f %s %d %d`` header, then per frame 68 ``%d`` mask entries,
    ``%d`` frame number and ``%d`` per masked FAP (integers only)."""
    sc = _Scanf(text)
    version, _name, fps, n = sc.f(), sc.s(), sc.d(), sc.d()
    faps = np.zeros((n, 69))
    for k in range(n):
        mask = [sc.d() for _ in range(68)]
        if sc.d() != k:
            raise EngineError(f"frame {k} out of order")
        for i in range(68):
            if mask[i]:
                faps[k, i + 1] = sc.d()
    if not sc.at_end():
        raise EngineError("data after the last frame")
    return Parsed(f"{version:.1f}", float(fps), n, faps)


ENGINES = [parse_like_xface, parse_like_greta, parse_like_vreng, parse_like_visage]


# --- helpers ------------------------------------------------------------------------------


def expected_ints(numbers, values) -> dict[int, list[int]]:
    """What the file must hold, computed one value at a time: NaN holds the last valid value
    (0 before any), halves round away from zero (Decimal ROUND_HALF_UP), unidirectional >= 0."""
    out = {}
    for j, number in enumerate(numbers):
        last, col = 0.0, []
        for v in values[:, j]:
            last = last if np.isnan(v) else float(v)
            r = int(Decimal(last).quantize(Decimal(1), rounding=ROUND_HALF_UP))
            col.append(max(r, 0) if number in UNIDIRECTIONAL else r)
        out[number] = col
    return out


@pytest.fixture
def take_values():
    """40 frames of FAPs, columns shuffled, NaN stretches in the middle (not at the start, where
    they would become 0 beside a non-zero lip twin and Xface would copy the twin in)."""
    rng = np.random.default_rng(1234)
    numbers = list(rng.permutation(NUMBERS))
    v = rng.normal(0.0, 300.0, (40, len(numbers)))
    v = np.sign(v) * (np.abs(v) + 1.0)  # no value rounds to 0: Xface's twin copy stays idle
    v[10:13, 2] = np.nan
    v[20, 5] = np.nan
    v[25:40, 7] = np.nan  # lost to the end
    v[5, :4] = [2.5, -2.5, 3.5, -0.5 - 1.0]
    return numbers, v


def fap_text(path) -> str:
    return Path(path).read_text(encoding="ascii")


# --- the writer, through each engine -------------------------------------------------------


@pytest.mark.parametrize("parse", ENGINES, ids=lambda f: f.__name__)
def test_each_engine_reads_our_file_with_every_value(tmp_path, take_values, parse):
    numbers, values = take_values
    path = tmp_path / "take.fap"
    write_fap(path, "take 7", 30, numbers, values)
    parsed = parse(fap_text(path))
    want = expected_ints(numbers, values)
    assert parsed.version == "2.1"
    assert parsed.n_frames == len(values)
    assert parsed.faps.shape == (len(values), 69)
    if parse is not parse_like_greta:  # Greta ignores the header (25 fps)
        assert parsed.fps in (30.0, 0.0)  # VREng does not keep it
    for number in range(1, 69):
        got = parsed.faps[:, number]
        assert got.tolist() == want.get(number, [0] * len(values)), f"FAP {number}"


def test_engine_parsers_catch_what_the_rules_forbid(tmp_path, take_values):
    """Each test parser fails (or misreads) on the violation its engine suffers from, so the
    test above could fail."""
    numbers, values = take_values
    path = tmp_path / "take.fap"
    write_fap(path, "take", 30, numbers, values)
    good = fap_text(path)
    lines = good.split("\n")
    # Xface: a 69th mask entry is read as the frame number, and the frame as a value.
    mask = ["0"] * 47 + ["1"] + ["0"] * 20
    one = f"2.1 x 25 1\n{' '.join(mask)}\n0 123\n"
    assert parse_like_xface(one).faps[0, 48] == 123
    with pytest.raises(EngineError):
        parse_like_xface(one.replace("0\n0 123", "0 0\n0 123"))
    # Xface: a comment after the header breaks the stream.
    with pytest.raises(EngineError):
        parse_like_xface("\n".join([lines[0], "# note", *lines[1:]]))
    # Greta: a comment before the header is taken as the header; the pairs shift.
    with pytest.raises(EngineError):
        parse_like_greta("# facecap\n" + good)
    # Greta: FAP 1 masked in with its 4 numbers: one parseInt for it, FAP 48 gets the 2nd.
    viseme = one.replace("\n0 0 0", "\n1 0 0", 1).replace("0 123", "0 3 7 1 50 123")
    assert parse_like_xface(viseme, adjust=False).faps[0, 48] == 123
    assert parse_like_greta(viseme).faps[0, 48] == 7
    # VREng: version 2.0 divides by 20.
    v20 = parse_like_vreng(good.replace("2.1", "2.0", 1))
    assert_allclose(v20.faps * 20, parse_like_vreng(good).faps)
    assert not np.array_equal(v20.faps, parse_like_vreng(good).faps)
    # visage: a decimal value stops %d.
    with pytest.raises(EngineError):
        parse_like_visage(re.sub(r"^(0 -?\d+)", r"\1.5", good, count=1, flags=re.M))


def test_real_xface_files_pass_the_test_parsers():
    """The parsers are not stricter than the engines: Xface's own files get through them."""
    for name in ("joy.fap", "anger.fap"):
        text = (SAMPLES / name).read_text(encoding="ascii")
        ours = read_fap(SAMPLES / name)
        for parse in ENGINES:
            parsed = parse(text)
            assert parsed.n_frames == 108
            if parse is parse_like_xface:
                parsed = parse(text, adjust=False)
            assert parsed.faps[:, ours.numbers].tolist() == ours.values.tolist(), parse.__name__


# --- the writer, rule by rule --------------------------------------------------------------


def test_file_layout_obeys_every_line_rule(tmp_path, take_values):
    numbers, values = take_values
    path = tmp_path / "take.fap"
    write_fap(path, "take", 30, numbers, values)
    raw = path.read_bytes()
    assert raw.endswith(b"\n") and not raw.endswith(b"\n\n") and b"\r" not in raw
    lines = raw.decode("ascii").split("\n")[:-1]
    assert lines[0] == f"2.1 take 30 {len(values)}"
    assert len(lines) == 1 + 2 * len(values)  # frame count = header
    masks, rows = lines[1::2], lines[2::2]
    assert len(set(masks)) == 1  # one constant mask
    mask = masks[0].split(" ")
    assert len(mask) == 68 and set(mask) <= {"0", "1"}
    assert [i + 1 for i, m in enumerate(mask) if m == "1"] == sorted(NUMBERS)
    assert mask[0] == mask[1] == "0"
    for k, row in enumerate(rows):
        tokens = row.split(" ")
        assert tokens[0] == str(k)
        assert len(tokens) == 1 + len(NUMBERS)
        assert all(re.fullmatch(r"-?\d+", t) for t in tokens)
    assert not any(line.strip() == "" or line.startswith("#") for line in lines)


def test_round_trip_write_read(tmp_path, take_values):
    numbers, values = take_values
    path = tmp_path / "take.fap"
    write_fap(path, "take", 30, numbers, values)
    f = read_fap(path)
    want = expected_ints(numbers, values)
    assert (f.version, f.name, f.fps) == ("2.1", "take", 30)
    assert f.numbers.tolist() == sorted(NUMBERS)
    assert f.mask.shape == (68,) and f.mask.sum() == len(NUMBERS)
    assert f.values.tolist() == [list(r) for r in zip(*[want[n] for n in f.numbers], strict=True)]
    # ... and writing what was read gives the same file.
    again = tmp_path / "again.fap"
    write_fap(again, f.name, f.fps, f.numbers, f.values.astype(float))
    assert again.read_bytes() == path.read_bytes()


def test_unidirectional_faps_are_clipped_at_zero_and_others_keep_their_sign(tmp_path):
    numbers = [3, 14, 41, 42, 47, 15, 48]
    values = np.array([[-7.0] * 7, [7.0] * 7, [-0.4] * 7])
    write_fap(tmp_path / "u.fap", "u", 25, numbers, values)
    f = read_fap(tmp_path / "u.fap")
    assert f.numbers.tolist() == [3, 14, 15, 41, 42, 47, 48]
    uni = np.isin(f.numbers, [3, 14, 41, 42, 47])
    assert f.values[:, uni].tolist() == [[0] * 5, [7] * 5, [0] * 5]
    assert f.values[:, ~uni].tolist() == [[-7, -7], [7, 7], [0, 0]]


def test_halves_round_away_from_zero(tmp_path):
    v = np.array([0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 0.49, -0.51, 1e6 + 0.5])[:, None]
    write_fap(tmp_path / "r.fap", "r", 25, [48], v)
    assert read_fap(tmp_path / "r.fap").values[:, 0].tolist() == [
        1,
        2,
        3,
        -1,
        -2,
        -3,
        0,
        -1,
        1_000_001,
    ]


def test_lost_values_hold_the_last_valid_one(tmp_path):
    nan = np.nan
    v = np.array([[nan, 1.0], [nan, nan], [5.4, 2.0], [nan, nan], [-2.5, nan], [nan, 4.0]])
    before = v.copy()
    write_fap(tmp_path / "h.fap", "h", 25, [15, 48], v)
    f = read_fap(tmp_path / "h.fap")
    assert f.values.tolist() == [[0, 1], [0, 1], [5, 2], [5, 2], [-3, 2], [-3, 4]]
    assert np.array_equal(v, before, equal_nan=True)  # the input is not modified


def test_name_with_spaces_becomes_one_token(tmp_path):
    write_fap(tmp_path / "n.fap", "  take 3\tleft  side é ", 25, [48], np.zeros((2, 1)))
    header = fap_text(tmp_path / "n.fap").split("\n")[0]
    assert header == "2.1 take_3_left_side_ 25 2"
    assert read_fap(tmp_path / "n.fap").name == "take_3_left_side_"
    with pytest.raises(ParameterError, match="empty"):
        write_fap(tmp_path / "e.fap", " \t", 25, [48], np.zeros((2, 1)))


@pytest.mark.parametrize("number", [1, 2])
def test_viseme_and_expression_faps_are_refused(tmp_path, number):
    with pytest.raises(ValueError, match=r"FAPs 1 \(viseme\) and 2 \(expression\)"):
        write_fap(tmp_path / "x.fap", "x", 25, [number, 48], np.zeros((3, 2)))
    assert not list(tmp_path.iterdir())


def test_inner_and_outer_lip_faps_come_in_pairs(tmp_path):
    with pytest.raises(ParameterError, match="FAP 51 is given without FAP 4"):
        write_fap(tmp_path / "l.fap", "l", 25, [51, 52, 5], np.ones((2, 3)))
    write_fap(tmp_path / "l.fap", "l", 25, [51, 4], np.array([[0.0, 9.0], [8.0, 9.0]]))
    assert read_fap(tmp_path / "l.fap").numbers.tolist() == [4, 51]
    # Why: with only the outer lip written, Xface moves the inner lip too.
    only_outer = fap_text(tmp_path / "l.fap")
    assert parse_like_xface(only_outer).faps[0, 4] == 9.0  # FAP 4's twin 51 was 0: copied


@pytest.mark.parametrize(
    ("numbers", "values", "fps", "match"),
    [
        ([48], np.full((2, 1), np.inf), 25, "infinite at frame 0"),
        ([48], np.full((2, 1), 3e9), 25, "beyond 32-bit"),
        ([48, 49], np.zeros((2, 1)), 25, "one per values column"),
        ([48, 48], np.zeros((2, 2)), 25, "repeat"),
        ([69], np.zeros((2, 1)), 25, "3..68"),
        ([], np.zeros((2, 0)), 25, "no FAPs"),
        ([48], np.zeros((0, 1)), 25, "no frames"),
        ([48], np.zeros(4), 25, r"\(frames, FAPs\)"),
        ([48], np.zeros((2, 1)), 29.97, "positive integer"),
        ([48], np.zeros((2, 1)), 0, "positive integer"),
        ([48], np.zeros((2, 1)), True, "positive integer"),
    ],
)
def test_bad_arguments_are_refused(tmp_path, numbers, values, fps, match):
    with pytest.raises(ParameterError, match=match):
        write_fap(tmp_path / "b.fap", "b", fps, numbers, values)


def test_fps_given_as_whole_float_is_accepted(tmp_path):
    write_fap(tmp_path / "f.fap", "f", 25.0, [48], np.zeros((1, 1)))
    assert read_fap(tmp_path / "f.fap").fps == 25


def test_written_atomically(tmp_path):
    path = tmp_path / "a.fap"
    path.write_text("old")
    with pytest.raises(ParameterError):
        write_fap(path, "a", 25, [1], np.zeros((1, 1)))
    assert path.read_text() == "old"
    write_fap(path, "a", 25, [48], np.zeros((1, 1)))
    assert read_fap(path).values.tolist() == [[0]]
    assert [p.name for p in tmp_path.iterdir()] == ["a.fap"]  # no temporary left
    with pytest.raises(ExportError, match="missing"):
        write_fap(tmp_path / "missing" / "a.fap", "a", 25, [48], np.zeros((1, 1)))


# --- the reader ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["joy.fap", "anger.fap"])
def test_real_xface_samples_read(name):
    f = read_fap(SAMPLES / name)
    raw = (SAMPLES / name).read_text(encoding="ascii").splitlines()
    assert (f.version, f.fps, len(f.values)) == ("2.1", 25, 108)
    assert f.name == raw[0].split()[1]
    assert f.mask.shape == (68,)
    assert f.values.shape == (108, f.mask.sum())
    assert f.numbers.tolist() == (np.flatnonzero(f.mask) + 1).tolist()
    for k in range(108):
        tokens = raw[2 + 2 * k].split()
        assert len(tokens) - 1 == f.mask.sum()
        assert [int(t) for t in tokens[1:]] == f.values[k].tolist()


def _sample(tmp_path, text: str) -> Path:
    path = tmp_path / "bad.fap"
    path.write_bytes(text.encode("ascii"))
    return path


MASK = " ".join(["0"] * 47 + ["1", "1"] + ["0"] * 19)  # FAPs 48, 49


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        (f"2.0 x 25 1\n{MASK}\n0 1 2\n", 1, "version '2.0'"),
        (f"2.1 x 25\n{MASK}\n0 1 2\n", 1, "3 tokens"),
        (f"2.1 x 25.5 1\n{MASK}\n0 1 2\n", 1, "fps '25.5'"),
        (f"2.1 x 25 2\n{MASK}\n0 1 2\n", 3, "says 2 frames"),
        (f"2.1 x 25 1\n{MASK} 0\n0 1 2\n", 2, "69 entries"),
        (f"2.1 x 25 1\n{MASK.replace('1', '2', 1)}\n0 1 2\n", 2, "0 or 1"),
        ("2.1 x 25 1\n1" + MASK[1:] + "\n0 9 9 9\n", 2, "FAP 1 or 2"),
        (f"2.1 x 25 2\n{MASK}\n0 1 2\n{MASK[:-1]}1\n1 1 2 3\n", 4, "differs"),
        (f"2.1 x 25 1\n{MASK}\n0 1\n", 3, "1 values for 2"),
        (f"2.1 x 25 1\n{MASK}\n0 1 2.5\n", 3, "'2.5' is not an integer"),
        (f"2.1 x 25 1\n{MASK}\n1 1 2\n", 3, "frame number '1', expected 0"),
        (f"2.1 x 25 1\n{MASK}\n\n0 1 2\n", 3, "blank line"),
        (f"# made by hand\n2.1 x 25 1\n{MASK}\n0 1 2\n", 1, "comment"),
        (f"2.1 x 25 1\n{MASK}\n0 1 2\n\n", 4, "blank line"),
    ],
)
def test_reader_names_the_line_and_the_fault(tmp_path, text, line, match):
    path = _sample(tmp_path, text)
    with pytest.raises(FapFileError, match=rf"bad\.fap, line {line}: .*{match}"):
        read_fap(path)


def test_reader_accepts_crlf_and_trailing_spaces(tmp_path):
    path = _sample(tmp_path, f"2.1 x 25 1\r\n{MASK} \r\n0 -1 2 \r\n")
    f = read_fap(path)
    assert f.numbers.tolist() == [48, 49] and f.values.tolist() == [[-1, 2]]


def test_reader_errors_on_missing_or_binary_file(tmp_path):
    with pytest.raises(FapFileError, match="cannot read"):
        read_fap(tmp_path / "none.fap")
    (tmp_path / "bin.fap").write_bytes(b"2.1 \xff")
    with pytest.raises(FapFileError, match="not an ASCII"):
        read_fap(tmp_path / "bin.fap")


# --- resampling ----------------------------------------------------------------------------


def test_resampling_30_to_25_fps_keeps_a_sine():
    f_hz, amp = 1.3, 200.0
    t = np.arange(90) / 30.0
    v = np.stack([amp * np.sin(2 * np.pi * f_hz * t), amp * np.cos(2 * np.pi * f_hz * t)], 1)
    out, grid = resample_faps(v, t, 25)
    assert len(grid) == 75  # 0 .. 2.96 s
    assert_allclose(grid, np.arange(75) / 25.0, atol=1e-12)
    # Linear interpolation's error bound: amplitude * (2 pi f)^2 * dt^2 / 8.
    bound = amp * (2 * np.pi * f_hz) ** 2 * (1 / 30.0) ** 2 / 8
    truth = np.stack(
        [amp * np.sin(2 * np.pi * f_hz * grid), amp * np.cos(2 * np.pi * f_hz * grid)], 1
    )
    err = np.abs(out - truth).max()
    assert err <= bound
    assert err > bound / 10  # the grids differ: values are interpolated, not copied
    assert_allclose(out[::5], v[::6], atol=1e-9)  # every 5th output lands on every 6th input


def test_resampling_starts_at_the_first_time_and_follows_jittered_times():
    rng = np.random.default_rng(1234)
    t = 12.0 + np.arange(60) / 30.0 + rng.uniform(-0.003, 0.003, 60)
    v = (3.0 * t - 1.0)[:, None]  # linear: interpolation is exact
    out, grid = resample_faps(v, t, 25.0)
    assert grid[0] == t[0] and grid[-1] <= t[-1] < grid[-1] + 1 / 25
    assert_allclose(out[:, 0], 3.0 * grid - 1.0, atol=1e-9)


def test_resampling_is_nan_aware():
    t = np.arange(10) / 30.0
    v = np.arange(10.0)[:, None].repeat(2, 1)
    v[3:7, 0] = np.nan
    v[:, 1] = np.nan
    before = v.copy()
    out, grid = resample_faps(v, t, 25)
    i = np.searchsorted(t, grid, side="right") - 1  # left neighbour of each output
    both = ~np.isnan(v[i, 0]) & ~np.isnan(v[np.minimum(i + 1, 9), 0])
    assert_allclose(out[both, 0], grid[both] * 30.0, atol=1e-9)
    inside_gap = (grid > t[3]) & (grid < t[6])  # both neighbours lost
    assert inside_gap.any() and np.isnan(out[inside_gap, 0]).all()
    edge = (grid > t[2]) & (grid < t[3])  # only the left neighbour is valid
    assert edge.any() and (out[edge, 0] == 2.0).all()
    assert np.isnan(out[:, 1]).all()
    assert np.array_equal(v, before, equal_nan=True)


@pytest.mark.parametrize(
    ("times", "fps", "match"),
    [
        (np.array([0.0, 0.0, 0.1]), 25, "strictly increasing"),
        (np.array([0.0, 0.1]), 25, "must match"),
        (np.array([0.0, 0.1, 0.2]), 0, "fps_out"),
        (np.array([0.0, 0.1, 0.2]), "25", "fps_out"),
    ],
)
def test_resampling_refuses_bad_input(times, fps, match):
    with pytest.raises(ParameterError, match=match):
        resample_faps(np.zeros((3, 1)), times, fps)
