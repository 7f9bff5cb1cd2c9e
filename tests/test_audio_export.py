"""The aligned WAV export and the sync marks: sample-exact against the synthetic audio."""

from dataclasses import replace

import numpy as np
import pytest
import soundfile

from facecap.errors import SessionError
from facecap.process import audio as audio_module
from facecap.process.audio import AudioStream, SyncError, export_wav, find_click, find_flash
from facecap.session import AudioBlock, Compression, SessionMeta, SessionWriter, open_session
from facecap.synth import GroundTruth, SynthParams, SynthTake, synthesize
from facecap.synth.damage import chunk_offsets

TAKES = {
    "mono48k": SynthParams(seconds=2.5, seed=1234),
    "stereo48k": SynthParams(seconds=2.5, seed=1234, audio_channels=2),
    "mono16k": SynthParams(seconds=2.5, seed=1234, audio_rate_hz=16_000),
}
T0 = 5_000_000_000  # first frame, ns
RATE = 8000
BLOCK = 400  # samples: 50 ms


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("audio")
    out = {}
    for name, params in TAKES.items():
        r = synthesize("speech", root / f"{name}.mcap", params)
        out[name] = (r.session_path, GroundTruth.load(r.truth_path), params)
    return out


def read_wav(path):
    samples, rate = soundfile.read(path, dtype="int16", always_2d=True)
    return samples, rate


def write_session(
    path, *, audio_start_ns, drop=(), n_frames=30, channels=2, n_blocks=None, **writer
):
    """Frames every 1/30 s from T0; audio blocks of BLOCK samples from ``audio_start_ns``,
    stamped from the sample count, blocks whose index is in ``drop`` left out (as a recorder
    whose queue overflowed); all the frames are written before the audio (`writer`: options of
    the SessionWriter). Returns the blocks written and left out, in order."""
    meta = SessionMeta(
        width=64,
        height=48,
        fps=30.0,
        audio_sample_rate_hz=RATE if channels else 0,
        audio_channels=channels,
    )
    rng = np.random.default_rng(1234)
    n_blocks = n_blocks or (n_frames * RATE // 30 + 2 * BLOCK) // BLOCK
    blocks = [
        rng.integers(-30000, 30000, (BLOCK, channels), dtype=np.int16) for _ in range(n_blocks)
    ]
    image = np.full((48, 64), 20, np.uint8)
    with SessionWriter(path, meta, **writer) as w:
        for k in range(n_frames):
            w.write_frame(image, T0 + round(k * 1e9 / 30), k)
        for b, samples in enumerate(blocks):
            if channels and b not in drop:
                w.write_audio(samples, audio_start_ns + round(b * BLOCK * 1e9 / RATE))
    return blocks


# --- synthetic takes: sample-exact alignment -----------------------------------------------


@pytest.mark.parametrize("name", list(TAKES))
def test_wav_is_the_session_audio_from_the_first_frame_on(takes, tmp_path, name):
    session, truth, params = takes[name]
    result = export_wav(session, tmp_path / "take.wav")
    wav, rate = read_wav(tmp_path / "take.wav")
    with open_session(session) as reader:
        summary = reader.summary()
    assert (rate, wav.shape[1]) == (summary.audio_sample_rate_hz, summary.audio_channels)
    assert (result.sample_rate_hz, result.channels) == (rate, params.audio_channels)
    first_ns = int(truth.time_ns[0])
    assert result.start_ns == first_ns == summary.first_time_ns
    # WAV sample 0 is the synthetic track's sample at the first frame's time.
    first = round((first_ns - truth.meta["audio_start_ns"]) * rate / 1e9)
    assert first > 0  # the synthetic audio leads by 20 ms: samples are dropped
    expected = SynthTake("speech", params).audio.samples(first, len(wav))
    assert np.array_equal(wav, expected[:, : params.audio_channels])
    assert result.trimmed_samples == first
    assert (result.padded_samples, result.gaps, result.gap_samples) == (0, 0, 0)
    assert result.samples == len(wav) == summary.audio_samples - first


@pytest.mark.parametrize("name", list(TAKES))
def test_click_lies_within_1_ms_of_the_flash_frame(takes, tmp_path, name):
    session, truth, params = takes[name]
    export_wav(session, tmp_path / "take.wav")
    click_s = find_click(tmp_path / "take.wav")
    flash_s = (truth.meta["flash_time_ns"] - int(truth.time_ns[0])) / 1e9
    assert abs(click_s - flash_s) < 1e-3
    # The alignment is exact to the sample: the click sample is the flash time, rounded.
    assert abs(click_s - flash_s) <= 0.5 / params.audio_rate_hz + 1e-9
    assert find_flash(session) == (truth.meta["flash_frame"], truth.meta["flash_time_ns"])


def test_first_frame_ns_moves_sample_zero(takes, tmp_path):
    session, truth, params = takes["mono16k"]
    start_ns = int(truth.time_ns[0]) + 250_000_000
    result = export_wav(session, tmp_path / "late.wav", first_frame_ns=start_ns)
    wav, rate = read_wav(tmp_path / "late.wav")
    first = round((start_ns - truth.meta["audio_start_ns"]) * rate / 1e9)
    assert result.start_ns == start_ns and result.trimmed_samples == first
    assert np.array_equal(wav, SynthTake("speech", params).audio.samples(first, len(wav)))


# --- built sessions: late audio, lost blocks, no audio -------------------------------------


def test_audio_starting_after_the_first_frame_is_padded_with_zeros(tmp_path):
    blocks = write_session(tmp_path / "late.mcap", audio_start_ns=T0 + 12_500_000)
    result = export_wav(tmp_path / "late.mcap", tmp_path / "late.wav")
    wav, _ = read_wav(tmp_path / "late.wav")
    pad = round(0.0125 * RATE)
    assert result.padded_samples == pad == 100 and result.trimmed_samples == 0
    assert not wav[:pad].any()
    assert np.array_equal(wav[pad:], np.concatenate(blocks))
    assert result.samples == len(wav) == pad + len(blocks) * BLOCK


def test_a_dropped_block_is_filled_with_zeros_and_counted(tmp_path):
    blocks = write_session(tmp_path / "drop.mcap", audio_start_ns=T0 - 25_000_000, drop={3})
    result = export_wav(tmp_path / "drop.mcap", tmp_path / "drop.wav")
    wav, _ = read_wav(tmp_path / "drop.wav")
    stream = np.concatenate([np.zeros_like(b) if i == 3 else b for i, b in enumerate(blocks)])
    trim = round(0.025 * RATE)
    assert result.trimmed_samples == trim == 200
    assert (result.gaps, result.gap_samples) == (1, BLOCK)
    assert np.array_equal(wav, stream[trim:])  # what follows the hole stays in sync


def test_a_hole_before_the_first_frame_is_not_counted(tmp_path):
    blocks = write_session(tmp_path / "early.mcap", audio_start_ns=T0 - 500_000_000, drop={2})
    result = export_wav(tmp_path / "early.mcap", tmp_path / "early.wav")
    wav, _ = read_wav(tmp_path / "early.wav")
    assert (result.gaps, result.gap_samples, result.trimmed_samples) == (0, 0, 4000)
    assert np.array_equal(wav, np.concatenate(blocks)[4000:])  # the hole was at -400 ms


def test_silence_and_audio_are_written_in_chunks(tmp_path, monkeypatch):
    """An hour-long take must not load into memory: nothing is written all at once."""
    write_session(tmp_path / "long.mcap", audio_start_ns=T0 + 20_000_000_000, n_blocks=400)
    sizes = []
    real_write = soundfile.SoundFile.write

    def spy(self, data):
        sizes.append(len(data))
        return real_write(self, data)

    monkeypatch.setattr(soundfile.SoundFile, "write", spy)
    result = export_wav(tmp_path / "long.mcap", tmp_path / "long.wav")
    assert result.padded_samples == 20 * RATE
    # Bounded writes, and blocks gathered into them (not a write per 400-sample block).
    assert max(sizes) <= audio_module._ZEROS_CHUNK
    assert sum(sizes) // audio_module._ZEROS_CHUNK <= len(sizes) < 400
    assert sum(sizes) == result.samples == 20 * RATE + 400 * BLOCK


def test_a_session_without_audio_gives_none(tmp_path):
    write_session(tmp_path / "mute.mcap", audio_start_ns=T0, channels=0)
    assert export_wav(tmp_path / "mute.mcap", tmp_path / "mute.wav") is None
    assert not (tmp_path / "mute.wav").exists()


def test_no_frames_and_no_start_is_an_error(tmp_path):
    write_session(tmp_path / "blind.mcap", audio_start_ns=T0, n_frames=0, n_blocks=3)
    with pytest.raises(SessionError, match=r"no video frames.*first_frame_ns"):
        export_wav(tmp_path / "blind.mcap", tmp_path / "blind.wav")
    result = export_wav(tmp_path / "blind.mcap", tmp_path / "blind.wav", first_frame_ns=T0)
    assert result is not None and result.samples == 3 * BLOCK


def test_the_wav_replaces_an_old_one_atomically(tmp_path):
    (tmp_path / "take.wav").write_bytes(b"old")
    write_session(tmp_path / "take.mcap", audio_start_ns=T0)
    export_wav(tmp_path / "take.mcap", tmp_path / "take.wav")
    assert read_wav(tmp_path / "take.wav")[1] == RATE
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.mcap", "take.wav"]


# --- the audio kept while the frames are read -------------------------------------------------


def kept_with_frames(path):
    """The session's audio handed over while its frames are read, and the frames' times."""
    stream = AudioStream(path)
    with open_session(path) as reader:
        times = [f.time_ns for f in reader.frames(audio_to=stream.add)]
    return stream, times


@pytest.mark.parametrize(
    ("start", "drop", "first_frame_ns"),
    [(T0 - 25_000_000, {3}, None), (T0 + 12_500_000, (), None), (T0, {0, 5}, T0 + 61_000_000)],
)
def test_the_audio_kept_with_the_frames_gives_the_wav_export_wav_gives(
    tmp_path, start, drop, first_frame_ns
):
    # Small chunks, the audio written after the frames: chunks of audio alone, overlapping
    # those of frames in time, whose messages the reader merges.
    path = tmp_path / "s.mcap"
    write_session(path, audio_start_ns=start, drop=drop, chunk_size_bytes=4000)
    assert len(chunk_offsets(path)) > 10
    stream, times = kept_with_frames(path)
    with open_session(path) as reader:
        assert times == [f.time_ns for f in reader.frames()]
    expected = export_wav(path, tmp_path / "read.wav", first_frame_ns)
    kept = stream.write_wav(tmp_path / "kept.wav", first_frame_ns or T0)
    assert kept == replace(expected, path=tmp_path / "kept.wav")
    assert (tmp_path / "kept.wav").read_bytes() == (tmp_path / "read.wav").read_bytes()


def test_a_damaged_chunk_of_audio_alone_fails_the_kept_audio_not_the_frames(tmp_path):
    path = tmp_path / "s.mcap"
    write_session(path, audio_start_ns=T0, chunk_size_bytes=4000, compression=Compression.NONE)
    offset, length = chunk_offsets(path)[-1]  # written last: audio blocks alone
    with open(path, "r+b") as f:
        f.seek(offset + length - 40)
        byte = f.read(1)
        f.seek(offset + length - 40)
        f.write(bytes([byte[0] ^ 0x10]))
    stream, times = kept_with_frames(path)
    assert times == [T0 + round(k * 1e9 / 30) for k in range(30)]
    with pytest.raises(SessionError) as read:
        export_wav(path, tmp_path / "read.wav")
    with pytest.raises(SessionError) as kept:
        stream.write_wav(tmp_path / "kept.wav", T0)
    assert str(kept.value) == str(read.value)
    assert f"chunk at byte {offset} fails its CRC" in str(read.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.mcap"]


def test_a_block_of_another_format_ends_the_stream_with_its_error(tmp_path):
    stream = AudioStream(tmp_path / "s.mcap")
    stream.add(AudioBlock(T0, np.ones((BLOCK, 2), np.int16), RATE))
    stream.add(AudioBlock(T0 + 50_000_000, np.ones((BLOCK, 1), np.int16), RATE))
    stream.add(AudioBlock(T0 + 100_000_000, np.ones((BLOCK, 2), np.int16), 2 * RATE))
    wrong = r"at 5050000000 ns in .*s\.mcap is 8000 Hz x1, the first was 8000 Hz x2"
    with pytest.raises(SessionError, match=wrong):
        stream.write_wav(tmp_path / "s.wav", T0)
    assert not (tmp_path / "s.wav").exists()
    empty = AudioStream(tmp_path / "s.mcap")
    assert empty.write_wav(tmp_path / "s.wav", T0) is None


# --- sync marks: failures ------------------------------------------------------------------


def test_no_click_in_a_quiet_wav(tmp_path):
    soundfile.write(tmp_path / "quiet.wav", np.full(1000, 16384, np.int16), RATE)  # = half
    with pytest.raises(SyncError, match=r"no sync click in .*quiet\.wav"):
        find_click(tmp_path / "quiet.wav")
    with pytest.raises(SyncError, match="cannot read"):
        find_click(tmp_path / "none.wav")


def test_no_flash_in_a_steady_video(tmp_path):
    write_session(tmp_path / "steady.mcap", audio_start_ns=T0)
    with pytest.raises(SyncError, match="no sync flash"):
        find_flash(tmp_path / "steady.mcap")


def test_flash_search_can_stop_early(takes):
    session, truth, _ = takes["mono48k"]
    flash_s = (truth.meta["flash_time_ns"] - int(truth.time_ns[0])) / 1e9
    assert find_flash(session, max_seconds=flash_s + 0.2)[0] == truth.meta["flash_frame"]
    with pytest.raises(SyncError):
        find_flash(session, max_seconds=flash_s - 0.2)
