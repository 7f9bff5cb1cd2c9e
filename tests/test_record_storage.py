"""The recorder's chunk compression: zstd at its own level, in standard MCAP files."""

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from facecap.errors import ParameterError
from facecap.record.storage import chunk_zstd_level, mcap_writer
from facecap.session import SessionMeta, SessionWriter, open_session

META = SessionMeta(
    width=64,
    height=48,
    fps=30.0,
    audio_sample_rate_hz=8000,
    audio_channels=1,
    created="2026-01-01T00:00:00.000+00:00",
)


def _frames(n):
    """Sensor-like noise: compressible, and differently at each zstd level."""
    rng = np.random.default_rng(1234)
    return [np.clip(rng.normal(60, 9, (48, 64)), 0, 255).astype(np.uint8) for _ in range(n)]


def _write(path, frames, **options):
    with SessionWriter(path, META, chunk_size_bytes=1 << 14, **options) as writer:
        for k, image in enumerate(frames):
            writer.write_frame(image, k * 33_333_333, k)
            writer.write_audio(np.full((266, 1), k, np.int16), k * 33_333_333)


def _chunks(path):
    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def test_zstd_chunks_at_the_recorders_level_in_a_standard_file(tmp_path):
    assert chunk_zstd_level() == 1
    frames = _frames(60)
    path = tmp_path / "level1.mcap"
    _write(path, frames, mcap_writer=mcap_writer(1))
    chunks = _chunks(path)
    assert len(chunks) > 5 and {c.compression for c in chunks} == {"zstd"}
    level1, level3 = zstandard.ZstdCompressor(level=1), zstandard.ZstdCompressor(level=3)
    differ = 0
    for chunk in chunks:
        raw = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        assert chunk.data == level1.compress(raw)
        differ += chunk.data != level3.compress(raw)
    assert differ > len(chunks) // 2  # level 3 (mcap's own) would have written other bytes
    with open(path, "rb") as f:  # indexed, readable by mcap's own reader
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count == 120
    with open_session(path) as session:
        assert all(np.array_equal(f.image, frames[f.index]) for f in session.frames())


def test_the_leveled_writer_at_mcaps_level_writes_mcaps_own_bytes(tmp_path):
    # The guard on running mcap's private chunk method with another compressor: at mcap's
    # level, nothing else in the file may change.
    frames = _frames(30)
    _write(tmp_path / "mcap.mcap", frames)
    _write(tmp_path / "ours.mcap", frames, mcap_writer=mcap_writer(3))
    assert (tmp_path / "ours.mcap").read_bytes() == (tmp_path / "mcap.mcap").read_bytes()


def test_a_zstd_level_out_of_range():
    with pytest.raises(ParameterError, match="zstd_level 0: must be 1 to 22"):
        mcap_writer(0)
