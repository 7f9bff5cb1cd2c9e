"""Synthetic audio: speech-like voicing from the take's syllables, microphone hiss, a sync click.

Voicing is additive: harmonics of a slowly varying f0 shaped by the current vowel's two formants,
times the syllable envelope (the same syllables that move the jaw). Hiss is seeded noise in fixed
blocks, so any range of samples can be generated on its own and matches the whole take sample for
sample (the real-time recorder asks for blocks as the clock goes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facecap.synth.scenarios import VOWELS, Syllables

_NOISE_BLOCK = 4096
_ENV_RATE_HZ = 1000.0


@dataclass(frozen=True)
class AudioTrack:
    """The take's audio as a function of sample index (sample 0 at time `start_s` of the take).

    Parameters
    ----------
    rate_hz, channels : output format.
    start_s : take time (s) of sample 0; negative when audio starts before the first frame.
    syllables : speech to voice, or None for silence.
    click_s : take time of the sync click (its first sample), or None.
    seed : hiss seed.
    """

    rate_hz: int
    channels: int
    start_s: float
    syllables: Syllables | None
    click_s: float | None
    seed: int
    hiss_level: float = 0.002
    voice_level: float = 0.25
    click_level: float = 0.9

    def click_sample(self) -> int | None:
        """Index of the click's first sample."""
        if self.click_s is None:
            return None
        return round((self.click_s - self.start_s) * self.rate_hz)

    def samples(self, first: int, count: int) -> np.ndarray:
        """(count, channels) int16 samples `first` .. `first + count - 1`."""
        n = np.arange(first, first + count)
        t = self.start_s + n / self.rate_hz
        x = self._hiss(first, count) + self._voice(t)
        c = self.click_sample()
        if c is not None and first <= c + 200 and c < first + count:
            k = n - c
            ring = np.where(k >= 0, np.exp(-np.maximum(k, 0) / 30.0), 0.0)
            x += (
                self.click_level
                * ring
                * np.cos(2 * np.pi * 3000.0 * np.maximum(k, 0) / self.rate_hz)
            )
        pcm = np.clip(np.rint(x * 32767.0), -32768, 32767).astype(np.int16)
        return np.repeat(pcm[:, None], self.channels, axis=1)

    def _hiss(self, first: int, count: int) -> np.ndarray:
        b0, b1 = first // _NOISE_BLOCK, (first + count - 1) // _NOISE_BLOCK
        blocks = [
            np.random.default_rng([self.seed, 99, b]).standard_normal(_NOISE_BLOCK)
            for b in range(b0, b1 + 1)
        ]
        noise = np.concatenate(blocks)
        s = first - b0 * _NOISE_BLOCK
        return self.hiss_level * noise[s : s + count]

    def _voice(self, t: np.ndarray) -> np.ndarray:
        syl = self.syllables
        if syl is None or len(syl.starts_s) == 0 or len(t) == 0:
            return np.zeros_like(t)
        # Envelope and formants are smooth: compute them on a 1 kHz grid, interpolate.
        g = (
            np.arange(np.floor(t[0] * _ENV_RATE_HZ), np.ceil(t[-1] * _ENV_RATE_HZ) + 1)
            / _ENV_RATE_HZ
        )
        env_g = syl.bumps(syl.loudness)(g)
        if not np.any(env_g > 1e-4):
            return np.zeros_like(t)
        k = np.clip(np.searchsorted(syl.starts_s, g, side="right") - 1, 0, len(syl.starts_s) - 1)
        f1 = np.array([VOWELS[v][3] for v in syl.vowels])[k]
        f2 = np.array([VOWELS[v][4] for v in syl.vowels])[k]
        env = np.interp(t, g, env_g)
        f1t, f2t = np.interp(t, g, f1), np.interp(t, g, f2)
        # f0 = 120 + 12 sin(2π 0.7 t) Hz, integrated analytically so any block lines up.
        phase = 2 * np.pi * (120.0 * t - 12.0 / (2 * np.pi * 0.7) * np.cos(2 * np.pi * 0.7 * t))
        f0 = 120.0 + 12.0 * np.sin(2 * np.pi * 0.7 * t)
        out = np.zeros_like(t)
        for h in range(1, 30):
            fh = h * f0
            gain = (
                np.exp(-(((fh - f1t) / 120.0) ** 2))
                + 0.6 * np.exp(-(((fh - f2t) / 160.0) ** 2))
                + 0.05 / h
            )
            out += gain * np.sin(h * phase)
        return self.voice_level * env * out / 3.0
