"""facecap.load: a processed take back in memory, equal to its files and near its ground truth."""

import csv
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import soundfile
from numpy.testing import assert_array_equal

from facecap.csvtable import Csv
from facecap.errors import FacecapWarning, ParameterError
from facecap.load import LoadError, Take, load
from facecap.process.fapfile import read_fap
from facecap.process.pipeline import process_session
from facecap.synth import GroundTruth, SynthParams, synthesize

POINT_COLUMNS = ["x", "y", "rx", "ry", "hx", "hy", "hz", "cx", "cy", "cz", "sigma_px", "sigma_mm"]


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    """A 3 s speech take, processed with pose3d (every output), and its truth."""
    root = tmp_path_factory.mktemp("load")
    r = synthesize("speech", root / "talk.mcap", SynthParams(seconds=3.0, seed=1234))
    process_session(r.session_path, root / "out")
    return root / "out", GroundTruth.load(r.truth_path)


@pytest.fixture()
def copy(processed, tmp_path):
    """A fresh copy of the outputs to spoil."""
    return shutil.copytree(processed[0], tmp_path / "out")


def rows_of(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def write_rows(path, rows):
    with open(path, "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def num(text):
    return float(text) if text != "" else np.nan


def test_a_take_equals_its_files(processed):
    out, _ = processed
    take = load(out / "talk")
    header, *rows = rows_of(out / "talk.tracks.csv")
    assert header == "frame,time,point,x,y,rx,ry,status,hx,hy,hz,cx,cy,cz,sigma_px,sigma_mm".split(
        ","
    )
    n = len(take.names)
    assert len(rows) == len(take) * n
    col = {name: i for i, name in enumerate(header)}
    assert list(take.names) == [r[col["point"]] for r in rows[:n]]
    assert_array_equal(take.frame, [int(r[0]) for r in rows[::n]])
    assert_array_equal(take.time_s, [float(r[1]) for r in rows[::n]])
    got = np.concatenate(
        [take.image_px, take.neutral_px, take.head_mm, take.camera_mm],
        axis=2,
    ).reshape(-1, 10)
    want = np.array([[num(r[col[c]]) for c in POINT_COLUMNS] for r in rows])
    assert_array_equal(got, want[:, :10])
    assert_array_equal(take.sigma_px.ravel(), want[:, 10])
    assert_array_equal(take.sigma_mm.ravel(), want[:, 11])
    assert_array_equal(take.tracked.ravel(), [r[col["status"]] == "tracked" for r in rows])
    assert np.isfinite(take.head_mm).any() and np.isfinite(take.sigma_mm).any()

    header, *rows = rows_of(out / "talk.faps.csv")
    assert [
        f"{n}_{name}" for n, name in zip(take.fap_numbers, take.fap_names, strict=True)
    ] == header[2:]
    assert_array_equal(take.faps, [[num(v) for v in r[2:]] for r in rows])
    assert not take.faps_rounded
    assert take.fap_numbers[0] == 3 and take.fap_names[0] == "open_jaw"
    for key in (3, "open_jaw", "3_open_jaw"):
        assert_array_equal(take.fap(key), [num(r[2]) for r in rows])

    header, *rows = rows_of(out / "talk.head.csv")
    assert header[-1] == "quality"
    assert_array_equal(take.ypr_deg, [[num(v) for v in r[2:5]] for r in rows])
    assert_array_equal(take.shift_mm, [[num(v) for v in r[5:8]] for r in rows])
    assert_array_equal(take.pose_se_deg, [num(r[9]) for r in rows])
    assert take.pose_quality.tolist() == [r[11] for r in rows]

    assert take.report == json.loads((out / "talk.report.json").read_text())
    samples, rate = soundfile.read(out / "talk.wav", dtype="float32", always_2d=True)
    assert take.audio is not None
    assert take.audio.sample_rate_hz == rate == take.report["audio"]["sample_rate_hz"]
    assert_array_equal(take.audio.samples, samples)
    assert len(take.audio.time_s) == take.report["audio"]["samples"]


def test_a_take_is_near_its_ground_truth(processed):
    out, truth = processed
    take = load(out)
    assert take.names == tuple(truth.meta["marker_names"])
    assert_array_equal(take.frame, np.arange(len(truth.time_ns)))
    np.testing.assert_allclose(take.time_s, (truth.time_ns - truth.time_ns[0]) / 1e9, atol=1e-6)
    visible = truth.visible[take.frame]
    assert not (take.tracked & ~visible).any()
    assert take.tracked.mean() > 0.99
    # Measured: 0.051 px and 0.22° at most.
    err = take.image_px - truth.image_xy_px[take.frame]
    assert np.abs(err[take.tracked]).max() < 0.1
    np.testing.assert_allclose(take.ypr_deg, truth.head_ypr_deg[take.frame], atol=0.5)


def test_a_stem_any_of_its_files_or_its_folder_name_the_take(processed):
    out, _ = processed
    want = load(out / "talk")
    for path in [out, str(out), *sorted(out.glob("talk.*"))]:
        take = load(path)
        assert (take.folder, take.stem) == (out, "talk")
        assert_array_equal(take.image_px, want.image_px)


def test_an_old_tracks_file_of_eight_columns_loads_without_3d(processed, copy):
    full = load(processed[0])
    rows = rows_of(copy / "talk.tracks.csv")
    write_rows(copy / "talk.tracks.csv", [r[:8] for r in rows])
    take = load(copy / "talk")
    assert np.isnan(take.head_mm).all() and np.isnan(take.camera_mm).all()
    assert np.isnan(take.sigma_px).all() and np.isnan(take.sigma_mm).all()
    assert_array_equal(take.image_px, full.image_px)
    assert_array_equal(take.neutral_px, full.neutral_px)
    assert_array_equal(take.tracked, full.tracked)


def test_without_faps_csv_the_fap_files_integers_are_used_and_flagged(processed, copy):
    (copy / "talk.faps.csv").unlink()
    report = json.loads((copy / "talk.report.json").read_text())
    report["faps"]["not_measured"] = {"3": [[2, 4]]}
    (copy / "talk.report.json").write_text(json.dumps(report))
    take = load(copy)
    assert take.faps_rounded
    fap = read_fap(copy / "talk.fap")
    assert take.fap_numbers == tuple(fap.numbers.tolist())
    assert fap.fps == 30  # the video's rate: .fap frame k is video frame k
    rows = np.minimum(take.frame, len(fap.values) - 1)
    want = fap.values[rows].astype(float)
    want[2:5, 0] = np.nan  # FAP 3 held, not measured, there
    assert_array_equal(take.faps, want)
    assert np.isnan(take.fap("open_jaw")[2:5]).all()
    assert_array_equal(take.fap_file.values, fap.values)  # the file as written, on demand
    assert take.fap_file.fps == fap.fps and take.fap_file is take.fap_file


def test_a_take_without_pose_faps_or_audio_has_empty_and_nan_fields(copy):
    for suffix in (".faps.csv", ".fap", ".head.csv", ".wav"):
        (copy / f"talk{suffix}").unlink()
    take = load(copy)
    assert take.faps.shape == (len(take), 0) and take.fap_numbers == ()
    assert np.isnan(take.ypr_deg).all() and (take.pose_quality == "").all()
    assert take.audio is None and take.fap_file is None
    assert sorted(take.paths) == ["report", "tracks"]
    with pytest.raises(ParameterError, match="FAP 3 is not in take talk; it has no FAPs"):
        take.fap(3)


def test_asking_for_a_fap_or_marker_it_lacks_names_those_it_has(processed):
    take = load(processed[0])
    with pytest.raises(ParameterError, match=r"FAP 14 is not in take talk; it has 3 open_jaw, 4"):
        take.fap(14)
    with pytest.raises(ParameterError, match="'jaw' is not in take talk"):
        take.fap("jaw")
    assert take.index("chin_l") == take.names.index("chin_l")
    with pytest.raises(ParameterError, match="marker 'chin' is not in take talk; it has ref_r_top"):
        take.index("chin")


def test_to_pandas_long_and_wide(processed):
    pd = pytest.importorskip("pandas")
    take = load(processed[0])
    f, n = take.tracked.shape
    long = take.to_pandas()
    assert len(long) == f * n
    assert list(long.columns[:4]) == ["frame", "time", "point", "x"]
    chin = long[long.point == "chin_l"]
    assert_array_equal(chin.hy.to_numpy(), take.head_mm[:, take.index("chin_l"), 1])
    wide = take.to_pandas("wide")
    assert len(wide) == f
    assert_array_equal(wide["3_open_jaw"].to_numpy(), take.fap(3))
    assert_array_equal(wide["chin_l_hy"].to_numpy(), take.head_mm[:, take.index("chin_l"), 1])
    assert_array_equal(wide["yaw"].to_numpy(), take.ypr_deg[:, 0])
    assert isinstance(pd.DataFrame, type)
    with pytest.raises(ParameterError, match="kind = 'tall' must be one of long, wide"):
        take.to_pandas("tall")


def test_to_pandas_without_pandas_says_how_to_install_it(processed, monkeypatch):
    take = load(processed[0])
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"^Take\.to_pandas needs pandas: pip install pandas$"):
        take.to_pandas()


def test_no_take_or_several_takes_in_a_folder_say_what_to_pass(processed, tmp_path):
    with pytest.raises(LoadError, match=r"no processed take in .*empty \(no \*\.tracks\.csv\)"):
        load((tmp_path / "empty").mkdir() or tmp_path / "empty")
    with pytest.raises(LoadError, match=r"nothing\.tracks\.csv not found: no processed take"):
        load(tmp_path / "nothing")
    both = tmp_path / "both"
    both.mkdir()
    for f in processed[0].iterdir():
        shutil.copy(f, both / f.name)
        shutil.copy(f, both / f.name.replace("talk", "other"))
    with pytest.raises(
        LoadError, match=r"holds 2 takes; load one by its stem: .*both/other, .*both/talk"
    ):
        load(both)
    (tmp_path / "take.mcap").write_bytes(b"")
    with pytest.raises(LoadError, match=r"take\.mcap is not one of a processed take's files"):
        load(tmp_path / "take.mcap")


def test_without_a_report_a_warning_says_the_outputs_may_be_incomplete(copy):
    (copy / "talk.report.json").unlink()
    with pytest.warns(FacecapWarning, match=r"talk\.report\.json not found: .* may be incomplete"):
        take = load(copy / "talk")
    assert take.report == {}
    (copy / "talk.report.json").write_text("{")
    with pytest.raises(LoadError, match=r"talk\.report\.json is not valid JSON"):
        load(copy / "talk")


def spoil(path, line, column, text):
    """Line `line` (1-based, the header is 1) of CSV `path` with field `column` set to `text`."""
    rows = rows_of(path)
    rows[line - 1][rows[0].index(column)] = text
    write_rows(path, rows)


@pytest.mark.parametrize(
    "column,text,message",
    [
        ("x", "12.3.4", r"line 30: x = '12\.3\.4' is not a number"),
        ("x", "abc", r"line 30: x = 'abc' is not a number"),
        ("status", "found", r"line 30: status 'found' is not one of lost, tracked"),
        ("point", "chin", r"line 30: point 'chin' is not one of ref_r_top, "),
        ("frame", "0.5", r"line 30: frame = '0\.5' is not a whole number"),
        ("time", "0.5", r"line 30: frame 1 has two times \(0\.033279 and 0\.500000\)"),
        ("time", "", r"line 30: time is empty"),
    ],
)
def test_a_spoilt_field_names_its_file_line_and_column(copy, column, text, message):
    spoil(copy / "talk.tracks.csv", 30, column, text)
    with pytest.raises(LoadError, match=r"talk\.tracks\.csv, " + message):
        load(copy)


def test_a_truncated_or_misshapen_tracks_file_names_what_is_wrong(copy):
    path = copy / "talk.tracks.csv"
    text = path.read_text()
    path.write_text(text[: len(text) // 2].rsplit(",", 5)[0])  # cut inside a row
    with pytest.raises(LoadError, match=r"talk\.tracks\.csv, line \d+: 11 fields where the header"):
        load(copy)
    rows = rows_of(copy / "talk.faps.csv")
    tracks = list(csv.reader(text.splitlines()))
    write_rows(path, tracks[:-1])  # the last frame's last marker gone
    with pytest.raises(LoadError, match=r"frame \d+ has marker chin_l not at all"):
        load(copy)
    write_rows(path, [*tracks, tracks[-1]])
    with pytest.raises(LoadError, match=r"frame \d+ has marker chin_l twice"):
        load(copy)
    write_rows(path, [["frame", "time", "point", "x"], *[r[:4] for r in tracks[1:]]])
    with pytest.raises(LoadError, match=r"header 'frame,time,point,x' is not a tracks file's"):
        load(copy)
    path.write_text(text.replace("ref_l_top", '"ref_l_top"', 1))
    with pytest.raises(LoadError, match=r"line 3: quoted fields"):
        load(copy)
    path.write_text(text)
    write_rows(copy / "talk.faps.csv", rows[:-1])
    with pytest.raises(LoadError, match=r"talk\.faps\.csv has \d+ frames .* not of one run"):
        load(copy)


def test_rows_in_another_order_and_windows_line_ends_load_the_same(processed, copy):
    want = load(processed[0])
    header, *rows = rows_of(copy / "talk.tracks.csv")
    rows.sort(key=lambda r: (r[2], -int(r[0])))  # by marker, frames backwards
    with open(copy / "talk.tracks.csv", "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh, lineterminator="\r\n").writerows([header, *rows])
    take = load(copy)
    assert take.names != want.names  # in the order of the first frame's rows, now the last's
    order = [take.names.index(name) for name in want.names]
    assert_array_equal(take.frame, want.frame)
    assert_array_equal(take.time_s, want.time_s)
    assert_array_equal(take.head_mm[:, order], want.head_mm)
    assert_array_equal(take.tracked[:, order], want.tracked)


def test_numbers_are_read_as_float_reads_them(tmp_path):
    rng = np.random.default_rng(1234)
    v = rng.normal(0, 10.0 ** rng.integers(-6, 9, 400))
    decimals = rng.integers(0, 12, 400)
    texts = [f"{x:.{d}f}" for x, d in zip(v, decimals, strict=True)] + [repr(float(x)) for x in v]
    odd = "1e-3 +2.5 -0 -0.000 nan NaN inf -inf 12345678901234567 0.12345678901234567890 5. .5 007"
    texts += [*odd.split(), ""]
    path = tmp_path / "numbers.csv"
    path.write_text("a,b\n" + "".join(f"{t},x\n" for t in texts))
    got = Csv.read(path, text=("b",)).numbers["a"]
    want = np.array([num(t) for t in texts])
    assert_array_equal(got, want)
    assert np.signbit(got[texts.index("-0.000")])


def test_a_take_is_a_frozen_record_with_documented_shapes(processed):
    take = load(processed[0])
    assert isinstance(take, Take)
    f, n = len(take), len(take.names)
    assert take.image_px.shape == take.neutral_px.shape == (f, n, 2)
    assert take.head_mm.shape == take.camera_mm.shape == (f, n, 3)
    assert take.tracked.dtype == bool and take.sigma_mm.shape == (f, n)
    assert take.faps.shape == (f, len(take.fap_numbers))
    assert take.ypr_deg.shape == take.shift_mm.shape == (f, 3)
    assert take.time is take.time_s
    with pytest.raises(AttributeError):
        take.stem = "other"  # type: ignore[misc]


def test_loading_imports_no_writers_dependencies(processed):
    """Load asks the outputs' registry for file names, which imports every writer module; the
    writers' own dependencies (mcap and protobuf, c3d, SciPy's signal and optimize) wait for
    a write."""
    heavy = ["c3d", "google.protobuf", "mcap", "scipy.optimize", "scipy.signal", "soundfile"]
    code = (
        "import sys; import facecap.load; from facecap.outputs import writers; "
        "facecap.load.load(sys.argv[1]); assert len(writers()) == 9; "
        f"print(','.join(m for m in {heavy!r} if m in sys.modules))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(processed[0] / "talk")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.strip() == ""
