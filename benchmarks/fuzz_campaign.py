"""Fuzz campaign: damaged session files through `inspect`, `repair` and `process`.

A 2 s synthetic take (640 x 480, zstd chunks, and copies of it in lz4 and uncompressed
chunks) is damaged N times, seeded: byte flips (1-8 bytes), truncations, zero tails (a cut, then
20-50 MiB of zeros), bombs (a random chunk's size, CRC, name length or records length set to a
random value up to 2**64) and the crafted files of ``facecap.synth.damage.CRAFTED``. Each
command runs in its own process, with a 30 s timeout, its peak RSS measured (``wait4``).

Counted per command, against the targets of issue 16 (all 0):

- **traceback**: ``Traceback`` or ``internal error`` in the output, or an exit code other
  than 0, 1 or 2;
- **> 30 s** and **> 1 GB** peak RSS;
- **silent**: exit 0, a result different from the undamaged take's, and no line naming the
  damage (``warning:``, ``lost``, ``damaged`` or ``truncated``). The result is, for `inspect`
  its ``--json`` summary (path left out); for `repair` every message of the file it wrote
  (topic, log time, bytes), read back with mcap's own reader; for `process` the bytes of the
  ``.fap``, ``.tracks.csv`` and ``.wav`` it wrote. A crafted file is compared with the small
  session it was made from (``facecap.synth.damage.small_session``); one made from nothing
  (the huge frames, the times near 2**64) has no twin, and any exit 0 without the damage named
  counts. The mixed-audio-rates file is not damaged: it only must not fail;
- **input changed**: the damaged file's SHA-256 after the command differs from before.

    python benchmarks/fuzz_campaign.py [--files 1000] [--process-files 300] [--seed 16]
        [--workers 2] [--json results.json]

Prints one table (runs, exit 0 / named / 1, and the counts above, max seconds, max RSS) per
command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facecap.session import Compression, SessionWriter, open_session
from facecap.synth import SynthParams, synthesize
from facecap.synth.damage import CRAFTED, chunk_offsets, craft, mutate, small_session

KINDS = ("flip", "truncate", "zero_tail", "bomb", "crafted")
SHARES = (0.55, 0.15, 0.1, 0.1, 0.1)
NAMED = re.compile(r"warning:|lost|damaged|truncated")
TIMEOUT_S = 30.0
GB = 1 << 30


@dataclass
class Run:
    command: str
    kind: str
    code: int
    seconds: float
    rss_bytes: int
    output: str
    traceback: bool = False
    silent: bool = False
    changed: bool = False


@dataclass
class Tally:
    runs: list[Run] = field(default_factory=list)


def run_command(
    args: list[str], log: Path, timeout_s: float = TIMEOUT_S
) -> tuple[int, float, int, str]:
    """Run ``facecap ARGS`` with a timeout; (exit code, seconds, peak RSS, output)."""
    env = dict(os.environ)
    with open(log, "w+b") as out:
        start = time.perf_counter()
        p = subprocess.Popen(
            [sys.executable, "-m", "facecap.cli", *args], stdout=out, stderr=out, env=env
        )
        while True:
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - start > timeout_s:
                p.kill()
                pid, status, usage = os.wait4(p.pid, 0)
                break
            time.sleep(0.02)
        p.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait
        seconds = time.perf_counter() - start
        out.seek(0)
        text = out.read().decode(errors="replace")
    return p.returncode, seconds, usage.ru_maxrss * 1024, text


def messages_digest(path: Path) -> str | None:
    """Every message of ``path`` as mcap's own reader reads it (independent of facecap)."""
    from mcap.reader import make_reader

    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                h.update(channel.topic.encode())
                h.update(struct.pack("<Q", message.log_time))
                h.update(message.data)
    except Exception as error:
        return f"unreadable: {type(error).__name__}"
    return h.hexdigest()


def named(text: str) -> bool:
    """Whether an output names damage: outside a JSON summary (whose keys include
    ``truncated``), a matching line; inside one, a non-empty ``damage`` or ``truncated``."""
    start, end = text.find("{"), text.rfind("}")
    if start < 0 or end < start:
        return bool(NAMED.search(text))
    try:
        summary = json.loads(text[start : end + 1])
    except ValueError:
        return bool(NAMED.search(text))
    rest = text[:start] + text[end + 1 :]
    return bool(NAMED.search(rest) or summary.get("damage") or summary.get("truncated"))


def inspect_result(text: str) -> str | None:
    start, end = text.find("{"), text.rfind("}")
    try:
        summary = json.loads(text[start : end + 1])
    except ValueError:
        return None
    summary.pop("path", None)
    return json.dumps(summary, sort_keys=True)


def process_result(folder: Path, stem: str) -> str:
    h = hashlib.sha256()
    for suffix in (".fap", ".tracks.csv", ".wav"):
        p = folder / f"{stem}{suffix}"
        h.update(p.read_bytes() if p.exists() else b"missing")
    return h.hexdigest()


def check(
    path: Path, kind: str, commands: list[str], clean: dict[str, str | None], work: Path
) -> list[Run]:
    """Run each command on the damaged ``path``; classify each run."""
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    runs = []
    for command in commands:
        out = work / f"{path.stem}.{command}"
        repaired = work / f"{path.stem}.repaired.mcap"
        if command == "inspect":
            args = ["inspect", "--json", str(path)]
        elif command == "repair":
            args = ["repair", str(path), "-o", str(repaired)]
        else:
            args = ["process", str(path), "-o", str(out)]
        code, seconds, rss, text = run_command(args, work / f"{path.stem}.{command}.log")
        run = Run(command, kind, code, seconds, rss, text)
        run.traceback = "Traceback" in text or "internal error" in text or code not in (0, 1, 2, -9)
        if code == 0 and not named(text):
            if command == "inspect":
                result = inspect_result(text)
            elif command == "repair":
                result = messages_digest(repaired)
            else:
                result = process_result(out, path.stem)
            # Without an undamaged twin (reference None), any exit 0 not naming damage counts.
            reference = clean.get(command)
            run.silent = kind != "undamaged" and (reference is None or result != reference)
        run.changed = hashlib.sha256(path.read_bytes()).hexdigest() != digest
        runs.append(run)
    for leftover in work.glob(f"{path.stem}.*"):
        if leftover == path:
            continue
        if leftover.is_dir():
            for p in leftover.iterdir():
                p.unlink()
            leftover.rmdir()
        elif leftover.suffix != ".log" or not any(r.traceback or r.silent for r in runs):
            leftover.unlink()
    return runs


def bomb(data: bytes, offsets: list[tuple[int, int]], rng: np.random.Generator) -> bytes:
    """A random chunk's uncompressed size, CRC, name length or records length set to a random
    value (a power of two up to 2**64, minus a little)."""
    offset, _ = offsets[int(rng.integers(len(offsets)))]
    field_at, size = [(16, 8), (24, 4), (28, 4), (-1, 8)][int(rng.integers(4))]
    if field_at == -1:
        name_length = struct.unpack_from("<I", data, offset + 9 + 28)[0]
        field_at = 32 + name_length
    value = (1 << int(rng.integers(8, 8 * size))) - int(rng.integers(0, 3))
    out = bytearray(data)
    out[offset + 9 + field_at : offset + 9 + field_at + size] = value.to_bytes(size, "little")
    return bytes(out)


def copy_with(source: Path, target: Path, compression: Compression) -> Path:
    with (
        open_session(source) as src,
        SessionWriter(target, src.meta, compression=compression) as dst,
    ):
        audio = list(src.audio_blocks())
        for frame in src.frames():
            while audio and audio[0].time_ns <= frame.time_ns:
                block = audio.pop(0)
                dst.write_audio(block.samples, block.time_ns)
            dst.write_frame(frame.image, frame.time_ns, frame.sequence)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--process-files", type=int, default=300)
    parser.add_argument("--seed", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--kinds", default=",".join(KINDS), help="Damage kinds to draw from (their shares kept)."
    )
    parser.add_argument("--json", type=Path, default=None, help="Write every run here.")
    parser.add_argument("--keep", type=Path, default=None, help="Keep failing files here.")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        take = synthesize("speech", root / "take.mcap", SynthParams(seconds=2.0, seed=5))
        bases = [
            take.session_path,
            copy_with(take.session_path, root / "lz4.mcap", Compression.LZ4),
            copy_with(take.session_path, root / "none.mcap", Compression.NONE),
        ]
        clean: dict[Path, dict[str, str | None]] = {}
        for base in bases:
            work = root / f"clean-{base.stem}"
            work.mkdir()
            results: dict[str, str | None] = {}
            # No timeout here: the first run compiles (and caches) facecap's numba kernels.
            _, _, _, text = run_command(["inspect", "--json", str(base)], work / "i.log", 600)
            results["inspect"] = inspect_result(text)
            run_command(["repair", str(base), "-o", str(work / "r.mcap")], work / "r.log", 600)
            results["repair"] = messages_digest(work / "r.mcap")
            code, _, _, text = run_command(
                ["process", str(base), "-o", str(work)], work / "p.log", 600
            )
            if code != 0:
                raise SystemExit(f"the undamaged take does not process: {text}")
            results["process"] = process_result(work, base.stem)
            clean[base] = results
        # The crafted files built on facecap.synth.damage.small_session have it as their twin;
        # the others have none, and mixed audio rates are not damage (inspect must sum them).
        small = small_session(root / "small.mcap")
        twin: dict[str, str | None] = {}
        _, _, _, text = run_command(["inspect", "--json", str(small)], root / "s.log", 600)
        twin["inspect"] = inspect_result(text)
        run_command(["repair", str(small), "-o", str(root / "s.r.mcap")], root / "s.log", 600)
        twin["repair"] = messages_digest(root / "s.r.mcap")
        no_twin = {"huge_raw", "huge_png", "huge_jpeg", "time_2_64", "mixed_rates"}
        data = {base: base.read_bytes() for base in bases}
        offsets = {base: chunk_offsets(base) for base in bases}
        crafted = sorted(CRAFTED)
        work = root / "runs"
        work.mkdir()
        chosen = args.kinds.split(",")
        shares = np.array(
            [share if k in chosen else 0.0 for k, share in zip(KINDS, SHARES, strict=True)]
        )
        shares /= shares.sum()
        jobs = []
        for i in range(args.files):
            kind = KINDS[int(rng.choice(len(KINDS), p=shares))]
            base = bases[int(rng.integers(len(bases)))]
            commands = ["inspect", "repair"] + (["process"] if i < args.process_files else [])
            jobs.append((i, kind, base, commands))

        def make(i: int, kind: str, base: Path) -> Path:
            """The i-th damaged file, from its own seeded generator (the same in any order)."""
            r = np.random.default_rng([args.seed, i])
            path = work / f"f{i:04d}.mcap"
            if kind == "crafted":
                craft(crafted[i % len(crafted)], path)
            elif kind == "bomb":
                path.write_bytes(bomb(data[base], offsets[base], r))
            elif kind == "zero_tail":
                cut = mutate(data[base], "truncate", r)
                path.write_bytes(cut + bytes(int(r.integers(20, 51)) << 20))
            else:
                path.write_bytes(mutate(data[base], kind, r))
            return path

        def one(job: tuple[int, str, Path, list[str]]) -> list[Run]:
            i, kind, base, commands = job
            path = make(i, kind, base)
            if kind == "crafted":
                name = crafted[i % len(crafted)]
                kind = "undamaged" if name == "mixed_rates" else kind
                reference = {} if name in no_twin else twin
            else:
                reference = clean[base]
            runs = check(path, kind, commands, reference, work)
            bad = any(
                r.traceback or r.silent or r.changed or r.seconds > TIMEOUT_S or r.rss_bytes > GB
                for r in runs
            )
            if bad and args.keep is not None:
                args.keep.mkdir(parents=True, exist_ok=True)
                (args.keep / path.name).write_bytes(path.read_bytes())
            path.unlink()
            return runs

        with ThreadPoolExecutor(args.workers) as pool:
            runs = [r for rs in pool.map(one, jobs) for r in rs]
    elapsed = time.perf_counter() - started
    kinds = Counter(job[1] for job in jobs)
    print(
        f"{args.files} files ("
        + ", ".join(f"{kinds[k]} {k}" for k in KINDS)
        + f"), seed {args.seed}, {elapsed / 60:.1f} min"
    )
    header = (
        f"{'command':8s} {'runs':>5s} {'exit 0':>6s} {'named':>6s} {'exit 1':>6s} "
        f"{'traceback':>9s} {'>30 s':>6s} {'>1 GB':>6s} {'silent':>6s} {'changed':>7s} "
        f"{'max s':>6s} {'max MB':>7s}"
    )
    print(header)
    for command in ("inspect", "repair", "process"):
        rs = [r for r in runs if r.command == command]
        if not rs:
            continue
        print(
            f"{command:8s} {len(rs):5d} {sum(r.code == 0 for r in rs):6d} "
            f"{sum(r.code == 0 and named(r.output) for r in rs):6d} "
            f"{sum(r.code == 1 for r in rs):6d} {sum(r.traceback for r in rs):9d} "
            f"{sum(r.seconds > TIMEOUT_S for r in rs):6d} {sum(r.rss_bytes > GB for r in rs):6d} "
            f"{sum(r.silent for r in rs):6d} {sum(r.changed for r in rs):7d} "
            f"{max(r.seconds for r in rs):6.1f} {max(r.rss_bytes for r in rs) / 1e6:7.0f}"
        )
    for r in runs:
        if r.traceback or r.silent:
            last = r.output.strip().splitlines()[-1:] or [""]
            print(f"  {r.command} {r.kind}: exit {r.code}: {last[0][:200]}")
    if args.json is not None:
        args.json.write_text(json.dumps([r.__dict__ for r in runs], indent=1))


if __name__ == "__main__":
    main()
