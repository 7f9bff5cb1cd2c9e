"""facecap sweep: tracking quality per parameter value, on a short synthetic take."""

import csv
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import ParameterError
from facecap.process.sweep import parse_sweep, split_overrides, sweep, sweep_chart
from facecap.synth import SynthParams, synthesize


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    return synthesize(
        "still", root / "still.mcap", SynthParams(seconds=2.5, seed=1234)
    ).session_path


def test_parse_sweep_ranges_are_inclusive_and_lists_keep_their_order():
    assert parse_sweep("detect.threshold=90:160:10") == (
        "detect.threshold",
        [90, 100, 110, 120, 130, 140, 150, 160],
    )
    assert parse_sweep("detect.threshold=100:90:-5")[1] == [100, 95, 90]
    assert parse_sweep("track.reach_share=0.1:0.3:0.1")[1] == [0.1, 0.2, 0.3]
    assert parse_sweep("detect.method=seed,default") == ("detect.method", ["seed", "default"])
    assert parse_sweep("neutral.frame=none,20")[1] == [None, 20]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("detect.threshold=90:160:0", "step must be non-zero"),
        ("detect.threshold=160:90:10", "toward 90"),
        ("detect.threshold=90:160", "start:stop:step"),
        ("detect.threshold=a:b:1", "not a number"),
        ("detect.threshold=1:10000:1", "200 at most"),
        ("detect.threshold=90", "nothing to sweep"),
        ("threshold", "section.key=start:stop:step"),
    ],
)
def test_parse_sweep_refuses_what_cannot_be_swept(text, message):
    with pytest.raises(ParameterError, match=message):
        parse_sweep(text)


def test_split_overrides_finds_the_one_swept_parameter():
    swept, fixed = split_overrides(
        ["detect.threshold=90:120:10", "rectify.camera_matrix=[1,0,0,0,1,0,0,0,1]", "x.y=2"]
    )
    assert swept == "detect.threshold=90:120:10"
    assert fixed == ["rectify.camera_matrix=[1,0,0,0,1,0,0,0,1]", "x.y=2"]
    with pytest.raises(ParameterError, match="exactly one"):
        split_overrides(["detect.threshold=90:120:10", "detect.min_area_px=4,8"])
    with pytest.raises(ParameterError, match="exactly one"):
        split_overrides(["detect.threshold=90"])


def test_a_threshold_above_the_markers_loses_them_and_the_sweep_says_so(still):
    seen = []
    result = sweep(still, "detect.threshold", [90, 170, 250], jobs=2, on_point=seen.append)
    assert [p.value for p in seen] == [90, 170, 250] == [p.value for p in result.points]
    assert result.has_truth  # still.truth.npz is beside the take
    low, mid, high = result.points
    assert low.error is None and low.neutral_frame == 0 and low.frames == 75
    assert low.tracked_pct == 100.0 and low.lost_frames_pct == 0.0
    assert low.rms_px < 0.06 and low.wrong == 0 and low.truth_lost_pct == 0.0
    # Dimmer threshold crossings: fewer marker pixels, but the markers are still there.
    assert mid.error is None and mid.rms_px < 0.1 and mid.tracked_pct <= low.tracked_pct
    # Above most markers' peak: the layout is never complete, so there is no neutral frame.
    assert high.error is not None and high.neutral_frame is None and high.frames == 0
    assert "layout" in high.error and "expected 23" in high.error and "see " not in high.error
    lines = result.table().splitlines()
    assert "centre RMS px" in lines[0] and len(lines) == 4
    assert lines[1].split()[:4] == ["90", "0", "100.00", "0.0"]
    assert lines[3].split()[:4] == ["250", "-", "not", "found:"]
    chart = sweep_chart(result)
    assert chart.shape[1] == 1000 and (chart < 200).any(axis=2).mean() > 0.01


def test_sweep_refuses_a_bad_value_before_tracking_anything(still):
    with pytest.raises(ParameterError, match=r"detect\.threshold = 300"):
        sweep(still, "detect.threshold", [90, 300])
    with pytest.raises(ParameterError, match=r"unknown key detect\.treshold"):
        sweep(still, "detect.treshold", [90, 100])


def test_cli_sweep_prints_the_table_and_writes_the_plot_and_csv(still, tmp_path):
    take = tmp_path / "archived.mcap"  # no ground truth beside this copy
    shutil.copy(still, take)
    out = tmp_path / "out"
    r = CliRunner().invoke(
        main,
        [
            "sweep",
            str(take),
            "--set",
            "detect.threshold=90,250",
            "--set",
            "neutral.search_s=1",
            "-o",
            str(out),
            "-j",
            "1",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "detect.threshold  neutral  tracked %" in r.output and "centre RMS" not in r.output
    assert "not found: no complete layout" in r.output
    with (out / "archived.sweep.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [row["detect.threshold"] for row in rows] == ["90", "250"]
    assert b"\r" not in (out / "archived.sweep.csv").read_bytes()  # LF, as every CSV
    assert rows[0]["neutral_frame"] == "0" and rows[1]["neutral_frame"] == ""
    assert float(rows[0]["tracked_pct"]) == 100.0
    assert (out / "archived.sweep.png").stat().st_size > 5000
    bad = CliRunner().invoke(main, ["sweep", str(take), "--set", "detect.threshold=90"])
    assert bad.exit_code == 2 and "exactly one parameter to sweep" in bad.output
    assert np.isfinite(float(rows[0]["seconds"]))
