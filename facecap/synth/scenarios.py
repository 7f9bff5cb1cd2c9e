"""Named synthetic scenarios: head pose and facial actions as smooth functions of time.

Every scenario starts with `NEUTRAL_S` seconds of a still, neutral, head-on face (initialization
needs it), then eases its motion in over `RAMP_S`. All randomness (syllable timing, phases) comes
from the seed, so the same seed gives the same take.

Speech is a train of syllables at 3-6 per second, each a jaw opening with a vowel's lip shape
(spread for i/e, rounded for o/u) and sometimes a bilabial closure; the same syllables make the
audio envelope (see `facecap.synth.audio`), so the audio drives the jaw and lips. Amplitudes are
set so the lower lip and mouth corners move up to about 8 mm between two frames at 30 fps, as on
real articulograph data.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from facecap.errors import ParameterError

NEUTRAL_S = 1.5
RAMP_S = 0.5

# Vowels: (jaw scale, spread, round, F1 Hz, F2 Hz).
VOWELS: dict[str, tuple[float, float, float, float, float]] = {
    "a": (1.0, 0.15, 0.0, 750.0, 1250.0),
    "e": (0.65, 0.45, 0.0, 500.0, 1900.0),
    "i": (0.35, 0.6, 0.0, 300.0, 2300.0),
    "o": (0.7, 0.0, 0.55, 500.0, 900.0),
    "u": (0.35, 0.0, 0.75, 320.0, 800.0),
}


def ramp(t: np.ndarray) -> np.ndarray:
    """0 during the neutral start, a smooth step over RAMP_S, then 1."""
    u = np.clip((np.asarray(t, dtype=np.float64) - NEUTRAL_S) / RAMP_S, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class Sines:
    """Sum of sinusoids a·sin(2π f t + φ), eased in by `ramp`: a smooth, bounded motion."""

    amps: tuple[float, ...]
    freqs_hz: tuple[float, ...]
    phases: tuple[float, ...]
    offset: float = 0.0

    @classmethod
    def random(cls, rng: np.random.Generator, peak: float, freqs_hz: tuple[float, ...]) -> Sines:
        """Random phases, amplitudes splitting `peak` so |value| ≤ peak."""
        w = rng.uniform(0.5, 1.0, len(freqs_hz))
        w = w / w.sum() * peak
        return cls(tuple(w), freqs_hz, tuple(rng.uniform(0, 2 * np.pi, len(freqs_hz))))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        v = np.zeros_like(t)
        for a, f, p in zip(self.amps, self.freqs_hz, self.phases, strict=True):
            v += a * np.sin(2 * np.pi * f * (t - NEUTRAL_S) + p)
        return (v + self.offset) * ramp(t)


@dataclass(frozen=True)
class Bumps:
    """A train of sin² bumps: amplitude a_k over [start_k, start_k + dur_k], 0 elsewhere."""

    starts_s: np.ndarray
    durs_s: np.ndarray
    amps: np.ndarray

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        if len(self.starts_s) == 0:
            return np.zeros_like(t)
        flat = t.reshape(-1)
        # Bumps are sorted and short: each t sees only the few that started just before it.
        k = np.searchsorted(self.starts_s, flat, side="right")[:, None] - np.arange(1, 5)
        kk = np.maximum(k, 0)
        u = (flat[:, None] - self.starts_s[kk]) / self.durs_s[kk]
        inside = (k >= 0) & (u >= 0) & (u <= 1)
        v = np.where(inside, self.amps[kk] * np.sin(np.pi * u) ** 2, 0.0).sum(axis=1)
        return v.reshape(t.shape)


@dataclass(frozen=True)
class Syllables:
    """The syllables of a speech take: onset, duration, loudness and vowel of each."""

    starts_s: np.ndarray
    durs_s: np.ndarray
    loudness: np.ndarray
    vowels: tuple[str, ...]
    bilabial: np.ndarray  # bool, syllable starts with a lip closure

    @classmethod
    def generate(cls, rng: np.random.Generator, t0: float, t1: float) -> Syllables:
        starts, durs, loud, vowels, bil = [], [], [], [], []
        t, n_in_phrase, phrase_len = t0, 0, int(rng.integers(5, 12))
        names = list(VOWELS)
        while True:
            d = float(rng.uniform(0.17, 0.33))
            if t + d > t1:
                break
            starts.append(t)
            durs.append(d)
            loud.append(float(rng.uniform(0.55, 1.0)))
            vowels.append(names[int(rng.integers(len(names)))])
            bil.append(bool(rng.random() < 0.3))
            t += d * float(rng.uniform(0.8, 1.0))  # neighbours overlap a little (coarticulation)
            n_in_phrase += 1
            if n_in_phrase == phrase_len:
                t += float(rng.uniform(0.25, 0.6))
                n_in_phrase, phrase_len = 0, int(rng.integers(5, 12))
        return cls(np.array(starts), np.array(durs), np.array(loud), tuple(vowels), np.array(bil))

    def bumps(self, amps: np.ndarray, widen_s: float = 0.0) -> Bumps:
        return Bumps(self.starts_s - widen_s, self.durs_s + 2 * widen_s, np.asarray(amps))

    def vowel_param(self, i: int) -> np.ndarray:
        return np.array([VOWELS[v][i] for v in self.vowels])

    def actions(self, *, jaw_peak: float = 0.3) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
        """Action functions of time that articulate these syllables."""
        if len(self.starts_s) == 0:
            return {}
        jaw = self.bumps(jaw_peak * self.loudness * self.vowel_param(0))
        spread = self.bumps(1.1 * self.vowel_param(1), widen_s=0.03)
        rnd = self.bumps(1.1 * self.vowel_param(2), widen_s=0.03)
        drop = self.bumps(0.3 * self.loudness * self.vowel_param(0))
        # A bilabial closure presses the lower lip up just before the vowel opens.
        press = Bumps(self.starts_s - 0.06, np.full(len(self.starts_s), 0.12), -0.5 * self.bilabial)
        return {
            "jaw": jaw,
            "smile": spread,
            "pucker": rnd,
            "lower_lip": lambda t: drop(t) + press(t),
            "upper_lip": self.bumps(0.25 * self.vowel_param(0) * self.loudness),
        }


@dataclass(frozen=True)
class Motion:
    """Head pose and facial actions of a take as functions of time (seconds from its start).

    Pose angles are degrees with MPEG-4's signs: yaw + toward the subject's left, pitch + nodding
    down, roll + tilting toward the subject's right; translation in mm on head axes.
    """

    yaw: Callable[[np.ndarray], np.ndarray] | None = None
    pitch: Callable[[np.ndarray], np.ndarray] | None = None
    roll: Callable[[np.ndarray], np.ndarray] | None = None
    shift: tuple[Callable[[np.ndarray], np.ndarray] | None, ...] = (None, None, None)
    actions: dict[str, Callable[[np.ndarray], np.ndarray]] = field(default_factory=dict)
    syllables: Syllables | None = None

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, 3) yaw, pitch, roll in degrees and (t, 3) translation in mm."""
        t = np.asarray(t, dtype=np.float64)

        def ev(f: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
            return np.zeros_like(t) if f is None else f(t)

        angles = np.stack([ev(self.yaw), ev(self.pitch), ev(self.roll)], axis=-1)
        shift = np.stack([ev(f) for f in self.shift], axis=-1)
        return angles, shift

    def action_weights(self, t: np.ndarray) -> dict[str, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        return {name: f(t) for name, f in self.actions.items()}


def _pulses(rng: np.random.Generator, t1: float, period: float, amp: float) -> Bumps:
    """Raise-and-release pulses every `period` s (±20 %) after the neutral start."""
    starts, t = [], NEUTRAL_S + RAMP_S
    while t + 0.6 * period < t1:
        starts.append(t)
        t += period * float(rng.uniform(0.8, 1.2))
    n = len(starts)
    return Bumps(np.array(starts), np.full(n, 0.7 * period), amp * rng.uniform(0.7, 1.0, n))


def _speech(rng: np.random.Generator, seconds: float) -> tuple[dict, Syllables]:
    syl = Syllables.generate(rng, NEUTRAL_S + RAMP_S, seconds - 0.2)
    return syl.actions(), syl


def _sway(rng: np.random.Generator, yaw=3.0, pitch=2.0, roll=1.5, mm=(5.0, 3.0, 6.0)) -> dict:
    """Small natural head motion of a seated speaker."""
    return {
        "yaw": Sines.random(rng, yaw, (0.13, 0.31)),
        "pitch": Sines.random(rng, pitch, (0.17, 0.41)),
        "roll": Sines.random(rng, roll, (0.11, 0.23)),
        "shift": tuple(Sines.random(rng, a, (0.09, 0.21)) for a in mm),
    }


def _still(rng, s):
    return Motion()


def _brow_left(rng, s):
    return Motion(actions={"brow_l": _pulses(rng, s, 1.6, 1.0)})


def _lips(rng, s):
    return Motion(
        actions={
            "smile": _pulses(rng, s, 2.2, 1.0),
            "pucker": Sines.random(rng, 0.5, (0.37,)),
            "upper_lip": Sines.random(rng, 0.6, (0.53, 0.9)),
            "lower_lip": Sines.random(rng, 0.8, (0.61, 1.1)),
        }
    )


def _jaw(rng, s):
    slow = Sines((0.5,), (0.25,), (-np.pi / 2,), offset=0.5)  # 0 → 1 → 0 every 4 s: the full 40 mm
    return Motion(actions={"jaw": lambda t: slow(t) + 0.15 * ramp(t) * np.sin(7.0 * t) ** 2})


def _speaking(rng, s, **pose) -> Motion:
    actions, syl = _speech(rng, s)
    sway = _sway(rng)
    sway.update(pose)
    return Motion(actions=actions, syllables=syl, **sway)


def _turn(deg: float):
    def build(rng, s):
        return _speaking(rng, s, yaw=Sines((deg,), (0.2,), (0.0,)))

    return build


def _nod(rng, s):
    return _speaking(rng, s, pitch=Sines((45.0,), (0.25,), (0.0,)))


def _tilt(rng, s):
    return _speaking(rng, s, roll=Sines((45.0,), (0.22,), (0.0,)))


def _mixed(rng, s):
    actions, syl = _speech(rng, s)
    actions["brow_l"] = actions["brow_r"] = _pulses(rng, s, 2.5, 0.8)
    actions["cheek"] = _pulses(rng, s, 3.1, 0.8)
    return Motion(
        yaw=Sines((27.0, 8.0), (0.14, 0.37), (0.0, 1.0)),
        pitch=Sines((15.0, 5.0), (0.19, 0.43), (0.5, 2.0)),
        roll=Sines((12.0, 3.0), (0.17, 0.29), (1.0, 0.3)),
        shift=(
            Sines((30.0,), (0.11,), (0.0,)),
            Sines((20.0,), (0.13,), (1.0,)),
            Sines((60.0,), (0.09,), (0.0,)),
        ),
        actions=actions,
        syllables=syl,
    )


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    build: Callable[[np.random.Generator, float], Motion]


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("still", "neutral face, head still: noise floor and static accuracy", _still),
        Scenario(
            "brow-left",
            "only the subject's left brow rises and falls (FAPs 31, 33, 35)",
            _brow_left,
        ),
        Scenario("lips", "only the lips move: smile, pucker, upper and lower lip", _lips),
        Scenario("jaw", "only the jaw opens and closes, up to 40 mm", _jaw),
        Scenario("speech", "speech-driven jaw and lips, small natural head motion", _speaking),
        Scenario("turn15", "speech while turning the head ±15°", _turn(15.0)),
        Scenario("turn30", "speech while turning the head ±30°", _turn(30.0)),
        Scenario("turn45", "speech while turning the head ±45°", _turn(45.0)),
        Scenario("nod", "speech while nodding ±45°", _nod),
        Scenario("tilt", "speech while tilting the head ±45°", _tilt),
        Scenario(
            "mixed",
            "turn, nod, tilt and translation combined (up to 45°), speech, brows and cheeks",
            _mixed,
        ),
    )
}


def motion_for(name: str, seed: int, seconds: float) -> Motion:
    """The Motion of scenario `name` for `seed`; ParameterError naming the known ones."""
    if name not in SCENARIOS:
        raise ParameterError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    return SCENARIOS[name].build(np.random.default_rng([seed, 7]), seconds)
