"""A sound card input through sounddevice (PortAudio; the ``live`` extra)."""

from __future__ import annotations

import queue
from typing import Any

import numpy as np

from facecap.errors import SourceError
from facecap.record.clock import Clock
from facecap.record.media import BLOCKS_PER_SECOND, MIC_TIMEOUT_S, AudioChunk

__all__ = ["Microphone"]


def _import_sounddevice() -> Any:
    try:
        import sounddevice  # the `live` extra
    except (ImportError, OSError) as error:  # OSError: the PortAudio library is missing
        raise SourceError(
            f"--audio mic needs the sounddevice package ({error}): pip install 'facecap[live]'; "
            "or pass --audio file:WAV, synthetic or none"
        ) from None
    return sounddevice


class Microphone:
    """A sound card input via sounddevice (PortAudio), 20 ms blocks of int16.

    The PortAudio callback copies each block onto a queue with its ADC time mapped to the
    recorder's clock; an input overflow marks the next block as an overrun.

    Raises
    ------
    SourceError
        sounddevice is not installed, the device is missing (the message lists the inputs) or
        cannot record the format asked.
    """

    def __init__(self, device: str | None, *, rate_hz: int = 48000, channels: int = 1) -> None:
        sd = self._sd = _import_sounddevice()
        self.sample_rate_hz, self.channels = rate_hz, channels
        self.block = rate_hz // BLOCKS_PER_SECOND
        self.device: int | str | None = int(device) if device and device.isdigit() else device
        self.spec = f"mic:{device}" if device else "mic"
        try:
            found = sd.query_devices(self.device, "input")
        except (ValueError, sd.PortAudioError):
            raise SourceError(self._not_found()) from None
        self.info = {"audio.device": str(found.get("name", ""))}
        self._queue: queue.Queue[AudioChunk] = queue.Queue(maxsize=BLOCKS_PER_SECOND * 10)
        self._clock: Clock | None = None
        self._lost = 0  # samples dropped since the last block queued
        try:
            self._stream = sd.InputStream(
                samplerate=rate_hz,
                channels=channels,
                dtype="int16",
                device=self.device,
                blocksize=self.block,
                callback=self._callback,
            )
        except (ValueError, sd.PortAudioError) as error:
            raise SourceError(
                f"{self.spec} cannot record {rate_hz} Hz with {channels} channel(s) ({error}); "
                "try another --audio-rate or --audio-channels"
            ) from None

    def _not_found(self) -> str:
        try:
            devices = self._sd.query_devices()
        except self._sd.PortAudioError:
            devices = []
        inputs = [
            f"{i} {d['name']!r}" for i, d in enumerate(devices) if d.get("max_input_channels", 0)
        ]
        what = f"inputs: {', '.join(inputs)}" if inputs else "this machine has no audio input"
        return (
            f"no microphone {self.device!r} ({what}); pass --audio mic:N or mic:NAME, or "
            "--audio file:WAV, synthetic or none"
        )

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._clock = clock
        self._stream.start()

    def _callback(self, indata: np.ndarray, frames: int, time_info: Any, status: Any) -> None:
        clock = self._clock
        if clock is None:
            return
        now = clock.now_ns()
        adc, current = getattr(time_info, "inputBufferAdcTime", 0), time_info.currentTime
        if adc and current and current >= adc:
            first_ns = now - round((current - adc) * 1e9)
        else:  # host API without timing: the block just ended
            first_ns = now - round(frames * 1e9 / self.sample_rate_hz)
        overrun = bool(getattr(status, "input_overflow", False))
        try:
            self._queue.put_nowait(AudioChunk(indata.copy(), first_ns, overrun, self._lost))
            self._lost = 0
        except queue.Full:  # the recorder is not reading: count what is lost
            self._lost += frames

    def read(self) -> AudioChunk | None:
        try:
            return self._queue.get(timeout=MIC_TIMEOUT_S)
        except queue.Empty:
            raise SourceError(
                f"{self.spec} delivered nothing for {MIC_TIMEOUT_S:g} s (unplugged?)"
            ) from None

    def close(self) -> None:
        try:
            self._stream.stop()
            self._stream.close()
        except self._sd.PortAudioError:
            pass
