"""Outputs written faster: tracks.csv formatted a row at a time, some outputs written by a
helper process. Neither may change anything but the time taken: the same bytes in every output
file, and errors raised to the caller as without them.
"""

import numpy as np
import pytest

from facecap.outputs import write_outputs
from facecap.process.audio import export_wav
from facecap.process.export import NAN_FIELD, write_tracks
from facecap.process.fapfile import ExportError
from facecap.process.helper import Helper
from facecap.process.pipeline import compute_take
from facecap.synth import SynthParams, synthesize


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("overlap")
    return synthesize("speech", root / "take.mcap", SynthParams(seconds=2.0, seed=7)).session_path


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


def test_the_helpers_wav_and_outputs_are_the_files_written_here(session, tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    helper = Helper.start()
    assert helper is not None
    with helper:
        helper.export_wav(session, there / "take.wav")
        result = compute_take(session, out_dir=tmp_path)
        audio = helper.wav()
        local = export_wav(session, here / "take.wav", first_frame_ns=result.first_ns)
        assert audio is not None and local is not None
        assert audio.start_ns == result.first_ns == local.start_ns
        assert (there / "take.wav").read_bytes() == (here / "take.wav").read_bytes()
        result.written["wav"], result.audio = local.path, local
        helper.write(result, there, ["results", "c3d", "tracks"])
        written = helper.written()
        write_outputs(result, here, ["results", "c3d", "tracks"])
        for name in ("results", "c3d", "tracks"):
            assert written[name].parent == there
            assert written[name].read_bytes() == result.written[name].read_bytes(), name
        # A user error in the helper is raised here, with its message.
        helper.write(result, tmp_path / "missing", ["tracks"])
        with pytest.raises(ExportError, match="missing"):
            helper.written()


@pytest.mark.parametrize("formats", [None, "tracks,results,c3d"])
def test_process_with_a_helper_writes_what_it_writes_without(session, tmp_path, formats):
    from facecap.process.pipeline import ProcessParams, process_session

    p = ProcessParams(formats=formats)
    alone = process_session(session, tmp_path / "alone", p, helper=False)
    helped = process_session(session, tmp_path / "helped", p, helper=True)
    assert sorted(helped.paths) == sorted(alone.paths)
    for name, path in alone.paths.items():
        assert helped.paths[name].read_bytes() == path.read_bytes(), name
    assert helped.report["outputs"] == alone.report["outputs"]
    # Nothing of the helper's is left behind (its staged WAV, temporary files).
    assert sorted(f.name for f in (tmp_path / "helped").iterdir()) == sorted(
        f.name for f in (tmp_path / "alone").iterdir()
    )
