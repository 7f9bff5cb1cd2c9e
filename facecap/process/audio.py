"""The session's audio as a WAV aligned to the first video frame, and the A/V sync marks.

:func:`export_wav` writes ``OUT/X.wav`` (DESIGN.md, "Processing outputs"): the audio at its
recorded rate, sample 0 at the first video frame's time, so that FAP frame k at ``fps`` starts
at sample ``round(k * rate / fps)``. :func:`find_click` and :func:`find_flash` locate the sync
click in a WAV and the sync flash in the video, for the A/V sync checks.

Audio timing follows the sample count: a block's position is where the samples before it end.
Its timestamp overrides that only when it is later by more than a tolerance, which means blocks
were lost (a recorder's queue overflowed): the hole is filled with zeros and counted, so that
everything after it stays in sync.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
import soundfile

from facecap.errors import FacecapError, SessionError
from facecap.process.fapfile import ExportError, atomic_output
from facecap.session import AudioBlock, SessionReader, open_session

__all__ = ["AudioExport", "AudioStream", "SyncError", "export_wav", "find_click", "find_flash"]

_NS = 1_000_000_000
_ZEROS_CHUNK = 1 << 16  # frames of silence written at a time
_WRITE_SAMPLES = _ZEROS_CHUNK  # frames gathered for one write, at most (unless one block is more)
_SPOOL_BYTES = 64 << 20  # audio kept in memory, at most, before it waits on disk
_FULL_SCALE = 32768
_T = TypeVar("_T")


class SyncError(FacecapError):
    """No sync click (or flash) can be found; the message names the file."""


@dataclass(frozen=True)
class AudioExport:
    """What :func:`export_wav` wrote.

    Attributes
    ----------
    path : Path
        The WAV file (16-bit PCM).
    sample_rate_hz, channels : int
        As recorded in the session.
    samples : int
        Sample frames in the WAV (per channel).
    start_ns : int
        Session time of WAV sample 0: the first video frame's time (or the one asked for).
    padded_samples : int
        Zeros written at the start because the audio began after ``start_ns``.
    trimmed_samples : int
        Audio samples before ``start_ns``, left out.
    gaps : int
        Holes between audio blocks (lost blocks) in the WAV, each filled with zeros.
    gap_samples : int
        Zeros written for them.
    """

    path: Path
    sample_rate_hz: int
    channels: int
    samples: int
    start_ns: int
    padded_samples: int
    trimmed_samples: int
    gaps: int = 0
    gap_samples: int = 0

    @property
    def duration_s(self) -> float:
        """Length of the WAV in seconds."""
        return self.samples / self.sample_rate_hz


def _silence(count: int, channels: int) -> Iterator[np.ndarray]:
    """`count` samples of silence (int16, `channels` wide), ``_ZEROS_CHUNK`` at a time."""
    for start in range(0, count, _ZEROS_CHUNK):
        yield np.zeros((min(_ZEROS_CHUNK, count - start), channels), np.int16)


def _ns_to_samples(dt_ns: int, rate_hz: int) -> int:
    """Samples in ``dt_ns`` at ``rate_hz``, rounded half up, in exact integer arithmetic."""
    return (2 * dt_ns * rate_hz + _NS) // (2 * _NS)


class AudioStream:
    """A session's audio gathered into one stream of samples from its first block on, each hole
    left by lost blocks filled with zeros (the module's timing rule): gathered while the session
    is read anyway (`facecap.process.tracking` hands over the blocks it reads with the frames),
    so that :meth:`write_wav` needs no pass over the file of its own.

    The samples wait in a temporary file (in memory up to ``_SPOOL_BYTES``). The first
    `SessionError` the blocks give (a block of another rate or channel count than the first, a
    damaged chunk) ends the stream and is raised by :meth:`write_wav`, as :func:`export_wav`
    raises it.

    Parameters
    ----------
    source : Path
        The session the blocks come from (named in messages).
    gap_tolerance_ns : int
        As in :func:`export_wav`.

    Attributes
    ----------
    close : callable
        Lets the samples go now (else they go with the stream).
    """

    def __init__(self, source: Path, *, gap_tolerance_ns: int = 2_000_000) -> None:
        self.source, self.gap_tolerance_ns = source, gap_tolerance_ns
        self.error: SessionError | None = None
        self.first_ns: int | None = None  # time of the first block
        self.rate_hz = self.channels = 0
        self.position = 0  # samples of the stream (audio and filled holes) so far
        self._holes: list[tuple[int, int]] = []  # (position, samples) of each hole filled
        self._spool = tempfile.SpooledTemporaryFile(max_size=_SPOOL_BYTES)
        # Closed with the stream, when its last holder drops it (a take's results live on).
        self.close = weakref.finalize(self, self._spool.close)
        self._pending: list[np.ndarray] = []
        self._pending_samples = 0

    def add(self, block: AudioBlock | SessionError) -> None:
        """Add the next block in time order, or the error met reading it."""
        if self.error is not None:
            return
        if isinstance(block, SessionError):
            self.error = block
            return
        if self.first_ns is None:
            rate = block.sample_rate_hz
            if rate <= 0:
                self.error = SessionError(f"the audio in {self.source} has sample rate {rate} Hz")
                return
            self.first_ns, self.rate_hz, self.channels = block.time_ns, rate, block.samples.shape[1]
        if block.sample_rate_hz != self.rate_hz or block.samples.shape[1] != self.channels:
            self.error = SessionError(
                f"audio block at {block.time_ns} ns in {self.source} is {block.sample_rate_hz} Hz"
                f" x{block.samples.shape[1]}, the first was {self.rate_hz} Hz x{self.channels}; "
                "the audio cannot be one WAV"
            )
            return
        late = block.time_ns - (self.first_ns + self.position * _NS // self.rate_hz)
        if late > self.gap_tolerance_ns:
            hole = _ns_to_samples(late, self.rate_hz)
            self._holes.append((self.position, hole))
            for zeros in _silence(hole, self.channels):
                self._append(zeros)
        self._append(block.samples)

    def _append(self, samples: np.ndarray) -> None:
        # A recorder's blocks are a few hundred samples: gathered, for fewer and larger writes.
        if self._pending_samples + len(samples) > _WRITE_SAMPLES:
            self._flush()
        self._pending.append(samples)
        self._pending_samples += len(samples)
        self.position += len(samples)

    def _flush(self) -> None:
        if self._pending:
            self._spool.write(np.concatenate(self._pending).astype("<i2").tobytes())
            self._pending.clear()
            self._pending_samples = 0

    def _pieces(self, skip: int) -> Iterator[np.ndarray]:
        """The stream from sample `skip` on, at most `_WRITE_SAMPLES` at a time."""
        self._flush()
        frame_bytes = 2 * self.channels
        self._spool.seek(skip * frame_bytes)
        while data := self._spool.read(_WRITE_SAMPLES * frame_bytes):
            yield np.frombuffer(data, "<i2").reshape(-1, self.channels)

    def write_wav(self, out_path: str | os.PathLike[str], start_ns: int) -> AudioExport | None:
        """Write the stream as a WAV whose sample 0 is at session time `start_ns`; see
        :func:`export_wav` (whose result and errors these are)."""
        if self.error is not None:
            raise self.error
        if self.first_ns is None:
            return None
        rate, channels = self.rate_hz, self.channels
        skip = _ns_to_samples(start_ns - self.first_ns, rate)
        dropped = min(max(skip, 0), self.position)
        try:
            with (
                atomic_output(out_path) as tmp,
                soundfile.SoundFile(  # bytes: soundfile cannot encode a non-UTF-8 name
                    os.fsencode(tmp), "w", rate, channels, subtype="PCM_16", format="WAV"
                ) as wav,
            ):
                for zeros in _silence(-skip, channels):
                    wav.write(zeros)
                for piece in self._pieces(dropped):
                    wav.write(piece)
        except soundfile.LibsndfileError as error:
            # libsndfile says only "System error." for a failed write (a full disk).
            raise ExportError(
                f"cannot write {out_path} (libsndfile: {error.error_string}); free space "
                "or choose another output folder"
            ) from None
        kept = [count - min(max(skip - at, 0), count) for at, count in self._holes]
        return AudioExport(
            path=Path(out_path),
            sample_rate_hz=rate,
            channels=channels,
            samples=max(-skip, 0) + self.position - dropped,
            start_ns=int(start_ns),
            padded_samples=max(-skip, 0),
            trimmed_samples=dropped,
            gaps=sum(1 for k in kept if k > 0),
            gap_samples=sum(kept),
        )


@contextlib.contextmanager
def _closing(items: Iterator[_T]) -> Iterator[Iterator[_T]]:
    """Close a generator when done with it (the session's file handles go with it)."""
    try:
        yield items
    finally:
        close = getattr(items, "close", None)
        if close is not None:
            close()


def _first_frame_ns(reader: SessionReader) -> int:
    with _closing(reader.frames()) as frames:
        frame = next(frames, None)
    if frame is None:
        raise SessionError(
            f"{reader.path} has no video frames to align the audio to; pass first_frame_ns"
        )
    return frame.time_ns


def export_wav(
    session_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    first_frame_ns: int | None = None,
    *,
    gap_tolerance_ns: int = 2_000_000,
) -> AudioExport | None:
    """Write the session's audio as a WAV whose first sample is at the first video frame.

    The audio is streamed block by block (an hour-long take is never in memory) into a 16-bit
    PCM WAV at the recorded rate and channel count, under a temporary name renamed at the end.
    Samples before the start are dropped; if the audio starts after it, zeros are prepended.

    Parameters
    ----------
    session_path : str or os.PathLike
        The session MCAP.
    out_path : str or os.PathLike
        The WAV to write (replaced if it exists).
    first_frame_ns : int, optional
        Session time (ns) of WAV sample 0; by default the first video frame's time.
    gap_tolerance_ns : int
        A block whose timestamp is later than the end of the samples before it by more than
        this is taken to follow lost blocks, and the hole is filled with zeros. Smaller
        differences (and earlier timestamps) are timestamp jitter: the sample count wins.

    Returns
    -------
    AudioExport or None
        None when the session has no audio channel or no audio samples (nothing is written).

    Raises
    ------
    SessionError
        The session cannot be read, has no frames (and no ``first_frame_ns``), or its audio
        changes rate or channel count.
    ExportError
        The WAV cannot be written.
    """
    source = Path(session_path)
    with open_session(source) as reader:
        if reader.audio_topic is None:
            return None
        start_ns = _first_frame_ns(reader) if first_frame_ns is None else int(first_frame_ns)
        stream = AudioStream(source, gap_tolerance_ns=gap_tolerance_ns)
        try:
            with _closing(reader.audio_blocks()) as blocks:
                for block in blocks:
                    stream.add(block)
                    if stream.error is not None:
                        break
            return stream.write_wav(out_path, start_ns)
        finally:
            stream.close()


def find_click(wav_path: str | os.PathLike[str], *, threshold: float = 0.5) -> float:
    """Time of the sync click in a WAV: its first sample beyond ``threshold`` of full scale.

    Parameters
    ----------
    wav_path : str or os.PathLike
        A WAV (e.g. from :func:`export_wav`); read in blocks, any channel counts.
    threshold : float
        Fraction of full scale (32768) that ``|sample|`` must exceed.

    Returns
    -------
    float
        Seconds from the WAV's first sample to the click's first sample.

    Raises
    ------
    SyncError
        The WAV cannot be read or no sample exceeds the threshold.
    """
    path = Path(wav_path)
    level = threshold * _FULL_SCALE
    try:
        with soundfile.SoundFile(os.fsencode(path)) as wav:
            rate, offset = wav.samplerate, 0
            for block in wav.blocks(blocksize=_ZEROS_CHUNK, dtype="int16", always_2d=True):
                loud = np.flatnonzero(np.any(np.abs(block.astype(np.int32)) > level, axis=1))
                if len(loud):
                    return (offset + int(loud[0])) / rate
                offset += len(block)
    except (soundfile.LibsndfileError, OSError) as error:
        raise SyncError(f"cannot read {path} ({error})") from None
    raise SyncError(
        f"no sync click in {path}: no sample exceeds {threshold:g} of full scale; was the "
        "clapper (or click) recorded?"
    )


def find_flash(
    session_path: str | os.PathLike[str], *, max_seconds: float | None = None
) -> tuple[int, int]:
    """The sync-flash frame: the one whose mean brightness jumps most above its neighbours.

    Parameters
    ----------
    session_path : str or os.PathLike
        The session MCAP; frames are streamed (one mean per frame is kept).
    max_seconds : float, optional
        Look only at the first ``max_seconds`` of video (the flash is at the start of a take).

    Returns
    -------
    frame_index : int
        0-based index among the session's video frames.
    time_ns : int
        That frame's time, ns.

    Raises
    ------
    SyncError
        Fewer than two frames, or no frame stands out above the frame-to-frame variation
        (the jump must be over 5 times its median).
    SessionError
        The session cannot be read.
    """
    path = Path(session_path)
    means: list[float] = []
    times: list[int] = []
    indexes: list[int] = []
    with open_session(path) as reader, _closing(reader.frames()) as frames:
        for frame in frames:
            if max_seconds is not None and times and frame.time_ns - times[0] > max_seconds * _NS:
                break
            means.append(float(frame.image.mean()))
            times.append(frame.time_ns)
            indexes.append(frame.index)
    if len(means) < 2:
        raise SyncError(f"{path} has {len(means)} frame(s); a flash needs neighbours")
    m = np.asarray(means)
    neighbours = np.maximum(np.r_[m[1], m[:-1]], np.r_[m[1:], m[-2]])
    jump = m - neighbours
    best = int(np.argmax(jump))
    noise = float(np.median(np.abs(np.diff(m))))
    if not jump[best] > 5.0 * noise:
        raise SyncError(
            f"no sync flash in {path}: the largest brightness jump ({jump[best]:.2f}) is not "
            f"above the frame-to-frame variation ({noise:.2f})"
        )
    return indexes[best], times[best]
