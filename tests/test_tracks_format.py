"""tracks.csv formatted a row at a time (faps.csv alike): numbers as Python formats each one,
NaN fields empty, names and other text untouched."""

import numpy as np

from facecap.process.export import NAN_FIELD, write_tracks


def test_nan_fields_are_emptied_but_not_names_or_numbers():
    assert NAN_FIELD.sub("", "nan,1.0,nan\nnan,banana,nan") == ",1.0,\n,banana,"
    assert NAN_FIELD.sub("", "0,0.1,m,nan,-nan,inf") == "0,0.1,m,,-nan,inf"


def test_tracks_csv_leaves_lost_points_empty_and_keeps_a_marker_named_nan(tmp_path):
    xy = np.array([[[1.23456, 2.0], [np.nan, np.nan]]])
    extra = np.full((1, 2, 8), np.nan)
    extra[0, 0, 6:] = [0.01234, 0.5]
    path = tmp_path / "t.csv"
    write_tracks(
        path, ["nan", "b"], np.array([4]), np.array([0.5]), xy, None, ~np.isnan(xy[..., 0]), extra
    )
    lines = path.read_text().splitlines()
    assert lines[1] == "4,0.500000,nan,1.235,2.000,,,tracked,,,,,,,0.0123,0.5000"
    assert lines[2] == "4,0.500000,b,,,,,lost,,,,,,,,"


def test_tracks_csv_numbers_are_pythons_formatting_of_every_value(tmp_path):
    rng = np.random.default_rng(1234)
    xy = rng.normal(300.0, 80.0, (5, 3, 2))
    xy[1, 2] = np.nan
    rxy = xy + rng.normal(0.0, 1.0, xy.shape)
    extra = rng.normal(0.0, 30.0, (5, 3, 8))
    extra[2, 0, 3:] = np.nan
    extra[3, 1, 0] = -1e-9  # rounds to -0.000, as Python writes it
    found = ~np.isnan(xy[..., 0])
    path = tmp_path / "t.csv"
    write_tracks(path, ["a", "b", "c"], np.arange(5), np.arange(5) / 30.0, xy, rxy, found, extra)
    rows = [line.split(",") for line in path.read_text().splitlines()[1:]]
    assert len(rows) == 15
    for (k, i), row in zip(np.ndindex(5, 3), rows, strict=True):
        plain = [_num(v) for v in (*xy[k, i], *rxy[k, i])] + ["tracked" if found[k, i] else "lost"]
        plain += [_num(v) for v in extra[k, i, :6]] + [_num(v, 4) for v in extra[k, i, 6:]]
        assert row == [str(k), f"{k / 30.0:.6f}", "abc"[i], *plain]


def _num(v: float, digits: int = 3) -> str:
    """The plain route: each number on its own, empty for NaN."""
    return "" if np.isnan(v) else f"{float(v):.{digits}f}"
