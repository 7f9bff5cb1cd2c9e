"""Session MCAP: write -> read round trips, other producers' files, truncated files, errors."""

import base64
import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawAudio_pb2 import RawAudio
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from facecap.errors import FacecapWarning, ParameterError, SessionError
from facecap.session import (
    AUDIO_TOPIC,
    IMAGE_TOPIC,
    METADATA_NAME,
    STATS_TOPIC,
    Compression,
    SessionMeta,
    SessionWriter,
    open_session,
)

T0 = 5_000_000_000  # first frame time, ns
PERIOD = 1e9 / 30
AUDIO_RATE = 8000
BLOCK = 400  # samples per audio block: 50 ms
AUDIO_OFFSET = 12_500_000  # first audio sample 12.5 ms after the first frame


def _meta(width: int = 64, height: int = 48, **kw: Any) -> SessionMeta:
    defaults: dict[str, Any] = {
        "fps": 30.0,
        "audio_sample_rate_hz": AUDIO_RATE,
        "audio_channels": 2,
        "video_source": "synthetic",
        "subject": "S01",
        "clock_origin_ns": 1_700_000_000_000_000_000,
    }
    return SessionMeta(width=width, height=height, **(defaults | kw))


def _write_session(path, rng, *, n=50, dtype=np.uint8, meta=None, gaps=((20, 2), (40, 1)), **kw):
    """Write n frames with jittered times, sequence gaps after the given frame indexes,
    audio blocks covering the frames and one stats message a second.

    Returns (writer, frames as (image, time_ns, sequence), audio blocks as (samples, time_ns)).
    """
    meta = meta or _meta()
    high = 256 if dtype == np.uint8 else 65536
    skip = dict(gaps)
    frames, blocks, sequence = [], [], 0
    jitter = rng.integers(-2_000_000, 2_000_000, n)
    jitter[0] = 0
    with SessionWriter(path, meta, **kw) as writer:
        audio_ns = T0 + AUDIO_OFFSET
        for i in range(n):
            time_ns = T0 + round(i * PERIOD) + int(jitter[i])
            image = rng.integers(0, high, (meta.height, meta.width), dtype=dtype)
            writer.write_frame(image, time_ns, sequence)
            frames.append((image, time_ns, sequence))
            sequence += 1 + skip.get(i, 0)
            while meta.audio_channels and audio_ns <= time_ns:
                samples = rng.integers(-30000, 30000, (BLOCK, meta.audio_channels), dtype=np.int16)
                writer.write_audio(samples, audio_ns)
                blocks.append((samples, audio_ns))
                audio_ns += BLOCK * 1_000_000_000 // AUDIO_RATE
            if i % 30 == 0:
                writer.write_stats(time_ns, {"frames": i + 1, "dropped": 0, "queue": 1.5})
    return writer, frames, blocks


def _write_mcap(path, streams):
    """Write a plain MCAP, as another producer would.

    streams: (topic, schema name, schema encoding, schema data, message encoding,
    [(log_time, data)]), messages written in time order.
    """
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        queue = []
        for topic, name, schema_encoding, schema_data, encoding, messages in streams:
            schema_id = writer.register_schema(name, schema_encoding, schema_data)
            channel_id = writer.register_channel(topic, encoding, schema_id)
            queue += [(time_ns, channel_id, data) for time_ns, data in messages]
        for time_ns, channel_id, data in sorted(queue):
            writer.add_message(channel_id, time_ns, data, time_ns)
        writer.finish()


def _proto(message_class):
    return build_file_descriptor_set(message_class).SerializeToString()


def _raw_proto(topic, images, encoding, *, step_pad=0):
    """A protobuf RawImage stream of (h, w[, 3]) uint8 images, rows padded by step_pad bytes."""
    messages = []
    for i, image in enumerate(images):
        height, width = image.shape[:2]
        row = image.reshape(height, -1)
        padded = np.pad(row, ((0, 0), (0, step_pad)), constant_values=7)
        message = RawImage(
            width=width,
            height=height,
            encoding=encoding,
            step=row.shape[1] + step_pad,
            data=padded.tobytes(),
        )
        messages.append((T0 + i * 33_000_000, message.SerializeToString()))
    return (topic, "foxglove.RawImage", "protobuf", _proto(RawImage), "protobuf", messages)


def _audio_proto(topic, n_blocks=2, fmt="pcm-s16"):
    messages = []
    for i in range(n_blocks):
        samples = np.arange(BLOCK, dtype="<i2") + i
        message = RawAudio(
            data=samples.tobytes(), format=fmt, sample_rate=AUDIO_RATE, number_of_channels=1
        )
        messages.append((T0 + i * 50_000_000, message.SerializeToString()))
    return (topic, "foxglove.RawAudio", "protobuf", _proto(RawAudio), "protobuf", messages)


def _compressed(topic, images, fmt, ext=None):
    messages = []
    for i, image in enumerate(images):
        ok, buf = cv2.imencode(ext or f".{fmt}", image)
        assert ok
        data = CompressedImage(data=buf.tobytes(), format=fmt).SerializeToString()
        messages.append((T0 + i * 33_000_000, data))
    return (
        topic,
        "foxglove.CompressedImage",
        "protobuf",
        _proto(CompressedImage),
        "protobuf",
        messages,
    )


def _gray_frames(path, **kw):
    with open_session(path, **kw) as reader:
        return [frame.image for frame in reader.frames()]


# --- round trip -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("dtype", "compression"),
    [(np.uint8, Compression.ZSTD), (np.uint16, Compression.LZ4), (np.uint8, Compression.NONE)],
)
def test_round_trip(tmp_path, dtype, compression):
    rng = np.random.default_rng(1234)
    path = tmp_path / "take.mcap"
    writer, written, blocks = _write_session(path, rng, dtype=dtype, compression=compression)
    assert writer.frames_written == 50
    assert writer.bytes_written == path.stat().st_size

    with open_session(path) as reader:
        assert reader.meta == writer.meta
        assert reader.meta.created  # filled in by the writer
        assert reader.truncated is False
        assert (reader.image_topic, reader.image_schema) == (IMAGE_TOPIC, "foxglove.RawImage")
        assert reader.audio_topic == AUDIO_TOPIC
        frames = list(reader.frames())
        audio = list(reader.audio_blocks())
        summary = reader.summary()

    assert len(frames) == 50
    for i, (frame, (image, time_ns, sequence)) in enumerate(zip(frames, written, strict=True)):
        assert (frame.index, frame.time_ns, frame.sequence) == (i, time_ns, sequence)
        assert frame.image.dtype == dtype
        assert np.array_equal(frame.image, image)
    assert len(audio) == len(blocks) == 33  # every 50 ms from 12.5 ms to the last frame (1.63 s)
    for block, (samples, time_ns) in zip(audio, blocks, strict=True):
        assert (block.time_ns, block.sample_rate_hz) == (time_ns, AUDIO_RATE)
        assert block.samples.dtype == np.int16
        assert np.array_equal(block.samples, samples)

    first, last = written[0][1], written[-1][1]
    assert summary.frames == 50
    assert (summary.first_time_ns, summary.last_time_ns) == (first, last)
    assert summary.duration_s == (last - first) / 1e9
    assert summary.measured_fps == 49 / ((last - first) / 1e9)
    assert summary.nominal_fps == 30.0
    assert (summary.width, summary.height) == (64, 48)
    assert summary.encoding == ("mono8" if dtype == np.uint8 else "mono16")
    assert summary.sequence_gaps == ((20, 2), (42, 1))  # frame 40 has sequence 42
    assert summary.dropped_frames == 3
    assert summary.audio_samples == 33 * BLOCK
    assert (summary.audio_sample_rate_hz, summary.audio_channels) == (AUDIO_RATE, 2)
    assert summary.audio_duration_s == 33 * BLOCK / AUDIO_RATE
    assert summary.av_offset_ms == 12.5
    assert summary.truncated is False
    assert summary.metadata[METADATA_NAME] == writer.meta.to_record()
    assert json.loads(json.dumps(summary.to_dict()))["sequence_gaps"] == [[20, 2], [42, 1]]
    text = summary.to_text()
    assert "50 frames" in text and "dropped 3 frames" in text and "+12.50 ms" in text


def test_file_follows_the_format_1_contract(tmp_path):
    """Read a session with plain mcap, as Foxglove or another tool would."""
    rng = np.random.default_rng(1234)
    path = tmp_path / "take.mcap"
    writer, written, blocks = _write_session(path, rng, n=31)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {
            c.topic: (c.message_encoding, summary.schemas[c.schema_id])
            for c in summary.channels.values()
        }
        assert {t: (e, s.name, s.encoding) for t, (e, s) in topics.items()} == {
            IMAGE_TOPIC: ("protobuf", "foxglove.RawImage", "protobuf"),
            AUDIO_TOPIC: ("protobuf", "foxglove.RawAudio", "protobuf"),
            STATS_TOPIC: ("json", "facecap.Stats", "jsonschema"),
        }
        json.loads(topics[STATS_TOPIC][1].data)  # the jsonschema is JSON
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata[METADATA_NAME]["format"] == "1"
        assert SessionMeta.from_record(metadata[METADATA_NAME]) == writer.meta
        images = [(m, d) for _, c, m, d in reader.iter_decoded_messages([IMAGE_TOPIC])]
        stats = [json.loads(m.data) for _, _, m in reader.iter_messages([STATS_TOPIC])]
        sounds = [d for _, _, _, d in reader.iter_decoded_messages([AUDIO_TOPIC])]
    for (message, image), (pixels, time_ns, sequence) in zip(images, written, strict=True):
        assert message.log_time == message.publish_time == time_ns
        assert message.sequence == sequence
        assert image.timestamp.ToNanoseconds() == time_ns
        assert (image.width, image.height, image.step, image.encoding) == (64, 48, 64, "mono8")
        assert image.data == pixels.tobytes()
    assert stats == [
        {"frames": 1, "dropped": 0, "queue": 1.5},
        {"frames": 31, "dropped": 0, "queue": 1.5},
    ]
    assert sounds[0].format == "pcm-s16"
    assert (sounds[0].sample_rate, sounds[0].number_of_channels) == (AUDIO_RATE, 2)
    assert sounds[0].timestamp.ToNanoseconds() == blocks[0][1]
    assert sounds[0].data == blocks[0][0].astype("<i2").tobytes()  # interleaved


def test_time_window_keeps_file_indexes(tmp_path):
    rng = np.random.default_rng(1234)
    path = tmp_path / "take.mcap"
    _, written, blocks = _write_session(path, rng)
    start, stop = written[10][1], written[20][1]
    with open_session(path) as reader:
        frames = list(reader.frames(start_ns=start, stop_ns=stop))
        audio = list(reader.audio_blocks(start_ns=start, stop_ns=stop))
    assert [f.index for f in frames] == list(range(10, 20))
    assert [f.time_ns for f in frames] == [t for _, t, _ in written[10:20]]
    assert [b.time_ns for b in audio] == [t for _, t in blocks if start <= t < stop]


def test_frames_and_audio_can_be_read_side_by_side(tmp_path):
    rng = np.random.default_rng(1234)
    path = tmp_path / "take.mcap"
    _, written, blocks = _write_session(path, rng, n=20, chunk_size_bytes=4096)
    with open_session(path) as reader:
        pairs = list(zip(reader.frames(), reader.audio_blocks(), strict=False))
    assert [f.time_ns for f, _ in pairs] == [t for _, t, _ in written[: len(pairs)]]
    assert [b.time_ns for _, b in pairs] == [t for _, t in blocks[: len(pairs)]]


def test_non_contiguous_input_is_written_as_seen_and_not_modified(tmp_path):
    rng = np.random.default_rng(1234)
    big = rng.integers(0, 256, (96, 128), dtype=np.uint8)
    view = big[::2, ::2]
    before = big.copy()
    path = tmp_path / "take.mcap"
    with SessionWriter(path, _meta(audio_sample_rate_hz=0, audio_channels=0)) as writer:
        writer.write_frame(view, T0, 0)
    assert np.array_equal(big, before)
    with open_session(path) as reader:
        assert reader.audio_topic is None
        assert list(reader.audio_blocks()) == []
        assert np.array_equal(next(reader.frames()).image, view)
        assert reader.summary().av_offset_ms is None


def test_empty_session_summary(tmp_path):
    path = tmp_path / "take.mcap"
    with SessionWriter(path, _meta()):
        pass
    with open_session(path) as reader:
        summary = reader.summary()
    assert (summary.frames, summary.first_time_ns, summary.measured_fps) == (0, None, 0.0)
    assert (summary.width, summary.height, summary.audio_samples) == (64, 48, 0)


# --- metadata ---------------------------------------------------------------------------------


def test_meta_record_round_trip_with_extra_keys():
    meta = _meta(
        fps=29.97,
        pixel_floor=40,
        notes="a, b = c",
        created="2024-05-01T12:00:00+00:00",
        extra={"roi": "10,20,300,200", "synth.seed": "1234"},
    )
    record = meta.to_record()
    assert all(isinstance(v, str) for v in record.values())
    assert record["fps"] == "29.97" and record["roi"] == "10,20,300,200"
    assert SessionMeta.from_record(record) == meta
    unknown = SessionMeta.from_record({"width": "8", "height": "6", "fps": "25", "lens": "8mm"})
    assert unknown.extra == {"lens": "8mm"} and unknown.fps == 25.0


def test_meta_extra_is_a_private_copy():
    extra = {"roi": "1,2,3,4"}
    meta = _meta(extra=extra)
    extra["roi"] = "changed"
    assert meta.extra == {"roi": "1,2,3,4"}


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"width": 0}, "width"),
        ({"height": -3}, "height"),
        ({"width": 6.5}, "width"),
        ({"fps": 0.0}, "fps"),
        ({"fps": float("nan")}, "fps"),
        ({"pixel_floor": 65536}, "pixel_floor"),
        ({"pixel_floor": -1}, "pixel_floor"),
        ({"audio_channels": -1}, "audio_channels"),
        ({"audio_channels": 0}, "audio_channels and audio_sample_rate_hz must both be 0"),
        ({"extra": {"width": "3"}}, "extra key 'width'"),
        ({"extra": {"roi": 3}}, "extra must map str to str"),
    ],
)
def test_meta_validation_names_the_field(changes, field):
    with pytest.raises(ParameterError, match=f"SessionMeta.{field}"):
        _meta(**changes)


@pytest.mark.parametrize(
    ("record", "message"),
    [
        ({"width": "8", "height": "6"}, "has no 'fps'"),
        ({"width": "8", "height": "six", "fps": "25"}, "height = 'six', not a number"),
    ],
)
def test_meta_from_bad_record(record, message):
    with pytest.raises(ParameterError, match=message):
        SessionMeta.from_record(record)


def test_bad_session_record_is_a_session_error(tmp_path):
    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.add_metadata(METADATA_NAME, {"width": "8", "height": "6", "fps": "-1"})
        writer.finish()
    with pytest.raises(SessionError, match=f"^{path} has a bad facecap.session record: .*fps"):
        open_session(path)


# --- other producers' files ---------------------------------------------------------------------


def test_json_raw_image_bgr8_with_padded_rows(tmp_path):
    rng = np.random.default_rng(1234)
    images = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    schema = json.dumps(
        {
            "title": "foxglove.RawImage",
            "type": "object",
            "properties": {
                "timestamp": {
                    "type": "object",
                    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                },
                "frame_id": {"type": "string"},
                "width": {"type": "integer"},
                "height": {"type": "integer"},
                "encoding": {"type": "string"},
                "step": {"type": "integer"},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
        }
    ).encode()
    messages = []
    for i, image in enumerate(images):
        padded = np.pad(image.reshape(48, -1), ((0, 0), (0, 5)))
        time_ns = T0 + i * 33_000_000
        message = {
            "timestamp": {"sec": time_ns // 10**9, "nsec": time_ns % 10**9},
            "frame_id": "cam",
            "width": 64,
            "height": 48,
            "encoding": "bgr8",
            "step": 64 * 3 + 5,
            "data": base64.b64encode(padded.tobytes()).decode(),
        }
        messages.append((time_ns, json.dumps(message).encode()))
    path = tmp_path / "foreign.mcap"
    _write_mcap(path, [("/cam", "foxglove.RawImage", "jsonschema", schema, "json", messages)])

    with open_session(path) as reader:
        assert (reader.meta, reader.image_topic, reader.audio_topic) == (None, "/cam", None)
        frames = list(reader.frames())
        summary = reader.summary()
    for frame, image, (time_ns, _) in zip(frames, images, messages, strict=True):
        assert frame.time_ns == time_ns
        assert np.array_equal(frame.image, cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    assert (summary.frames, summary.width, summary.height) == (3, 64, 48)
    assert (summary.encoding, summary.nominal_fps, summary.sequence_gaps) == ("bgr8", None, ())
    assert "no facecap.session record" in summary.to_text()


def test_protobuf_rgb8_on_another_topic(tmp_path):
    rng = np.random.default_rng(1234)
    images = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    path = tmp_path / "foreign.mcap"
    _write_mcap(path, [_raw_proto("/front/image_raw", images, "rgb8", step_pad=3)])
    frames = _gray_frames(path)
    assert len(frames) == 3
    for frame, image in zip(frames, images, strict=True):
        assert np.array_equal(frame, cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))


def test_compressed_png_gray_and_color(tmp_path):
    rng = np.random.default_rng(1234)
    gray = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    color = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    deep = rng.integers(0, 65536, (48, 64), dtype=np.uint16)
    path = tmp_path / "png.mcap"
    _write_mcap(path, [_compressed("/png", [gray, color, deep], "png")])
    frames = _gray_frames(path)
    assert np.array_equal(frames[0], gray)
    assert np.array_equal(frames[1], cv2.cvtColor(color, cv2.COLOR_BGR2GRAY))
    assert frames[2].dtype == np.uint16 and np.array_equal(frames[2], deep)


def test_compressed_jpeg(tmp_path):
    y, x = np.mgrid[0:48, 0:64]
    color = np.stack([2 * x + y, 4 * y, 255 - 3 * x], axis=2).astype(np.uint8)
    cv2.circle(color, (30, 20), 6, (250, 250, 250), -1)
    path = tmp_path / "jpeg.mcap"
    _write_mcap(path, [_compressed("/jpeg", [color], "jpeg", ext=".jpg")])
    with open_session(path) as reader:
        assert reader.image_schema == "foxglove.CompressedImage"
        (frame,) = list(reader.frames())
        assert reader.summary().encoding == "jpeg"
    expected = cv2.cvtColor(color, cv2.COLOR_BGR2GRAY).astype(int)
    assert frame.image.shape == (48, 64)
    assert np.abs(frame.image.astype(int) - expected).max() <= 12  # jpeg is lossy
    assert abs(frame.image.astype(int) - expected).mean() < 2


def test_several_image_channels_need_a_topic(tmp_path):
    rng = np.random.default_rng(1234)
    left = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(2)]
    right = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(2)]
    path = tmp_path / "stereo.mcap"
    _write_mcap(path, [_raw_proto("/left", left, "mono8"), _raw_proto("/right", right, "mono8")])
    with pytest.raises(SessionError) as error:
        open_session(path)
    assert str(error.value) == (
        f"several image channels in {path} (/left, /right); pass --image-topic to choose one"
    )
    frames = _gray_frames(path, image_topic="/right")
    assert all(np.array_equal(a, b) for a, b in zip(frames, right, strict=True))


def test_camera_image_is_preferred_among_several(tmp_path):
    rng = np.random.default_rng(1234)
    images = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(2)]
    path = tmp_path / "two.mcap"
    _write_mcap(
        path, [_raw_proto("/debug", images[::-1], "mono8"), _raw_proto(IMAGE_TOPIC, images, "8UC1")]
    )
    frames = _gray_frames(path)
    assert all(np.array_equal(a, b) for a, b in zip(frames, images, strict=True))


def test_several_audio_channels(tmp_path):
    images = [np.zeros((48, 64), np.uint8)]
    path = tmp_path / "mics.mcap"
    _write_mcap(
        path,
        [_raw_proto(IMAGE_TOPIC, images, "mono8"), _audio_proto("/mic1"), _audio_proto("/mic2")],
    )
    with pytest.raises(SessionError) as error:
        open_session(path)
    assert str(error.value) == (
        f"several audio channels in {path} (/mic1, /mic2); pass --audio-topic to choose one"
    )
    with open_session(path, audio_topic="/mic2") as reader:
        blocks = list(reader.audio_blocks())
    assert [b.samples[0, 0] for b in blocks] == [0, 1]
    path2 = tmp_path / "mics2.mcap"
    _write_mcap(
        path2,
        [
            _raw_proto(IMAGE_TOPIC, images, "mono8"),
            _audio_proto("/mic1"),
            _audio_proto(AUDIO_TOPIC),
        ],
    )
    with open_session(path2) as reader:
        assert reader.audio_topic == AUDIO_TOPIC


# --- errors -------------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    path = tmp_path / "nope.mcap"
    with pytest.raises(SessionError) as error:
        open_session(path)
    assert str(error.value) == f"{path} does not exist; check the name and folder"


def test_directory(tmp_path):
    with pytest.raises(SessionError) as error:
        open_session(tmp_path)
    assert str(error.value) == f"{tmp_path} is a folder, not a session file; pass the .mcap file"


@pytest.mark.parametrize(
    ("content", "start"),
    [
        (b"hello world\n", "b'hello wo'"),
        (b"RIFF\x24\x08\x00\x00WAVEfmt ", "b'RIFF$\\x08\\x00\\x00'"),
    ],
)
def test_not_an_mcap_file(tmp_path, content, start):
    path = tmp_path / "take.mcap"
    path.write_bytes(content)
    with pytest.raises(SessionError) as error:
        open_session(path)
    assert str(error.value) == (
        f"{path} is not an MCAP file (it starts with {start}); pass a session recorded by "
        "facecap record"
    )


def test_no_image_channel(tmp_path):
    path = tmp_path / "take3.mcap"
    _write_mcap(path, [_audio_proto(AUDIO_TOPIC)])
    with pytest.raises(SessionError) as error:
        open_session(path)
    assert str(error.value) == (
        f"no image channel in {path} (channels: /audio); pass a session recorded by facecap "
        "record, or --image-topic"
    )


@pytest.mark.parametrize(
    ("option", "topic", "message"),
    [
        (
            "image_topic",
            "/nope",
            "no topic /nope in {path} (channels: /audio, /camera/image, "
            "/facecap/stats); pass one of them to --image-topic",
        ),
        (
            "audio_topic",
            "/mic",
            "no topic /mic in {path} (channels: /audio, /camera/image, "
            "/facecap/stats); pass one of them to --audio-topic",
        ),
        (
            "image_topic",
            "/audio",
            "/audio in {path} carries foxglove.RawAudio messages, not "
            "foxglove.RawImage or foxglove.CompressedImage; pass --image-topic an image topic",
        ),
    ],
)
def test_chosen_topic_must_exist_and_fit(tmp_path, option, topic, message):
    path = tmp_path / "take.mcap"
    _write_session(path, np.random.default_rng(1234), n=2)
    with pytest.raises(SessionError) as error:
        open_session(path, **{option: topic})
    assert str(error.value) == message.format(path=path)


@pytest.mark.parametrize(
    ("stream", "message"),
    [
        (
            _raw_proto("/cam", [np.zeros((4, 4, 4), np.uint8)], "rgba8"),
            "frame 0 in {path} has encoding 'rgba8'; supported: mono8, mono16, rgb8, bgr8 "
            "(RawImage); png, jpeg (CompressedImage)",
        ),
        (
            _raw_proto("/cam", [np.zeros((4, 4, 2), np.uint8)], "yuv422"),
            "frame 0 in {path} has encoding 'yuv422'; supported: mono8, mono16, rgb8, bgr8 "
            "(RawImage); png, jpeg (CompressedImage)",
        ),
        (
            _compressed("/cam", [np.zeros((4, 4), np.uint8)], "webp"),
            "frame 0 in {path} has encoding 'webp'; supported: mono8, mono16, rgb8, bgr8 "
            "(RawImage); png, jpeg (CompressedImage)",
        ),
        (
            (
                "/cam",
                "foxglove.RawImage",
                "protobuf",
                _proto(RawImage),
                "protobuf",
                [
                    (
                        T0,
                        RawImage(
                            width=4, height=4, step=4, encoding="mono8", data=bytes(15)
                        ).SerializeToString(),
                    )
                ],
            ),
            "frame 0 in {path}: 15 bytes do not hold a 4x4 mono8 image with step 4; "
            "the file is damaged",
        ),
        (
            (
                "/cam",
                "foxglove.RawImage",
                "protobuf",
                _proto(RawImage),
                "protobuf",
                [(T0, b"\xff\xff\xff")],
            ),
            "frame 0 in {path} cannot be decoded (a varint runs past the end of the message)",
        ),
    ],
)
def test_unsupported_or_damaged_frame(tmp_path, stream, message):
    path = tmp_path / "odd.mcap"
    _write_mcap(path, [stream])
    with open_session(path) as reader, pytest.raises(SessionError) as error:
        list(reader.frames())
    assert str(error.value).startswith(message.format(path=path))


def test_raw_image_wire_reader_matches_protobuf():
    """The hand-written RawImage reader gives what the generated parser gives, with every
    field set (unknown and unread ones skipped), and refuses a message cut short."""
    from google.protobuf.timestamp_pb2 import Timestamp

    from facecap.session import _decode_raw_image

    pixels = np.arange(48, dtype=np.uint8).tobytes()
    message = RawImage(
        timestamp=Timestamp(seconds=12, nanos=345),
        frame_id="cam",
        width=8,
        height=6,
        encoding="mono8",
        step=8,
        data=pixels,
    ).SerializeToString()
    got = _decode_raw_image(message)
    assert (got.width, got.height, got.step, got.encoding) == (8, 6, 8, "mono8")
    assert bytes(got.data) == pixels
    with pytest.raises(ValueError):
        _decode_raw_image(message[:-10])  # into the pixels


def test_unsupported_audio_format(tmp_path):
    path = tmp_path / "odd.mcap"
    _write_mcap(
        path,
        [
            _raw_proto(IMAGE_TOPIC, [np.zeros((4, 4), np.uint8)], "mono8"),
            _audio_proto(AUDIO_TOPIC, fmt="pcm-f32"),
        ],
    )
    with open_session(path) as reader, pytest.raises(SessionError) as error:
        list(reader.audio_blocks())
    assert (
        str(error.value)
        == f"audio block at {T0} ns in {path} has format 'pcm-f32'; only pcm-s16 is supported"
    )


def test_unsupported_message_encoding(tmp_path):
    path = tmp_path / "ros.mcap"
    _write_mcap(path, [("/cam", "foxglove.RawImage", "ros2msg", b"", "cdr", [(T0, b"\x00")])])
    with pytest.raises(SessionError) as error:
        open_session(path)
    assert str(error.value) == f"/cam in {path} is encoded as 'cdr'; supported: protobuf, json"


# --- writer errors ----------------------------------------------------------------------------


def test_writer_refuses_an_existing_file(tmp_path):
    path = tmp_path / "take.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(SessionError) as error:
        SessionWriter(path, _meta())
    assert str(error.value) == f"{path} exists; pass --overwrite or choose another name"
    assert path.read_bytes() == b"precious"
    with SessionWriter(path, _meta(), overwrite=True) as writer:
        writer.write_frame(np.zeros((48, 64), np.uint8), T0, 0)
    assert len(_gray_frames(path)) == 1


def test_writer_needs_an_existing_writable_folder(tmp_path):
    missing = tmp_path / "no" / "such"
    with pytest.raises(SessionError) as error:
        SessionWriter(missing / "take.mcap", _meta())
    assert str(error.value) == (
        f"output folder {missing} does not exist; create it or choose another path"
    )
    bad = tmp_path / ("x" * 300 + ".mcap")  # longer than any file system allows
    with pytest.raises(SessionError) as error:
        SessionWriter(bad, _meta())
    assert str(error.value).startswith(f"cannot create {bad.name} in folder {tmp_path} (")
    assert str(error.value).endswith("); choose a writable folder and a valid name")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"chunk_size_bytes": 0}, "chunk_size_bytes must be > 0, got 0"),
        ({"flush_interval_ns": -5}, "flush_interval_ns must be > 0, got -5"),
    ],
)
def test_writer_options_are_checked(tmp_path, options, message):
    with pytest.raises(ParameterError, match=message):
        SessionWriter(tmp_path / "take.mcap", _meta(), **options)
    assert not (tmp_path / "take.mcap").exists()


def test_writer_refuses_a_folder(tmp_path):
    with pytest.raises(SessionError) as error:
        SessionWriter(tmp_path, _meta(), overwrite=True)
    assert str(error.value) == f"{tmp_path} is a folder; choose a file name such as take.mcap"


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda w: w.write_frame(np.zeros((48, 63), np.uint8), T0, 0),
            r"frame 0 has shape \(48, 63\), the session's is \(48, 64\)",
        ),
        (
            lambda w: w.write_frame(np.zeros((48, 64), np.float32), T0, 3),
            "frame 3 has dtype float32; pass uint8",
        ),
        (lambda w: w.write_frame(np.zeros((48, 64), np.uint8), -1, 0), "time_ns must be >= 0"),
        (lambda w: w.write_frame(np.zeros((48, 64), np.uint8), T0, 1 << 32), "sequence"),
        (
            lambda w: w.write_audio(np.zeros((10, 1), np.int16), T0),
            r"audio block must be int16 of shape \(n >= 1, 2\)",
        ),
        (lambda w: w.write_audio(np.zeros((10, 2), np.float32), T0), "audio block must be int16"),
        (lambda w: w.write_stats(T0, {"period_error": float("nan")}), "finite numbers"),
    ],
)
def test_writer_rejects_bad_input(tmp_path, call, message):
    with SessionWriter(tmp_path / "take.mcap", _meta()) as writer:
        with pytest.raises(ParameterError, match=message):
            call(writer)


def test_writer_without_audio_and_after_close(tmp_path):
    path = tmp_path / "take.mcap"
    writer = SessionWriter(path, _meta(audio_sample_rate_hz=0, audio_channels=0))
    with pytest.raises(ParameterError, match="this session has no audio"):
        writer.write_audio(np.zeros((10, 1), np.int16), T0)
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(SessionError, match=f"^{path} is closed"):
        writer.write_frame(np.zeros((48, 64), np.uint8), T0, 0)


def test_writer_closes_the_file_on_an_exception(tmp_path):
    path = tmp_path / "take.mcap"
    with pytest.raises(RuntimeError), SessionWriter(path, _meta()) as writer:
        writer.write_frame(np.zeros((48, 64), np.uint8), T0, 0)
        raise RuntimeError("recorder failed")
    with open_session(path) as reader:  # finished: no truncation warning
        assert reader.summary().frames == 1


# --- truncated files and the flush rule -------------------------------------------------------


def _chunks(path):
    """The chunk indexes of a finished file, and the (channel, log_time) of each chunk's
    messages, read with plain mcap."""
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
        f.seek(0)
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    contents = [
        [(r.channel_id, r.log_time) for r in breakup_chunk(c) if isinstance(r, Message)]
        for c in chunks
    ]
    return indexes, contents


def test_truncated_file_reads_complete_chunks(tmp_path):
    rng = np.random.default_rng(1234)
    path = tmp_path / "take.mcap"
    _, written, blocks = _write_session(
        path,
        rng,
        n=60,
        meta=_meta(160, 120),
        chunk_size_bytes=64 << 10,
        flush_interval_ns=100_000_000,
    )
    data = path.read_bytes()
    chunks, contents = _chunks(path)
    assert len(chunks) > 10
    k = len(chunks) // 2
    boundary = chunks[k].chunk_start_offset  # just before chunk k
    cuts = [
        len(data) // 3,
        len(data) // 2,
        2 * len(data) // 3,
        boundary,
        boundary + 100,
        len(data) - 10,
    ]
    for cut in cuts:
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
        kept = [m for chunk in contents[: len(complete)] for m in chunk]
        expected = written[: sum(channel == 1 for channel, _ in kept)]  # channel 1: images
        expected_audio = blocks[: sum(channel == 2 for channel, _ in kept)]
        with pytest.warns(FacecapWarning) as warned:
            reader = open_session(cut_path)
        assert len(warned) == 1
        assert str(warned[0].message) == (
            f"{cut_path} is truncated (no index; a recorder was killed?): reading up to the "
            "last complete chunk; `facecap repair` rewrites it"
        )
        with reader:
            assert reader.truncated and reader.meta is not None
            frames = list(reader.frames())
            audio = list(reader.audio_blocks())
            summary = reader.summary()
        assert len(frames) == len(expected) > 0
        for frame, (image, time_ns, sequence) in zip(frames, expected, strict=True):
            assert (frame.time_ns, frame.sequence) == (time_ns, sequence)
            assert np.array_equal(frame.image, image)
        assert len(audio) == len(expected_audio)
        for block, (samples, time_ns) in zip(audio, expected_audio, strict=True):
            assert block.time_ns == time_ns and np.array_equal(block.samples, samples)
        assert summary.truncated and summary.frames == len(expected)
        assert "truncated" in summary.to_text()
    assert len(expected) == len(written)  # the last cut only loses the footer


def test_truncated_before_the_first_chunk_is_an_empty_session(tmp_path):
    path = tmp_path / "take.mcap"
    writer, _, _ = _write_session(path, np.random.default_rng(1234), n=5)
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(path.read_bytes()[: _chunks(path)[0][0].chunk_start_offset])
    with pytest.warns(FacecapWarning, match="truncated"):
        reader = open_session(cut_path)
    with reader:
        assert reader.meta == writer.meta
        assert (reader.image_topic, reader.audio_topic) == (IMAGE_TOPIC, None)
        assert list(reader.frames()) == []
        assert reader.summary().frames == 0


@pytest.mark.parametrize("cut", [0, 4, 8, 20, 60])
def test_truncated_inside_the_header(tmp_path, cut):
    path = tmp_path / "take.mcap"
    _write_session(path, np.random.default_rng(1234), n=5)
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(path.read_bytes()[:cut])
    with pytest.raises(SessionError) as error:
        open_session(cut_path)
    assert (
        str(error.value)
        == f"{cut_path} is truncated inside its header: nothing can be read from it"
    )


def test_flush_rule_bounds_the_loss_to_a_second(tmp_path, monkeypatch):
    syncs = []
    monkeypatch.setattr(os, "fsync", syncs.append)
    path = tmp_path / "take.mcap"
    rng = np.random.default_rng(1234)
    meta = _meta(audio_sample_rate_hz=0, audio_channels=0)
    images = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(90)]
    times = [T0 + round(i * PERIOD) for i in range(90)]
    with SessionWriter(path, meta, fsync=True) as writer:
        for i in range(90):  # 3 s at 30 fps: flushes after frames 30 (1.0 s) and 60 (2.0 s)
            writer.write_frame(images[i], times[i], i)
        assert len(syncs) == 3  # at start, and the two flushes
        with pytest.warns(FacecapWarning, match="truncated"):
            reader = open_session(path)  # while the writer is still open
        with reader:
            frames = list(reader.frames())
        assert [f.time_ns for f in frames] == times[:61]
        assert all(np.array_equal(f.image, images[f.index]) for f in frames)
    assert len(syncs) == 4
    assert writer.bytes_written == Path(path).stat().st_size
    assert len(_gray_frames(path)) == 90


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_frames_read_from_chunks_in_order_or_not(tmp_path, compression):
    """Chunks that follow one another in time are read by facecap's own chunk reader; chunks
    that overlap (another producer writing out of order) by mcap's merging reader. Either way
    the frames come in log-time order, the same as mcap's reader gives them."""
    from mcap.writer import CompressionType

    stream = _raw_proto("/cam", [np.full((4, 4), i, np.uint8) for i in range(12)], "mono8")
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    for name, order in (
        ("in-order", range(12)),
        ("shuffled", [3, 0, 1, 2, 7, 4, 5, 6, 11, 8, 9, 10]),
        ("overlapping", [0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11]),  # chunks interleave in time
    ):
        path = tmp_path / f"{name}.mcap"
        with open(path, "wb") as f:
            writer = Writer(f, chunk_size=200, compression=kind[compression])
            writer.start()
            channel = writer.register_channel(
                "/cam", "protobuf", writer.register_schema(*stream[1:4])
            )
            for i in order:  # chunks of about 4 frames
                time_ns, data = stream[5][i]
                writer.add_message(channel, time_ns, data, time_ns, sequence=i)
            writer.finish()
        with open_session(path) as reader:
            frames = list(reader.frames())
        assert [f.sequence for f in frames] == list(range(12))
        assert [int(f.image[0, 0]) for f in frames] == list(range(12))
        assert [f.index for f in frames] == list(range(12))
