"""The aligned WAV export and the sync marks: sample-exact against the synthetic audio."""

import numpy as np
import pytest
import soundfile

from facecap.errors import SessionError
from facecap.process import audio as audio_module
from facecap.process.audio import SyncError, export_wav, find_click, find_flash
from facecap.session import SessionMeta, SessionWriter, open_session
from facecap.synth import GroundTruth, SynthParams, SynthTake, synthesize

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


def write_session(path, *, audio_start_ns, drop=(), n_frames=30, channels=2, n_blocks=None):
    """Frames every 1/30 s from T0; audio blocks of BLOCK samples from ``audio_start_ns``,
    stamped from the sample count, blocks whose index is in ``drop`` left out (as a recorder
    whose queue overflowed). Returns the blocks written and left out, in order."""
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
    with SessionWriter(path, meta) as w:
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
