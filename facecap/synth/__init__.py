"""The built-in synthetic face: a seeded 3-D marker face seen by a pinhole camera, plus truth.

``SynthTake`` renders any instant of a scenario (the real-time recorder's synthetic source uses
it); ``synthesize`` writes a whole take as a session file plus ``take.truth.npz`` beside it.
``SynthParams.subject`` picks the face: the default one the processing was tuned on, or one drawn
from a population (`facecap.synth.subject`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from facecap.errors import check_fields
from facecap.layout import Layout, load_layout
from facecap.synth.artefacts import ARTEFACTS, HAND_AXES_MM, MIN_SECONDS, Rig, jpeg_roundtrip
from facecap.synth.audio import AudioTrack
from facecap.synth.face import Face
from facecap.synth.mocap import MocapMotion
from facecap.synth.render import Camera, NoiseBank, Optics, Spots, expose, skin_grid
from facecap.synth.scenarios import NEUTRAL_S, RAMP_S, SCENARIOS, motion_for
from facecap.synth.subject import Anatomy, draw_subject
from facecap.synth.truefaps import true_faps
from facecap.synth.truth import TRUTH_FORMAT, GroundTruth, truth_path

__all__ = ["SCENARIOS", "GroundTruth", "SynthParams", "SynthResult", "SynthTake", "synthesize"]

#: Synthetic takes start at this Unix time (2026-01-01T00:00:00Z), so a seed fixes every byte
#: of the frames and their timestamps.
EPOCH_NS = 1_767_225_600_000_000_000
AUDIO_BLOCK = 1024
#: The average face's nose as an occluder: a sphere in head coordinates (its front is the
#: nose-tip marker); a face's own is its ``anatomy``.
NOSE_CENTRE_MM = np.array(Anatomy().nose_centre_mm)
NOSE_RADIUS_MM = Anatomy().nose_radius_mm
#: With the ``spots`` artefact a head-on marker's peak is this many times the default's: past
#: full scale, as real IR-lit markers are.
SATURATED_PEAK = 1.8
#: ``SynthParams.subject`` values besides a population subject's number.
SUBJECT_DEFAULT = "default"
SUBJECT_FROM_SEED = "seed"


@dataclass(frozen=True)
class SynthParams:
    """Options of a synthetic take (all keyword-only in spirit; see `facecap synth --help`)."""

    seconds: float = 10.0
    seed: int = 0
    fps: float = 30.0
    width: int = 640
    height: int = 480
    bits: int = 8
    exposure_ms: float = 8.0
    jitter_ms: float = 0.3
    motion_samples: int = 5
    audio_rate_hz: int = 48_000
    audio_channels: int = 1
    audio_lead_ms: float = 20.0  # audio starts this much before the first frame
    pixel_floor: int = 40
    flash_s: float = 0.5
    # 0: the flash lights frame round(flash_s * fps) whole (a strobe); > 0: an LED on from
    # flash_s (any instant) for this long, each frame lit by the share of its exposure it spans.
    flash_ms: float = 0.0
    # The click's lag behind the flash's onset (a rig's A/V latency, for `facecap sync` to find).
    av_offset_ms: float = 0.0
    motion_file: str | None = None  # real mocap (.npz) to drive the face; see synth.mocap
    focal_px: float = 800.0
    distance_mm: float = 460.0
    optics: Optics = field(default_factory=Optics)
    # "default": the face the processing was tuned on; "seed": the population subject drawn from
    # `seed`; "17": population subject 17 whatever the seed.
    subject: str = SUBJECT_DEFAULT
    # Share of the frames after the neutral start that the camera drops (not written), in
    # bursts of 1-5 frames, as a busy machine or a USB webcam does.
    drop: float = 0.0
    # Real rigs' and faces' artefacts to show (`facecap.synth.artefacts.ARTEFACTS`).
    artefacts: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        checks = [
            ("seconds", 1.0 <= self.seconds <= 86_400, "between 1 and 86400"),
            ("fps", 1.0 <= self.fps <= 240.0, "between 1 and 240 (30, 60, 120 are typical)"),
            ("width", 64 <= self.width <= 8192, "between 64 and 8192"),
            ("height", 64 <= self.height <= 8192, "between 64 and 8192"),
            ("bits", self.bits in (8, 16), "8 or 16"),
            (
                "exposure_ms",
                self.fps > 0 and 0.0 < self.exposure_ms <= 1000.0 / self.fps,
                "> 0 and ≤ the frame period",
            ),
            (
                "jitter_ms",
                self.fps > 0 and 0.0 <= self.jitter_ms < 250.0 / self.fps,
                "≥ 0 and under a quarter period",
            ),
            ("motion_samples", 1 <= self.motion_samples <= 32, "between 1 and 32"),
            ("audio_rate_hz", 8000 <= self.audio_rate_hz <= 48000, "between 8000 and 48000"),
            ("audio_channels", self.audio_channels in (0, 1, 2), "0 (no audio), 1 or 2"),
            (
                "pixel_floor",
                0 <= self.pixel_floor <= 255,
                "between 0 and 255 (0 keeps every pixel)",
            ),
            (
                "flash_s",
                0.0 <= self.flash_s < min(self.seconds, NEUTRAL_S),
                "inside the neutral start",
            ),
            (
                "flash_ms",
                0.0 <= self.flash_ms <= 1000.0
                and self.flash_s + self.flash_ms / 1000.0 < min(self.seconds, NEUTRAL_S),
                "between 0 and 1000, the flash ending inside the neutral start",
            ),
            (
                "av_offset_ms",
                -1000.0 <= self.av_offset_ms <= 1000.0
                and -self.audio_lead_ms / 1000.0
                < self.flash_s + self.av_offset_ms / 1000.0
                < self.seconds,
                "between -1000 and 1000, the click inside the audio",
            ),
            ("drop", 0.0 <= self.drop <= 0.6, "between 0 and 0.6 (a share of the frames)"),
            (
                "artefacts",
                all(a in ARTEFACTS for a in self.artefacts),
                f"names from {', '.join(ARTEFACTS)}",
            ),
            (
                "bits",
                self.bits == 8 or "mjpeg" not in self.artefacts,
                "8 with the mjpeg artefact (MJPEG frames are 8-bit)",
            ),
            (
                "seconds",
                all(self.seconds >= MIN_SECONDS.get(a, 0.0) for a in self.artefacts),
                "long enough for the artefacts: "
                + ", ".join(f"{a} ≥ {s:g} s" for a, s in MIN_SECONDS.items()),
            ),
            (
                "subject",
                isinstance(self.subject, str)
                and (
                    self.subject in (SUBJECT_DEFAULT, SUBJECT_FROM_SEED)
                    or (
                        self.subject.isdigit() and self.subject.isascii() and len(self.subject) < 19
                    )
                ),
                '"default" (the face the processing was tuned on), "seed" (the population '
                'subject drawn from the seed) or a population subject number such as "17"',
            ),
        ]
        check_fields(self, "synth option ", checks)

    @property
    def subject_number(self) -> int | None:
        """The population subject this take's face is, or None for the default face."""
        if self.subject == SUBJECT_DEFAULT:
            return None
        return self.seed if self.subject == SUBJECT_FROM_SEED else int(self.subject)

    @property
    def camera(self) -> Camera:
        return Camera(self.width, self.height, self.focal_px, self.distance_mm)

    @property
    def n_frames(self) -> int:
        return round(self.seconds * self.fps)


@dataclass(frozen=True)
class FrameState:
    """The scene at some instants: (t, n, 3) head and camera positions, (t, 3, 3) R, ..."""

    xyz_head_mm: np.ndarray
    xyz_cam_mm: np.ndarray
    ypr_deg: np.ndarray
    shift_mm: np.ndarray
    r_cam: np.ndarray
    t_cam_mm: np.ndarray
    t_s: np.ndarray  # (t,) the take times


@dataclass(frozen=True)
class Scene:
    """What one frame sees: its discs, the skin glow's ellipse, the flash, its noise generator.

    spots : every disc (markers, their reflections, glints) at each exposure instant;
    skin : the glow's centre (2,) and axes (2,) in px and its roll in degrees; lift : the
    flash's added signal (0 but on the flash frame); rng : the frame's generator, after the
    glints' draws, for the sensor noise.
    """

    spots: Spots
    skin: tuple[np.ndarray, np.ndarray, float]
    lift: float
    rng: np.random.Generator


class SynthTake:
    """A synthetic take: render any instant, list its frame times, produce its ground truth.

    Parameters
    ----------
    scenario : str
        One of `SCENARIOS`.
    params : SynthParams
    layout : Layout, optional
        Markers to wear (default layout if None). Markers the expression model does not know
        move rigidly with the head.
    """

    def __init__(
        self, scenario: str, params: SynthParams | None = None, layout: Layout | None = None
    ):
        self.scenario = scenario
        self.params = p = params or SynthParams()
        self.layout = layout or load_layout()
        self.motion = motion_for(scenario, p.seed, p.seconds)
        number = p.subject_number
        self.face = (
            Face.build(self.layout, np.random.default_rng([p.seed, 1]))
            if number is None
            else Face.from_subject(self.layout, draw_subject(self.layout, number))
        )
        self.mocap = (
            MocapMotion.load(p.motion_file, self.layout, NEUTRAL_S + RAMP_S)
            if p.motion_file
            else None
        )
        self.rig = Rig.draw(
            tuple(p.artefacts), p.seed, p.seconds, len(self.layout.names), self.layout.rigid
        )
        self.camera = replace(p.camera, dist=self.rig.dist)
        self.frame_times_s = self._frame_times()
        self.flash_frame = self._first_flash_frame()
        self.audio = AudioTrack(
            rate_hz=p.audio_rate_hz,
            channels=max(p.audio_channels, 1),
            start_s=-p.audio_lead_ms / 1000.0,
            syllables=self.motion.syllables,
            click_s=self.flash_onset_s + p.av_offset_ms / 1000.0,
            seed=p.seed,
        )
        self._glint_head_mm = np.array(self.face.anatomy.eyes_mm)
        self._glints_on = p.optics.glints or self.rig.blinks_s is not None
        y = self.face.neutral_mm[:, 1]
        low = y < y.min() + 0.45 * (y.max() - y.min())  # the mouth and chin
        self._mouth_mm = self.face.neutral_mm[low].mean(axis=0)
        self._bank: NoiseBank | None = None  # drawn on the first render

    def kept_frames(self) -> np.ndarray:
        """(F,) bool: the frames the camera delivers. With ``drop``, bursts of 1-5 frames
        after the neutral start are missing, `drop` of those frames in all (to within a
        burst), placed at random."""
        p = self.params
        keep = np.ones(p.n_frames, dtype=bool)
        first = int(np.ceil(NEUTRAL_S * p.fps))
        n = p.n_frames - first
        if p.drop <= 0 or n <= 0:
            return keep
        rng = np.random.default_rng([p.seed, 5])
        want = int(round(p.drop * n))
        # Bursts and the kept runs between them: as many runs as bursts, their lengths drawn so
        # the kept share comes out at 1 - drop.
        bursts: list[int] = []
        while sum(bursts) < want:
            bursts.append(min(int(rng.integers(1, 6)), want - sum(bursts)))
        kept = rng.dirichlet(np.ones(len(bursts) + 1)) * (n - want)
        runs = np.maximum(np.diff(np.round(np.concatenate([[0], np.cumsum(kept)]))), 0)
        at = first + int(runs[0])
        for burst, run in zip(bursts, runs[1:], strict=True):
            keep[at : at + burst] = False
            at += burst + max(int(run), 1)
        return keep

    @property
    def flash_onset_s(self) -> float:
        """Take time (s) the flash lights: the flash frame's time, or the LED's onset."""
        p = self.params
        return float(self.frame_times_s[self.flash_frame]) if p.flash_ms == 0 else p.flash_s

    def _first_flash_frame(self) -> int:
        """The first frame the flash lights."""
        p = self.params
        if p.flash_ms == 0:
            return round(p.flash_s * p.fps)
        end = self.frame_times_s + p.exposure_ms / 2000.0
        return int(np.flatnonzero(end > p.flash_s)[0])

    def flash_share(self, t_s: float, index: int) -> float:
        """How much of frame `index`'s exposure (around take time `t_s`) the flash lights."""
        p = self.params
        if p.flash_ms == 0:
            return 1.0 if index == self.flash_frame else 0.0
        half = p.exposure_ms / 2000.0
        lit = min(t_s + half, p.flash_s + p.flash_ms / 1000.0) - max(t_s - half, p.flash_s)
        return max(lit, 0.0) / (2 * half)

    def _frame_times(self) -> np.ndarray:
        p = self.params
        k = np.arange(p.n_frames)
        jitter = np.random.default_rng([p.seed, 3]).normal(0.0, p.jitter_ms / 1000.0, p.n_frames)
        return k / p.fps + np.clip(jitter, -3 * p.jitter_ms / 1000.0, 3 * p.jitter_ms / 1000.0)

    def time_ns(self, t_s: np.ndarray | float) -> np.ndarray:
        """Session timestamps (Unix ns) of take times `t_s` (s)."""
        return EPOCH_NS + np.rint(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)

    def state(self, t_s: np.ndarray) -> FrameState:
        """Marker positions and head pose at take times `t_s` (t,)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        xyz = self.face.positions(self.motion.action_weights(t), len(t))
        if self.mocap is not None:
            xyz += self.mocap.displacement(t)
        ypr, shift = self.motion.pose(t)
        r, tc = self.camera.head_to_camera(ypr, shift)
        cam = np.einsum("tij,tnj->tni", r, xyz) + tc[:, None, :]
        return FrameState(xyz, cam, ypr, shift, r, tc, t)

    def visibility(self, s: FrameState) -> np.ndarray:
        """(t, n) bool: the marker is seen.

        Seen means: it is on the face (the ``falloff`` artefact), it faces the camera (within the
        hidden angle), its whole disc images inside the frame, neither the nose nor a hand
        (``hand``) stands between it and the camera, and no nearer marker's disc overlaps its
        own (the nearer one covers it).
        """
        o = self.params.optics
        cam = s.xyz_cam_mm
        normals = np.einsum("tij,nj->tni", s.r_cam, self.face.normals)
        to_cam = -cam / np.linalg.norm(cam, axis=-1, keepdims=True)
        facing = np.sum(normals * to_cam, axis=-1) > np.cos(np.radians(o.hidden_beyond_deg))
        xy = self.camera.project(cam)
        r = 0.5 * self._diameters_mm() * self.camera.focal_px / cam[..., 2]
        inside = (xy[..., 0] >= r) & (xy[..., 0] <= self.camera.width - 1 - r)
        inside &= (xy[..., 1] >= r) & (xy[..., 1] <= self.camera.height - 1 - r)
        # The nose as a sphere: a marker behind it, on the line of sight, is covered.
        nose_mm, nose_r = (
            np.array(self.face.anatomy.nose_centre_mm),
            self.face.anatomy.nose_radius_mm,
        )
        c = np.einsum("tij,j->ti", s.r_cam, nose_mm) + s.t_cam_mm  # (t, 3)
        rel = c[:, None, :] - cam  # marker → nose centre
        ray = -cam  # marker → camera
        u = np.clip(np.sum(rel * ray, -1) / np.sum(ray * ray, -1), 0.0, 1.0)
        gap = np.linalg.norm(cam + u[..., None] * ray - c[:, None, :], axis=-1)
        on_nose = np.linalg.norm(rel, axis=-1) < nose_r + 3.0
        free = (gap >= nose_r) | on_nose
        seen = facing & inside & free & self.rig.attached(s.t_s, cam.shape[1])
        seen &= ~self._under_hand(s, xy)
        # Discs that overlap: the farther marker is covered by the nearer.
        d = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=-1)
        touch = d < r[:, :, None] + r[:, None, :]
        nearer = cam[:, None, :, 2] < cam[:, :, None, 2]  # [t, i, j]: j is nearer than i
        covered = np.any(touch & nearer & seen[:, None, :], axis=2)
        return seen & ~covered

    def _diameters_mm(self) -> np.ndarray:
        """(n,) each marker's diameter (one size for all without the ``spots`` artefact)."""
        d = self.rig.diameter_mm
        if d is None:
            return np.full(len(self.layout.names), self.params.optics.marker_diameter_mm)
        return d

    def _under_hand(self, s: FrameState, xy: np.ndarray) -> np.ndarray:
        """(t, n) bool: the marker at image position `xy` (t, n, 2) is behind the hand."""
        hidden = np.zeros(xy.shape[:2], dtype=bool)
        hand = self.rig.hand
        if hand is None:
            return hidden
        offset = hand.offset_mm(s.t_s)
        near = ~np.isnan(offset)
        if not near.any():
            return hidden
        palm = self._mouth_mm + offset[near, None] * np.array([1.0, 0.0, 0.0])  # head mm
        centre = np.einsum("tij,tj->ti", s.r_cam[near], palm) + s.t_cam_mm[near]
        axes = np.array(HAND_AXES_MM) * (self.camera.focal_px / centre[:, 2])[:, None]
        rel = (xy[near] - self.camera.project(centre)[:, None]) / axes[:, None]
        hidden[near] = np.sum(rel * rel, axis=-1) < 1.0
        return hidden

    def _row_delay_s(self, xy: np.ndarray) -> np.ndarray:
        """Rolling shutter: how much later than the frame time (its middle row's) the rows at
        image positions `xy` (..., 2) are exposed (s); 0 without the ``shutter`` artefact."""
        h = self.params.height
        return (xy[..., 1] - (h - 1) / 2.0) / h * self.rig.readout_ms / 1000.0

    def _each_at(self, times_s: np.ndarray) -> np.ndarray:
        """(t, n, 3) camera positions of each marker i at its own times `times_s[:, i]` (t, n)."""
        t, n = times_s.shape
        cam = self.state(times_s.ravel()).xyz_cam_mm.reshape(t, n, n, 3)
        return cam[:, np.arange(n), np.arange(n)]

    def _shutter_cam(self, t_s: float, xy: np.ndarray, offsets_s: np.ndarray) -> np.ndarray:
        """(n, s, 3) camera positions of every marker at its row's time (frame-time image
        position `xy` (n, 2)) plus `offsets_s` (s,)."""
        times = (t_s + self._row_delay_s(xy))[None, :] + offsets_s[:, None]  # (s, n)
        return np.swapaxes(self._each_at(times), 0, 1)

    def _image_xy(self, s: FrameState) -> np.ndarray:
        """(t, n, 2) where the frames show the markers of state `s`: the projection, each
        marker at its row's time under a rolling shutter."""
        xy = self.camera.project(s.xyz_cam_mm)
        if not self.rig.readout_ms:
            return xy
        out = np.empty_like(xy)
        for a in range(0, len(xy), 256):
            b = min(a + 256, len(xy))
            times = s.t_s[a:b, None] + self._row_delay_s(xy[a:b])
            out[a:b] = self.camera.project(self._each_at(times))
        return out

    def render(self, t_s: float, index: int) -> np.ndarray:
        """The camera frame (h, w) uint8 (or uint16) exposed around take time `t_s` (s).

        `index` is the frame counter: it seeds the sensor noise and picks the sync-flash frame.
        The first call also compiles (or loads) the renderer's kernels and draws the take's
        noise bank, so a real-time caller renders one frame before its clock starts.
        """
        p, o = self.params, self.params.optics
        scene = self.scene(t_s, index)
        if self._bank is None:
            self._bank = NoiseBank.draw(np.random.default_rng([p.seed, 5]))
            self._warm_up()
        gain = float(self.rig.gain(np.array(t_s)))
        quality = self.rig.jpeg_quality
        frame = expose(
            scene.spots,
            skin_grid(self.camera, *scene.skin, level=o.skin_level * gain),
            optics=o,
            shape=(p.height, p.width),
            bits=p.bits,
            # A webcam compresses the whole frame; the pixel floor comes after, in the recorder.
            pixel_floor=0 if quality else p.pixel_floor,
            lift=scene.lift * gain,
            rng=scene.rng,
            bank=self._bank,
        )
        if quality:
            frame = jpeg_roundtrip(frame, quality)
            frame[frame < p.pixel_floor] = 0
        return frame

    def scene(self, t_s: float, index: int) -> Scene:
        """What frame `index`, exposed around take time `t_s` (s), sees (see `Scene`)."""
        p, o, cam = self.params, self.params.optics, self.camera
        ns = p.motion_samples
        sub = t_s + (np.linspace(-0.5, 0.5, ns) if ns > 1 else np.zeros(1)) * p.exposure_ms / 1000.0
        s_all = self.state(np.concatenate([[t_s], sub]))
        mid = FrameState(*(getattr(s_all, f)[:1] for f in FrameState.__dataclass_fields__))
        vis = self.visibility(mid)[0]
        rig = self.rig
        mid_xy = cam.project(mid.xyz_cam_mm[0])
        if rig.readout_ms:
            exposed = self._shutter_cam(t_s, mid_xy, sub - t_s)  # (n, s, 3)
        else:
            exposed = np.swapaxes(s_all.xyz_cam_mm[1:], 0, 1)
        centres = cam.project(exposed[vis])  # (m, s, 2)
        z = mid.xyz_cam_mm[0, vis, 2]
        normals = np.einsum("ij,nj->ni", mid.r_cam[0], self.face.normals[vis])
        to_cam = -mid.xyz_cam_mm[0, vis] / np.linalg.norm(mid.xyz_cam_mm[0, vis], axis=-1)[:, None]
        facing = np.clip(np.sum(normals * to_cam, axis=-1), 0.0, 1.0)
        radius = 0.5 * self._diameters_mm()[vis] * cam.focal_px / z
        sigma = o.edge_blur_px + o.defocus_px_per_mm * np.abs(z - p.distance_mm)
        if rig.brightness is None:
            peak = o.marker_peak * (p.distance_mm / z) ** 2 * (0.4 + 0.6 * facing)
        else:
            # Real retro-reflectors: each its own brightness, steeper falloff with incidence,
            # and head-on centres past full scale (flat tops at 255).
            peak = (
                o.marker_peak
                * SATURATED_PEAK
                * rig.brightness[vis]
                * (p.distance_mm / z) ** 2
                * (0.25 + 0.75 * facing**2)
            )
        peak = peak * rig.gain(t_s + self._row_delay_s(mid_xy[vis]))
        parts = [Spots(centres, radius, sigma, peak)]
        if o.reflection:
            shifted = centres + np.array([0.0, o.reflection_offset_px])
            parts.append(
                Spots(
                    shifted,
                    radius * 1.1,
                    sigma + o.reflection_extra_blur_px,
                    peak * o.reflection_gain,
                )
            )
        rng = np.random.default_rng([p.seed, index, 2])
        if self._glints_on:
            parts.append(self._glints(mid, rng, rig.eyes_open(t_s)))
        lift = o.flash_level * self.flash_share(t_s, index)
        return Scene(Spots.concat(parts), self._skin_ellipse(mid), lift, rng)

    def _warm_up(self) -> None:
        """Run every kernel once on a tiny frame of this take's type (compiles or loads them)."""
        p, o = self.params, self.params.optics
        dot = Spots(np.full((1, 1, 2), 4.0), np.ones(1), np.ones(1), np.full(1, 100.0))
        bank = NoiseBank(np.zeros(4, np.float32), np.zeros(3, np.float32))
        for floor in (0, p.pixel_floor):
            expose(
                dot,
                np.zeros((2, 2), np.float32),
                optics=o,
                shape=(9, 9),
                bits=p.bits,
                pixel_floor=floor,
                lift=0.0,
                rng=np.random.default_rng(0),
                bank=bank,
            )

    def _skin_ellipse(self, s: FrameState) -> tuple[np.ndarray, np.ndarray, float]:
        anatomy = self.face.anatomy
        centre = s.r_cam[0] @ np.array(anatomy.skin_centre_mm) + s.t_cam_mm[0]
        px_per_mm = self.camera.focal_px / centre[2]
        return (
            self.camera.project(centre),
            np.array(anatomy.skin_axes_mm) * px_per_mm,
            float(-s.ypr_deg[0, 2]),
        )

    def _glints(self, s: FrameState, rng: np.random.Generator, eyes_open: bool) -> Spots:
        """Corneal glints (while the eyes are open) and a rare skin glint."""
        pts = self._glint_head_mm if eyes_open else np.zeros((0, 3))
        if rng.random() < 0.1:
            pts = np.vstack(
                [
                    pts,
                    self.face.neutral_mm[rng.integers(len(self.face.neutral_mm))]
                    + rng.normal(0, 8.0, 3),
                ]
            )
        cam = s.r_cam[0] @ pts.T + s.t_cam_mm[0][:, None]
        n = len(pts)
        xy = np.repeat(self.camera.project(cam.T)[:, None, :], self.params.motion_samples, axis=1)
        return Spots(xy, np.full(n, 0.7), np.full(n, 0.5), np.full(n, 255.0))

    def subject_layout(self) -> Layout:
        """The subject as a layout with its true geometry (`Face.as_layout`)."""
        return self.face.as_layout()

    @property
    def subject_label(self) -> str:
        """Who the subject is, in words (the session's ``subject``)."""
        p = self.params
        number = p.subject_number
        if number is None:
            return f"synthetic face, seed {p.seed}"
        return f"synthetic population subject {number}" + (
            " (from the seed)" if p.subject == SUBJECT_FROM_SEED else ""
        )

    def truth(self) -> GroundTruth:
        """Ground truth at every frame time of the take."""
        p, t = self.params, self.frame_times_s
        s = self.state(t)
        neutral = self.state(np.zeros(1))
        neutral_r, neutral_t = neutral.r_cam[0], neutral.t_cam_mm[0]
        neutral_cam = np.einsum("ij,tnj->tni", neutral_r, s.xyz_head_mm) + neutral_t
        disp = s.xyz_head_mm - self.face.neutral_mm[None]
        # The true FAPs by a route of their own, not processing's `facecap.fap`.
        numbers, values = true_faps(disp, self.layout, self.face.fapu.to_dict(), s.r_cam, neutral_r)
        meta = {
            "format": TRUTH_FORMAT,
            "scenario": self.scenario,
            "seed": p.seed,
            "fps": p.fps,
            "width": p.width,
            "height": p.height,
            "frames": p.n_frames,
            "marker_names": list(self.layout.names),
            "sections": [m.section for m in self.layout.markers],
            "rigid": [bool(r) for r in self.layout.rigid],
            "fapu_mm": self.face.fapu.to_dict(),
            "subject": self.face.info(),
            "flash_frame": self.flash_frame,
            "flash_time_ns": int(self.time_ns(self.flash_onset_s)),
            "click_time_ns": int(self.time_ns(self.audio.click_s or 0.0)),
            "click_sample": self.audio.click_sample(),
            "audio_start_ns": int(self.time_ns(self.audio.start_s)),
            "audio_rate_hz": p.audio_rate_hz if p.audio_channels else 0,
            "neutral_s": NEUTRAL_S,
            "artefacts": self.rig.info(list(self.layout.names)),
            "dist_coeffs": list(self.camera.dist),
            "params": {k: v for k, v in asdict(p).items() if k != "optics"}
            | {"optics": asdict(p.optics)},
        }
        return GroundTruth(
            time_ns=self.time_ns(t),
            image_xy_px=self._image_xy(s),
            visible=self.visibility(s),
            neutral_xy_px=self.camera.project(neutral_cam),
            xyz_head_mm=s.xyz_head_mm,
            disp_mm=disp,
            xyz_cam_mm=s.xyz_cam_mm,
            head_ypr_deg=s.ypr_deg,
            head_shift_mm=s.shift_mm,
            head_R=s.r_cam,
            head_t_mm=s.t_cam_mm,
            camera_matrix=self.camera.matrix,
            neutral_mm=self.face.neutral_mm,
            fap_numbers=numbers,
            fap_values=values,
            meta=meta,
        )


@dataclass(frozen=True)
class SynthResult:
    session_path: Path
    truth_path: Path
    frames: int  # written to the session
    audio_samples: int
    seconds_taken: float
    bytes_written: int
    dropped: int = 0  # the camera's frames not written (`SynthParams.drop`)


def synthesize(
    scenario: str,
    out: str | Path,
    params: SynthParams | None = None,
    *,
    layout: Layout | None = None,
    overwrite: bool = False,
) -> SynthResult:
    """Write a synthetic take: session file `out` and its ground truth beside it.

    Frames and audio blocks are written in time order; the session's pixel floor, format and
    metadata are those `facecap record` writes, with ``synth.*`` keys added.

    Raises
    ------
    ParameterError
        Unknown scenario or option out of range.
    SessionError
        `out` exists (without `overwrite`) or cannot be written.
    """
    from facecap.session import SessionMeta, SessionWriter

    t_start = time.perf_counter()
    take = SynthTake(scenario, params, layout)
    p = take.params
    out = Path(out)
    tpath = truth_path(out)
    meta = SessionMeta(
        width=p.width,
        height=p.height,
        fps=p.fps,
        video_source=f"synthetic:{scenario}",
        audio_source="synthetic" if p.audio_channels else "none",
        pixel_floor=p.pixel_floor,
        audio_sample_rate_hz=p.audio_rate_hz if p.audio_channels else 0,
        audio_channels=p.audio_channels,
        subject=take.subject_label,
        notes=SCENARIOS[scenario].description,
        clock_origin_ns=EPOCH_NS,
        extra={
            "synth.scenario": scenario,
            "synth.seed": str(p.seed),
            "synth.subject": p.subject if p.subject_number is None else str(p.subject_number),
            "synth.truth": tpath.name,
        }
        | ({"synth.artefacts": ",".join(p.artefacts)} if p.artefacts else {}),
    )
    times_ns = take.time_ns(take.frame_times_s)
    audio_t0 = int(take.time_ns(take.audio.start_s))
    rate = p.audio_rate_hz
    end_sample = round((p.seconds - take.audio.start_s) * rate) if p.audio_channels else 0
    next_sample = 0
    keep = take.kept_frames()
    with SessionWriter(out, meta, overwrite=overwrite) as writer:
        next_stats = int(times_ns[0]) + 1_000_000_000
        for k, t in enumerate(take.frame_times_s):
            tk = int(times_ns[k])
            while next_sample < end_sample and audio_t0 + next_sample * 1_000_000_000 // rate <= tk:
                n = min(AUDIO_BLOCK, end_sample - next_sample)
                block = take.audio.samples(next_sample, n)[:, : p.audio_channels]
                writer.write_audio(block, audio_t0 + next_sample * 1_000_000_000 // rate)
                next_sample += n
            if keep[k]:
                writer.write_frame(take.render(float(t), k), tk, k)
            if tk >= next_stats:
                dropped = int(np.sum(~keep[: k + 1]))
                writer.write_stats(
                    tk, {"frames": k + 1 - dropped, "dropped": dropped, "source": "synth"}
                )
                next_stats += 1_000_000_000
        while next_sample < end_sample:
            n = min(AUDIO_BLOCK, end_sample - next_sample)
            block = take.audio.samples(next_sample, n)[:, : p.audio_channels]
            writer.write_audio(block, audio_t0 + next_sample * 1_000_000_000 // rate)
            next_sample += n
    truth = take.truth()
    if not keep.all():
        rows = np.flatnonzero(keep)
        truth = truth.at_frames(rows, truth.time_ns[rows], dropped_frames=int(np.sum(~keep)))
    truth.save(tpath)
    dropped = int(np.sum(~keep))
    return SynthResult(
        out,
        tpath,
        p.n_frames - dropped,
        next_sample,
        time.perf_counter() - t_start,
        out.stat().st_size,
        dropped,
    )
