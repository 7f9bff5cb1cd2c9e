"""Jaw opening against the speech it made: a processed take loaded with `facecap.load`.

    python examples/jaw_vs_audio.py [TAKE] [-o PNG]

TAKE is what ``facecap process`` wrote (the output folder, a stem ``out/X`` or any of its
files); without one, a synthetic speech take is made and processed in ``./jaw_vs_audio/``.
Plots FAP 3 (open_jaw, unrounded) and how far the chin markers dropped in the head's frame (mm)
over the audio's envelope, with matplotlib if it is installed, else with facecap's own charts,
and prints how well the jaw follows the loudness.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np

import facecap.load
from facecap.load import Take


def synthetic_take(folder: Path) -> Path:
    """`facecap synth speech` and `facecap process` through the library: the outputs' folder."""
    from facecap.process.pipeline import process_session
    from facecap.synth import SynthParams, synthesize

    folder.mkdir(parents=True, exist_ok=True)
    made = synthesize(
        "speech", folder / "speech.mcap", SynthParams(seconds=8.0, seed=1), overwrite=True
    )
    print(f"processing the synthetic take {made.session_path} …")
    process_session(made.session_path, folder / "out")
    return folder / "out"


def envelope(take: Take, window_s: float = 0.02, hop_s: float = 0.005) -> tuple[np.ndarray, ...]:
    """The audio's RMS in `window_s` windows every `hop_s`: times (s from the first video
    frame, as the take's) and levels (full scale 1)."""
    audio = take.audio
    if audio is None:
        raise SystemExit(f"take {take.folder / take.stem} has no audio ({take.stem}.wav)")
    mono = audio.samples.mean(axis=1, dtype=np.float64)
    rate = audio.sample_rate_hz
    win, hop = max(int(window_s * rate), 1), max(int(hop_s * rate), 1)
    energy = np.concatenate([[0.0], np.cumsum(mono**2)])
    starts = np.arange(0, max(len(mono) - win, 0) + 1, hop)
    rms = np.sqrt((energy[starts + win] - energy[starts]) / win)
    return (starts + win / 2) / rate, rms


def chin_drop_mm(take: Take) -> np.ndarray:
    """(F,) how far below its neutral place the chin is (mean of the markers named chin*),
    head frame, mm; NaN where no marker of it was tracked."""
    chin = [i for i, name in enumerate(take.names) if name.startswith("chin")]
    neutral = np.flatnonzero(take.frame == take.report.get("neutral_frame", take.frame[0]))
    y = take.head_mm[:, chin, 1]
    drop = y[int(neutral[0]) if len(neutral) else 0] - y
    seen = np.isfinite(drop)  # a mean of the markers tracked in each frame
    count = seen.sum(axis=1)
    total = np.where(seen, drop, 0.0).sum(axis=1)
    return np.divide(total, count, out=np.full(len(y), np.nan), where=count > 0)


def plot_matplotlib(take: Take, t_audio: np.ndarray, rms: np.ndarray, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(11, 5.5), constrained_layout=True)
    for ax, values, label, colour in (
        (axes[0], take.fap(3), "FAP 3 open_jaw (MNS units)", "#0072B2"),
        (axes[1], chin_drop_mm(take), "chin drop, head frame (mm)", "#D55E00"),
    ):
        level = ax.twinx()
        level.fill_between(t_audio, 0, rms, color="0.85", lw=0)
        level.set_ylabel("audio RMS (full scale 1)", color="0.45")
        level.set_ylim(0, max(float(np.percentile(rms, 99.5)), 1e-9) * 1.1)
        ax.set_zorder(level.get_zorder() + 1)
        ax.patch.set_visible(False)
        ax.plot(take.time_s, values, color=colour, lw=1.2)
        ax.set_ylabel(label, color=colour)
    axes[1].set_xlabel("time since the first video frame (s)")
    rounded = " (.fap integers)" if take.faps_rounded else ""
    axes[0].set_title(f"{take.stem}: jaw opening{rounded} against the audio envelope")
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_facecap(take: Take, t_audio: np.ndarray, rms: np.ndarray, out: Path) -> None:
    from facecap.plot import Band, Series, line_chart, save_png, stack

    band = Band(t_audio, -rms, rms, "audio envelope")
    charts = [
        line_chart(
            [Series(take.time_s, values, label)],
            title=title,
            xlabel="time since the first video frame (s)",
            ylabel=ylabel,
            band=band,
        )
        for values, label, title, ylabel in (
            (take.fap(3), "FAP 3", f"{take.stem}: jaw opening", "open_jaw (MNS units)"),
            (chin_drop_mm(take), "chin drop", f"{take.stem}: chin, head frame", "drop (mm)"),
        )
    ]
    save_png(out, stack(charts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("take", nargs="?", help="output folder, stem or file of a processed take")
    parser.add_argument("-o", "--output", type=Path, default=Path("jaw_vs_audio.png"))
    args = parser.parse_args()
    take = facecap.load.load(args.take or synthetic_take(Path("jaw_vs_audio")))
    t_audio, rms = envelope(take)
    jaw = take.fap(3)
    ok = np.isfinite(jaw)
    loudness = np.interp(take.time_s[ok], t_audio, rms)
    r = np.corrcoef(jaw[ok], loudness)[0, 1] if ok.sum() > 2 and jaw[ok].std() > 0 else np.nan
    print(
        f"{take.stem}: {len(take)} frames, {take.time_s[-1]:.1f} s; jaw opening (FAP 3) against "
        f"the audio envelope at each frame: r = {r:.2f}"
    )
    if importlib.util.find_spec("matplotlib") is not None:
        plot_matplotlib(take, t_audio, rms, args.output)
    else:
        plot_facecap(take, t_audio, rms, args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
