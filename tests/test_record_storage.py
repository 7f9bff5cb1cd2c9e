"""The recorder's chunk compression: zstd at its own level, in standard MCAP files.

Its writer (facecap.record.chunked) is checked against mcap's own reader and Writer."""

import numpy as np
import pytest
import zstandard
from mcap.reader import SeekingReader, make_reader
from mcap.records import Chunk, Footer, Message
from mcap.stream_reader import StreamReader

from facecap.errors import ParameterError
from facecap.record.storage import find_bright_spots, mcap_writer
from facecap.session import Compression, SessionMeta, SessionWriter, open_session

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


def test_at_mcaps_level_the_file_is_byte_for_byte_mcaps_own(tmp_path):
    # The layout (records, indexes, summary, statistics, CRCs) is mcap's Writer's: at mcap's
    # zstd level only the compressor could differ, and it does not.
    frames = _frames(30)
    _write(tmp_path / "mcap.mcap", frames)
    _write(tmp_path / "ours.mcap", frames, mcap_writer=mcap_writer(3))
    assert (tmp_path / "ours.mcap").read_bytes() == (tmp_path / "mcap.mcap").read_bytes()


def test_a_zstd_level_out_of_range():
    with pytest.raises(ParameterError, match="zstd_level 0: must be 1 to 22"):
        mcap_writer(0)


def test_every_reading_route_of_mcap_accepts_the_file(tmp_path):
    frames = _frames(60)
    path = tmp_path / "level1.mcap"
    _write(path, frames, mcap_writer=mcap_writer(1))
    with open(path, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)  # chunk CRCs checked
    assert sum(isinstance(r, Message) for r in records) == 120
    assert isinstance(records[-1], Footer) and records[-1].summary_crc != 0
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        stats = summary.statistics
        assert stats is not None and stats.chunk_count == len(summary.chunk_indexes) > 5
        assert stats.message_count == 120 and stats.channel_count == 3
        assert (stats.message_start_time, stats.message_end_time) == (0, 59 * 33_333_333)
        images = list(reader.iter_messages(topics=["/camera/image"]))
        assert [m.log_time for _, _, m in images] == [k * 33_333_333 for k in range(60)]
        later = list(reader.iter_messages(starting_at=30 * 33_333_333, log_time_order=False))
        assert len(later) == 60  # 30 frames and 30 audio blocks, found through the indexes
        assert [m.name for m in reader.iter_metadata()] == ["facecap.session"]


def test_lz4_and_none_stay_with_mcaps_writer(tmp_path):
    frames = _frames(10)
    for compression in (Compression.LZ4, Compression.NONE):
        ours = tmp_path / f"ours-{compression.value}.mcap"
        theirs = tmp_path / f"mcap-{compression.value}.mcap"
        _write(ours, frames, compression=compression, mcap_writer=mcap_writer(1))
        _write(theirs, frames, compression=compression)
        assert ours.read_bytes() == theirs.read_bytes()


def test_bright_spots_are_the_centres_of_blobs_big_enough():
    image = np.full((120, 160), 30, np.uint8)
    image[10:14, 20:26] = 250  # 4 x 6: centre (22.5, 11.5)
    image[100:103, 150:153] = 200  # 3 x 3: centre (151, 101)
    image[50, 80] = 255  # one pixel: noise, not a marker
    wide = image.astype(np.uint16) * 257
    for frame in (image, wide):
        spots = find_bright_spots(frame)
        order = np.argsort(spots[:, 1])
        np.testing.assert_allclose(spots[order], [[22.5, 11.5], [151.0, 101.0]], atol=1e-9)
    assert find_bright_spots(np.zeros((48, 64), np.uint8)).shape == (0, 2)
