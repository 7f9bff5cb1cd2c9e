"""What ``record --live`` costs: the recorder's CPU with and without the live view.

Takes of 640×480 at 30 fps with 48 kHz mono audio, in real time, alternately without and with
``--live`` (the default 10 frames a second to the viewer), each in its own process so its CPU
is its own. With ``--live`` a Foxglove WebSocket client (in this, the parent, process) is
subscribed to every channel the whole take, so every JPEG, marker set, audio level and status
is made and sent.

The camera is 30 frames of the synthetic face rendered beforehand and played in a loop on an
absolute schedule (so no rendering is in the way); the audio is the synthetic speech, its cost
measured by the source and left out. Recorder CPU is the take process's CPU (``getrusage``:
every thread, the SDK's own WebSocket threads included) minus that emulation. Baseline, in the
same run: the same takes without ``--live``; the difference per second of take is the live
view's cost in % of one core, the target being at most 5 %.

    python benchmarks/bench_live.py [--seconds 20] [--runs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from facecap.record import Clock, Pacer, RecordParams, Sources, VideoFrame, record
from facecap.record.live import TOPICS, LiveParams
from facecap.record.sources import SyntheticAudio
from facecap.synth import SynthParams, SynthTake

WIDTH, HEIGHT, FPS = 640, 480, 30.0


class LoopedFrames:
    """A camera showing ``frames`` in a loop, frame k at ``t0 + k / fps``."""

    spec = "bench:looped-synthetic"

    def __init__(self, frames: list[np.ndarray], fps: float) -> None:
        self.frames, self.fps = frames, fps
        self.height, self.width = frames[0].shape
        self._pacer: Pacer | None = None

    def start(self, clock: Clock, t0_ns: int) -> None:
        self._pacer = Pacer(clock, 1e9 / self.fps, t0_ns, buffer=4, spin_ns=0)

    def read(self) -> VideoFrame | None:
        assert self._pacer is not None
        tick = self._pacer.wait()
        return VideoFrame(tick.index, tick.deadline_ns, self.frames[tick.index % len(self.frames)])

    def close(self) -> None:
        pass


def child(seconds: float, port: int, out: Path) -> None:
    """One take; prints its CPU as JSON."""
    take = SynthTake(
        "speech",
        SynthParams(seconds=seconds + 2, fps=FPS, width=WIDTH, height=HEIGHT, audio_channels=0),
    )
    frames = [take.render(float(t), k) for k, t in enumerate(take.frame_times_s[:30])]
    sources = Sources(LoopedFrames(frames, FPS), SyntheticAudio(take, rate_hz=48000))
    live = LiveParams(port=port) if port else None
    if live is not None:
        import foxglove  # noqa: F401  (imported once per process: not a per-frame cost)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    started = usage.ru_utime + usage.ru_stime
    result = record(
        RecordParams(out, duration_s=seconds, overwrite=True, live=live), sources=sources
    )
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu = usage.ru_utime + usage.ru_stime - started
    print(
        json.dumps(
            {
                "cpu_s": cpu - result.emulation_cpu_s,
                "frames": result.frames,
                "dropped": result.dropped + result.missed,
                "video_s": result.video_s,
            }
        )
    )


def watch(port: int, stop: threading.Event, counts: dict[str, int]) -> None:
    """A Foxglove client subscribed to every channel until ``stop`` (in this process)."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    deadline = time.monotonic() + 30
    while not stop.is_set():
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
    with ws:
        ids: set[int] = set()
        while len(ids) < len(TOPICS):
            message = json.loads(ws.recv(timeout=10))
            if message["op"] == "advertise":
                ids |= {c["id"] for c in message["channels"]}
        subscriptions = [{"id": i, "channelId": i} for i in ids]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        while not stop.is_set():
            try:
                data = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except ConnectionClosed:  # the take ended
                return
            counts["messages"] += 1
            counts["bytes"] += len(data)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_take(seconds: float, live: bool, folder: Path) -> dict[str, float]:
    port = free_port() if live else 0
    counts = {"messages": 0, "bytes": 0}
    stop = threading.Event()
    client = threading.Thread(target=watch, args=(port, stop, counts), daemon=True)
    if live:
        client.start()
    env = dict(os.environ)
    done = subprocess.run(
        [sys.executable, __file__, "--child", str(port), "--seconds", str(seconds),
         "--out", str(folder / "take.mcap")],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    stop.set()
    if live:
        client.join()
    row = json.loads(done.stdout.strip().splitlines()[-1])
    return row | counts | {"load": os.getloadavg()[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        child(args.seconds, args.child, args.out)
        return
    rows: dict[bool, list[dict[str, float]]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            for live in (False, True) if run % 2 == 0 else (True, False):
                rows[live].append(run_take(args.seconds, live, Path(tmp)))
    print(f"{WIDTH}x{HEIGHT} at {FPS:g} fps + 48 kHz mono, {args.seconds:g} s takes")
    print("| take | recorder CPU (% of a core) | dropped | messages to the client | MB sent "
          "| load |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    mean = {}
    for live, label in ((False, "without --live (baseline)"), (True, "with --live")):
        share = [100 * r["cpu_s"] / r["video_s"] for r in rows[live]]
        mean[live] = float(np.mean(share))
        for r, s in zip(rows[live], share, strict=True):
            print(
                f"| {label} | {s:.1f} | {r['dropped']:.0f} | {r['messages']:.0f} | "
                f"{r['bytes'] / 1e6:.1f} | {r['load']:.1f} |"
            )
    print(
        f"live view: +{mean[True] - mean[False]:.1f} % of a core "
        f"(ratio {mean[True] / mean[False]:.2f} against the baseline; target <= 5 %)"
    )


if __name__ == "__main__":
    main()
