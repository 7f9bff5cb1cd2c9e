"""Audio from one sample rate to another, as a stream: a WAV file played at another rate.

scipy's polyphase filter (:func:`scipy.signal.resample_poly`, Kaiser window) runs over segments
of about half a second, each with enough of its neighbours' samples on both sides that the
result equals resampling the whole signal at once (zeros before its start and after its end),
to the rounding of int16.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["Resampler"]

#: resample_poly's filter reaches this many input samples per max(up, down) / up on each side.
_HALF_TAPS = 10


def _resample_poly(x: np.ndarray, up: int, down: int, axis: int) -> np.ndarray:
    # scipy.signal costs a recorder 50 MB of memory to import: only when a WAV is resampled.
    from scipy.signal import resample_poly

    return np.asarray(resample_poly(x, up, down, axis=axis))


class Resampler:
    """Reads int16 samples at ``rate_in_hz`` from ``read`` and hands them out at ``rate_out_hz``.

    Parameters
    ----------
    read : callable
        ``read(n)`` returns up to ``n`` more input samples, shape (m, channels) int16; fewer
        than ``n`` means the input has ended.
    rate_in_hz, rate_out_hz : int
        > 0.
    channels : int
    """

    def __init__(
        self,
        read: Callable[[int], np.ndarray],
        rate_in_hz: int,
        rate_out_hz: int,
        channels: int,
    ) -> None:
        g = math.gcd(rate_in_hz, rate_out_hz)
        self.up, self.down = rate_out_hz // g, rate_in_hz // g
        self._read = read
        reach = math.ceil(_HALF_TAPS * max(self.up, self.down) / self.up) + 1
        # Segment starts and padding on multiples of `down`: every segment's output samples
        # then fall on the whole signal's output grid.
        self._pad = self.down * math.ceil(reach / self.down)
        self._segment = self.down * max(1, rate_in_hz // (2 * self.down))
        self._input = np.zeros((self._pad, channels))  # from `pad` before the next segment
        self._output = np.empty((0, channels), np.int16)
        self._read_in = 0  # input samples read
        self._made = 0  # output samples made
        self._ended = False

    def read(self, n: int) -> np.ndarray:
        """The next ``n`` output samples, (n, channels) int16; fewer at the end, then none."""
        while len(self._output) < n and not self._done():
            self._next_segment()
        out, self._output = self._output[:n], self._output[n:]
        return out

    def _done(self) -> bool:
        return self._ended and self._made >= math.ceil(self._read_in * self.up / self.down)

    def _next_segment(self) -> None:
        want = 2 * self._pad + self._segment
        if not self._ended:
            need = want - len(self._input)
            data = self._read(need)
            self._read_in += len(data)
            self._ended = len(data) < need
            self._input = np.concatenate([self._input, data])
        if len(self._input) < want:  # past the end: zeros, as resample_poly pads
            gap = np.zeros((want - len(self._input), self._input.shape[1]))
            self._input = np.concatenate([self._input, gap])
        y = _resample_poly(self._input[:want], self.up, self.down, axis=0)
        first = self._pad * self.up // self.down
        y = y[first : first + self._segment * self.up // self.down]
        if self._ended:
            y = y[: max(0, math.ceil(self._read_in * self.up / self.down) - self._made)]
        self._made += len(y)
        self._input = self._input[self._segment :]
        samples = np.clip(np.rint(y), -32768, 32767).astype(np.int16)
        self._output = np.concatenate([self._output, samples])
