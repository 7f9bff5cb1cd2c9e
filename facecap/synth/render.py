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
the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erfc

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
        """(..., 2) pixel positions of (..., 3) camera-coordinate points."""
        p = np.asarray(xyz_cam_mm, dtype=np.float64)
        k = self.matrix
        return np.stack(
            [k[0, 0] * p[..., 0] / p[..., 2] + k[0, 2], k[1, 1] * p[..., 1] / p[..., 2] + k[1, 2]],
            axis=-1,
        )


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


def add_spots(image: np.ndarray, spots: Spots) -> None:
    """Add blurred discs into float32 `image` (h, w) in place, averaged over the exposure instants.

    Each disc's profile is peak · ½ erfc((r - R) / (√2 σ)): a uniform disc of radius R with a
    Gaussian edge; its intensity centroid is the disc's centre.
    """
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
