"""The synthetic camera's image formation before issue 13 part 5: the benchmark's baseline.

Every frame is formed in full with NumPy: the skin glow upsampled to the whole frame
(`cv2.resize`), every disc's erfc profile on one square patch per disc (the size of the
largest disc's reach) at every exposure instant, then read and shot noise drawn for all of the
frame's pixels, quantization and the pixel floor. The scene (spots, glow, flash, generator) is
the product's own `SynthTake.scene`, so the two renderers differ only in forming the image
(the scene's own speed-up in the same change, ~0.3 ms a frame, is in both).

    from reference_render import render
    image = render(take, t_s, index)
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.special import erfc

from facecap.synth import SynthTake
from facecap.synth.render import Camera, Optics, Spots


def add_spots(image: np.ndarray, spots: Spots) -> None:
    """Add blurred discs into float32 `image` (h, w) in place, averaged over the instants."""
    n = len(spots.radius_px)
    if n == 0:
        return
    h, w = image.shape
    c = spots.centres_px
    lo = c.min(axis=1)
    hi = c.max(axis=1)
    reach = spots.radius_px + 4.0 * spots.sigma_px + 1.0
    half = int(np.ceil(np.max((hi - lo).max(axis=1) / 2 + reach)))
    mid = np.rint((lo + hi) / 2).astype(np.int64)  # (n, 2) patch centres
    off = np.arange(-half, half + 1, dtype=np.float64)
    # (n, s, p) distances along x and y from each instant's centre to the patch pixels
    dx = mid[:, None, 0, None] + off[None, None, :] - c[:, :, 0, None]
    dy = mid[:, None, 1, None] + off[None, None, :] - c[:, :, 1, None]
    r = np.sqrt(dx[:, :, None, :] ** 2 + dy[:, :, :, None] ** 2)  # (n, s, py, px)
    arg = (r - spots.radius_px[:, None, None, None]) / (
        np.sqrt(2.0) * spots.sigma_px[:, None, None, None]
    )
    patch = (0.5 * spots.peak)[:, None, None] * erfc(arg).mean(axis=1)
    for i in range(n):
        x0, y0 = mid[i] - half
        xa, ya = max(x0, 0), max(y0, 0)
        xb, yb = min(x0 + 2 * half + 1, w), min(y0 + 2 * half + 1, h)
        if xa < xb and ya < yb:
            image[ya:yb, xa:xb] += patch[i, ya - y0 : yb - y0, xa - x0 : xb - x0]


def skin_image(
    camera: Camera, centre_px: np.ndarray, axes_px: np.ndarray, roll_deg: float, level: float
) -> np.ndarray:
    """Faint, soft-edged elliptical face glow (h, w) float32, rendered at 1/8 size and scaled up."""
    s = 8
    hs, ws = (camera.height + s - 1) // s, (camera.width + s - 1) // s
    yy, xx = np.mgrid[0:hs, 0:ws].astype(np.float32)
    xx = (xx + 0.5) * s - 0.5 - float(centre_px[0])
    yy = (yy + 0.5) * s - 0.5 - float(centre_px[1])
    a = np.radians(roll_deg)
    u = (np.cos(a) * xx - np.sin(a) * yy) / max(float(axes_px[0]), 1.0)
    v = (np.sin(a) * xx + np.cos(a) * yy) / max(float(axes_px[1]), 1.0)
    small = (level * np.exp(-((u * u + v * v) ** 2))).astype(np.float32)
    return cv2.resize(small, (ws * s, hs * s), interpolation=cv2.INTER_LINEAR)[
        : camera.height, : camera.width
    ]


def finish(signal: np.ndarray, optics: Optics, rng: np.random.Generator, bits: int) -> np.ndarray:
    """Sensor noise and quantization: float signal (h, w) in 8-bit units → uint8 or uint16."""
    sigma = np.sqrt(optics.read_noise**2 + optics.shot_noise_gain * signal)
    noisy = signal + rng.standard_normal(signal.shape, dtype=np.float32) * sigma
    if bits == 8:
        return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
    return np.clip(noisy * 257.0 + 0.5, 0, 65535).astype(np.uint16)


def render(take: SynthTake, t_s: float, index: int) -> np.ndarray:
    """Frame `index` of `take` exposed around `t_s`, formed as before (see the module)."""
    p, o = take.params, take.params.optics
    scene = take.scene(t_s, index)
    signal = skin_image(take.camera, *scene.skin, level=o.skin_level)
    add_spots(signal, scene.spots)
    signal += scene.lift
    image = finish(signal, o, scene.rng, p.bits)
    if p.pixel_floor:
        floor = p.pixel_floor if p.bits == 8 else p.pixel_floor * 257
        image[image < floor] = 0
    return image
