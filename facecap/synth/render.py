"""Camera and IR-like image formation for the synthetic face.

Pixel convention (all of facecap): pixel centres at integer coordinates, as in OpenCV; (x, y) with
y down. The camera is a pinhole without distortion at the origin of camera coordinates (OpenCV's:
x right, y down, z forward); head coordinates (+x subject's left, +y up, +z toward the camera)
map to it by a head pose. The head turns about a neck pivot behind and below the face.

A retro-reflective marker is a small hemisphere: it images as a disc whose radius follows its
depth, with edge blur that grows as the head comes closer than the focus distance, brightness that
falls with distance and with the angle it faces away, and motion blur over the exposure. Optional
artefacts seen on the real rig: a dim second reflection just below every marker (a bent filter),
and small bright glints (eyes, skin). Faint skin, read and shot noise and 8-bit quantization finish
the frame (`expose`).

Only what the markers light is formed pixel by pixel with fresh noise (compiled kernels,
`facecap.synth.kernels`); the rest of the frame, skin glow and flash alone, is either all below
the pixel floor by many noise sigmas (then stored as 0 without forming it) or formed in one
compiled pass with noise read from a per-take bank at random starts (`NoiseBank`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facecap.synth import kernels

#: Head coordinates → camera axes (x stays, y and z flip): a proper rotation.
HEAD_TO_CAMERA = np.diag([1.0, -1.0, -1.0])
#: The neck pivot the head turns about, in head coordinates (mm).
PIVOT_MM = np.array([0.0, -30.0, -95.0])


def rotation_matrix(yaw_pitch_roll_deg: np.ndarray) -> np.ndarray:
    """Head rotations (..., 3, 3) from (..., 3) yaw, pitch, roll in degrees, MPEG-4 signs.

    R = Ry(yaw) · Rx(pitch) · Rz(roll) in head coordinates: yaw turns the face toward +x (the
    subject's left), pitch turns it down, roll tips the top of the head toward -x (the right).
    """
    a = np.radians(np.asarray(yaw_pitch_roll_deg, dtype=np.float64))
    cy, sy = np.cos(a[..., 0]), np.sin(a[..., 0])
    cp, sp = np.cos(a[..., 1]), np.sin(a[..., 1])
    cr, sr = np.cos(a[..., 2]), np.sin(a[..., 2])
    one, zero = np.ones_like(cy), np.zeros_like(cy)
    ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(*cy.shape, 3, 3)
    rx = np.stack([one, zero, zero, zero, cp, -sp, zero, sp, cp], -1).reshape(*cy.shape, 3, 3)
    rz = np.stack([cr, -sr, zero, sr, cr, zero, zero, zero, one], -1).reshape(*cy.shape, 3, 3)
    return ry @ rx @ rz


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at the head from `distance_mm` in front of the forehead square.

    `aim_y_mm` is the head-coordinate height (on the forehead plane's axis) that the optical axis
    passes through in the neutral pose, so the face sits in the middle of the image.
    """

    width: int = 640
    height: int = 480
    focal_px: float = 800.0
    distance_mm: float = 460.0
    aim_y_mm: float = -3.0
    #: Lens distortion, OpenCV's (k1, k2, p1, p2, k3); empty: a pinhole without distortion.
    dist: tuple[float, ...] = ()

    @property
    def matrix(self) -> np.ndarray:
        """3×3 intrinsics K (pixel centres at integers: cx = (width - 1) / 2)."""
        return np.array(
            [
                [self.focal_px, 0.0, (self.width - 1) / 2.0],
                [0.0, self.focal_px, (self.height - 1) / 2.0],
                [0.0, 0.0, 1.0],
            ]
        )

    def head_to_camera(
        self, yaw_pitch_roll_deg: np.ndarray, shift_mm: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rotation (..., 3, 3) and translation (..., 3) with X_cam = R · X_head + t.

        The head turns by the pose's rotation about `PIVOT_MM` and then shifts by `shift_mm`
        (head axes); the neutral pose puts the forehead plane `distance_mm` from the camera.
        """
        r = rotation_matrix(yaw_pitch_roll_deg)
        shift = np.asarray(shift_mm, dtype=np.float64)
        world_t = PIVOT_MM - np.einsum("...ij,j->...i", r, PIVOT_MM) + shift
        origin = np.array([0.0, self.aim_y_mm, self.distance_mm])
        r_cam = HEAD_TO_CAMERA @ r
        t_cam = np.einsum("ij,...j->...i", HEAD_TO_CAMERA, world_t) + origin
        return r_cam, t_cam

    def project(self, xyz_cam_mm: np.ndarray) -> np.ndarray:
        """(..., 2) pixel positions of (..., 3) camera-coordinate points (through `dist`, by
        OpenCV's model, as ``cv2.projectPoints`` does)."""
        p = np.asarray(xyz_cam_mm, dtype=np.float64)
        k = self.matrix
        x, y = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
        if self.dist:
            k1, k2, p1, p2, k3 = (tuple(self.dist) + (0.0,) * 5)[:5]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x, y = (
                x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
            )
        return np.stack([k[0, 0] * x + k[0, 2], k[1, 1] * y + k[1, 2]], axis=-1)


@dataclass(frozen=True)
class Optics:
    """How markers and the rest of the scene image (intensities in 8-bit units)."""

    marker_diameter_mm: float = 4.0
    marker_peak: float = 200.0  # a head-on marker at the focus distance
    edge_blur_px: float = 0.8  # edge sigma at the focus distance (optics + pixel)
    defocus_px_per_mm: float = 0.012  # added edge sigma per mm closer (or farther) than focus
    hidden_beyond_deg: float = 78.0  # a marker facing further away than this is not seen
    reflection: bool = True
    reflection_offset_px: float = 9.0  # straight down in the image
    reflection_gain: float = 0.3
    reflection_extra_blur_px: float = 0.6
    glints: bool = False
    skin_level: float = 18.0
    read_noise: float = 2.0
    shot_noise_gain: float = 0.08  # variance per unit of signal
    flash_level: float = 60.0  # the sync flash lifts the whole frame this much


@dataclass(frozen=True)
class Spots:
    """Discs to render, each seen at several instants over the exposure.

    centres_px : (n, s, 2); radius_px, sigma_px, peak : (n,).
    """

    centres_px: np.ndarray
    radius_px: np.ndarray
    sigma_px: np.ndarray
    peak: np.ndarray

    @staticmethod
    def concat(parts: list[Spots]) -> Spots:
        return Spots(
            *(
                np.concatenate([getattr(p, f) for p in parts])
                for f in ("centres_px", "radius_px", "sigma_px", "peak")
            )
        )


#: The skin glow is computed on a grid this many times coarser and upsampled bilinearly.
SKIN_STEP = 8
#: A frame's background (skin and flash alone) is skipped, stored as 0, when the pixel floor
#: lies more than this many noise sigmas above its brightest pixel: a chance of 1e-15 a pixel
#: that the full frame would have kept one (at the defaults the floor is 9.2 sigmas up).
DARK_SIGMAS = 8.0
#: Lengths of the two noise banks (unequal, coprime, so their pair repeats only after 2^40).
BANK_LENGTHS = (1 << 20, (1 << 20) - 1)


def add_spots(image: np.ndarray, spots: Spots) -> None:
    """Add blurred discs into float32 `image` (h, w) in place, averaged over the exposure instants.

    Each disc's profile is peak · ½ erfc((r - R) / (√2 σ)): a uniform disc of radius R with a
    Gaussian edge; its intensity centroid is the disc's centre. It is evaluated out to where it
    is below 1e-10 of the peak (`kernels.EDGE_CUT`).
    """
    if len(spots.radius_px) == 0:
        return
    pixels, light = _spot_light(spots, image.shape)
    image.reshape(-1)[pixels] += light.astype(np.float32)


def _spot_light(spots: Spots, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    discs = np.column_stack([spots.radius_px, spots.sigma_px, spots.peak]).astype(np.float64)
    centres = np.ascontiguousarray(spots.centres_px, dtype=np.float64)  # (n, s, 2)
    return kernels.spot_light(centres, discs, int(shape[0]), int(shape[1]))


def skin_grid(
    camera: Camera, centre_px: np.ndarray, axes_px: np.ndarray, roll_deg: float, level: float
) -> np.ndarray:
    """Faint, soft-edged elliptical face glow on a grid `SKIN_STEP` times coarser (hs, ws) float32.

    Grid cell (i, j) covers full-size pixels j · SKIN_STEP … (j + 1) · SKIN_STEP - 1 (and so for
    rows); its value is the glow at the cell's centre. The frame's glow is its bilinear
    upsampling (OpenCV's INTER_LINEAR, cropped to the frame).
    """
    s = SKIN_STEP
    shape = ((camera.height + s - 1) // s, (camera.width + s - 1) // s)
    return kernels.skin_glow(
        float(centre_px[0]),
        float(centre_px[1]),
        max(float(axes_px[0]), 1.0),
        max(float(axes_px[1]), 1.0),
        float(np.radians(roll_deg)),
        float(level),
        shape,
        s,
    )


@dataclass(frozen=True)
class NoiseBank:
    """Two banks of standard normals (float32) that a frame's background noise is read from.

    A frame reads each bank from its own random start on, wrapping around, and takes
    (a + b) / √2 per pixel: standard normal, independent between the pixels of a frame up to
    `BANK_LENGTHS[1]` pixels (a 1280×720 frame is 0.9 M), and between frames unless both starts
    differ by the same amount (a chance of 1e-6 for a pair of frames; even then only the
    background of those two frames is a shifted copy).
    """

    a: np.ndarray
    b: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator) -> NoiseBank:
        return cls(*(rng.standard_normal(n, dtype=np.float32) for n in BANK_LENGTHS))


def expose(
    spots: Spots,
    skin: np.ndarray,
    *,
    optics: Optics,
    shape: tuple[int, int],
    bits: int,
    pixel_floor: int,
    lift: float,
    rng: np.random.Generator,
    bank: NoiseBank,
) -> np.ndarray:
    """The sensor's frame (h, w) uint8 or uint16 of discs over the skin glow `skin_grid`.

    The signal (8-bit units) is the discs' light + the glow + `lift` (the flash); each pixel gets
    read and shot noise, standard deviation √(read_noise² + shot_noise_gain · signal), is
    quantized (×257 for 16 bits) and stored as 0 below `pixel_floor` (8-bit units).

    Only the pixels the discs light are computed in full, with fresh normals from `rng` (the
    same ones whatever the background). The background of skin and lift alone is computed for
    every pixel, its noise read from `bank`, unless the pixel floor is so far above it that no
    pixel of it could be kept (`DARK_SIGMAS`): then it is all 0, as the full frame would be.
    """
    scale, top = (1.0, 255.0) if bits == 8 else (257.0, 65535.0)
    floor = float(pixel_floor) * scale
    sensor = np.array(
        [(optics.read_noise**2, optics.shot_noise_gain, lift, scale, top, floor)],
        dtype=kernels.SENSOR,
    )[0]
    out = np.zeros(shape, dtype=np.uint8 if bits == 8 else np.uint16)
    pixels, light = _spot_light(spots, shape)
    noise = rng.standard_normal(len(pixels), dtype=np.float32)
    brightest = float(skin.max(initial=0.0)) + lift
    spread = np.sqrt(optics.read_noise**2 + optics.shot_noise_gain * brightest)
    if pixel_floor == 0 or (floor - 0.5) / scale - brightest <= DARK_SIGMAS * spread:
        start_a, start_b = (int(rng.integers(len(x))) for x in (bank.a, bank.b))
        kernels.background(skin, SKIN_STEP, sensor, bank.a, start_a, bank.b, start_b, out)
    kernels.sense(pixels, light, skin, SKIN_STEP, sensor, noise, out)
    return out
