"""Damaged and hostile files (docs/integrity.md): each crafted case ends in its own one-line
error or named warning, repair keeps every intact chunk and says what it lost, and a seeded
mutation suite over inspect, repair and process finds no traceback, no result silently
different from the undamaged file's, and no input changed."""

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import FacecapWarning, SessionError
from facecap.session import open_session, repair
from facecap.synth.damage import CRAFTED, chunk_offsets, craft, mutate, small_session

#: crafted file -> (inspect's exit code, what its output must say)
INSPECT = {
    "crc": (1, "fails its CRC (its bytes changed since writing)"),
    "claim_tib": (1, "claims 1099511627776 bytes uncompressed, more than the 134217728 allowed"),
    "zstd_garbage": (1, "cannot be decompressed (zstd: "),
    "lz4_tib": (1, "cannot be decompressed (lz4: "),
    "lz4_claim": (1, "has an lz4 frame claiming 4185 bytes, not 4184"),
    "huge_raw": (1, "is 40000x50000 pixels, more than the 16777216 allowed"),
    "huge_png": (1, "is 32000x32000 pixels, more than the 16777216 allowed"),
    "huge_jpeg": (1, "is 30000x30000 pixels, more than the 16777216 allowed"),
    "bad_metadata": (1, "is damaged: a metadata record cannot be read ('utf-8' codec"),
    "metadata_length": (1, "is damaged: a metadata record cannot be read"),
    "metadata_value": (1, "its metadata record 'facecap.session' fails its CRC"),
    "time_2_64": (1, "holds a message at 18446744073709551611 ns, past the 2**63 ns"),
    "zero_tail": (0, "is truncated (no index; a recorder was killed?)"),
    "bad_index": (0, "has a damaged index (it fails its CRC): reading its records in file order"),
    "mixed_rates": (0, "8000/16000 Hz x1 (mixed blocks)  4800 samples  0.40 s"),
    "records_length": (1, "has a records length that does not fit the chunk"),
    "chunk_length": (1, "begins 1723 unreadable bytes"),  # chunk 1, up to chunk 2
}
#: crafted file -> what repair's output must say it lost (None: nothing lost)
REPAIR = {
    "crc": "fails its CRC (its bytes changed since writing), 3 frames at 0.167-0.233 s lost",
    "claim_tib": "claims 1099511627776 bytes uncompressed",
    "zstd_garbage": "cannot be decompressed (zstd: ",
    "lz4_tib": "cannot be decompressed (lz4: ",
    "lz4_claim": "has an lz4 frame claiming 4185 bytes, not 4184, 3 frames at 0.067-0.133 s lost",
    "huge_raw": "is 40000x50000 pixels, more than the 16777216 allowed",
    "huge_png": "is 32000x32000 pixels",
    "huge_jpeg": "is 30000x30000 pixels",
    "bad_metadata": "the metadata record at byte 57 does not parse ('utf-8' codec",
    "metadata_length": "the metadata record at byte 57 does not parse",
    "metadata_value": "the metadata record 'facecap.session' at byte 57 fails its CRC",
    "time_2_64": "holds a message at 18446744073709551611 ns, past the 2**63 ns",
    "zero_tail": None,
    "bad_index": None,
    "mixed_rates": None,
    "records_length": "has a records length that does not fit the chunk, 3 frames",
    "chunk_length": "bytes {1}-{2} are not records (skipped)",  # chunk offsets
}
_NAMED = re.compile(r"warning:|lost|damaged|truncated")


def _run(*args: str):
    result = CliRunner().invoke(main, list(args))
    # Only SystemExit (the CLI's exit codes) may end a command: anything else is a traceback.
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output and "internal error" not in result.output
    return result


def test_every_crafted_case_is_listed():
    assert set(INSPECT) == set(REPAIR) == set(CRAFTED)


@pytest.mark.parametrize("kind", sorted(CRAFTED))
def test_a_crafted_file_gives_its_one_line_and_repair_keeps_the_rest(kind, tmp_path):
    path = craft(kind, tmp_path / f"{kind}.mcap")
    before = path.read_bytes()
    code, says = INSPECT[kind]
    result = _run("inspect", str(path))
    assert result.exit_code == code, result.output
    assert says in result.output
    if code:
        errors = [line for line in result.output.splitlines() if line.startswith("error: ")]
        assert len(errors) == 1 and errors[0].startswith(f"error: {path} is damaged")
    fixed = tmp_path / "fixed.mcap"
    result = _run("repair", str(path), "-o", str(fixed))
    assert result.exit_code == 0, result.output
    lost = REPAIR[kind]
    if kind == "chunk_length":
        offsets = [o for o, _ in chunk_offsets(small_session(tmp_path / "clean.mcap"))]
        lost = lost.format(*offsets[:2], offsets[2] - 1)
    if lost is None:
        assert "lost:" not in result.output
    else:
        assert "lost: " in result.output and lost in result.output
    again = _run("inspect", str(fixed))  # what repair writes reads clean
    assert again.exit_code == 0 and "warning:" not in again.output, again.output
    assert path.read_bytes() == before


def test_a_damaged_chunk_fails_the_read_naming_its_frames(tmp_path):
    path = craft("crc", tmp_path / "crc.mcap")
    offset = chunk_offsets(path)[2][0]
    with open_session(path) as session:
        frames = session.frames()
        # Chunks hold frames 0-1 (after the schemas), 2-4, 5-7, ...: the third is damaged.
        good = [next(frames).index for _ in range(5)]
        with pytest.raises(SessionError) as error:
            next(frames)
    assert good == list(range(5))
    assert str(error.value) == (
        f"{path} is damaged: the chunk at byte {offset} fails its CRC (its bytes changed since "
        f"writing), holding frames 5-7 (0.167-0.233 s); `facecap repair {path}` writes a copy "
        "with every intact chunk"
    )


def test_repair_keeps_every_intact_chunk_of_a_damaged_file(tmp_path):
    clean = small_session(tmp_path / "clean.mcap")
    path = craft("crc", tmp_path / "crc.mcap")
    r = repair(path, tmp_path / "fixed.mcap")
    assert len(r.lost) == 1 and not r.source_truncated
    with open_session(clean) as a, open_session(r.path) as b:
        kept = {f.sequence: f.image for f in b.frames()}
        assert sorted(kept) == [i for i in range(20) if i not in (5, 6, 7)]
        for frame in a.frames():
            if frame.sequence in kept:
                assert np.array_equal(kept[frame.sequence], frame.image)
        assert b.metadata["facecap.repair"]["lost"] == r.lost[0]


def test_a_zero_tail_is_skipped_at_disk_speed(tmp_path):
    path = craft("zero_tail", tmp_path / "z.mcap")  # 20 MiB of zeros after a cut chunk
    with pytest.warns(FacecapWarning, match="is truncated"), open_session(path) as session:
        summary = session.summary()
    # The last chunk (frames 17-19) is cut half way, and lost.
    assert summary.frames == 17 and summary.truncated and not summary.damage
    r = repair(path, tmp_path / "fixed.mcap")
    assert r.source_truncated and r.bytes_dropped > 20 << 20 and not r.lost


def test_the_frame_limit_is_settable(tmp_path, monkeypatch):
    path = small_session(tmp_path / "s.mcap")  # 32 x 24 frames: 768 pixels
    monkeypatch.setenv("FACECAP_MAX_FRAME_PIXELS", "700")
    result = _run("inspect", str(path))
    assert result.exit_code == 1
    assert "is 32x24 pixels, more than the 700 allowed; if the camera really makes such " in (
        result.output
    )
    monkeypatch.setenv("FACECAP_MAX_FRAME_PIXELS", "lots")
    result = _run("inspect", str(path))
    assert result.exit_code == 1
    assert result.output.strip() == (
        "error: FACECAP_MAX_FRAME_PIXELS='lots' must be a whole number of pixels > 0 "
        "(default 16777216)"
    )


def _inspect_json(path: Path) -> tuple[int, str, dict | None]:
    result = _run("inspect", "--json", str(path))
    text = result.output
    start, end = text.find("{"), text.rfind("}")
    summary = json.loads(text[start : end + 1]) if result.exit_code == 0 else None
    if summary is not None:
        summary.pop("path")
    return result.exit_code, text, summary


def _messages(path: Path) -> dict[str, list]:
    with open_session(path) as s:
        return {
            "frames": [(f.sequence, f.time_ns, f.image.tobytes()) for f in s.frames()],
            "audio": [(b.time_ns, b.samples.tobytes()) for b in s.audio_blocks()],
        }


@pytest.mark.parametrize("kind,count", [("flip", 200), ("truncate", 30), ("zero_tail", 8)])
def test_mutated_files_are_never_silently_different(kind, count, tmp_path):
    """Seeded mutations of a small session: inspect and repair end in exit 0 or 1, never a
    traceback; exit 0 means the result is the undamaged file's or the damage is named; the
    input is never changed; what repair writes reads clean."""
    clean = small_session(tmp_path / "clean.mcap")
    _, _, clean_summary = _inspect_json(clean)
    clean_messages = _messages(clean)
    rng = np.random.default_rng(16)
    data = clean.read_bytes()
    silent = []
    for i in range(count):
        damaged = mutate(data, kind, rng, max_zeros_mib=2)
        path = tmp_path / f"{kind}{i}.mcap"
        path.write_bytes(damaged)
        digest = hashlib.sha256(damaged).digest()
        code, text, summary = _inspect_json(path)
        assert code in (0, 1), text
        # Named: a warning line outside the JSON (its keys include "truncated"), or the
        # summary's own damage list or truncated flag.
        warned = _NAMED.search(text[: text.find("{")] + text[text.rfind("}") + 1 :])
        named = warned or (summary is not None and (summary["damage"] or summary["truncated"]))
        if code == 0 and summary != clean_summary and not named:
            silent.append(("inspect", i))
        fixed = tmp_path / f"{kind}{i}.fixed.mcap"
        result = _run("repair", str(path), "-o", str(fixed))
        if result.exit_code == 0:
            try:
                same = _messages(fixed) == clean_messages
            except SessionError as error:  # the chunk declaring the channels was lost
                assert _NAMED.search(result.output) and "no image channel" in str(error)
                continue
            if not same and not _NAMED.search(result.output):
                silent.append(("repair", i))
            assert _run("inspect", str(fixed)).exit_code == 0
        else:
            assert result.exit_code == 1 and result.output.startswith("error: "), result.output
        assert hashlib.sha256(path.read_bytes()).digest() == digest
    assert silent == []


@pytest.fixture(scope="module")
def face_take(tmp_path_factory):
    from facecap.synth import SynthParams, synthesize

    d = tmp_path_factory.mktemp("face")
    take = synthesize("speech", d / "take.mcap", SynthParams(seconds=1.0, seed=3))
    out = d / "out"
    result = _run("process", str(take.session_path), "-o", str(out))
    assert result.exit_code == 0, result.output
    return take.session_path, _outputs(out, "take")


def _outputs(folder: Path, stem: str) -> dict[str, bytes]:
    return {
        p.name[len(stem) :]: p.read_bytes()
        for p in folder.glob(f"{stem}.*")
        if p.suffix in (".fap", ".csv", ".wav")
    }


def test_process_fails_or_names_the_damage_of_a_mutated_take(face_take, tmp_path):
    take, clean = face_take
    data = take.read_bytes()
    rng = np.random.default_rng(1616)
    for i, kind in enumerate(["flip"] * 8 + ["truncate", "zero_tail"]):
        path = tmp_path / f"m{i}.mcap"
        path.write_bytes(mutate(data, kind, rng, max_zeros_mib=2))
        out = tmp_path / f"out{i}"
        result = _run("process", str(path), "-o", str(out))
        assert result.exit_code in (0, 1), result.output
        if result.exit_code == 0:
            same = _outputs(out, f"m{i}") == clean
            assert same or _NAMED.search(result.output), (kind, result.output)
        else:
            assert "FAILED: " in result.output or result.output.startswith("error: ")


def test_process_of_a_take_with_a_damaged_chunk_fails_naming_it(face_take, tmp_path):
    take, _ = face_take
    offset, length = chunk_offsets(take)[3]
    data = bytearray(take.read_bytes())
    data[offset + length - 100] ^= 0x40
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(data))
    result = _run("process", str(path), "-o", str(tmp_path / "out"))
    assert result.exit_code == 1
    assert f"FAILED: {path} is damaged: the chunk at byte {offset} " in result.output
    assert f"`facecap repair {path}` writes a copy with every intact chunk" in result.output
    assert not list((tmp_path / "out").glob("bad.*"))  # no outputs for a failed take
    # Repaired, the take processes, the lost chunk's frames reported as a gap.
    fixed = tmp_path / "fixed.mcap"
    result = _run("repair", str(path), "-o", str(fixed))
    lost = re.search(r"lost: .*, (\d+) frames at", result.output)
    assert result.exit_code == 0 and lost is not None, result.output
    result = _run("process", str(fixed), "-o", str(tmp_path / "out"))
    assert result.exit_code == 0, result.output
    assert f"warning: {lost.group(1)} frames " in result.output and "missing" in result.output


def test_repair_refuses_to_write_over_its_input_through_a_link(tmp_path):
    path = small_session(tmp_path / "x.mcap")
    before = path.read_bytes()
    (tmp_path / "hard.mcap").hardlink_to(path)
    (tmp_path / "soft.mcap").symlink_to(path)
    for link in ("hard.mcap", "soft.mcap"):
        result = _run("repair", str(path), "-o", str(tmp_path / link), "--overwrite")
        assert result.exit_code == 1
        assert result.output.strip() == (
            f"error: output {tmp_path / link} is the same file as input {path} and would be "
            "overwritten; choose another output (-o)"
        )
    assert path.read_bytes() == before
