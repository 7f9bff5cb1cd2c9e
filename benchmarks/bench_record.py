"""The recorder over long takes: drops, CPU, file size, audio drift; its writer path; A/V sync.

Takes of 640×480 at 30 fps with 48 kHz stereo audio, in real time, from the synthetic face
(and its speech) and from a video file + WAV file (raw AVI of the same face, made first), at
pixel floors 0, 32 and 64 with zstd chunks at the recorder's level (1), and at floor 0 with
zstd at mcap's own level (3, what the recorder used before) and with lz4 (the cheaper lossless
choice). Each take runs in its own process, so its CPU and memory are its own.

Writer path: where the recorder's CPU goes at floor 0. The same 640×480 frames of the
synthetic face (sensor noise and all) and its 48 kHz stereo speech, written by the writer
thread's own calls (pixel floor, SessionWriter with fsync at each flush) at full speed, each
compression in turn, CPU time per frame (median of runs, ``time.thread_time``); then its
stages one by one on the same frames: the floor, the RawImage message (copy + protobuf), the
chunk CRC and each compressor on its own. Baseline: zstd at mcap's level 3.

Baselines measured in the same run: the raw size of the frames recorded (width × height bytes
each: 553 MB/min at 640×480, 30 fps), one core (CPU shares), the take's own length.

Recorder CPU is the CPU time of the recorder's threads (capture, writer, main: queueing, floor,
protobuf, compression, writing, pacing, stats) minus the time the sources spent emulating
hardware inside their read calls (rendering the synthetic face, decoding the video file,
making the synthetic speech, reading the WAV): per-thread ``time.thread_time`` (user and
system), so it is what a real camera and sound card would leave. "Process CPU" is everything,
emulation included (``getrusage``). The machine's load is given with each take: thread CPU time
moves with what else runs, and a starved emulation misses frames.

A/V sync: short synthetic takes at several audio formats; the flash frame (the brightest)
against the click (the first sample above a third of full scale) read back from the file.

    python benchmarks/bench_record.py [--minutes 3] [--takes 0:zstd:3,0:zstd,32:zstd]
        [--sync-takes 5] [--writer-runs 5] [--writer-only]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import lz4.frame
import numpy as np
import soundfile
import zstandard
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.writer import Writer

from facecap.record import RecordParams, SourceParams, record
from facecap.record.recorder import FLUSH_INTERVAL_NS
from facecap.record.storage import MCAP_ZSTD_LEVEL, ZSTD_LEVEL, apply_floor, mcap_writer
from facecap.session import Compression, McapWriter, SessionMeta, SessionWriter, open_session
from facecap.synth import SynthParams, SynthTake
from facecap.synth.audio import AudioTrack

WIDTH, HEIGHT, FPS, RATE, CHANNELS = 640, 480, 30.0, 48000, 2
BLOCK = RATE // 50  # the emulated sound cards' 20 ms blocks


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


FLASH_FRAME = 15  # the synthetic take's flash, at 0.5 s


def sync_error_us(path: Path) -> tuple[int, float]:
    """(flash frame number, click time minus flash frame time in µs) of a synthetic take."""
    with open_session(path) as session:
        frames = [(f.sequence, f.time_ns, float(f.image.mean())) for f in session.frames()]
        blocks = list(session.audio_blocks())
    index, flash_ns, _ = max(frames, key=lambda f: f[2])
    rate = blocks[0].sample_rate_hz
    for block in blocks:
        loud = np.flatnonzero(np.abs(block.samples[:, 0].astype(np.int32)) > 32767 // 3)
        if len(loud):
            return index, (block.time_ns + loud[0] * 1e9 / rate - flash_ns) / 1e3
    raise RuntimeError(f"no click in {path}")


def _chunks_name(compression: str, level: int) -> str:
    return f"zstd {level}" if compression == "zstd" else compression


def one_take(
    source: str, floor: int, compression: str, level: int, seconds: float, folder: Path
) -> dict:
    """Record one take in this process; return its figures."""
    if source == "synthetic":
        sources = SourceParams(video="synthetic:speech", audio="synthetic", audio_channels=CHANNELS)
    else:
        sources = SourceParams(
            video=f"file:{folder / 'face.avi'}", audio=f"file:{folder / 'face.wav'}"
        )
    out = folder / f"take-{source}-{floor}-{compression}{level}.mcap"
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
            zstd_level=level,
        )
    )
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_SELF)
    with open_session(out) as session:
        summary = session.summary()
    figures = {
        "source": source,
        "floor": floor,
        "compression": _chunks_name(compression, level),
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
        "load": os.getloadavg()[1],  # the machine's, over the last 5 minutes (2 cores)
    }
    if source == "synthetic":
        flash, error_us = sync_error_us(out)
        if flash == FLASH_FRAME:  # else the flash frame was lost: nothing to measure
            figures["av_error_us"] = error_us
    out.unlink()
    return figures


class WriterInput:
    """What the writer thread is handed for ``n`` frames: the frames (floor 0, sensor noise)
    and the audio blocks due before each, at 30 fps and 48 kHz stereo."""

    def __init__(self, n: int) -> None:
        take = SynthTake("speech", SynthParams(seconds=max(2.0, n / FPS + 1), pixel_floor=0))
        self.frames = [take.render(float(t), k) for k, t in enumerate(take.frame_times_s[:n])]
        track = AudioTrack(RATE, CHANNELS, 0.0, take.motion.syllables, None, seed=0)
        self.blocks: list[list[tuple[int, np.ndarray]]] = []
        first = 0
        for k in range(n):
            due = []
            while first * FPS < k * RATE:  # blocks starting before frame k
                due.append((round(first * 1e9 / RATE), track.samples(first, BLOCK)))
                first += BLOCK
            self.blocks.append(due)


def write_frames(
    data: WriterInput,
    path: Path,
    floor: int,
    compression: Compression,
    make_writer: Callable[..., McapWriter],
) -> tuple[float, int]:
    """Write the frames and blocks as the writer thread does; (CPU s, file bytes)."""
    meta = SessionMeta(
        width=WIDTH,
        height=HEIGHT,
        fps=FPS,
        pixel_floor=floor,
        audio_sample_rate_hz=RATE,
        audio_channels=CHANNELS,
    )
    started = time.thread_time()
    with SessionWriter(
        path,
        meta,
        compression=compression,
        flush_interval_ns=FLUSH_INTERVAL_NS,
        fsync=True,
        overwrite=True,
        mcap_writer=make_writer,
    ) as writer:
        for k, image in enumerate(data.frames):
            for time_ns, block in data.blocks[k]:
                writer.write_audio(block, time_ns)
            writer.write_frame(apply_floor(image, floor), round(k * 1e9 / FPS), k)
    return time.thread_time() - started, path.stat().st_size


def _medians(jobs: list[Callable[[], float]], runs: int) -> list[float]:
    """Median of each job's result over ``runs`` rounds, the jobs taking turns in each round
    (so that a busy spell on a shared machine falls on all of them alike)."""
    results: list[list[float]] = [[] for _ in jobs]
    for _ in range(runs):
        for job, result in zip(jobs, results, strict=True):
            result.append(job())
    return [statistics.median(r) for r in results]


def _cpu_ms(fn: Callable[[], object], per: float) -> Callable[[], float]:
    """A job: the CPU ms of ``fn()``, divided by ``per``."""

    def job() -> float:
        started = time.thread_time()
        fn()
        return (time.thread_time() - started) * 1e3 / per

    return job


def writer_path(folder: Path, runs: int, n: int = 150) -> tuple[list[dict], list[dict]]:
    """CPU per frame of the whole writer path per compression, and of its stages."""
    data = WriterInput(n)
    path = folder / "writer.mcap"
    configs: list[tuple[str, Compression, Callable[..., McapWriter], str]] = [
        (f"zstd {MCAP_ZSTD_LEVEL}", Compression.ZSTD, Writer, "mcap's Writer: the recorder before"),
        (
            f"zstd {MCAP_ZSTD_LEVEL}",
            Compression.ZSTD,
            mcap_writer(MCAP_ZSTD_LEVEL),
            "one zstd context per file, not per chunk",
        ),
        (f"zstd {ZSTD_LEVEL}", Compression.ZSTD, mcap_writer(ZSTD_LEVEL), "the recorder now"),
        ("lz4", Compression.LZ4, Writer, ""),
        ("none", Compression.NONE, Writer, ""),
    ]
    sizes: dict[int, int] = {}

    def whole_job(i: int) -> Callable[[], float]:
        def job() -> float:
            seconds, sizes[i] = write_frames(data, path, 0, configs[i][1], configs[i][2])
            return seconds * 1e3 / n

        return job

    ms = _medians([whole_job(i) for i in range(len(configs))], runs)
    path.unlink()
    whole = [
        {"chunks": c[0], "note": c[3], "ms": m, "raw_over_file": n * WIDTH * HEIGHT / sizes[i]}
        for i, (c, m) in enumerate(zip(configs, ms, strict=True))
    ]

    def message(image: np.ndarray) -> bytes:
        m = RawImage(width=WIDTH, height=HEIGHT, encoding="mono8", step=WIDTH, data=image.tobytes())
        return m.SerializeToString()

    messages = [message(image) for image in data.frames]
    # 1 MiB chunks of consecutive frames, as mcap compresses them (audio left out).
    stream, mib = b"".join(messages), 1 << 20
    chunks = [stream[i : i + mib] for i in range(0, len(stream) - mib + 1, mib)]
    per_chunk = len(chunks) * mib / len(messages[0])  # frames in them
    fast = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
    stages = [
        ("floor 0 (nothing to do)", _cpu_ms(lambda: [apply_floor(i, 0) for i in data.frames], n)),
        ("floor 32", _cpu_ms(lambda: [apply_floor(i, 32) for i in data.frames], n)),
        (
            "RawImage message (bytes copy + protobuf)",
            _cpu_ms(lambda: [message(i) for i in data.frames], n),
        ),
        ("chunk CRC (crc32)", _cpu_ms(lambda: [zlib.crc32(c) for c in chunks], per_chunk)),
        (
            f"zstd {MCAP_ZSTD_LEVEL}, a context per chunk (mcap's zstandard.compress)",
            _cpu_ms(lambda: [zstandard.compress(c) for c in chunks], per_chunk),
        ),
        (
            f"zstd {ZSTD_LEVEL}, one context",
            _cpu_ms(lambda: [fast.compress(c) for c in chunks], per_chunk),
        ),
        ("lz4", _cpu_ms(lambda: [lz4.frame.compress(c) for c in chunks], per_chunk)),
    ]
    ms = _medians([job for _, job in stages], runs)
    parts = [{"stage": name, "ms": m} for (name, _), m in zip(stages, ms, strict=True)]
    return whole, parts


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
    if index != FLASH_FRAME:
        raise RuntimeError(f"the flash was frame {index}, not {FLASH_FRAME}")
    out.unlink()
    return error_us


def _ratio(x: float) -> str:
    return f"{x:.1f}×" if x < 10 else f"{x:.0f}×"


def _child(args: argparse.Namespace) -> None:
    source, floor, compression, level = args.one.split(",")
    figures = one_take(
        source, int(floor), compression, int(level), args.minutes * 60, Path(args.folder)
    )
    print(json.dumps(figures))


def _parse_take(take: str) -> tuple[int, str, int]:
    """``floor:compression[:zstd level]`` (the recorder's level by default)."""
    floor, compression, *level = take.split(":")
    return int(floor), compression, int(level[0]) if level else ZSTD_LEVEL


def _print_writer_path(whole: list[dict], parts: list[dict], runs: int) -> None:
    print(
        f"Writer path at floor 0, {WIDTH}x{HEIGHT} frames with {RATE} Hz x{CHANNELS} audio, "
        f"full speed, CPU per frame (median of {runs} runs of 150 frames):"
    )
    print()
    print("| chunks | CPU ms per frame | of one core at 30 fps | vs zstd 3 | raw / file | |")
    print("|---|---|---|---|---|---|")
    base = whole[0]["ms"]
    for w in whole:
        print(
            f"| {w['chunks']} | {w['ms']:.2f} | {w['ms'] * FPS / 10:.1f} % "
            f"| {w['ms'] / base:.2f}× | {w['raw_over_file']:.2f}× | {w['note']} |"
        )
    print()
    print("| stage, on its own | CPU ms per frame | of one core at 30 fps |")
    print("|---|---|---|")
    for part in parts:
        print(f"| {part['stage']} | {part['ms']:.3f} | {part['ms'] * FPS / 10:.2f} % |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument(
        "--takes",
        default=f"0:zstd:{MCAP_ZSTD_LEVEL},0:zstd,0:lz4,32:zstd,64:zstd",
        help="floor:compression[:zstd level] of each take, comma-separated",
    )
    ap.add_argument("--sources", default="synthetic,file")
    ap.add_argument("--sync-takes", type=int, default=5)
    ap.add_argument("--writer-runs", type=int, default=5)
    ap.add_argument("--writer-only", action="store_true", help="only the writer path")
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        _child(args)
        return
    rows = []
    sync: dict[tuple[int, int], list[float]] = {}
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
        folder = Path(tmp)
        sources = [] if args.writer_only else args.sources.split(",")
        if "file" in sources:
            started = time.perf_counter()
            make_file_source(folder, args.minutes * 60 + 2)
            print(f"  file source made in {time.perf_counter() - started:.0f} s", flush=True)
        for source in sources:
            for take in args.takes.split(","):
                floor, compression, level = _parse_take(take)
                out = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        "--one",
                        f"{source},{floor},{compression},{level}",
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
                print(f"  {source} floor {floor} {rows[-1]['compression']} done", flush=True)
        if not args.writer_only:
            for rate, channels in ((8000, 1), (16000, 1), (44100, 2), (48000, 2)):
                sync[(rate, channels)] = [
                    sync_take(rate, channels, folder) for _ in range(args.sync_takes)
                ]
        # Last: its frames would count in the peak memory of takes started after it (a child
        # process inherits its parent's peak).
        whole, parts = writer_path(folder, args.writer_runs)
    print()
    _print_writer_path(whole, parts, args.writer_runs)
    if args.writer_only:
        return
    minutes = args.minutes
    print()
    print(f"{minutes:g}-minute takes, {WIDTH}x{HEIGHT} at {FPS:g} fps, {RATE} Hz x{CHANNELS}")
    print()
    print(
        "| source | floor | chunks | frames | dropped + missed | recorder CPU (of one core) "
        "| process CPU | "
        "MB | MB/min | raw / file | audio drift ppm | A/V error µs | peak RSS MB | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        take_s = r["seconds"]
        drift = f"{r['drift_ppm']:+.2f}" if r["drift_ppm"] is not None else "-"
        av = f"{r['av_error_us']:+.0f}" if "av_error_us" in r else "-"
        print(
            f"| {r['source']} | {r['floor']} | {r['compression']} | {r['frames']} "
            f"| {r['dropped']} + {r['missed']} "
            f"| {100 * r['recorder_cpu_s'] / take_s:.1f} % "
            f"| {100 * r['process_cpu_s'] / take_s:.0f} % "
            f"| {r['bytes'] / 1e6:.1f} | {r['bytes'] / 1e6 / (take_s / 60):.1f} "
            f"| {_ratio(r['raw_bytes'] / r['bytes'])} | {drift} | {av} | {r['peak_rss_mb']:.0f} "
            f"| {r['load']:.1f} |"
        )
    raw_mb_min = WIDTH * HEIGHT * FPS * 60 / 1e6
    print()
    print(
        f"Raw frames: {raw_mb_min:.0f} MB/min. Expected frames: {round(minutes * 60 * FPS)}. "
        "Dropped: the writer behind (queue full); missed: frames the source could not deliver "
        "in time (the emulation starved of CPU). "
        "Recorder CPU: its threads minus source emulation (see the docstring). Load: the "
        "machine's 5-minute load average at the end of the take (2 cores; others share it)."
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
