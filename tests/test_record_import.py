"""`facecap import` (archived video + WAV into a session) and `facecap frames` (the frame
grabber): counts, sizes, times and content against the files written here."""

import numpy as np
import pytest
import soundfile
from click.testing import CliRunner
from record_fakes import numbered_frames, write_video, write_wav

from facecap.cli import main
from facecap.errors import ParameterError, SourceError
from facecap.record.grabber import GrabParams, ImageFormat, grab_frames
from facecap.record.importer import ImportParams, import_video
from facecap.record.storage import Roi
from facecap.session import SessionMeta, SessionWriter, open_session


@pytest.mark.parametrize(("codec", "suffix"), [("raw", "avi"), ("mjpg", "avi"), ("mp4v", "mp4")])
def test_import_keeps_every_frame_at_the_container_rate(tmp_path, codec, suffix):
    images = numbered_frames(24)
    video = write_video(tmp_path / f"old.{suffix}", images, fps=25.0, codec=codec)
    r = import_video(ImportParams(video, tmp_path / "take.mcap", pixel_floor=0))
    assert (r.frames, r.container_frames, r.width, r.height, r.fps) == (24, 24, 64, 48, 25.0)
    with open_session(tmp_path / "take.mcap") as session:
        frames = list(session.frames())
        meta = session.meta
    assert [f.time_ns for f in frames] == [k * 40_000_000 for k in range(24)]
    assert [f.sequence for f in frames] == list(range(24))
    for frame, image in zip(frames, images, strict=True):
        if codec == "raw":
            assert np.array_equal(frame.image, image)
        else:  # lossy: the right frame (flat level 2k + 20), in order
            assert abs(np.median(frame.image) - image[0, 0]) <= 2
    assert meta.video_source == f"file:{video}" and meta.audio_source == "none"
    assert meta.extra["recorder"] == "facecap import" and meta.extra["video.file_frames"] == "24"


def test_import_with_audio_an_offset_floor_and_roi(tmp_path):
    video = write_video(tmp_path / "v.avi", numbered_frames(10), fps=10.0)
    wav = write_wav(tmp_path / "v.wav", 1.0, rate=8000, channels=2)
    out = tmp_path / "t.mcap"
    params = ImportParams(
        video,
        out,
        audio=wav,
        audio_offset_ms=-50.0,
        roi=Roi(16, 8, 32, 32),
        pixel_floor=100,
        subject="archive 2009",
    )
    r = import_video(params)
    assert r.audio_samples == 8000 and r.audio_rate_hz == 8000
    assert r.summary().startswith(f"wrote {out}: 10 frames 32x32 at 10 fps, 1.0 s of audio")
    with open_session(out) as session:
        frames = list(session.frames())
        blocks = list(session.audio_blocks())
        meta = session.meta
    # The audio started 50 ms before the video: times stay >= 0, the video moves later.
    assert frames[0].time_ns == 50_000_000 and blocks[0].time_ns == 0
    samples = np.concatenate([b.samples for b in blocks])
    assert np.array_equal(samples, soundfile.read(wav, dtype="int16")[0])
    assert [b.time_ns for b in blocks] == sorted(b.time_ns for b in blocks)
    assert frames[0].image.shape == (32, 32)
    assert set(np.unique(frames[3].image)) == {0, 240}  # the flat level 26 fell under the floor
    assert (meta.audio_channels, meta.subject, meta.extra["roi"]) == (
        2,
        "archive 2009",
        "16,8,32,32",
    )


def test_import_refuses_what_it_cannot_read(tmp_path):
    with pytest.raises(SourceError, match="has no frames"):
        import_video(ImportParams(write_video(tmp_path / "e.avi", []), tmp_path / "a.mcap"))
    good = write_video(tmp_path / "v.avi", numbered_frames(3))
    with pytest.raises(SourceError, match="does not exist"):
        import_video(ImportParams(good, tmp_path / "b.mcap", audio=tmp_path / "none.wav"))
    with pytest.raises(ParameterError, match="--roi 60,0,32,32 reaches outside the 64x48 frames"):
        import_video(ImportParams(good, tmp_path / "c.mcap", roi=Roi(60, 0, 32, 32)))
    assert not any(tmp_path.glob("*.mcap"))


def test_import_command(tmp_path):
    video = write_video(tmp_path / "v.avi", numbered_frames(5), fps=30.0)
    out = tmp_path / "t.mcap"
    result = CliRunner().invoke(main, ["import", str(video), "-o", str(out), "--floor", "0"])
    assert result.exit_code == 0, result.output
    assert result.output.startswith(f"wrote {out}: 5 frames 64x48 at 30 fps, ")
    again = CliRunner().invoke(main, ["import", str(video), "-o", str(out)])
    assert again.exit_code == 1 and "exists; pass --overwrite" in again.output


# --- the frame grabber --------------------------------------------------------------------------


@pytest.mark.parametrize(("codec", "suffix"), [("raw", "avi"), ("mjpg", "avi"), ("mp4v", "mp4")])
def test_grabbing_a_video_file_agrees_with_its_container(tmp_path, codec, suffix):
    video = write_video(tmp_path / f"v.{suffix}", numbered_frames(15), codec=codec)
    r = grab_frames(GrabParams(video, tmp_path / "out", format=ImageFormat.BMP))
    assert (r.saved, r.frames_read, r.container_frames) == (15, 15, 15)
    assert (r.width, r.height) == (64, 48)
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == [f"frame_{k:06d}.bmp" for k in range(15)]


def _session(path, images):
    meta = SessionMeta(width=images[0].shape[1], height=images[0].shape[0], fps=30.0)
    with SessionWriter(path, meta) as writer:
        for k, image in enumerate(images):
            writer.write_frame(image, k * 33_333_333, k)
    return path


def test_grabbing_a_session_writes_its_frames_exactly(tmp_path):
    images = numbered_frames(12)
    session = _session(tmp_path / "t.mcap", images)
    r = grab_frames(GrabParams(session, tmp_path / "png", start=2, stop=9, every=3))
    assert (r.saved, r.frames_read, r.container_frames) == (3, 9, None)
    import cv2

    for k in (2, 5, 8):
        saved = cv2.imread(str(tmp_path / "png" / f"frame_{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(saved, images[k])
    assert len(list((tmp_path / "png").iterdir())) == 3
    with pytest.raises(ParameterError, match=r"frame_000002\.png exists; pass --overwrite"):
        grab_frames(GrabParams(session, tmp_path / "png", start=2, stop=9, every=3))
    assert grab_frames(GrabParams(session, tmp_path / "png", overwrite=True)).saved == 12


def test_grabbing_16_bit_frames(tmp_path):
    deep = [np.full((20, 30), 1000 * (k + 1), np.uint16) for k in range(3)]
    session = _session(tmp_path / "deep.mcap", deep)
    import cv2

    grab_frames(GrabParams(session, tmp_path / "png"))
    saved = cv2.imread(str(tmp_path / "png" / "frame_000001.png"), cv2.IMREAD_UNCHANGED)
    assert saved.dtype == np.uint16 and np.array_equal(saved, deep[1])
    with pytest.raises(
        ParameterError, match="has 16-bit frames; BMP holds 8 bits: use --format png"
    ):
        grab_frames(GrabParams(session, tmp_path / "bmp", format=ImageFormat.BMP))


def test_frames_command_and_its_errors(tmp_path):
    session = _session(tmp_path / "t.mcap", numbered_frames(4))
    out = tmp_path / "frames"
    result = CliRunner().invoke(main, ["frames", str(session), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith(f"saved 4 of 4 frames (64x48) to {out}")
    missing = CliRunner().invoke(main, ["frames", str(tmp_path / "no.mcap"), "-o", str(out)])
    assert missing.exit_code == 1
    assert (
        missing.output.strip()
        == f"error: {tmp_path / 'no.mcap'} does not exist; check the name and folder"
    )
    deep = CliRunner().invoke(main, ["frames", str(session), "-o", str(tmp_path / "a" / "b")])
    assert deep.exit_code == 1 and "does not exist; create it first" in deep.output
