"""A session writer on a disk that fails, and `repair` of files cut short."""

import numpy as np
import pytest
from record_fakes import FillingDisk

from facecap.errors import FacecapWarning, SessionError, StorageError
from facecap.session import SessionMeta, SessionWriter, open_session, repair

META = SessionMeta(width=64, height=48, fps=30.0, audio_sample_rate_hz=8000, audio_channels=1)
PERIOD = 33_333_333


def _noise(rng, k):
    return rng.integers(0, 256, (48, 64), dtype=np.uint8)


def _write(writer, n, rng, start=0):
    for k in range(start, start + n):
        writer.write_frame(_noise(rng, k), k * PERIOD, k)
        if k % 3 == 0:
            writer.write_audio(rng.integers(-99, 99, (800, 1), dtype=np.int16), k * PERIOD)


def test_a_full_disk_breaks_the_writer_and_close_keeps_what_is_complete(tmp_path):
    rng = np.random.default_rng(1234)
    path = tmp_path / "full.mcap"
    writer = SessionWriter(
        path, META, chunk_size_bytes=20_000, opener=lambda p, o: FillingDisk(p, 60_000)
    )
    with pytest.raises(StorageError) as error:
        _write(writer, 1000, rng)
    assert str(error.value) == f"disk full writing {path}; free space or write to another disk"
    assert error.value.errno == 28
    written = writer.frames_written
    with pytest.raises(StorageError, match="disk full"):  # broken for good
        writer.write_frame(np.zeros((48, 64), np.uint8), 10**12, 99_999)
    writer.close()
    writer.close()  # a second close does nothing
    with open_session(path) as session:  # ends properly: no truncation warning
        frames = list(session.frames())
        assert not session.truncated and session.meta == writer.meta
    assert 0 < len(frames) <= written
    assert [f.sequence for f in frames] == list(range(len(frames)))


def test_the_disk_filling_while_finishing(tmp_path):
    rng = np.random.default_rng(1234)
    path = tmp_path / "late.mcap"
    disk: list[FillingDisk] = []

    def opener(p, overwrite):
        disk.append(FillingDisk(p, 1 << 30))
        return disk[0]

    writer = SessionWriter(path, META, chunk_size_bytes=20_000, opener=opener)
    _write(writer, 40, rng)
    writer.flush()
    disk[0].capacity = disk[0].tell() + 100  # no room for the last chunk and the index
    with pytest.raises(StorageError, match="disk full"):
        writer.close()
    with open_session(path) as session:
        assert len(list(session.frames())) > 0 and not session.truncated


def test_no_room_even_for_the_header_leaves_no_file(tmp_path):
    path = tmp_path / "none.mcap"
    with pytest.raises(StorageError, match="disk full"):
        SessionWriter(path, META, opener=lambda p, o: FillingDisk(p, 100))
    assert not path.exists()


def _complete(tmp_path, n=90):
    path = tmp_path / "whole.mcap"
    with SessionWriter(path, META, chunk_size_bytes=30_000) as writer:
        _write(writer, n, np.random.default_rng(7))
        writer.write_metadata("facecap.session.end", {"frames": str(n)})
    return path


@pytest.mark.parametrize("keep", [0.35, 0.7, 0.99])
def test_repair_of_a_cut_file_keeps_every_complete_chunk(tmp_path, keep):
    whole = _complete(tmp_path)
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep)])
    with pytest.warns(FacecapWarning, match="truncated"), open_session(cut) as session:
        readable = [(f.sequence, f.time_ns, f.image.tobytes()) for f in session.frames()]
        audio = [(b.time_ns, b.samples.tobytes()) for b in session.audio_blocks()]
    r = repair(cut, tmp_path / "fixed.mcap")
    assert r.source_truncated and r.bytes_dropped > 0
    assert r.messages["/camera/image"] == len(readable)
    with open_session(r.path) as session:  # complete and indexed: no warning
        assert [(f.sequence, f.time_ns, f.image.tobytes()) for f in session.frames()] == readable
        assert [(b.time_ns, b.samples.tobytes()) for b in session.audio_blocks()] == audio
        assert session.meta == _meta_of(whole)
        assert session.metadata["facecap.repair"]["source"] == "cut.mcap"
    assert cut.read_bytes() == data[: int(len(data) * keep)]  # the input is never changed


def _meta_of(path):
    with open_session(path) as session:
        return session.meta


def test_repair_of_a_complete_file_rewrites_it(tmp_path):
    whole = _complete(tmp_path)
    r = repair(whole, tmp_path / "again.mcap")
    assert not r.source_truncated and r.bytes_dropped == 0 and r.metadata == 2
    with open_session(whole) as a, open_session(r.path) as b:
        assert [f.image.tobytes() for f in a.frames()] == [f.image.tobytes() for f in b.frames()]
        assert b.metadata["facecap.session.end"] == {"frames": "90"}


def test_repair_errors(tmp_path):
    whole = _complete(tmp_path)
    with pytest.raises(SessionError, match="repair writes a new file"):
        repair(whole, whole)
    with pytest.raises(SessionError, match="repair writes a new file"):
        repair(whole, tmp_path / "." / "whole.mcap", overwrite=True)  # never in place
    (tmp_path / "taken.mcap").write_bytes(b"x")
    with pytest.raises(SessionError, match=r"taken\.mcap exists; pass --overwrite"):
        repair(whole, tmp_path / "taken.mcap")
    with pytest.raises(SessionError, match="does not exist"):
        repair(tmp_path / "gone.mcap", tmp_path / "y.mcap")
    header_only = tmp_path / "short.mcap"
    header_only.write_bytes(whole.read_bytes()[:12])
    with pytest.raises(SessionError, match="truncated inside its header"):
        repair(header_only, tmp_path / "z.mcap")
    assert not (tmp_path / "z.mcap").exists()
