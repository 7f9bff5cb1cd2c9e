"""Compiled inner loops of the synthetic camera (numba).

A synthetic frame is mostly dark: the markers, their reflections and a few pixels around each
are some 5 % of a 640×480 frame. `spot_light` evaluates the blurred discs only there and lists
the pixels it lit; `sense` turns listed pixels' light into sensor counts (noise, quantization,
pixel floor); `background` does the same for every pixel from the faint skin and the flash
alone, its noise read from a bank. They are compiled once and cached beside this file
(``cache=True``).

The caller (`facecap.synth.render.expose`) owns the arguments' meaning and checks; these
functions assume valid, contiguous input. Sensor constants travel as one record of `SENSOR`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)
#: A disc's edge is evaluated out to (r - R) / (√2 σ) = EDGE_CUT, where ½ erfc is 4e-7: the
#: light left out is below 1e-4 of a count for the brightest disc (peak 255).
EDGE_CUT = 3.5
#: erfc on [-EDGE_CUT, EDGE_CUT], read with linear interpolation: within 4e-7 of erfc (a disc of
#: peak 255 within 1e-4 of a count of its formula) at a fifth of the cost of calling erfc.
ERFC_STEPS = 4096
ERFC_TABLE = np.array(
    [math.erfc(EDGE_CUT * (2.0 * i / ERFC_STEPS - 1.0)) for i in range(ERFC_STEPS + 2)]
)
#: Sensor constants of a frame (8-bit units of signal; counts of the output type).
SENSOR = np.dtype(
    [
        ("read_var", np.float64),  # read noise variance
        ("shot_gain", np.float64),  # added variance per unit of signal
        ("lift", np.float64),  # added to every pixel's signal (the sync flash)
        ("scale", np.float64),  # counts per 8-bit unit (1 or 257)
        ("top", np.float64),  # largest count (255 or 65535)
        ("floor", np.float64),  # counts below this are stored as 0 (0: none)
    ]
)


@njit(cache=True, nogil=True)
def spot_light(
    centres: np.ndarray, discs: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """The light of blurred discs on the pixels they reach, averaged over exposure instants.

    centres : (n, s, 2) float64 disc centres (x, y) at each of s instants.
    discs : (n, 3) float64 radius R (px), edge sigma σ (px) and peak (8-bit units).

    A disc adds peak · ½ erfc((r - R) / (√2 σ)) at distance r from its centre (mean over the
    instants); pixels farther than R + √2 σ · EDGE_CUT from every instant's centre get nothing.
    Returns the lit pixels (m,) int64 as flat indices (y · width + x), each once, and their
    light (m,) float64; pixels outside the frame are dropped.
    """
    n, s = centres.shape[0], centres.shape[1]
    rects = np.empty((n, 4), dtype=np.int64)
    room = 0
    for i in range(n):
        reach = discs[i, 0] + SQRT2 * discs[i, 1] * EDGE_CUT
        lo_x = hi_x = centres[i, 0, 0]
        lo_y = hi_y = centres[i, 0, 1]
        for k in range(1, s):
            lo_x, hi_x = min(lo_x, centres[i, k, 0]), max(hi_x, centres[i, k, 0])
            lo_y, hi_y = min(lo_y, centres[i, k, 1]), max(hi_y, centres[i, k, 1])
        x0, x1 = max(math.ceil(lo_x - reach), 0), min(math.floor(hi_x + reach), width - 1)
        y0, y1 = max(math.ceil(lo_y - reach), 0), min(math.floor(hi_y + reach), height - 1)
        rects[i] = x0, x1, y0, y1
        if x0 <= x1 and y0 <= y1:
            room += (x1 - x0 + 1) * (y1 - y0 + 1)
    # Each lit pixel's place in the list, over the rectangles' bounding box.
    bx0, by0, bx1, by1 = width, height, -1, -1
    for i in range(n):
        if rects[i, 0] <= rects[i, 1] and rects[i, 2] <= rects[i, 3]:
            bx0, bx1 = min(bx0, rects[i, 0]), max(bx1, rects[i, 1])
            by0, by1 = min(by0, rects[i, 2]), max(by1, rects[i, 3])
    bw = max(bx1 - bx0 + 1, 0)
    slot = np.full(bw * max(by1 - by0 + 1, 0), -1, dtype=np.int32)
    pixels = np.empty(room, dtype=np.int64)
    light = np.zeros(room, dtype=np.float64)
    m = 0
    for i in range(n):
        radius, sigma = discs[i, 0], discs[i, 1]
        inv = 1.0 / (SQRT2 * sigma)
        gain = 0.5 * discs[i, 2] / s
        out2 = (radius + SQRT2 * sigma * EDGE_CUT) ** 2  # r² beyond which ½ erfc ≈ 0
        inner = radius - SQRT2 * sigma * EDGE_CUT  # r below which erfc ≈ 2
        in2 = inner * inner if inner > 0.0 else -1.0
        x0, x1, y0, y1 = rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3]
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                acc = 0.0
                for k in range(s):
                    dx, dy = x - centres[i, k, 0], y - centres[i, k, 1]
                    r2 = dx * dx + dy * dy
                    if r2 >= out2:
                        continue
                    if r2 < in2:
                        acc += 2.0
                    else:
                        acc += _erfc((math.sqrt(r2) - radius) * inv)
                if acc == 0.0:
                    continue
                q = (y - by0) * bw + x - bx0
                j = slot[q]
                if j < 0:
                    j = m
                    slot[q] = j
                    pixels[j] = y * width + x
                    m += 1
                light[j] += gain * acc
    return pixels[:m], light[:m]


@njit(cache=True, nogil=True)
def skin_glow(
    centre_x: float,
    centre_y: float,
    axis_u: float,
    axis_v: float,
    roll_rad: float,
    level: float,
    shape: tuple[int, int],
    step: int,
) -> np.ndarray:
    """level · exp(-(u² + v²)²) at the centres of a grid `step` px a cell, (hs, ws) float32.

    (u, v) are the cell centre's offsets from the ellipse centre, turned by `roll_rad` and
    divided by the semi-axes (px).
    """
    out = np.empty(shape, dtype=np.float32)
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    for i in range(shape[0]):
        y = (i + 0.5) * step - 0.5 - centre_y
        for j in range(shape[1]):
            x = (j + 0.5) * step - 0.5 - centre_x
            u = (c * x - s * y) / axis_u
            v = (s * x + c * y) / axis_v
            r2 = u * u + v * v
            out[i, j] = level * math.exp(-r2 * r2)
    return out


@njit(cache=True, nogil=True, inline="always")
def _erfc(a: float) -> float:
    """erfc(a) for -EDGE_CUT ≤ a < EDGE_CUT, from `ERFC_TABLE`."""
    u = (a + EDGE_CUT) * (ERFC_STEPS / (2.0 * EDGE_CUT))
    i = min(max(int(u), 0), ERFC_STEPS)
    return ERFC_TABLE[i] + (u - i) * (ERFC_TABLE[i + 1] - ERFC_TABLE[i])


@njit(cache=True, nogil=True, inline="always")
def _axis(i: int, step: int, size: int) -> tuple[int, int, float]:
    """Bilinear taps along one axis of a grid `step` times coarser (OpenCV's INTER_LINEAR)."""
    f = (i + 0.5) / step - 0.5
    a = math.floor(f)
    t = f - a
    if a < 0:
        a, t = 0, 0.0
    if a >= size - 1:
        a, t = size - 1, 0.0
    return a, min(a + 1, size - 1), t


@njit(cache=True, nogil=True, inline="always")
def _count(signal: float, noise: float, sensor: np.void) -> float:
    """Noisy, quantized, floored count of one pixel: signal + noise · √(read² + gain · signal)."""
    v = signal + noise * math.sqrt(sensor["read_var"] + sensor["shot_gain"] * signal)
    q = float(int(min(max(v * sensor["scale"] + 0.5, 0.0), sensor["top"])))  # ≥ 0: int floors
    return 0.0 if q < sensor["floor"] else q


@njit(cache=True, nogil=True)
def sense(
    pixels: np.ndarray,
    light: np.ndarray,
    skin: np.ndarray,
    step: int,
    sensor: np.void,
    noise: np.ndarray,
    out: np.ndarray,
) -> None:
    """Write the counts of listed pixels into `out` (h, w): their light, skin and lift, noise.

    pixels, light : (m,) from `spot_light`; skin : (hs, ws) float32 glow on a grid `step` times
    coarser, upsampled bilinearly; sensor : a `SENSOR` record; noise : (m,) standard normals.
    """
    width = out.shape[1]
    hs, ws = skin.shape
    for j in range(pixels.shape[0]):
        y = pixels[j] // width
        x = pixels[j] - y * width
        ya, yb, fy = _axis(y, step, hs)
        xa, xb, fx = _axis(x, step, ws)
        glow = (1.0 - fy) * ((1.0 - fx) * skin[ya, xa] + fx * skin[ya, xb]) + fy * (
            (1.0 - fx) * skin[yb, xa] + fx * skin[yb, xb]
        )
        out[y, x] = _count(light[j] + glow + sensor["lift"], noise[j], sensor)


@njit(cache=True, nogil=True, inline="always")
def _read_bank(dst: np.ndarray, bank: np.ndarray, start: int) -> int:
    """dst += bank[start …] (wrapping around); returns where the next read starts."""
    n, size = dst.shape[0], bank.shape[0]
    if start + n <= size:
        for i in range(n):
            dst[i] += bank[start + i]
        return start + n
    for i in range(n):
        dst[i] += bank[(start + i) % size]
    return (start + n) % size


@njit(cache=True, nogil=True, fastmath=True)
def background(
    skin: np.ndarray,
    step: int,
    sensor: np.void,
    bank_a: np.ndarray,
    start_a: int,
    bank_b: np.ndarray,
    start_b: int,
    out: np.ndarray,
) -> None:
    """Write every pixel's count of skin glow and lift alone into `out` (h, w).

    A pixel's standard normal is (a + b) / √2 of consecutive entries of two banks of unequal
    length, read from `start_a` and `start_b` on (row after row) and wrapping around.
    """
    height, width = out.shape
    hs, ws = skin.shape
    # The glow's grid rows upsampled along x first (then each frame row is a blend of two).
    across = np.empty((hs, width), dtype=np.float64)
    for x in range(width):
        xa, xb, fx = _axis(x, step, ws)
        for i in range(hs):
            across[i, x] = (1.0 - fx) * skin[i, xa] + fx * skin[i, xb]
    noise = np.empty(width, dtype=np.float64)
    counts = np.empty(width, dtype=np.float64)
    inv = 1.0 / SQRT2
    ia, ib = start_a, start_b
    lift, read_var, shot_gain = sensor["lift"], sensor["read_var"], sensor["shot_gain"]
    scale, top, floor = sensor["scale"], sensor["top"], int(sensor["floor"])
    for y in range(height):
        ya, yb, fy = _axis(y, step, hs)
        noise[:] = 0.0
        ia = _read_bank(noise, bank_a, ia)
        ib = _read_bank(noise, bank_b, ib)
        for x in range(width):
            s = (1.0 - fy) * across[ya, x] + fy * across[yb, x] + lift
            v = s + inv * noise[x] * math.sqrt(read_var + shot_gain * s)
            counts[x] = min(max(v * scale + 0.5, 0.0), top)
        for x in range(width):
            c = int(counts[x])  # ≥ 0: int floors
            out[y, x] = c if c >= floor else 0
