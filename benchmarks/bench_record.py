"""The recorder over long takes: drops, CPU, file size, audio drift; and A/V sync.

Takes of 640×480 at 30 fps with 48 kHz stereo audio, in real time, from the synthetic face
(and its speech) and from a video file + WAV file (raw AVI of the same face, made first), at
pixel floors 0, 32 and 64 with zstd chunks, and at floor 0 with lz4 (the cheaper lossless
choice). Each take runs in its own process, so its CPU and memory are its own.

Baselines measured in the same run: the raw size of the frames recorded (width × height bytes
each: 553 MB/min at 640×480, 30 fps), one core (CPU shares), the take's own length.

Recorder CPU is the CPU time of the recorder's threads (capture, writer, main: queueing, floor,
protobuf, compression, writing, pacing, stats) minus the time the sources spent emulating
hardware inside their read calls (rendering the synthetic face, decoding the video file,
making the synthetic speech): per-thread ``time.thread_time``, so it is what a real camera and
sound card would leave. "Process CPU" is everything, emulation included (``getrusage``).

A/V sync: short synthetic takes at several audio formats; the flash frame (the brightest)
against the click (the first sample above a third of full scale) read back from the file.

    python benchmarks/bench_record.py [--minutes 3] [--takes 0:zstd,32:zstd] [--sync-takes 5]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import soundfile

from facecap.record import RecordParams, SourceParams, record
from facecap.session import Compression, open_session
from facecap.synth import SynthParams, SynthTake
from facecap.synth.audio import AudioTrack

WIDTH, HEIGHT, FPS, RATE, CHANNELS = 640, 480, 30.0, 48000, 2


def make_file_source(folder: Path, seconds: float) -> tuple[Path, Path]:
    """A raw AVI of the synthetic face (no floor: sensor noise and all) and its speech WAV."""
    video, audio = folder / "face.avi", folder / "face.wav"
    take = SynthTake("speech", SynthParams(seconds=seconds, pixel_floor=0, audio_channels=2))
    writer = cv2.VideoWriter(str(video), 0, FPS, (WIDTH, HEIGHT), isColor=False)
    for k, t in enumerate(take.frame_times_s):
        writer.write(take.render(float(t), k))
    writer.release()
    track = AudioTrack(RATE, CHANNELS, 0.0, take.motion.syllables, None, seed=0)
    with soundfile.SoundFile(audio, "w", RATE, CHANNELS, "PCM_16") as f:
        for first in range(0, round(seconds * RATE), RATE):
            f.write(track.samples(first, min(RATE, round(seconds * RATE) - first)))
    return video, audio


def sync_error_us(path: Path) -> tuple[int, float]:
    """(flash frame index, click time minus flash frame time in µs) of a synthetic take."""
    with open_session(path) as session:
        frames = [(f.index, f.time_ns, float(f.image.mean())) for f in session.frames()]
        blocks = list(session.audio_blocks())
    index, flash_ns, _ = max(frames, key=lambda f: f[2])
    rate = blocks[0].sample_rate_hz
    for block in blocks:
        loud = np.flatnonzero(np.abs(block.samples[:, 0].astype(np.int32)) > 32767 // 3)
        if len(loud):
            return index, (block.time_ns + loud[0] * 1e9 / rate - flash_ns) / 1e3
    raise RuntimeError(f"no click in {path}")


def one_take(source: str, floor: int, compression: str, seconds: float, folder: Path) -> dict:
    """Record one take in this process; return its figures."""
    if source == "synthetic":
        sources = SourceParams(video="synthetic:speech", audio="synthetic", audio_channels=CHANNELS)
    else:
        sources = SourceParams(
            video=f"file:{folder / 'face.avi'}", audio=f"file:{folder / 'face.wav'}"
        )
    out = folder / f"take-{source}-{floor}-{compression}.mcap"
    before = resource.getrusage(resource.RUSAGE_SELF)
    wall = time.perf_counter()
    r = record(
        RecordParams(
            out,
            sources=sources,
            duration_s=seconds,
            pixel_floor=floor,
            compression=Compression(compression),
            overwrite=True,
        )
    )
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_SELF)
    with open_session(out) as session:
        summary = session.summary()
    figures = {
        "source": source,
        "floor": floor,
        "compression": compression,
        "seconds": seconds,
        "wall_s": wall,
        "frames": summary.frames,
        "gaps": summary.dropped_frames,
        "dropped": r.dropped,
        "missed": r.missed,
        "audio_s": summary.audio_duration_s,
        "audio_overruns": r.audio_overruns,
        "bytes": out.stat().st_size,
        "raw_bytes": summary.frames * WIDTH * HEIGHT,
        "recorder_cpu_s": r.recorder_cpu_s,
        "emulation_cpu_s": r.emulation_cpu_s,
        "threads_cpu_s": r.cpu_s,
        "process_cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
        "drift_ppm": r.drift_ppm,
        "peak_rss_mb": after.ru_maxrss / 1024,
    }
    if source == "synthetic":
        figures["flash_frame"], figures["av_error_us"] = sync_error_us(out)
    out.unlink()
    return figures


def sync_take(rate: int, channels: int, folder: Path) -> float:
    out = folder / f"sync-{rate}-{channels}.mcap"
    sources = SourceParams(
        video="synthetic:speech",
        audio="synthetic",
        width=320,
        height=240,
        audio_rate_hz=rate,
        audio_channels=channels,
    )
    record(RecordParams(out, sources=sources, duration_s=1.5, overwrite=True))
    index, error_us = sync_error_us(out)
    if index != 15:
        raise RuntimeError(f"the flash was frame {index}, not 15")
    out.unlink()
    return error_us


def _ratio(x: float) -> str:
    return f"{x:.1f}×" if x < 10 else f"{x:.0f}×"


def _child(args: argparse.Namespace) -> None:
    source, floor, compression = args.one.split(",")
    figures = one_take(source, int(floor), compression, args.minutes * 60, Path(args.folder))
    print(json.dumps(figures))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument(
        "--takes",
        default="0:zstd,0:lz4,32:zstd,64:zstd",
        help="floor:compression of each take, comma-separated",
    )
    ap.add_argument("--sources", default="synthetic,file")
    ap.add_argument("--sync-takes", type=int, default=5)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        _child(args)
        return
    rows = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
        folder = Path(tmp)
        sources = args.sources.split(",")
        if "file" in sources:
            started = time.perf_counter()
            make_file_source(folder, args.minutes * 60 + 2)
            print(f"  file source made in {time.perf_counter() - started:.0f} s", flush=True)
        for source in sources:
            for take in args.takes.split(","):
                floor, compression = take.split(":")
                out = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        "--one",
                        f"{source},{floor},{compression}",
                        "--folder",
                        tmp,
                        "--minutes",
                        str(args.minutes),
                    ],
                    check=True,
                    capture_output=True,
                    text=True,
                ).stdout
                rows.append(json.loads(out.strip().splitlines()[-1]))
                print(f"  {source} floor {floor} {compression} done", flush=True)
        sync = {}
        for rate, channels in ((8000, 1), (16000, 1), (44100, 2), (48000, 2)):
            sync[(rate, channels)] = [
                sync_take(rate, channels, folder) for _ in range(args.sync_takes)
            ]
    minutes = args.minutes
    print()
    print(f"{minutes:g}-minute takes, {WIDTH}x{HEIGHT} at {FPS:g} fps, {RATE} Hz x{CHANNELS}")
    print()
    print(
        "| source | floor | chunks | frames | dropped | recorder CPU (of one core) "
        "| process CPU | "
        "MB | MB/min | raw / file | audio drift ppm | A/V error µs | peak RSS MB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        take_s = r["seconds"]
        drift = f"{r['drift_ppm']:+.2f}" if r["drift_ppm"] is not None else "-"
        av = f"{r['av_error_us']:+.0f}" if "av_error_us" in r else "-"
        print(
            f"| {r['source']} | {r['floor']} | {r['compression']} | {r['frames']} "
            f"| {r['dropped'] + r['missed']} "
            f"| {100 * r['recorder_cpu_s'] / take_s:.1f} % "
            f"| {100 * r['process_cpu_s'] / take_s:.0f} % "
            f"| {r['bytes'] / 1e6:.1f} | {r['bytes'] / 1e6 / (take_s / 60):.1f} "
            f"| {_ratio(r['raw_bytes'] / r['bytes'])} | {drift} | {av} | {r['peak_rss_mb']:.0f} |"
        )
    raw_mb_min = WIDTH * HEIGHT * FPS * 60 / 1e6
    print()
    print(
        f"Raw frames: {raw_mb_min:.0f} MB/min. Expected frames: {round(minutes * 60 * FPS)}. "
        "Recorder CPU: its threads minus source emulation (see the docstring)."
    )
    print()
    print(f"A/V sync, 1.5 s synthetic takes at 320x240, {args.sync_takes} per format:")
    print()
    print("| audio | mean error µs | worst error µs | one sample µs |")
    print("|---|---|---|---|")
    for (rate, channels), errors in sync.items():
        e = np.array(errors)
        print(
            f"| {rate} Hz x{channels} | {e.mean():+.0f} | {np.abs(e).max():.0f} "
            f"| {1e6 / rate:.0f} |"
        )


if __name__ == "__main__":
    main()
