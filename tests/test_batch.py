"""facecap process over many takes: workers, Dask, the summary, skipping, faults, parameters."""

import csv
import hashlib
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import FacecapError, ParameterError
from facecap.process import batch
from facecap.process.batch import (
    OUTPUT_SUFFIXES,
    EventKind,
    TakeStatus,
    find_takes,
    output_digests,
    process_batch,
)
from facecap.process.config import build_params, load_config, parse_set, valid_keys
from facecap.process.pipeline import ProcessParams
from facecap.progress import BatchDisplay
from facecap.synth import SynthParams, synthesize

EXAMPLE = Path(__file__).parents[1] / "examples" / "params.toml"
FRAMES = 60  # 2 s at 30 fps


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    return [
        synthesize("speech", root / f"t{i}.mcap", SynthParams(seconds=2.0, seed=i)).session_path
        for i in range(1, 5)
    ]


@pytest.fixture(scope="module")
def reference(takes, tmp_path_factory):
    """The takes processed in this process, one after another, and the events it reported."""
    out = tmp_path_factory.mktemp("reference")
    events = []
    before = {p.stem: hashlib.sha256(p.read_bytes()).hexdigest() for p in takes}
    result = process_batch(takes, out, jobs=1, progress=events.append)
    return out, result, events, before


def summary(folder):
    with open(Path(folder) / "summary.csv", newline="") as f:
        return {Path(row["take"]).stem: row for row in csv.DictReader(f)}


def test_the_reference_batch_reports_every_take_and_its_progress(takes, reference):
    out, result, events, _ = reference
    rows = summary(out)
    assert list(rows) == ["t1", "t2", "t3", "t4"]
    assert list(rows["t1"]) == list(batch.SUMMARY_COLUMNS)
    for row in rows.values():
        assert row["status"] == "ok" and row["error"] == ""
        assert int(row["frames"]) == FRAMES and row["neutral_frame"] == "0"
        assert float(row["tracked_share"]) > 0.99 and int(row["fap_frames"]) >= FRAMES - 1
    report = json.loads((out / "t1.report.json").read_text())
    assert set(report["outputs"]) <= {f"t1{s}" for s in OUTPUT_SUFFIXES}
    # The report names the session by its hash; the sessions are as they were synthesized.
    before = reference[3]
    assert report["input"]["sha256"] == before["t1"]
    assert {p.stem: hashlib.sha256(p.read_bytes()).hexdigest() for p in takes} == before
    assert report["lost_frames"] == int(rows["t1"]["lost_frames"])
    kinds = [e.kind for e in events]
    assert kinds[0] is EventKind.BATCH and events[0].total == 4 and kinds[-1] is EventKind.DONE
    assert [e.done for e in events if e.kind is EventKind.TAKE] == [1, 2, 3, 4]
    first = result.outcomes[0].take
    frames = [e for e in events if e.kind is EventKind.FRAMES and e.take == first]
    assert frames[-1].done == frames[-1].total == FRAMES
    assert [e.done for e in frames] == sorted(e.done for e in frames)


def test_progress_is_a_line_redrawn_on_a_terminal_or_json_lines(reference, tmp_path):
    out, _, events, _ = reference
    import io

    lines, status = io.StringIO(), io.StringIO()
    display = BatchDisplay(out, out=lines, err=status, tty=True)
    for e in events:
        display(e)
    assert status.getvalue().startswith("\r[") and "takes" in status.getvalue()
    assert "1/4 takes" in status.getvalue() and "frames" in status.getvalue()
    assert status.getvalue().endswith("\r\x1b[K")  # taken off the terminal at the end
    assert lines.getvalue().count("\n") == 4 and "t3.mcap: 60 frames" in lines.getvalue()
    as_json = io.StringIO()
    display = BatchDisplay(out, as_json=True, out=as_json, err=status, tty=True)
    for e in events:
        display(e)
    parsed = [json.loads(line) for line in as_json.getvalue().splitlines()]
    assert parsed[0] == {"event": "batch", "takes": 4}
    assert parsed[-1]["event"] == "done" and parsed[-1]["ok"] == 4
    frames = [p for p in parsed if p["event"] == "frames"]
    assert frames and all(set(p) == {"event", "take", "frames", "frames_total"} for p in frames)
    takes = [p for p in parsed if p["event"] == "take"]
    assert len(takes) == 4 and all(set(batch.SUMMARY_COLUMNS) < set(p) for p in takes)
    quiet = io.StringIO()
    display = BatchDisplay(out, quiet=True, out=quiet, err=quiet, tty=True)
    for e in events:
        display(e)
    assert quiet.getvalue() == ""


def test_two_workers_give_the_outputs_of_one(takes, reference, tmp_path):
    result = process_batch(takes, tmp_path, jobs=2)
    assert [o.status for o in result.outcomes] == [TakeStatus.OK] * 4
    assert output_digests(tmp_path) == output_digests(reference[0])


def test_a_dask_cluster_gives_the_outputs_of_one_worker(takes, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        result = process_batch(takes, tmp_path, scheduler=cluster.scheduler_address)
    assert [o.status for o in result.outcomes] == [TakeStatus.OK] * 4
    assert output_digests(tmp_path) == output_digests(reference[0])


def test_an_unreachable_scheduler_or_no_dask_is_one_line(takes, tmp_path, monkeypatch):
    monkeypatch.setattr(batch, "DASK_CONNECT_TIMEOUT_S", 0.5)
    args = ["process", str(takes[0]), "-o", str(tmp_path), "--scheduler"]
    r = CliRunner().invoke(main, [*args, "tcp://127.0.0.1:9"])
    if importlib.util.find_spec("distributed") is not None:
        assert r.exit_code == 1 and r.output.startswith("error: cannot reach the Dask scheduler")
        assert "tcp://127.0.0.1:9" in r.output and r.output.count("\n") == 1
    r = CliRunner().invoke(main, [*args, "no-port"])
    assert r.exit_code == 1 and "tcp://HOST:PORT" in r.output
    monkeypatch.setitem(sys.modules, "distributed", None)
    r = CliRunner().invoke(main, [*args, "tcp://127.0.0.1:9"])
    assert r.exit_code == 1 and "facecap[dask]" in r.output and r.output.count("\n") == 1
    assert not list(tmp_path.glob("t1.*"))


def damaged_copy(path, to):
    data = bytearray(Path(path).read_bytes())
    data[len(data) // 2 : len(data) // 2 + 4000] = bytes(4000)
    to.write_bytes(data)
    return to


def test_a_corrupt_take_fails_alone_and_a_rerun_skips_the_finished(takes, reference, tmp_path):
    bad = damaged_copy(takes[1], tmp_path / "bad.mcap")
    out = tmp_path / "out"
    args = ["process", *map(str, takes), str(bad), "-o", str(out), "--jobs", "2"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1
    assert re.search(r"error: 1 of 5 takes failed \(.*bad\.mcap\); see .*summary\.csv", r.output)
    rows = summary(out)
    assert [rows[t]["status"] for t in ("t1", "t2", "t3", "t4")] == ["ok"] * 4
    assert rows["bad"]["status"] == "failed" and rows["bad"]["frames"] == ""
    assert re.search(
        r"bad\.mcap is damaged: the chunk at byte \d+ .*, holding frames \d+-\d+ ",
        rows["bad"]["error"],
    )
    assert not [f for f in out.iterdir() if f.name.startswith("bad.")]
    assert output_digests(out) == output_digests(reference[0])
    assert bad.read_bytes() == damaged_copy(takes[1], tmp_path / "again.mcap").read_bytes()

    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1
    assert "5 takes: 0 processed, 4 skipped (outputs current), 1 failed" in r.output
    assert [row["status"] for row in summary(out).values()] == ["skipped"] * 4 + ["failed"]
    assert summary(out)["t3"]["frames"] == str(FRAMES)  # figures kept from the report


def test_in_a_batch_of_20_a_corrupt_take_is_named_and_the_other_19_finish(takes, tmp_path):
    folder = tmp_path / "archive"
    folder.mkdir()
    for i in range(19):
        shutil.copyfile(takes[i % len(takes)], folder / f"s{i:02d}.mcap")
    damaged_copy(takes[0], folder / "s19.mcap")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["process", str(folder), "-o", str(out), "--jobs", "2"])
    assert r.exit_code == 1
    assert re.search(r"error: 1 of 20 takes failed \(.*s19\.mcap\)", r.output)
    rows = summary(out)
    assert len(rows) == 20
    assert [t for t, row in rows.items() if row["status"] != "ok"] == ["s19"]
    assert "s19.mcap is damaged" in rows["s19"]["error"]
    assert all((out / f"s{i:02d}.report.json").is_file() for i in range(19))


def test_a_killed_worker_fails_its_take_and_a_rerun_finishes_only_it(takes, reference, tmp_path):
    victim, pids, killed = str(takes[1]), {}, []

    def kill_victim(event):
        if event.kind is EventKind.START:
            pids[event.take] = event.pid
        if event.kind is EventKind.FRAMES and event.take == victim and not killed:
            os.kill(pids[victim], signal.SIGKILL)
            killed.append(pids[victim])

    result = process_batch(takes, tmp_path, jobs=2, progress=kill_victim)
    assert killed
    status = {Path(o.take).stem: o for o in result.outcomes}
    assert status["t2"].status is TakeStatus.FAILED and "killed by SIGKILL" in status["t2"].error
    assert [status[t].status for t in ("t1", "t3", "t4")] == [TakeStatus.OK] * 3
    assert not (tmp_path / "t2.report.json").exists()

    events = []
    again = process_batch(takes, tmp_path, jobs=2, progress=events.append)
    assert [o.status.value for o in again.outcomes] == ["skipped", "ok", "skipped", "skipped"]
    assert {e.take for e in events if e.kind is EventKind.FRAMES} == {victim}
    assert output_digests(tmp_path) == output_digests(reference[0])


def test_ctrl_c_keeps_finished_takes_and_leaves_nothing_that_looks_finished(
    takes, reference, tmp_path
):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "facecap.cli", "process", *map(str, takes)]
    proc = subprocess.Popen(
        [*command, "-o", str(out), "--jobs", "2", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    finished = 0
    assert proc.stdout is not None
    for line in proc.stdout:
        event = json.loads(line)
        finished += event["event"] == "take"
        if finished and event["event"] == "frames":
            proc.send_signal(signal.SIGINT)  # what Ctrl-C sends
            break
    rest, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "interrupted:" in err and "run the same command again" in err
    assert json.loads(rest.splitlines()[-1])["interrupted"] is True
    rows = summary(out)
    done = {t for t, row in rows.items() if row["status"] == "ok"}
    assert done == {f.name.split(".")[0] for f in out.glob("*.report.json")}
    assert 1 <= len(done) < 4
    for t in set(rows) - done:
        assert "interrupted" in rows[t]["error"]
        assert not [s for s in OUTPUT_SUFFIXES if (out / f"{t}{s}").exists()]
    assert not list(out.glob(".*")) and not list(out.glob("*.part"))
    ref = output_digests(reference[0])
    assert output_digests(out) == {k: v for k, v in ref.items() if k.split(".")[0] in done}

    again = process_batch(takes, out, jobs=1)
    skipped = {Path(o.take).stem for o in again.outcomes if o.status is TakeStatus.SKIPPED}
    assert skipped == done and not again.failed
    assert output_digests(out) == ref


def test_changed_parameters_or_a_missing_output_redo_only_those_takes(takes, reference, tmp_path):
    for f in reference[0].glob("t[12].*"):
        shutil.copy(f, tmp_path)
    args = ["process", str(takes[0]), str(takes[1]), "-o", str(tmp_path), "--jobs", "1"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0 and "2 takes: 0 processed, 2 skipped" in r.output
    r = CliRunner().invoke(main, [*args, "--set", "fap.fps=25"])
    assert r.exit_code == 0 and "2 processed, 0 skipped" in r.output
    report = json.loads((tmp_path / "t1.report.json").read_text())
    assert report["parameters"]["fap"]["fps"] == 25 and report["faps"]["fps"] == 25
    (tmp_path / "t1.wav").unlink()
    r = CliRunner().invoke(main, ["-q", *args, "--set", "fap.fps=25"])
    assert r.exit_code == 0 and r.output == ""
    assert [row["status"] for row in summary(tmp_path).values()] == ["ok", "skipped"]
    assert (tmp_path / "t1.wav").exists()


def test_an_unknown_config_key_is_named_with_the_valid_ones(takes, tmp_path):
    config = tmp_path / "params.toml"
    config.write_text("[detect]\nthreshold = 100\ntreshold = 100\n")
    out = tmp_path / "out"
    base = ["process", str(takes[0]), "-o", str(out)]
    r = CliRunner().invoke(main, [*base, "--config", str(config)])
    assert r.exit_code == 1 and r.output.count("\n") == 1
    assert f"{config}: unknown key detect.treshold; [detect] has: method, threshold" in r.output
    assert not out.exists()
    r = CliRunner().invoke(main, [*base, "--set", "trak.x=1"])  # an option: a usage error
    assert r.exit_code == 2 and "unknown key trak.x; valid sections: detect, track" in r.output
    assert "top-level keys: layout_path, image_topic" in r.output


def test_a_value_out_of_range_or_of_the_wrong_type_is_named_with_its_origin(takes, tmp_path):
    config = tmp_path / "params.toml"
    config.write_text("[track]\nreach_share = 3.0\n")
    out = tmp_path / "out"
    base = ["process", str(takes[0]), "-o", str(out)]
    r = CliRunner().invoke(main, [*base, "--config", str(config)])
    assert r.exit_code == 1
    assert f"{config}: track.reach_share = 3.0 must be between 0.1 and 1" in r.output
    r = CliRunner().invoke(main, [*base, "--set", "detect.threshold=300"])
    assert "--set detect.threshold=300: detect.threshold = 300.0 must be between 1 and 254" in (
        r.output
    )
    r = CliRunner().invoke(main, [*base, "--threshold", "0"])
    assert r.exit_code == 2 and "--threshold 0.0: detect.threshold = 0.0" in r.output
    r = CliRunner().invoke(main, [*base, "--set", "track.iterations=1.5"])
    assert "track.iterations = 1.5 must be an integer" in r.output
    r = CliRunner().invoke(main, [*base, "--set", "rectify.method=cube"])
    assert "rectify.method = 'cube' must be one of 'square', 'multi', 'pose3d'" in r.output
    assert not out.exists()


def test_settings_layer_file_then_options_then_set(tmp_path):
    config = tmp_path / "params.toml"
    config.write_text(
        'layout_path = "lab.toml"\n[detect]\nthreshold = 100\nmethod = "seed"\n'
        '[neutral]\nframe = 12\n[rectify]\nmethod = "multi"\n'
    )
    p = build_params([*load_config(config), parse_set("detect.threshold=110")])
    assert p.detect.threshold == 110.0 and p.detect.method.value == "seed"
    assert p.neutral.frame == 12 and p.rectify.method.value == "multi"
    assert p.layout_path == str(tmp_path / "lab.toml")  # relative to the file
    assert build_params([parse_set("detect.method=seed")]).detect.threshold == 125.0
    unset = build_params([*load_config(config), parse_set("neutral.frame=none")])
    assert unset.neutral.frame is None
    offset = build_params([parse_set("detect.reflection_offset_px=[0, 9]")])
    assert offset.detect.reflection_offset_px == (0.0, 9.0)
    with pytest.raises(ParameterError, match=r"section\.key=value"):
        parse_set("threshold")


def test_the_example_config_has_every_key_at_its_default():
    assert build_params(load_config(EXAMPLE)) == ProcessParams()
    text = EXAMPLE.read_text()
    sections = dict.fromkeys(re.findall(r"^\[(\w+)\]", text, re.M))
    for key in valid_keys():
        section, _, name = key.rpartition(".")
        block = text.split(f"[{section}]")[1].split("\n[")[0] if section else text.split("\n[")[0]
        assert re.search(rf"^(# )?{name} = ", block, re.M), key
    assert list(sections) == ["detect", "track", "neutral", "rectify", "fap"]


def test_folders_globs_and_files_become_takes(tmp_path):
    for rel in ("a/x.mcap", "a/day2/x.mcap", "a/day2/.hidden.mcap", "a/y.results.mcap", "b/z.mcap"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    out = tmp_path / "a" / "out"
    out.mkdir()
    (out / "x.results.mcap").write_bytes(b"")
    takes = find_takes([tmp_path / "a", str(tmp_path / "b" / "*.mcap"), tmp_path / "a/x.mcap"], out)
    assert [(t.output, t.out_dir) for t in takes] == [
        ("day2/x", out.resolve() / "day2"),
        ("x", out.resolve()),
        ("z", out.resolve()),
    ]
    with pytest.raises(ParameterError, match=r"x\.mcap and .*x\.mcap would both write"):
        find_takes([tmp_path / "a/x.mcap", tmp_path / "a/day2/x.mcap"], out)
    with pytest.raises(ParameterError, match="no session file matches"):
        find_takes([str(tmp_path / "c*/*.mcap")], out)
    with pytest.raises(ParameterError, match=r"nope\.mcap not found"):
        find_takes([tmp_path / "nope.mcap"], out)
    with pytest.raises(FacecapError, match="--jobs 0"):
        process_batch([tmp_path / "a/x.mcap"], out, jobs=0)
