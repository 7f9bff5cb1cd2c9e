"""What facecap refuses, in one line each (issue 16): outputs over inputs, non-finite and
mistyped parameters, layouts and profiles, damaged metadata, unwritable or full output folders,
odd file names, frames out of order or of another size, and a second Ctrl-C while recording."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.writer import Writer

from facecap.cli import main
from facecap.errors import LayoutError, ParameterError, SessionError
from facecap.layout import layout_toml, load_layout
from facecap.paths import check_not_inputs, remove_abandoned
from facecap.process.config import build_params, parse_set
from facecap.process.fapfile import atomic_output
from facecap.process.pipeline import ProcessParams, fapu_profile, process_session
from facecap.process.sweep import parse_sweep
from facecap.session import METADATA_NAME, SessionMeta
from facecap.synth import SynthParams, synthesize


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A 2 s synthetic take."""
    root = tmp_path_factory.mktemp("take")
    return synthesize("speech", root / "s.mcap", SynthParams(seconds=2.0, seed=3)).session_path


def rewrite(src, dst, *, meta=None, frame=None):
    """Copy session `src` to `dst` record by record (mcap's public reader and writer),
    `meta(SessionMeta)` changing its metadata and `frame(index, log_time, data)` each image
    message (returning log_time, data)."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        schemas, channels = {}, {}
        for record in reader.iter_metadata():
            data = dict(record.metadata)
            if record.name == METADATA_NAME and meta is not None:
                data = meta(SessionMeta.from_record(data)).to_record()
            writer.add_metadata(record.name, data)
        index = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            log_time, data = message.log_time, message.data
            if channel.topic == "/camera/image" and frame is not None:
                log_time, data = frame(index, log_time, data)
                index += 1
            writer.add_message(channels[channel.id], log_time, data, log_time, message.sequence)
        writer.finish()
    return dst


def strict_load(path):
    def refuse(name):
        raise AssertionError(f"{path} holds {name}, which is not JSON")

    return json.loads(Path(path).read_text("utf-8"), parse_constant=refuse)


# --- never write over an input ----------------------------------------------------------------


def test_process_refuses_an_input_that_is_an_output_of_the_batch(tmp_path):
    (tmp_path / "s.mcap").write_bytes(b"a session")
    (tmp_path / "s.results.mcap").write_bytes(b"another session")
    r = CliRunner().invoke(
        main,
        [
            "process",
            str(tmp_path / "s.mcap"),
            str(tmp_path / "s.results.mcap"),
            "-o",
            str(tmp_path),
        ],
    )
    assert r.exit_code == 1
    assert r.output.strip().splitlines() == [
        f"error: output {tmp_path}/s.results.mcap is input {tmp_path}/s.results.mcap and would "
        "be overwritten; choose another output (-o)"
    ]
    assert (tmp_path / "s.results.mcap").read_bytes() == b"another session"


def test_an_output_that_is_a_hard_or_symbolic_link_of_an_input_is_refused(tmp_path):
    x = tmp_path / "x.mcap"
    x.write_bytes(b"the only copy")
    os.link(x, tmp_path / "hard.mcap")
    (tmp_path / "sym.mcap").symlink_to(x)
    for name in ("hard.mcap", "sym.mcap"):
        r = CliRunner().invoke(main, ["repair", str(x), "-o", str(tmp_path / name), "--overwrite"])
        assert r.exit_code == 1, r.output
        assert r.output.strip() == (
            f"error: output {tmp_path / name} is the same file as input {x} and would be "
            "overwritten; choose another output (-o)"
        )
    assert x.read_bytes() == b"the only copy"
    # A take whose output names land on an input by a link, in process.
    out = tmp_path / "out"
    out.mkdir()
    os.link(x, out / "x.fap")
    with pytest.raises(ParameterError, match=r"output .*x\.fap is the same file as input"):
        check_not_inputs([out / "x.fap"], [x])


@pytest.mark.parametrize(
    "command",
    [
        ["import", "v.mp4", "-o", "v.mp4", "--overwrite"],
        ["calibrate", "v.mp4", "-o", "link.json"],
        ["subject", "v.mp4", "-o", "./v.mp4"],
        ["sync", "v.mp4", "-o", "./v.mp4", "--overwrite"],
    ],
)
def test_commands_that_write_one_file_refuse_their_input_as_output(tmp_path, command):
    (tmp_path / "v.mp4").write_bytes(b"the take")
    os.link(tmp_path / "v.mp4", tmp_path / "link.json")
    args = [str(tmp_path / a) if a.endswith((".mp4", ".json")) else a for a in command]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1, r.output
    assert r.output.strip().startswith(f"error: output {args[3]} is ")
    assert r.output.strip().endswith(
        f"input {tmp_path / 'v.mp4'} and would be overwritten; choose another output (-o)"
    )
    assert (tmp_path / "v.mp4").read_bytes() == b"the take"


def test_a_live_runs_temporary_file_survives_another_runs_clean_up(tmp_path):
    final = tmp_path / "s.tracks.csv"
    with atomic_output(final) as tmp:
        tmp.write_text("half")
        os.utime(tmp, (time.time() - 3600, time.time() - 3600))  # old, but its run is alive
        assert remove_abandoned(tmp_path.glob(".s.*.tmp")) == []
        assert tmp.exists()
    assert final.read_text() == "half"
    # A killed run's leftover (no one holds it) is removed.
    leftover = tmp_path / ".s.faps.csv.999-abcd.tmp"
    leftover.write_text("left")
    os.utime(leftover, (time.time() - 3600, time.time() - 3600))
    assert remove_abandoned(tmp_path.glob(".s.*.tmp")) == [leftover]


# --- parameters -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("neutral.time_s=nan", "neutral.time_s = nan must be a finite number or none"),
        ("neutral.search_s=nan", "neutral.search_s = nan must be a finite number"),
        ("neutral.search_s=inf", "neutral.search_s = inf must be a finite number"),
        (
            "detect.reflection_offset_px=[nan, 9]",
            "detect.reflection_offset_px = [nan, 9] must be a list of 2 finite numbers or none",
        ),
        (
            "rectify.camera_matrix=[0, 0, 0, 0, 0, 0, 0, 0, 0]",
            "rectify.camera_matrix = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] must be 9 "
            "finite numbers, row-major [fx, 0, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0; take it "
            "from facecap calibrate (--camera)",
        ),
    ],
)
def test_non_finite_and_degenerate_parameters_are_refused(tmp_path, setting, message):
    with pytest.raises(ParameterError) as e:
        build_params([parse_set(setting)])
    assert str(e.value) == f"--set {setting}: {message}"
    (tmp_path / "s.mcap").write_bytes(b"not read")
    r = CliRunner().invoke(
        main, ["process", str(tmp_path / "s.mcap"), "-o", str(tmp_path / "o"), "--set", setting]
    )
    # A bad --set is a bad option: a usage error (exit 2), with the same line.
    assert r.exit_code == 2 and r.output.strip().endswith(f"Error: --set {setting}: {message}")


def test_the_library_refuses_nan_in_any_stage():
    from facecap.process.pipeline import NeutralParams

    with pytest.raises(ParameterError, match=r"^neutral.search_s = nan must be > 0 s"):
        ProcessParams(neutral=NeutralParams(search_s=float("nan")))
    with pytest.raises(ParameterError, match=r"^neutral.time_s = inf must be ≥ 0 s"):
        NeutralParams(time_s=float("inf"))


@pytest.mark.parametrize("values", ["nan:nan:1", "90:inf:10"])
def test_a_sweep_range_must_be_finite(values):
    bad = values.split(":")[1]
    with pytest.raises(ParameterError) as e:
        parse_sweep(f"detect.threshold={values}")
    assert str(e.value) == (
        f"--set detect.threshold={values}: {bad!r} in a range must be a finite number"
    )


# --- layout and profile files -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('sections = ["a"]\nmarkers = 5\n', "markers = 5 must be a list"),
        ("XYZ nan", "markers[0].xyz_mm: expected a list of 3 finite numbers, got [nan, 0, 0]"),
        ("XYZ inf", "markers[0].xyz_mm: expected a list of 3 finite numbers, got [inf, 0, 0]"),
        ("RIGID", "markers[0].rigid = 'yes' must be true or false"),
    ],
)
def test_mistyped_layout_files_name_the_marker_and_key(tmp_path, text, message):
    base = layout_toml(load_layout())
    if text.startswith("XYZ"):
        text = base.replace("xyz_mm = [", f"xyz_mm = [{text[4:]}, 0, 0]\n#", 1)
    elif text == "RIGID":
        text = base.replace("rigid = true", 'rigid = "yes"', 1)
    path = tmp_path / "face.toml"
    path.write_text(text)
    with pytest.raises(LayoutError) as e:
        load_layout(path)
    assert str(e.value) == f"{path}: {message}"


def test_unreadable_layout_paths_are_one_line(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'name = "caf\xe9"\n')
    cases = {
        ".": "layout file . is a folder; check the --layout path",
        "/dev/zero": "layout file /dev/zero is not a regular file; check the --layout path",
        str(bad): f"layout file {bad} is not UTF-8 text (byte 11, line 1); save it as UTF-8",
    }
    for path, message in cases.items():
        with pytest.raises(LayoutError) as e:
            load_layout(path)
        assert str(e.value) == message


def test_a_config_file_that_is_a_device_or_folder_is_refused(tmp_path):
    from facecap.process.config import load_config

    (tmp_path / "s.mcap").write_bytes(b"not read")
    r = CliRunner().invoke(
        main, ["process", str(tmp_path / "s.mcap"), "-o", str(tmp_path), "--config", "/dev/zero"]
    )
    assert r.exit_code == 1
    assert r.output.strip() == (
        "error: config file /dev/zero is not a regular file; check the --config path"
    )
    with pytest.raises(ParameterError) as e:
        load_config(tmp_path)
    assert str(e.value) == f"config file {tmp_path} is a folder; check the --config path"


def test_layout_path_of_a_folder_fails_the_take_in_one_line(tmp_path, take):
    r = CliRunner().invoke(
        main, ["process", str(take), "-o", str(tmp_path), "--set", "layout_path=/dev/zero"]
    )
    assert r.exit_code == 1
    rows = (tmp_path / "summary.csv").read_text().splitlines()
    assert rows[1].endswith(",layout file /dev/zero is not a regular file; check the --layout path")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('es0_mm = "wide"\n', "es0_mm = 'wide' must be a distance in mm (1-300)"),
        ("es0_mm = true\n", "es0_mm = True must be a distance in mm (1-300)"),
        ("es0_mm = nan\n", "es0_mm = nan must be a distance in mm (1-300)"),
    ],
)
def test_mistyped_profiles_are_refused(tmp_path, text, message):
    path = tmp_path / "subject.toml"
    path.write_text(text)
    layout = load_layout()
    with pytest.raises(ParameterError) as e:
        fapu_profile(layout, layout.xyz_mm, str(path))
    assert str(e.value) == f"subject profile {path}: {message}"


# --- damaged or odd sessions ------------------------------------------------------------------


@pytest.mark.parametrize("fps", [1e300, 1e-300])
def test_a_metadata_frame_rate_no_camera_has_is_refused(tmp_path, take, fps):
    bad = rewrite(take, tmp_path / "fps.mcap", meta=lambda m: replace(m, fps=fps))
    with pytest.raises(SessionError) as e:
        process_session(bad, tmp_path / "out")
    assert str(e.value) == (
        f"{bad}: its metadata gives fps = {fps:g}, not a camera's frame rate (1-10000); the "
        "metadata record is damaged: copy the file again from where it was recorded"
    )
    assert not (tmp_path / "out" / "fps.fap").exists()


def test_frames_of_another_size_and_out_of_order_are_warned_and_reported(tmp_path, take):
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    def frame(index, log_time, data):
        if index == 30:  # a frame of half the size
            image = RawImage.FromString(data)
            image.width, image.height, image.step = 32, 24, 32
            image.data = image.data[: 32 * 24]
            return log_time, image.SerializeToString()
        if index in (40, 41):  # two frames' timestamps swapped
            return log_time + (33_333_333 if index == 40 else -33_333_333), data
        return log_time, data

    odd = rewrite(take, tmp_path / "odd.mcap", frame=frame)
    with pytest.warns(Warning) as caught:
        result = process_session(odd, tmp_path)
    notes = [str(w.message) for w in caught]
    assert any(
        n.startswith("odd.mcap: 1 frame(s) not tracked, of another size than the neutral frame's")
        for n in notes
    ), notes
    assert any(
        n.startswith("odd.mcap: 1 frame(s) stored out of capture order, taken in timestamp order")
        for n in notes
    ), notes
    report = strict_load(result.report_path)
    assert report["skipped_frames"] == ["frame 30: size (24, 32), not (480, 640)"]
    assert report["reordered_frames"] == [
        "frame 41: sequence 40 after 41 (timestamps out of capture order)"
    ]


def test_a_non_utf8_file_name_is_processed_and_summarized(tmp_path, take):
    folder = tmp_path / "in"
    folder.mkdir()
    name = os.fsdecode(b"t\xff.mcap")
    (folder / name).write_bytes(take.read_bytes())
    r = CliRunner().invoke(main, ["process", str(folder), "-o", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    summary = (tmp_path / "out" / "summary.csv").read_text("utf-8").splitlines()
    assert summary[1].startswith(f"{folder}/t\\xff.mcap,t\\xff,ok,60,")
    report = strict_load(tmp_path / "out" / os.fsdecode(b"t\xff.report.json"))
    assert report["input"]["path"] == f"{folder}/t\\xff.mcap"


# --- output folders -----------------------------------------------------------------------------


def test_a_read_only_output_folder_is_refused_before_tracking(tmp_path, take, monkeypatch):
    """The OS refuses files in `out` (simulated at os.open: root ignores permissions)."""
    out = tmp_path / "ro"
    out.mkdir()
    real_open = os.open

    def read_only(path, flags, *args, **kwargs):
        if Path(path).parent == out and flags & os.O_CREAT:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", read_only)
    r = CliRunner().invoke(main, ["process", str(take), "-o", str(out)])
    assert r.exit_code == 1
    assert r.output.strip() == (
        f"error: cannot write in output folder {out} (Read-only file system); make it writable "
        "or choose another (-o)"
    )


def test_a_full_disk_names_the_output_and_keeps_the_complete_ones(tmp_path, take, monkeypatch):
    """ENOSPC is simulated at the OS boundary (os.replace of the C3D); tmpfs needs root."""
    out = tmp_path / "full"
    real_replace = os.replace

    def full(src, dst, *args, **kwargs):
        if str(dst).endswith(".c3d"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", full)
    r = CliRunner().invoke(main, ["process", str(take), "-o", str(out)])
    assert r.exit_code == 1
    kept = "s.tracks.csv, s.faps.csv, s.head.csv, s.subject.toml, s.fap, s.results.mcap, s.wav"
    error = (
        f"cannot write {out}/s.c3d (No space left on device); free space or choose another "
        f"output folder ({kept} written and kept; no report: re-run the take)"
    )
    assert r.output.splitlines()[0] == f"{take}: FAILED: {error}"
    assert sorted(p.name for p in out.iterdir()) == sorted([*kept.split(", "), "summary.csv"])


# --- record ------------------------------------------------------------------------------------


def test_two_ctrl_c_while_recording_give_a_complete_file_and_exit_0(tmp_path):
    out = tmp_path / "rec.mcap"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "facecap.cli",
            "record",
            "-o",
            str(out),
            "--source",
            "synthetic:speech",
            "--audio",
            "synthetic",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert p.stderr is not None
    while "recording" not in (line := p.stderr.readline()):
        assert line, "record ended before it started"
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    time.sleep(0.1)  # the second press: here, as the take is finishing or the process exits
    p.send_signal(signal.SIGINT)
    stdout, _ = p.communicate(timeout=60)
    assert p.returncode == 0
    assert "stopped: Ctrl-C" in stdout
    r = CliRunner().invoke(main, ["inspect", str(out)])
    assert r.exit_code == 0 and "truncated" not in r.output


def test_record_refuses_to_write_over_the_video_it_reads(tmp_path):
    """`record --source file:VIDEO -o VIDEO --overwrite` would truncate the video it reads."""
    video = tmp_path / "v.mp4"
    video.write_bytes(b"the archived take")
    r = CliRunner().invoke(
        main,
        ["record", "--source", f"file:{video}", "--audio", "none", "-o", str(video), "--overwrite"],
    )
    assert r.exit_code == 1, r.output
    assert r.output.strip().startswith(f"error: output {video} is input {video}")
    assert video.read_bytes() == b"the archived take"


def test_a_fresh_leftover_of_a_process_that_has_exited_is_removed(tmp_path):
    """Within FRESH_S a leftover is kept while its writer may still be between creating and
    claiming it; once the pid in its name has exited (a killed batch worker) it is abandoned."""
    import subprocess
    import sys

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead = tmp_path / f".s.c3d.{int(gone.stdout)}-e5bfd031.tmp"
    alive = tmp_path / f".s.wav.{os.getpid()}-e5bfd031.tmp"
    for p in (dead, alive):
        p.write_text("half")  # fresh: just written
    assert remove_abandoned(sorted(tmp_path.glob(".s.*.tmp"))) == [dead]
    assert alive.exists()
