"""Reading a session: :func:`open_session` and :class:`SessionReader` stream frames and audio
out of a facecap session or any MCAP with Foxglove images, truncated files included."""

import os
import struct
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, Self

import numpy as np
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.records import (
    Channel,
    Message,
)
from mcap_protobuf.decoder import DecoderFactory

from facecap.errors import FacecapWarning, ParameterError, SessionError
from facecap.session.chunks import (
    ChunkDamage,
    ReadLimits,
    frames_in_chunk,
    indexed_messages,
    indexed_reader,
    open_mcap,
    scan_file,
    stream_messages,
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
    check_record,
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
    limits: ReadLimits | None = None,
) -> "SessionReader":
    """Open a session (or any MCAP with Foxglove images) for reading; see :class:`SessionReader`."""
    return SessionReader(path, image_topic=image_topic, audio_topic=audio_topic, limits=limits)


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
    limits : ReadLimits, optional
        Largest frame and chunk accepted (default :class:`~facecap.session.chunks.ReadLimits`:
        4096 x 4096 pixels, or ``FACECAP_MAX_FRAME_PIXELS``).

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
    indexed : bool
        Read through the file's index (in log-time order); else every record in file order (a
        file without an index, or whose index is damaged).
    frame_count : int or None
        Video frames in the file, from its index; None in a file without one.
    limits : ReadLimits
        The limits in force.
    damage : list of ChunkDamage
        Damage found while opening a file without an index (its records were all read).

    Raises
    ------
    SessionError
        The file is missing, a directory, not an MCAP file, truncated before anything readable,
        has no (or an ambiguous, or a missing chosen) image or audio channel, an unsupported
        message encoding, or a damaged metadata record.

    Notes
    -----
    Nothing read is taken on trust: every chunk's size is checked before it is decompressed
    and its CRC after; a damaged chunk makes :meth:`frames` and :meth:`audio_blocks` raise a
    :class:`~facecap.errors.SessionError` naming its frames (docs/integrity.md: a damaged take
    fails, `facecap repair` keeps its intact chunks).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        image_topic: str | None = None,
        audio_topic: str | None = None,
        limits: ReadLimits | None = None,
    ) -> None:
        self.path = Path(path)
        self.limits = limits if limits is not None else ReadLimits()
        self._file = open_mcap(self.path)
        self._protobuf = DecoderFactory()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        try:
            self._init(image_topic, audio_topic)
        except BaseException:
            self._file.close()
            raise

    def _init(self, image_topic: str | None, audio_topic: str | None) -> None:
        indexed, index_damaged = indexed_reader(self._file)
        summary = indexed.get_summary() if indexed is not None else None
        # Read through the index only when it has chunks; else every record in file order.
        self._chunk_index = list(summary.chunk_indexes) if summary is not None else []
        self._indexed = indexed if self._chunk_index else None
        self.damage: list[ChunkDamage] = []
        if indexed is not None and summary is not None:
            schemas, channels = summary.schemas, summary.channels
            try:
                records = list(indexed.iter_metadata())
            except (McapError, struct.error, UnicodeDecodeError, ValueError, OSError) as error:
                raise SessionError(
                    f"{self.path} is damaged: a metadata record cannot be read ({error}); "
                    f"`facecap repair {self.path}` keeps every intact record"
                ) from None
            self.truncated = False
        else:
            scan = scan_file(self._file, self.limits)
            schemas, channels, records = scan.schemas, scan.channels, scan.metadata
            self.truncated, self.damage = scan.truncated, scan.damage
            if self.truncated and not (channels or records):
                raise SessionError(
                    f"{self.path} is truncated inside its header: nothing can be read from it"
                )
        self._channels = channels
        self._schemas = schemas
        self.metadata = {}
        for record in records:
            values = check_record(record.name, record.metadata)
            if values is None:
                raise SessionError(
                    f"{self.path} is damaged: its metadata record {record.name!r} fails its CRC; "
                    f"`facecap repair {self.path}` keeps every intact record"
                )
            self.metadata[record.name] = values
        self.meta = None
        if METADATA_NAME in self.metadata:
            try:
                self.meta = SessionMeta.from_record(self.metadata[METADATA_NAME])
            except ParameterError as error:
                raise SessionError(
                    f"{self.path} has a bad {METADATA_NAME} record: {error}"
                ) from None
        if index_damaged:
            warnings.warn(
                f"{self.path} has a damaged index (it fails its CRC): reading its records in "
                "file order; `facecap repair` rewrites it",
                FacecapWarning,
                stacklevel=3,
            )
        elif self.truncated:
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

    @property
    def indexed(self) -> bool:
        """Read through the file's index (see the class's attributes)."""
        return self._indexed is not None

    def frames(
        self,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        audio_to: Callable[[AudioBlock | SessionError], object] | None = None,
    ) -> Iterator[Frame]:
        """Yield the video frames in time order (file order if truncated), decoded to gray.

        Parameters
        ----------
        start_ns, stop_ns : int, optional
            Yield only frames with ``start_ns <= time_ns < stop_ns``. Frames before ``start_ns``
            are still read (not decoded) to number them.
        audio_to : callable, optional
            Called with the audio blocks read with the frames (from the same chunks: no second
            reading of the file), in time order, those `audio_blocks` yields for the same
            times; where `audio_blocks` would raise, with its `SessionError` (the frames go
            on), and nothing after it. Through the file's index only: `audio_to` is not
            called for a file read in file order (:attr:`indexed`).

        Yields
        ------
        Frame
            ``image`` is (height, width) uint8, or uint16 for mono16 / 16-bit png.

        Raises
        ------
        SessionError
            A frame has an unsupported encoding or damaged data; the message names its index.
        """
        audio = self.audio_topic if audio_to is not None and self.indexed else None
        topics = [self.image_topic] + ([audio] if audio is not None else [])
        image_id = next((i for i, c in self._channels.items() if c.topic == self.image_topic), -1)
        holding_frames = {
            c.chunk_start_offset
            for c in (self._chunk_index if audio is not None else [])
            if image_id in c.message_index_offsets
        }
        audio_done = audio is None

        def hand(item: AudioBlock | SessionError) -> None:
            nonlocal audio_done
            if not audio_done and audio_to is not None:
                audio_done = isinstance(item, SessionError)
                audio_to(item)

        def damaged(damage: ChunkDamage) -> None:
            # A chunk of frames is damage to the frames, as without `audio_to`; a chunk of
            # audio alone only to the audio.
            if damage.offset in holding_frames:
                raise damage
            hand(self._damaged(damage, None))

        index = -1
        try:
            for channel, message in self._messages(
                topics, stop_ns=stop_ns, on_damage=None if audio is None else damaged
            ):
                if channel.topic != self.image_topic:
                    if not audio_done and (start_ns is None or message.log_time >= start_ns):
                        try:
                            block = self._audio_block(channel, message)
                        except SessionError as error:
                            hand(error)
                        else:
                            hand(block)
                    continue
                index += 1
                if start_ns is not None and message.log_time < start_ns:
                    continue
                where = f"frame {index} in {self.path}"
                decoded = self._decode(channel, message, where)
                yield Frame(
                    index,
                    message.sequence,
                    message.log_time,
                    _to_gray(decoded, self.image_schema, where, self.limits),
                )
        except ChunkDamage as damage:
            raise self._damaged(damage, index if index >= 0 else None) from None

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
        try:
            for channel, message in self._messages(
                [self.audio_topic], start_ns=start_ns, stop_ns=stop_ns
            ):
                yield self._audio_block(channel, message)
        except ChunkDamage as damage:
            raise self._damaged(damage, None) from None

    def summary(self, *, verify: bool = True) -> SessionSummary:
        """Count frames, gaps and audio in one pass; with ``verify``, decode every frame.

        Every chunk is read and checked either way. A damaged chunk does not stop the count:
        it is listed in :attr:`SessionSummary.damage` (which frames it held, and why) and its
        messages are left out. Frame times and sequences come from the MCAP message records.

        Parameters
        ----------
        verify : bool
            Decode every frame (a frame that cannot be decoded is listed as damage); without,
            only the first frame is decoded, for the size and encoding.
        """
        topics = [self.image_topic] + ([self.audio_topic] if self.audio_topic else [])
        frames, first_ns, last_ns, previous = 0, None, None, None
        gaps: list[tuple[int, int]] = []
        damage: list[str] = [f"{d}" for d in self.damage]
        size: tuple[int, int] | None = None
        encoding = ""
        audio_samples, audio_first_ns = 0, None
        rates: dict[int, int] = {}  # samples at each rate, in the order the rates are met
        layouts: dict[int, None] = {}

        def damaged(chunk: ChunkDamage) -> None:
            damage.append(
                f"{chunk}, holding {self.describe(chunk, frames - 1 if frames else None)}"
            )

        for channel, message in self._messages(topics, on_damage=damaged):
            if channel.topic == self.image_topic:
                if first_ns is None:
                    first_ns = message.log_time
                if size is None or verify:
                    where = f"frame {frames} in {self.path}"
                    try:
                        decoded = self._decode(channel, message, where)
                        height, width = _to_gray(
                            decoded, self.image_schema, where, self.limits
                        ).shape
                    except SessionError as error:
                        damage.append(str(error))
                    else:
                        if size is None:
                            size = (width, height)
                            raw = self.image_schema == RAW_IMAGE
                            encoding = decoded.encoding if raw else decoded.format
                if previous is not None and message.sequence > previous + 1:
                    gaps.append((previous, message.sequence - previous - 1))
                previous, last_ns = message.sequence, message.log_time
                frames += 1
            else:
                block = self._audio_block(channel, message)
                if audio_first_ns is None:
                    audio_first_ns = block.time_ns
                rate = block.sample_rate_hz
                rates[rate] = rates.get(rate, 0) + len(block.samples)
                layouts.setdefault(block.samples.shape[1])
                audio_samples += len(block.samples)
        if size is None and self.meta is not None:
            size = (self.meta.width, self.meta.height)
        span_s = (last_ns - first_ns) / 1e9 if first_ns is not None and last_ns is not None else 0.0
        return SessionSummary(
            path=str(self.path),
            frames=frames,
            first_time_ns=first_ns,
            last_time_ns=last_ns,
            duration_s=span_s,
            measured_fps=(frames - 1) / span_s if span_s > 0 else 0.0,
            nominal_fps=self.meta.fps if self.meta is not None else None,
            width=size[0] if size is not None else None,
            height=size[1] if size is not None else None,
            encoding=encoding,
            image_topic=self.image_topic,
            sequence_gaps=tuple(gaps),
            dropped_frames=sum(n for _, n in gaps),
            audio_topic=self.audio_topic,
            audio_samples=audio_samples,
            audio_sample_rate_hz=next(iter(rates), 0),
            audio_channels=next(iter(layouts), 0),
            audio_duration_s=sum(n / rate for rate, n in rates.items() if rate > 0),
            av_offset_ms=(audio_first_ns - first_ns) / 1e6
            if audio_first_ns is not None and first_ns is not None
            else None,
            truncated=self.truncated,
            metadata={name: dict(values) for name, values in self.metadata.items()},
            audio_sample_rates_hz=tuple(rates),
            audio_channel_counts=tuple(layouts),
            damage=tuple(damage),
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
        self,
        topics: list[str],
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        on_damage: Callable[[ChunkDamage], None] | None = None,
    ) -> Iterator[tuple[Channel, Message]]:
        """Yield the raw messages of ``topics``: in log-time order through the index, else in
        file order (the same for any recorder that writes in capture order). A damaged chunk
        raises :class:`ChunkDamage`, or is passed to ``on_damage`` and skipped."""
        wanted = {i: c for i, c in self._channels.items() if c.topic in topics}
        # A handle of our own, so that several iterators can run side by side (and the chunks
        # read ahead through the index are read while `describe` reads the file's).
        with open(self.path, "rb") as f:
            if self._indexed is not None:
                yield from indexed_messages(
                    f, self._chunk_index, wanted, self.limits, start_ns, stop_ns, on_damage
                )
                return
            yield from stream_messages(f, wanted, self.limits, start_ns, stop_ns, on_damage)

    def describe(self, damage: ChunkDamage, after_frame: int | None) -> str:
        """Say which frames a damaged chunk held: ``"frames 42-71 (1.400-2.367 s)"``.

        ``after_frame`` is the index of the last frame read before it (None: none was), for a
        file read without its index; through the index, the frames are counted there.
        """
        if self._indexed is not None:  # chunks are merged in time: count through the index
            first = self._frames_before(damage.offset)
        else:
            first = 0 if after_frame is None else after_frame + 1
        count = None
        chunk = next((c for c in self._chunk_index if c.chunk_start_offset == damage.offset), None)
        image = next((c.id for c in self._channels.values() if c.topic == self.image_topic), None)
        if chunk is not None and image is not None:
            count = frames_in_chunk(self._file, chunk, image)
        if count == 0:
            frames = "no frames"
        elif count is not None:
            frames = f"frames {first}-{first + count - 1}"
        else:
            frames = f"the frames from {first}"
        if damage.start_ns is not None and damage.end_ns is not None and self._chunk_index:
            t0 = min(c.message_start_time for c in self._chunk_index)
            frames += f" ({(damage.start_ns - t0) / 1e9:.3f}-{(damage.end_ns - t0) / 1e9:.3f} s)"
        return frames

    def _frames_before(self, offset: int) -> int:
        """Frames in the chunks before the one at ``offset`` (0 without an index)."""
        image = next((c.id for c in self._channels.values() if c.topic == self.image_topic), None)
        chunks = [c for c in self._chunk_index if c.chunk_start_offset < offset]
        if image is None:
            return 0
        return sum(frames_in_chunk(self._file, c, image) or 0 for c in chunks)

    def _damaged(self, damage: ChunkDamage, after_frame: int | None) -> SessionError:
        return SessionError(
            f"{self.path} is damaged: {damage}, holding {self.describe(damage, after_frame)}; "
            f"`facecap repair {self.path}` writes a copy with every intact chunk"
        )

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
            except (McapError, DecodeError, TypeError) as error:  # TypeError: a bad descriptor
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
