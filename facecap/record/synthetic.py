"""The synthetic face as a camera and its speech as a sound card, paced in real time.

Both come from one :class:`~facecap.synth.SynthTake` and share a :class:`SyncFlash`, so the
click sits on the instant the flash frame is exposed
(:func:`facecap.record.sources.open_sources`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from facecap.errors import SourceError
from facecap.record.clock import Clock, Pacer
from facecap.record.media import (
    BLOCKS_PER_SECOND,
    AudioChunk,
    VideoFrame,
    camera_pacer,
    cpu_timer,
)
from facecap.synth import GroundTruth, SynthTake
from facecap.synth.audio import AudioTrack

__all__ = ["SyncFlash", "SyntheticAudio", "SyntheticVideo"]


@dataclass
class SyncFlash:
    """When the synthetic face's sync flash lights, shared by its video and audio sources.

    The video source sets it when it starts (the deadline of the flash frame, the instant that
    frame is exposed); the audio source puts its click at that instant of its own sample clock.
    """

    time_ns: int | None = None


class SyntheticVideo:
    """The synthetic face as a camera whose frame k is exposed at ``t0 + k / fps``.

    The frame is rendered for that instant (take time = clock time since ``t0_ns``), stamped
    with it and delivered when the pacer wakes for it, plus the rendering time, like a camera's
    readout. Like a camera driver it queues ``CAMERA_BUFFER_FRAMES``: a reader late by a few
    frames gets them all (at once); frames beyond that are lost, leaving a sequence gap. The
    take's end ends the recording.
    """

    def __init__(self, take: SynthTake, flash: SyncFlash | None = None) -> None:
        p = take.params
        self.take = take
        self.flash = flash
        self.spec = f"synthetic:{take.scenario}"
        self.width, self.height, self.fps = p.width, p.height, p.fps
        self.info = {"synth.scenario": take.scenario, "synth.seed": str(p.seed)}
        self.notes: list[str] = []
        self.emulation_cpu_s = 0.0
        self._pacer: Pacer | None = None
        self.t0_ns = 0  # when frame 0 is exposed, once started
        take.render(0.0, 1)  # warm up (first calls allocate), then time a few
        started = time.perf_counter()
        for k in range(3):
            take.render(0.0, k + 2)
        per_frame_s = (time.perf_counter() - started) / 3
        if per_frame_s > 0.6 / p.fps:
            self.notes.append(
                f"rendering the synthetic face at {p.width}x{p.height} takes "
                f"{per_frame_s * 1e3:.0f} ms a frame, too slow for {p.fps:g} fps here: frames "
                "will be missed; pass a smaller --size (e.g. 320x240)"
            )

    def start(self, clock: Clock, t0_ns: int) -> None:
        self.t0_ns = t0_ns
        self._pacer = camera_pacer(clock, self.fps, t0_ns)
        if self.flash is not None:
            self.flash.time_ns = self._flash_ns(self._pacer)

    def _flash_ns(self, pacer: Pacer) -> int:
        """The flash's onset on the clock: its frame's deadline, or the LED's instant."""
        if self.take.params.flash_ms == 0:
            return pacer.deadline_ns(self.take.flash_frame)
        return self.t0_ns + round(self.take.flash_onset_s * 1e9)

    def read(self) -> VideoFrame | None:
        if self._pacer is None:
            raise SourceError(f"{self.spec} was read before start()")
        tick = self._pacer.wait()
        if tick.index >= self.take.params.n_frames:
            return None
        with cpu_timer(self):
            image = self.take.render((tick.deadline_ns - self.t0_ns) / 1e9, tick.index)
        return VideoFrame(tick.index, tick.deadline_ns, image)

    def truth(self, time_ns: np.ndarray, **meta: Any) -> GroundTruth:
        """Ground truth of frames this camera delivered, given their timestamps in a session.

        Frame k of the take is exposed and stamped at ``t0 + k / fps``, so each timestamp names
        its frame whatever was dropped on the way: row i of the result is the session's frame
        i. ``flash_frame`` and ``flash_time_ns`` are the session's (the flash frame's index
        there, -1 if it was dropped), ``click_time_ns`` the flash instant (where the synthetic
        sound card puts its click); ``meta`` adds or replaces keys (``audio_start_ns``, ...).

        Raises
        ------
        SourceError
            Called before start(), or a timestamp is not one of this camera's frames.
        """
        if self._pacer is None:
            raise SourceError(f"{self.spec}: truth() needs the frames of a started take")
        t = np.asarray(time_ns, dtype=np.int64)
        k = np.rint((t - self.t0_ns) * self.fps / 1e9).astype(np.int64)
        n = self.take.params.n_frames
        deadlines = self.t0_ns + np.rint(k * (1e9 / self.fps)).astype(np.int64)
        if len(k) and (k.min() < 0 or k.max() >= n or np.any(np.abs(t - deadlines) > 1)):
            raise SourceError(
                f"{self.spec}: a timestamp is not one of its frames' (frames 0-{n - 1} from "
                f"{self.t0_ns} ns); pass the timestamps of the session it recorded"
            )
        flash = np.flatnonzero(k == self.take.flash_frame)
        flash_ns = self._flash_ns(self._pacer)
        recorded = {
            "flash_frame": int(flash[0]) if len(flash) else -1,
            "flash_time_ns": flash_ns,
            "click_time_ns": flash_ns + round(self.take.params.av_offset_ms * 1e6),
            "click_sample": None,
            "audio_start_ns": None,
            "audio_rate_hz": None,
        }
        return self.take.truth().at_frames(k, t, **(recorded | meta))

    def close(self) -> None:
        pass


class SyntheticAudio:
    """The synthetic face's speech as a sound card whose sample clock starts at :meth:`start`.

    Blocks of 20 ms are delivered when their last sample has been "recorded" (paced on the
    clock at ``rate_hz · (1 + rate_error_ppm·1e-6)`` true samples per second, so tests can
    emulate a sound card's crystal error). The sync click sits at the sample this card records
    at the instant of the video's flash (:class:`SyncFlash`), or at the take's own flash time
    without a synthetic video.
    """

    def __init__(
        self,
        take: SynthTake,
        *,
        rate_hz: int = 48000,
        channels: int = 1,
        flash: SyncFlash | None = None,
        rate_error_ppm: float = 0.0,
    ) -> None:
        self.take = take
        self.flash = flash
        self.spec = "synthetic"
        self.sample_rate_hz, self.channels = rate_hz, channels
        self.block = rate_hz // BLOCKS_PER_SECOND
        self.true_rate_hz = rate_hz * (1.0 + rate_error_ppm * 1e-6)
        self.emulation_cpu_s = 0.0
        self._pacer: Pacer | None = None
        self._track: AudioTrack | None = None
        self._t0_ns = self._start_ns = 0

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._t0_ns = t0_ns
        self._start_ns = clock.now_ns()
        period_ns = self.block * 1e9 / self.true_rate_hz
        # Tick k: the moment block k's last sample is recorded.
        self._pacer = Pacer(
            clock, period_ns, self._start_ns + round(period_ns), buffer=None, spin_ns=0
        )

    def _make_track(self) -> AudioTrack:
        """The track on this card's sample clock; made at the first read, once the video has
        started and knows its flash instant."""
        start_s = (self._start_ns - self._t0_ns) / 1e9
        if self.flash is not None and self.flash.time_ns is not None:
            # The sample recorded at the flash instant, on the card's own (true-rate) clock.
            click_ns = self.flash.time_ns + self.take.params.av_offset_ms * 1e6
            sample = (click_ns - self._start_ns) / 1e9 * self.true_rate_hz
            click_s = start_s + sample / self.sample_rate_hz
        else:
            click_s = self.take.audio.click_s or 0.0
        return AudioTrack(
            rate_hz=self.sample_rate_hz,
            channels=self.channels,
            start_s=start_s,
            syllables=self.take.motion.syllables,
            click_s=click_s,
            seed=self.take.params.seed,
        )

    def read(self) -> AudioChunk | None:
        if self._pacer is None:
            raise SourceError(f"{self.spec} audio was read before start()")
        tick = self._pacer.wait()
        if self._track is None:
            self._track = self._make_track()
        with cpu_timer(self):
            samples = self._track.samples(tick.index * self.block, self.block)
        nominal_ns = round(self.block * 1e9 / self.sample_rate_hz)
        return AudioChunk(samples, tick.woke_ns - nominal_ns)

    def close(self) -> None:
        pass
