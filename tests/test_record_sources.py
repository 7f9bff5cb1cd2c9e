"""Recording sources: specs, video and audio files, the synthetic face, cameras and mics
(faked, or absent as on a machine without them)."""

import sys
from dataclasses import replace

import numpy as np
import pytest
import soundfile
from numpy.testing import assert_allclose
from record_fakes import fake_sounddevice, numbered_frames, write_video, write_wav
from scipy.signal import resample_poly

from facecap.errors import ParameterError, SourceError
from facecap.record.camera import Camera
from facecap.record.clock import Clock
from facecap.record.resample import Resampler
from facecap.record.sources import (
    AudioKind,
    AudioSpec,
    LoopPeriod,
    Microphone,
    SourceParams,
    VideoFile,
    VideoKind,
    VideoSpec,
    WavFile,
    open_sources,
    parse_audio_spec,
    parse_video_spec,
)


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("camera:0", VideoSpec(VideoKind.CAMERA, "0")),
        ("camera", VideoSpec(VideoKind.CAMERA, "0")),
        ("camera:12", VideoSpec(VideoKind.CAMERA, "12")),
        ("/dev/video2", VideoSpec(VideoKind.DEVICE, "/dev/video2")),
        ("rtsp://cam.local/stream", VideoSpec(VideoKind.DEVICE, "rtsp://cam.local/stream")),
        ("file:old takes/t1.avi", VideoSpec(VideoKind.FILE, "old takes/t1.avi")),
        ("synthetic:turn30", VideoSpec(VideoKind.SYNTHETIC, "turn30")),
        ("synthetic", VideoSpec(VideoKind.SYNTHETIC, "speech")),
    ],
)
def test_video_specs(text, spec):
    assert parse_video_spec(text) == spec
    assert parse_video_spec(str(spec)) == spec  # str() gives a spec back


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("take.avi", "--source 'take.avi' is not a video source; use camera:N, a device path"),
        ("camera:one", "the camera index must be a number, e.g. camera:0"),
        ("synthetic:sing", "no scenario 'sing'; choose one of: still, brow-left"),
        ("file:", "is not a video source"),
    ],
)
def test_bad_video_specs(text, message):
    with pytest.raises(ParameterError, match=message):
        parse_video_spec(text)


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("mic", AudioSpec(AudioKind.MIC)),
        ("mic:USB Audio", AudioSpec(AudioKind.MIC, "USB Audio")),
        ("file:take.wav", AudioSpec(AudioKind.FILE, "take.wav")),
        ("synthetic", AudioSpec(AudioKind.SYNTHETIC)),
        ("none", AudioSpec(AudioKind.NONE)),
    ],
)
def test_audio_specs(text, spec):
    assert parse_audio_spec(text) == spec
    assert parse_audio_spec(str(spec)) == spec


def test_bad_audio_spec():
    with pytest.raises(ParameterError, match="--audio 'speaker' is not an audio source; use mic"):
        parse_audio_spec("speaker")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"width": 640}, "--size needs both width and height"),
        ({"width": 8, "height": 8}, "--size 8x8: width and height must be 16 to 8192"),
        ({"video": "file:x.avi", "width": 64, "height": 48}, "file:x.avi records at its own size"),
        ({"fps": 500.0}, "--fps 500.0: must be 1 to 240"),
        ({"audio_rate_hz": 96000}, "--audio-rate 96000: must be 8000 to 48000 Hz"),
        ({"audio_channels": 6}, "--audio-channels 6: must be 1 or 2"),
    ],
)
def test_source_params_name_the_option(changes, message):
    with pytest.raises(ParameterError, match=message):
        SourceParams(**changes)


# --- video files ------------------------------------------------------------------------------


def test_video_file_is_paced_at_its_rate_and_stamped_on_schedule(tmp_path):
    frames = numbered_frames(8)
    path = write_video(tmp_path / "t.avi", frames, fps=25.0)
    source = VideoFile(path, fps=200.0)  # --fps overrides the container's rate (fast test)
    assert (source.width, source.height, source.fps) == (64, 48, 200.0)
    clock = Clock()
    t0 = clock.now_ns() + 10_000_000
    source.start(clock, t0)
    got = []
    while (frame := source.read()) is not None:
        assert clock.now_ns() >= frame.time_ns  # delivered at (or after) its exposure, never before
        got.append(frame)
    source.close()
    assert [f.index for f in got] == list(range(8))
    assert [f.time_ns for f in got] == [t0 + round(k * 5_000_000) for k in range(8)]
    for frame, image in zip(got, frames, strict=True):
        assert np.array_equal(frame.image, image)  # raw AVI: lossless, gray


def test_video_file_loops(tmp_path):
    frames = numbered_frames(3)
    source = VideoFile(write_video(tmp_path / "t.avi", frames), fps=200.0, loop=True)
    source.start(Clock(), Clock.now_ns())
    got = [source.read()]
    while got[-1].index < 7:
        got.append(source.read())
    source.close()
    indexes = [f.index for f in got]
    assert indexes == sorted(set(indexes))  # the counter runs on (a busy machine may skip)
    assert all(np.array_equal(f.image, frames[f.index % 3]) for f in got)


@pytest.mark.parametrize("wav_s", [0.02, 0.045])  # shorter and longer than the video
def test_a_looped_video_and_wav_restart_together(tmp_path, wav_s):
    # 6 frames at 200 fps loop every 30 ms: 480 samples at 16 kHz, whatever the WAV's length
    # (independent loops would drift 160 or 240 samples a loop).
    write_video(tmp_path / "t.avi", numbered_frames(6))
    noise = np.random.default_rng(1234).integers(-9999, 9999, (round(wav_s * 16000), 1))
    soundfile.write(tmp_path / "t.wav", noise.astype(np.int16), 16000, subtype="PCM_16")
    params = SourceParams(video=f"file:{tmp_path / 't.avi'}", audio=f"file:{tmp_path / 't.wav'}")
    sources = open_sources(replace(params, fps=200.0, loop=True))
    video, audio = sources.video, sources.audio
    assert video.loop_period == audio.loop_period == LoopPeriod(6, 200.0)
    audio.start(Clock(), Clock.now_ns())
    played = np.concatenate([audio.read().samples for _ in range(8)])[:, 0]  # 5 loops
    sources.video.close()
    audio.close()
    wav = soundfile.read(tmp_path / "t.wav", dtype="int16")[0]
    kept = min(len(wav), 480)
    for loop in range(5):
        assert np.array_equal(played[480 * loop : 480 * loop + kept], wav[:kept])
        assert not played[480 * loop + kept : 480 * (loop + 1)].any()  # silence after a short WAV


def test_missing_unreadable_and_empty_videos(tmp_path):
    with pytest.raises(SourceError, match=r"gone\.avi does not exist; check the name and folder"):
        VideoFile(tmp_path / "gone.avi")
    text = tmp_path / "notes.avi"
    text.write_text("not a video\n" * 100)
    with pytest.raises(SourceError, match=r"OpenCV cannot read .*notes\.avi: not a video"):
        VideoFile(text)
    empty = write_video(tmp_path / "empty.avi", [])
    with pytest.raises(SourceError, match=r"empty\.avi has no frames; pass a video with at least"):
        VideoFile(empty)
    with pytest.raises(SourceError, match="is a folder"):
        VideoFile(tmp_path)


# --- audio files ------------------------------------------------------------------------------


def test_wav_is_paced_in_blocks_and_keeps_every_sample(tmp_path):
    path = write_wav(tmp_path / "a.wav", 0.3, rate=16000, channels=2)
    source = WavFile(path)
    assert (source.sample_rate_hz, source.channels, source.block) == (16000, 2, 320)
    clock = Clock()
    source.start(clock, clock.now_ns())
    chunks = []
    while (chunk := source.read()) is not None:
        assert clock.now_ns() >= chunk.first_sample_ns + len(chunk.samples) * 62_500 - 1
        chunks.append(chunk)
    source.close()
    got = np.concatenate([c.samples for c in chunks])
    assert np.array_equal(got, soundfile.read(path, dtype="int16")[0])


def test_wav_channels_are_mixed_or_duplicated(tmp_path):
    stereo = soundfile.read(write_wav(tmp_path / "s.wav", 0.1, channels=2), dtype="int16")[0]
    source = WavFile(tmp_path / "s.wav", channels=1)
    source.start(Clock(), Clock.now_ns())
    mono = source.read().samples
    expected = np.round(stereo[: len(mono)].mean(axis=1, keepdims=True)).astype(np.int16)
    assert np.array_equal(mono, expected)
    write_wav(tmp_path / "m.wav", 0.1, channels=1)
    source = WavFile(tmp_path / "m.wav", channels=2)
    source.start(Clock(), Clock.now_ns())
    both = source.read().samples
    assert both.shape[1] == 2 and np.array_equal(both[:, 0], both[:, 1])


def test_a_wav_at_another_rate_than_asked_is_resampled_as_it_plays(tmp_path):
    path = write_wav(tmp_path / "a.wav", 0.25, rate=44100, channels=2)
    source = WavFile(path, rate_hz=48000)
    assert (source.sample_rate_hz, source.block, source.info["audio.file_rate_hz"]) == (
        48000,
        960,
        "44100",
    )
    assert source.notes == [
        f"{path} is 44100 Hz: resampled to the 48000 Hz asked as it plays (leave out "
        "--audio-rate to record it as it is)"
    ]
    source.start(Clock(), Clock.now_ns())
    chunks = []
    while (chunk := source.read()) is not None:
        chunks.append(chunk.samples)
    got = np.concatenate(chunks)
    # Every sample as scipy resamples the whole file at once, and the 300 Hz tone kept.
    whole = resample_poly(soundfile.read(path, dtype="int16")[0].astype(float), 160, 147, axis=0)
    assert np.array_equal(got, np.rint(whole).astype(np.int16))
    t = np.arange(len(got)) / 48000
    middle = slice(2000, -2000)  # the tone starts and stops abruptly: ringing at the ends
    assert_allclose(got[middle, 0], 0.5 * 32767 * np.sin(2 * np.pi * 300 * t[middle]), atol=40)
    assert WavFile(path).sample_rate_hz == 44100  # without --audio-rate: the file's own


@pytest.mark.parametrize(("rate_in", "rate_out"), [(48000, 44100), (8000, 48000), (48000, 8000)])
def test_resampling_in_blocks_equals_resampling_at_once(rate_in, rate_out):
    rng = np.random.default_rng(1234)
    signal = rng.normal(0, 6000, (round(1.3 * rate_in), 2)).astype(np.int16)
    read_at = [0]

    def read(n):
        out = signal[read_at[0] : read_at[0] + n]
        read_at[0] += len(out)
        return out

    resampler = Resampler(read, rate_in, rate_out, 2)
    blocks = []
    while len(block := resampler.read(777)):  # any block size
        blocks.append(block)
    g = np.gcd(rate_in, rate_out)
    whole = resample_poly(signal.astype(float), rate_out // g, rate_in // g, axis=0)
    assert np.array_equal(np.concatenate(blocks), np.clip(np.rint(whole), -32768, 32767))


def test_bad_wavs(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        WavFile(tmp_path / "gone.wav")
    junk = tmp_path / "junk.wav"
    junk.write_bytes(b"RIFF0000WAVEjunk" * 10)
    with pytest.raises(SourceError, match=r"cannot read .*junk\.wav as audio"):
        WavFile(junk)
    soundfile.write(tmp_path / "empty.wav", np.zeros((0, 1)), 16000)
    with pytest.raises(SourceError, match="has no samples"):
        WavFile(tmp_path / "empty.wav")
    write_wav(tmp_path / "hi.wav", 0.1, rate=96000)
    with pytest.raises(SourceError, match="is 96000 Hz; sessions take 8000 to 48000 Hz"):
        WavFile(tmp_path / "hi.wav")


# --- the synthetic face -------------------------------------------------------------------------


def test_synthetic_sources_share_a_take_and_the_flash_instant():
    video, audio = open_sources(
        SourceParams(video="synthetic:speech", audio="synthetic", width=96, height=72, take_s=2.0)
    )
    assert (video.width, video.height, video.fps) == (96, 72, 30.0)
    assert video.info == {"synth.scenario": "speech", "synth.seed": "0"}
    clock = Clock()
    t0 = clock.now_ns() + 5_000_000
    video.start(clock, t0)
    audio.start(clock, t0)
    assert video.flash.time_ns == t0 + round(15 * 1e9 / 30)  # frame 15, exposed at 0.5 s
    assert audio.flash is video.flash
    first = video.read()
    assert (first.index, first.time_ns, first.image.shape) == (0, t0, (72, 96))
    chunk = audio.read()
    assert chunk.samples.shape == (960, 1) and chunk.samples.dtype == np.int16
    video.close()
    audio.close()


def test_synthetic_video_ends_with_its_take():
    video, audio = open_sources(
        SourceParams(
            video="synthetic:still", audio="none", width=64, height=64, fps=100.0, take_s=1.0
        )
    )
    assert audio is None
    video.start(Clock(), Clock.now_ns())
    indexes = []
    while (frame := video.read()) is not None:
        indexes.append(frame.index)
    # 100 frames, unless the machine was too busy for some (skipped, as a camera would)
    assert indexes[-1] == 99 and indexes == sorted(set(indexes))


# --- hardware that is not there ----------------------------------------------------------------


def test_a_camera_that_does_not_open_says_what_does():
    with pytest.raises(SourceError) as error:
        Camera(97)
    message = str(error.value)
    assert message.startswith("camera:97 does not open")
    # Either the cameras that do open, or that none does and what to record from instead.
    assert "cameras that open: camera:" in message or (
        "no camera opens on this machine; pass --source file:VIDEO or synthetic:speech" in message
    )


def test_mic_without_sounddevice_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # import fails, as when not installed
    with pytest.raises(SourceError) as error:
        Microphone(None)
    assert "--audio mic needs the sounddevice package" in str(error.value)
    assert "pip install 'facecap[live]'; or pass --audio file:WAV, synthetic or none" in str(
        error.value
    )


def test_a_missing_mic_lists_the_inputs(monkeypatch):
    monkeypatch.setitem(sys.modules, "sounddevice", fake_sounddevice(inputs=("Fake USB mic",)))
    with pytest.raises(SourceError) as error:
        Microphone("Zoom H4")
    assert str(error.value) == (
        "no microphone 'Zoom H4' (inputs: 0 'Fake USB mic'); pass --audio mic:N or mic:NAME, or "
        "--audio file:WAV, synthetic or none"
    )
    monkeypatch.setitem(sys.modules, "sounddevice", fake_sounddevice(inputs=()))
    with pytest.raises(SourceError, match=r"no microphone None \(this machine has no audio input"):
        Microphone(None)


def test_fake_mic_blocks_carry_their_adc_time(monkeypatch):
    monkeypatch.setitem(sys.modules, "sounddevice", fake_sounddevice())
    mic = Microphone("USB", rate_hz=16000, channels=2)
    assert mic.spec == "mic:USB" and mic.info == {"audio.device": "Fake USB mic"}
    clock = Clock()
    mic.start(clock, clock.now_ns())
    chunks = [mic.read() for _ in range(5)]
    mic.close()
    assert all(c.samples.shape == (320, 2) for c in chunks)
    starts = np.array([c.first_sample_ns for c in chunks])
    # ADC times 20 ms apart, whatever the callback's own jitter
    assert np.allclose(np.diff(starts), 20_000_000, atol=200_000)
