"""What real rigs and faces add to the synthetic take: webcam artefacts, real spots, hands, blinks.

``SynthParams.artefacts`` names which (``facecap synth --artefacts spots,mjpeg,…`` or ``all``);
each one's strength is drawn from the take's seed within a range wider than real rigs show, so
that no figure belongs to one setting. `Rig.draw` fixes them for a take; `SynthTake` applies them
and keeps the truth exact (what the frame shows: the rolling shutter's and the lens's image
positions, the markers a hand or a lost marker hides).

=============  ==================================================================================
name           what the take shows
=============  ==================================================================================
spots          markers of 3-5 mm and ±30 % brightness, dimmer as the skin turns away (stronger
               than the default falloff) and bright enough that head-on centres saturate (255)
mjpeg          every frame JPEG-compressed (quality 70-95, as USB webcams deliver MJPEG) before
               the pixel floor
shutter        rolling shutter: rows read out top to bottom over 20-30 ms (fast lips skew)
flicker        auto-exposure drift (gain ±20 % over seconds) and mains flicker (±5 % at 100 or
               120 Hz)
distortion     a webcam lens's radial (k1 -0.1 … -0.3, k2) and tangential distortion
hand           a hand passes over the mouth for 1.5 s (the lower face hidden, then back)
falloff        one non-reference marker falls off mid-take (gone from then on)
blinks         corneal glints from the eyes below the brows, gone while the eyes blink
=============  ==================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facecap.synth.scenarios import NEUTRAL_S

ARTEFACTS = ("spots", "mjpeg", "shutter", "flicker", "distortion", "hand", "falloff", "blinks")
#: How long the hand covers the mouth (s), and of that how long it takes to come and to go.
HAND_S, HAND_MOVE_S = 1.5, 0.3
#: The hand's palm as an ellipse in the face's plane (mm): half-width, half-height.
HAND_AXES_MM = (48.0, 38.0)
#: A blink: how long the eyes are shut (s); blinks start 2-6 s apart.
BLINK_S = 0.15
#: The shortest take that can show each artefact (s): the hand comes a second after the neutral
#: start and stays `HAND_S`; a marker falls off after it.
MIN_SECONDS = {"hand": NEUTRAL_S + 1.0 + HAND_S + 0.5, "falloff": NEUTRAL_S + 1.0}


def parse_artefacts(text: str | None) -> tuple[str, ...]:
    """``"spots,mjpeg"`` or ``"all"`` → the names in `ARTEFACTS` order; raises ValueError."""
    if not text:
        return ()
    names = {n.strip().lower() for n in text.split(",") if n.strip()}
    unknown = sorted(names - set(ARTEFACTS) - {"all"})
    if unknown:
        raise ValueError(
            f"unknown artefact {', '.join(unknown)}; choose from {', '.join(ARTEFACTS)} or all"
        )
    return ARTEFACTS if "all" in names else tuple(n for n in ARTEFACTS if n in names)


@dataclass(frozen=True)
class Flicker:
    """Exposure gain over time: a slow drift (sum of sines) times mains flicker."""

    drift: float  # peak share of the slow drift
    periods_s: tuple[float, ...]
    phases: tuple[float, ...]
    mains_hz: float
    mains: float  # share of the mains flicker
    mains_phase: float

    def gain(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=np.float64)
        slow = sum(
            np.sin(2 * np.pi * t / p + f) for p, f in zip(self.periods_s, self.phases, strict=True)
        ) / len(self.periods_s)
        fast = np.sin(2 * np.pi * self.mains_hz * t + self.mains_phase)
        return (1.0 + self.drift * slow) * (1.0 + self.mains * fast)


@dataclass(frozen=True)
class Hand:
    """A hand over the mouth from `start_s` for `HAND_S`, coming in from one side."""

    start_s: float
    side: float  # +1 from the subject's left (+x), -1 from the right
    travel_mm: float  # how far to the side it starts and ends

    def offset_mm(self, t_s: np.ndarray) -> np.ndarray:
        """(t,) the palm's sideways offset from the mouth (mm); NaN when no hand is near."""
        t = np.asarray(t_s, dtype=np.float64) - self.start_s
        come = np.clip(t / HAND_MOVE_S, 0.0, 1.0)
        go = np.clip((HAND_S - t) / HAND_MOVE_S, 0.0, 1.0)
        share = np.minimum(come, go)  # 0 beside the face, 1 over the mouth
        out = self.side * self.travel_mm * (1.0 - share)
        return np.where((t >= 0) & (t <= HAND_S), out, np.nan)


@dataclass(frozen=True)
class Rig:
    """A take's artefacts with their strengths drawn (`draw`); None / empty where not on."""

    names: tuple[str, ...]
    diameter_mm: np.ndarray | None  # (n,) per marker
    brightness: np.ndarray | None  # (n,) gain per marker
    jpeg_quality: int | None
    readout_ms: float
    flicker: Flicker | None
    dist: tuple[float, ...]  # OpenCV's k1, k2, p1, p2, k3 (empty: none)
    hand: Hand | None
    falls_off: tuple[int, float] | None  # (marker index, time s)
    blinks_s: np.ndarray | None  # blink start times

    @classmethod
    def draw(
        cls, names: tuple[str, ...], seed: int, seconds: float, n: int, rigid: np.ndarray
    ) -> Rig:
        # Each artefact from a stream of its own, so it keeps its setting alone and together
        # with the others (and the lens is the same whatever the face: `lens`).
        rng = {name: np.random.default_rng([seed, 7, i]) for i, name in enumerate(ARTEFACTS)}
        diam = rng["spots"].uniform(3.0, 5.0, n)
        bright = rng["spots"].uniform(0.7, 1.3, n)
        quality = int(rng["mjpeg"].integers(70, 96))
        readout = float(rng["shutter"].uniform(20.0, 30.0))
        r = rng["flicker"]
        flicker = Flicker(
            drift=float(r.uniform(0.12, 0.2)),
            periods_s=tuple(float(v) for v in r.uniform(1.5, 6.0, 3)),
            phases=tuple(float(v) for v in r.uniform(0, 2 * np.pi, 3)),
            mains_hz=float(r.choice([100.0, 120.0])),
            mains=0.05,
            mains_phase=float(r.uniform(0, 2 * np.pi)),
        )
        late = max(seconds - HAND_S - 0.5, NEUTRAL_S + 1.0)
        r = rng["hand"]
        hand = Hand(
            start_s=float(r.uniform(min(NEUTRAL_S + 1.0, late), late)),
            side=float(r.choice([-1.0, 1.0])),
            travel_mm=140.0,
        )
        movable = np.flatnonzero(~np.asarray(rigid, dtype=bool))
        r = rng["falloff"]
        when = max(float(r.uniform(0.4, 0.7) * seconds), NEUTRAL_S + 0.5)
        off = (int(r.choice(movable)) if len(movable) else 0, when)
        r = rng["blinks"]
        gaps = r.uniform(2.0, 6.0, int(seconds / 2.0) + 2)
        blinks = NEUTRAL_S + np.cumsum(gaps) - gaps[0] * r.uniform(0.2, 1.0)
        on = set(names)
        return cls(
            names=names,
            diameter_mm=diam if "spots" in on else None,
            brightness=bright if "spots" in on else None,
            jpeg_quality=quality if "mjpeg" in on else None,
            readout_ms=readout if "shutter" in on else 0.0,
            flicker=flicker if "flicker" in on else None,
            dist=lens(seed) if "distortion" in on else (),
            hand=hand if "hand" in on else None,
            falls_off=off if "falloff" in on and len(movable) else None,
            blinks_s=blinks[blinks < seconds] if "blinks" in on else None,
        )

    def gain(self, t_s: np.ndarray) -> np.ndarray:
        """Exposure gain at times `t_s` (1 without flicker)."""
        t = np.asarray(t_s, dtype=np.float64)
        return np.ones_like(t) if self.flicker is None else self.flicker.gain(t)

    def eyes_open(self, t_s: float) -> bool:
        if self.blinks_s is None:
            return True
        return not np.any((t_s >= self.blinks_s) & (t_s < self.blinks_s + BLINK_S))

    def attached(self, t_s: np.ndarray, n: int) -> np.ndarray:
        """(t, n) bool: the marker is still on the face."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        on = np.ones((len(t), n), dtype=bool)
        if self.falls_off is not None:
            j, when = self.falls_off
            on[t >= when, j] = False
        return on

    def info(self, names: list[str]) -> dict[str, object]:
        """The drawn settings, for the truth's metadata."""
        out: dict[str, object] = {"names": list(self.names)}
        if self.diameter_mm is not None and self.brightness is not None:
            out["diameter_mm"] = [round(float(v), 3) for v in self.diameter_mm]
            out["brightness"] = [round(float(v), 3) for v in self.brightness]
        if self.jpeg_quality is not None:
            out["jpeg_quality"] = self.jpeg_quality
        if self.readout_ms:
            out["readout_ms"] = round(self.readout_ms, 3)
        if self.flicker is not None:
            out["flicker"] = {"drift": self.flicker.drift, "mains_hz": self.flicker.mains_hz}
        if self.dist:
            out["dist"] = list(self.dist)
        if self.hand is not None:
            out["hand"] = {"start_s": self.hand.start_s, "seconds": HAND_S}
        if self.falls_off is not None:
            out["falls_off"] = {"marker": names[self.falls_off[0]], "time_s": self.falls_off[1]}
        if self.blinks_s is not None:
            out["blinks_s"] = [round(float(v), 3) for v in self.blinks_s]
        return out


def lens(seed: int) -> tuple[float, ...]:
    """The ``distortion`` artefact's lens for `seed`: OpenCV's (k1, k2, p1, p2, k3), a webcam's
    barrel distortion (the same for a take and for the checkerboard take that calibrates it)."""
    r = np.random.default_rng([seed, 7, ARTEFACTS.index("distortion")])
    k1 = float(r.uniform(-0.3, -0.1))
    k2 = float(r.uniform(-0.05, 0.1))
    p1, p2 = (float(v) for v in r.uniform(-1e-3, 1e-3, 2))
    return (k1, k2, p1, p2, 0.0)


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    """The frame as an MJPEG webcam delivers it: JPEG-encoded at `quality` and decoded."""
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    decoded = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if ok else None
    # OpenCV encodes and decodes any 8-bit mono image; the frame stays as it was if not.
    return image if decoded is None else np.asarray(decoded)
