"""Reading a session: :func:`open_session` and :class:`SessionReader` stream frames and audio
out of a facecap session or any MCAP with Foxglove images, truncated files included."""

import itertools
import os
import struct
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, Self, cast

import numpy as np
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.records import (
    Channel,
    Message,
)
from mcap_protobuf.decoder import DecoderFactory

from facecap.errors import FacecapWarning, ParameterError, SessionError
from facecap.session.chunks import (
    _CHUNK_OPCODE,
    _DAMAGED,
    _MESSAGE_OPCODE,
    _indexed_reader,
    _lz4_decompress,
    _open_mcap,
    _scan,
    _zstd_decompressor,
)
from facecap.session.decode import _decode_json, _decode_raw_image, _to_gray
from facecap.session.meta import (
    AUDIO_TOPIC,
    COMPRESSED_IMAGE,
    IMAGE_TOPIC,
    METADATA_NAME,
    RAW_AUDIO,
    RAW_IMAGE,
    SessionMeta,
)
from facecap.session.summary import SessionSummary


class _Kind(NamedTuple):
    """A kind of channel a reader looks for, and how to choose one."""

    name: str
    schemas: tuple[str, ...]
    default_topic: str
    option: str


_IMAGE = _Kind("image", (RAW_IMAGE, COMPRESSED_IMAGE), IMAGE_TOPIC, "--image-topic")
_AUDIO = _Kind("audio", (RAW_AUDIO,), AUDIO_TOPIC, "--audio-topic")


@dataclass(frozen=True, eq=False)
class Frame:
    """One video frame read from a session.

    Attributes
    ----------
    index : int
        0-based position among the file's video frames.
    sequence : int
        The MCAP message sequence (facecap: the recorder's frame counter).
    time_ns : int
        The message's log time in ns (facecap: capture time).
    image : np.ndarray, shape (height, width), uint8 or uint16
        Gray image (uint16 only for mono16 and 16-bit png).
    """

    index: int
    sequence: int
    time_ns: int
    image: np.ndarray


@dataclass(frozen=True, eq=False)
class AudioBlock:
    """One block of audio read from a session.

    Attributes
    ----------
    time_ns : int
        Log time of the block (facecap: time of its first sample) in ns.
    samples : np.ndarray, shape (n, channels), int16
    sample_rate_hz : int
    """

    time_ns: int
    samples: np.ndarray
    sample_rate_hz: int


def open_session(
    path: str | os.PathLike[str],
    *,
    image_topic: str | None = None,
    audio_topic: str | None = None,
) -> "SessionReader":
    """Open a session (or any MCAP with Foxglove images) for reading; see :class:`SessionReader`."""
    return SessionReader(path, image_topic=image_topic, audio_topic=audio_topic)


class SessionReader:
    """Stream frames and audio out of an MCAP file.

    Reads facecap sessions and other producers' files whose image channel is
    ``foxglove.RawImage`` (protobuf or JSON; mono8, mono16, rgb8, bgr8) or
    ``foxglove.CompressedImage`` (png, jpeg), with optional ``foxglove.RawAudio`` (pcm-s16).
    A file without an index (a recorder killed before finishing) is read up to its last
    complete chunk, with one :class:`~facecap.errors.FacecapWarning`.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file.
    image_topic, audio_topic : str, optional
        Channels to read. By default the only image (audio) channel, else ``/camera/image``
        (``/audio``) if it is one of several.

    Attributes
    ----------
    path : Path
    meta : SessionMeta or None
        The ``facecap.session`` record, None in a file facecap did not write.
    metadata : dict[str, dict[str, str]]
        Every metadata record, by name.
    image_topic : str
    image_schema : str
        ``"foxglove.RawImage"`` or ``"foxglove.CompressedImage"``.
    audio_topic : str or None
        None when the file has no audio channel.
    truncated : bool
        The file has no summary and ends inside a record.
    frame_count : int or None
        Video frames in the file, from its index; None in a file without one.

    Raises
    ------
    SessionError
        The file is missing, a directory, not an MCAP file, truncated before anything readable,
        has no (or an ambiguous, or a missing chosen) image or audio channel, or an unsupported
        message encoding.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        image_topic: str | None = None,
        audio_topic: str | None = None,
    ) -> None:
        self.path = Path(path)
        self._file = _open_mcap(self.path)
        self._protobuf = DecoderFactory()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        try:
            self._init(image_topic, audio_topic)
        except BaseException:
            self._file.close()
            raise

    def _init(self, image_topic: str | None, audio_topic: str | None) -> None:
        indexed = _indexed_reader(self._file)
        summary = indexed.get_summary() if indexed is not None else None
        # Iterate through the index only when it has chunks: without, mcap falls back to
        # streaming on the shared file handle, which interleaved iterators would disturb.
        self._indexed = indexed if summary is not None and summary.chunk_indexes else None
        # Chunks that follow one another in time are read by `_chunk_messages`.
        self._chunk_index = sorted(
            summary.chunk_indexes if self._indexed is not None and summary else [],
            key=lambda c: c.chunk_start_offset,
        )
        self._in_order = bool(self._chunk_index) and all(
            a.message_end_time <= b.message_start_time
            for a, b in itertools.pairwise(self._chunk_index)
        )
        self._channels = summary.channels if summary is not None else {}
        if indexed is not None and summary is not None:
            schemas, channels = summary.schemas, summary.channels
            records = list(indexed.iter_metadata())
            self.truncated = False
        else:
            schemas, channels, records, self.truncated = _scan(self._file)
            if self.truncated and not (channels or records):
                raise SessionError(
                    f"{self.path} is truncated inside its header: nothing can be read from it"
                )
        self._schemas = schemas
        self.metadata = {record.name: dict(record.metadata) for record in records}
        self.meta = None
        if METADATA_NAME in self.metadata:
            try:
                self.meta = SessionMeta.from_record(self.metadata[METADATA_NAME])
            except ParameterError as error:
                raise SessionError(
                    f"{self.path} has a bad {METADATA_NAME} record: {error}"
                ) from None
        if self.truncated:
            warnings.warn(
                f"{self.path} is truncated (no index; a recorder was killed?): reading up to the "
                "last complete chunk; `facecap repair` rewrites it",
                FacecapWarning,
                stacklevel=3,
            )

        listed = list(channels.values())
        image = self._choose(listed, image_topic, _IMAGE)
        audio = self._choose(listed, audio_topic, _AUDIO)
        if image is not None:
            self.image_topic, self.image_schema = image.topic, self._schema_name(image)
        elif self.truncated and self.meta is not None and not listed:
            # A recorder killed before its first chunk: a facecap session with no frames yet.
            self.image_topic, self.image_schema = IMAGE_TOPIC, RAW_IMAGE
        else:
            raise SessionError(
                f"no image channel in {self.path} (channels: {_topics(listed)}); pass a session "
                "recorded by facecap record, or --image-topic"
            )
        self.audio_topic = audio.topic if audio is not None else None
        counts = summary.statistics.channel_message_counts if summary and summary.statistics else {}
        self.frame_count = counts.get(image.id) if image is not None else None
        for channel in (image, audio):
            if channel is not None:
                self._decoder(channel)  # unsupported encodings fail now, not at frame 1

    def frames(self, *, start_ns: int | None = None, stop_ns: int | None = None) -> Iterator[Frame]:
        """Yield the video frames in time order (file order if truncated), decoded to gray.

        Parameters
        ----------
        start_ns, stop_ns : int, optional
            Yield only frames with ``start_ns <= time_ns < stop_ns``. Frames before ``start_ns``
            are still read (not decoded) to number them.

        Yields
        ------
        Frame
            ``image`` is (height, width) uint8, or uint16 for mono16 / 16-bit png.

        Raises
        ------
        SessionError
            A frame has an unsupported encoding or damaged data; the message names its index.
        """
        for index, (channel, message) in enumerate(
            self._messages([self.image_topic], stop_ns=stop_ns)
        ):
            if start_ns is not None and message.log_time < start_ns:
                continue
            where = f"frame {index} in {self.path}"
            decoded = self._decode(channel, message, where)
            yield Frame(
                index,
                message.sequence,
                message.log_time,
                _to_gray(decoded, self.image_schema, where),
            )

    def audio_blocks(
        self, *, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[AudioBlock]:
        """Yield the audio blocks in time order (nothing if the file has no audio).

        Parameters
        ----------
        start_ns, stop_ns : int, optional
            Yield only blocks with ``start_ns <= time_ns < stop_ns`` (time of the first sample).

        Raises
        ------
        SessionError
            A block is not pcm-s16 or its data is damaged.
        """
        if self.audio_topic is None:
            return
        for channel, message in self._messages(
            [self.audio_topic], start_ns=start_ns, stop_ns=stop_ns
        ):
            yield self._audio_block(channel, message)

    def summary(self) -> SessionSummary:
        """Count frames, gaps and audio in one pass, decoding only the first frame.

        Frame times and sequences come from the MCAP message records; only the small audio
        messages are decoded, for their sample counts.
        """
        topics = [self.image_topic] + ([self.audio_topic] if self.audio_topic else [])
        frames, first_ns, last_ns, previous = 0, None, None, None
        gaps: list[tuple[int, int]] = []
        first_frame: tuple[Channel, Message] | None = None
        audio_samples, audio_rate, audio_channels, audio_first_ns = 0, 0, 0, None
        for channel, message in self._messages(topics):
            if channel.topic == self.image_topic:
                if first_frame is None:
                    first_frame, first_ns = (channel, message), message.log_time
                if previous is not None and message.sequence > previous + 1:
                    gaps.append((previous, message.sequence - previous - 1))
                previous, last_ns = message.sequence, message.log_time
                frames += 1
            else:
                block = self._audio_block(channel, message)
                if audio_first_ns is None:
                    audio_first_ns = block.time_ns
                    audio_rate, audio_channels = block.sample_rate_hz, block.samples.shape[1]
                audio_samples += len(block.samples)
        width = height = None
        encoding = ""
        if first_frame is not None:
            where = f"frame 0 in {self.path}"
            decoded = self._decode(*first_frame, where)
            encoding = decoded.encoding if self.image_schema == RAW_IMAGE else decoded.format
            height, width = _to_gray(decoded, self.image_schema, where).shape
        elif self.meta is not None:
            width, height = self.meta.width, self.meta.height
        span_s = (last_ns - first_ns) / 1e9 if first_ns is not None and last_ns is not None else 0.0
        return SessionSummary(
            path=str(self.path),
            frames=frames,
            first_time_ns=first_ns,
            last_time_ns=last_ns,
            duration_s=span_s,
            measured_fps=(frames - 1) / span_s if span_s > 0 else 0.0,
            nominal_fps=self.meta.fps if self.meta is not None else None,
            width=width,
            height=height,
            encoding=encoding,
            image_topic=self.image_topic,
            sequence_gaps=tuple(gaps),
            dropped_frames=sum(n for _, n in gaps),
            audio_topic=self.audio_topic,
            audio_samples=audio_samples,
            audio_sample_rate_hz=audio_rate,
            audio_channels=audio_channels,
            audio_duration_s=audio_samples / audio_rate if audio_rate else 0.0,
            av_offset_ms=(audio_first_ns - first_ns) / 1e6
            if audio_first_ns is not None and first_ns is not None
            else None,
            truncated=self.truncated,
            metadata={name: dict(values) for name, values in self.metadata.items()},
        )

    def close(self) -> None:
        """Close the file; iterators already started from a truncated file keep their own."""
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _messages(
        self, topics: list[str], *, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[tuple[Channel, Message]]:
        """Yield the raw messages of ``topics``: in log-time order through the index, else in
        file order (the same for any recorder that writes in capture order)."""
        if self._indexed is not None and self._in_order:
            try:
                yield from self._chunk_messages(topics, start_ns, stop_ns)
            except _DAMAGED as e:
                raise self._damaged(e) from None
            return
        if self._indexed is not None:
            # log_time_order=False would read every chunk before yielding anything (mcap 1.6
            # queues all chunk indexes ahead of their messages); time order streams.
            try:
                for _, channel, message in self._indexed.iter_messages(
                    topics, log_time_order=True, starting_at=start_ns, ending_before=stop_ns
                ):
                    yield channel, message
            except _DAMAGED as e:
                raise self._damaged(e) from None
            return
        # Streaming: a handle of our own, so that several iterators can run side by side.
        with open(self.path, "rb") as f:
            stream = NonSeekingReader(f).iter_messages(
                topics, log_time_order=False, starting_at=start_ns, ending_before=stop_ns
            )
            try:
                for _, channel, message in stream:
                    yield channel, message
            except (McapError, struct.error):
                return  # the cut: every complete chunk has been yielded (warned at open)

    def _damaged(self, error: Exception) -> SessionError:
        return SessionError(
            f"{self.path} is damaged: a chunk cannot be read ({type(error).__name__}: {error}); "
            "copy the file again from where it was recorded"
        )

    def _chunk_messages(
        self, topics: list[str], start_ns: int | None, stop_ns: int | None
    ) -> Iterator[tuple[Channel, Message]]:
        """`_messages` through the index when its chunks follow one another in time (what
        every recorder that writes in capture order makes): each chunk read, decompressed and
        its message records parsed here, in log-time order — what mcap's reader yields, at a
        third of its cost per frame (it merges the chunks in a heap and parses record by
        record through a stream)."""
        wanted = {i: c for i, c in self._channels.items() if c.topic in topics}
        zstd = None
        for chunk in self._chunk_index:
            if not wanted.keys() & chunk.message_index_offsets.keys():
                continue
            if stop_ns is not None and chunk.message_start_time >= stop_ns:
                break
            if start_ns is not None and chunk.message_end_time < start_ns:
                continue
            self._file.seek(chunk.chunk_start_offset)
            record = self._file.read(chunk.chunk_length)
            if len(record) < chunk.chunk_length or record[0] != _CHUNK_OPCODE:
                raise McapError(f"no chunk record at offset {chunk.chunk_start_offset}")
            size = struct.unpack_from("<Q", record, 25)[0]
            name_length = struct.unpack_from("<I", record, 37)[0]
            compression = record[41 : 41 + name_length].decode()
            at = 41 + name_length
            (length,) = struct.unpack_from("<Q", record, at)
            body = record[at + 8 : at + 8 + length]
            if compression == "zstd":
                zstd = zstd or _zstd_decompressor()
                data = zstd.decompress(body, max_output_size=size)
            elif compression == "lz4":
                data = _lz4_decompress(body)
            elif compression == "":
                data = body
            else:
                raise McapError(f"unknown chunk compression {compression!r}")
            found = []
            view = memoryview(data)  # payloads are views: a frame's pixels are not copied
            i, end = 0, len(data)
            while i + 9 <= end:
                opcode = data[i]
                (length,) = struct.unpack_from("<Q", data, i + 1)
                if opcode == _MESSAGE_OPCODE:
                    channel_id, sequence, log_time, publish_time = struct.unpack_from(
                        "<HIQQ", data, i + 9
                    )
                    channel = wanted.get(channel_id)
                    if (
                        channel is not None
                        and (start_ns is None or log_time >= start_ns)
                        and (stop_ns is None or log_time < stop_ns)
                    ):
                        payload = view[i + 31 : i + 9 + length]
                        message = Message(
                            channel_id=channel_id,
                            sequence=sequence,
                            log_time=log_time,
                            publish_time=publish_time,
                            # A view, not bytes: `_decode`'s readers all take the buffer.
                            data=cast(bytes, payload),
                        )
                        found.append((log_time, channel, message))
                i += 9 + length
            if i != end:
                raise McapError(f"the chunk at offset {chunk.chunk_start_offset} is cut short")
            if any(a[0] > b[0] for a, b in itertools.pairwise(found)):
                found.sort(key=lambda m: m[0])  # stable: ties keep the file's order
            for _, channel, message in found:
                yield channel, message

    def _choose(self, channels: list[Channel], topic: str | None, kind: _Kind) -> Channel | None:
        """Pick the channel to read: the chosen topic, the only candidate, or the default."""
        if topic is not None:
            chosen = next((c for c in channels if c.topic == topic), None)
            if chosen is None:
                raise SessionError(
                    f"no topic {topic} in {self.path} (channels: {_topics(channels)}); "
                    f"pass one of them to {kind.option}"
                )
            if self._schema_name(chosen) not in kind.schemas:
                raise SessionError(
                    f"{topic} in {self.path} carries {self._schema_name(chosen) or 'schemaless'} "
                    f"messages, not {' or '.join(kind.schemas)}; pass {kind.option} an "
                    f"{kind.name} topic"
                )
            return chosen
        candidates = [c for c in channels if self._schema_name(c) in kind.schemas]
        if len(candidates) <= 1:
            return candidates[0] if candidates else None
        preferred = [c for c in candidates if c.topic == kind.default_topic]
        if not preferred:
            raise SessionError(
                f"several {kind.name} channels in {self.path} ({_topics(candidates)}); "
                f"pass {kind.option} to choose one"
            )
        return preferred[0]

    def _schema_name(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def _decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        decoder = self._decoders.get(channel.id)
        if decoder is not None:
            return decoder
        if channel.message_encoding == "json":
            decoder = _decode_json
        elif channel.message_encoding == "protobuf" and self._schema_name(channel) == RAW_IMAGE:
            decoder = _decode_raw_image
        else:
            try:
                decoder = self._protobuf.decoder_for(
                    channel.message_encoding, self._schemas.get(channel.schema_id)
                )
            except (McapError, DecodeError) as error:
                raise SessionError(
                    f"{channel.topic} in {self.path} has a broken protobuf schema ({error})"
                ) from None
            if decoder is None:
                raise SessionError(
                    f"{channel.topic} in {self.path} is encoded as {channel.message_encoding!r}; "
                    "supported: protobuf, json"
                )
        self._decoders[channel.id] = decoder
        return decoder

    def _decode(self, channel: Channel, message: Message, where: str) -> Any:
        try:
            return self._decoder(channel)(message.data)
        except (DecodeError, ValueError) as error:  # json and base64 errors are ValueErrors
            raise SessionError(
                f"{where} cannot be decoded ({error}); the file is damaged"
            ) from None

    def _audio_block(self, channel: Channel, message: Message) -> AudioBlock:
        where = f"audio block at {message.log_time} ns in {self.path}"
        decoded = self._decode(channel, message, where)
        if decoded.format != "pcm-s16":
            raise SessionError(f"{where} has format {decoded.format!r}; only pcm-s16 is supported")
        channels, data = decoded.number_of_channels, decoded.data
        if channels < 1 or len(data) % (2 * channels):
            raise SessionError(
                f"{where} has {len(data)} bytes for {channels} channels of pcm-s16; "
                "the file is damaged"
            )
        samples = np.frombuffer(data, "<i2").reshape(-1, channels).astype(np.int16)
        return AudioBlock(message.log_time, samples, decoded.sample_rate)


def _topics(channels: Sequence[Channel]) -> str:
    return ", ".join(sorted({c.topic for c in channels})) or "none"
