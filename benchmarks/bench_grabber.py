"""The frame grabber on archived videos: raw AVI, MJPG AVI and MP4 of 3 s, 30 s and 3 min.

The original design's check: parse every frame of an existing video, save each as a bitmap,
and verify that the number of frames is the one the container's header states and that each
frame has the right size. Here each video (640×480 at 30 fps, the synthetic face, written by
OpenCV) is both imported into a session (``facecap import``) and grabbed to BMP files
(``facecap frames``); the baseline is the container's own frame count and size, read from its
header in the same run.

    python benchmarks/bench_grabber.py [--lengths 3,30,180]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2

from facecap.record.grabber import GrabParams, ImageFormat, grab_frames
from facecap.record.importer import ImportParams, import_video
from facecap.session import open_session
from facecap.synth import SynthParams, SynthTake

WIDTH, HEIGHT, FPS = 640, 480, 30.0
FORMATS = (("raw AVI", "avi", 0), ("MJPG AVI", "avi", "MJPG"), ("MP4 (mp4v)", "mp4", "mp4v"))


def make_videos(folder: Path, seconds: int) -> list[tuple[str, Path]]:
    """The same synthetic take written in each format (one render, three writers)."""
    take = SynthTake("speech", SynthParams(seconds=seconds, pixel_floor=0))
    out = []
    writers = []
    for name, suffix, code in FORMATS:
        path = folder / f"{seconds}s-{name.split()[0].lower()}.{suffix}"
        fourcc = code if isinstance(code, int) else cv2.VideoWriter_fourcc(*code)
        writers.append(cv2.VideoWriter(str(path), fourcc, FPS, (WIDTH, HEIGHT), isColor=False))
        out.append((name, path))
    for k, t in enumerate(take.frame_times_s):
        image = take.render(float(t), k)
        for writer in writers:
            writer.write(image)
    for writer in writers:
        writer.release()
    return out


def header(path: Path) -> tuple[int, int, int]:
    capture = cv2.VideoCapture(str(path))
    values = (
        int(capture.get(cv2.CAP_PROP_FRAME_COUNT)),
        int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
        int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
    )
    capture.release()
    return values


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", default="3,30,180", help="seconds, comma-separated")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
        folder = Path(tmp)
        for seconds in (int(s) for s in args.lengths.split(",")):
            for name, video in make_videos(folder, seconds):
                stated, width, height = header(video)
                session = folder / "take.mcap"
                started = time.perf_counter()
                imported = import_video(ImportParams(video, session, pixel_floor=0, overwrite=True))
                import_s = time.perf_counter() - started
                with open_session(session) as s:
                    summary = s.summary()
                images = folder / "bmp"
                grabbed = grab_frames(GrabParams(video, images, format=ImageFormat.BMP))
                sizes = {cv2.imread(str(p)).shape[:2] for p in sorted(images.iterdir())[::97]}
                shutil.rmtree(images)
                rows.append(
                    (
                        name,
                        seconds,
                        video.stat().st_size / 1e6,
                        stated,
                        f"{width}x{height}",
                        summary.frames,
                        f"{summary.width}x{summary.height}",
                        grabbed.saved,
                        sizes == {(HEIGHT, WIDTH)},
                        summary.measured_fps,
                        imported.frames / import_s,
                        grabbed.saved / grabbed.seconds_taken,
                    )
                )
                video.unlink()
                session.unlink()
                print(f"  {name} {seconds} s done", flush=True)
    print()
    print(
        "| format | length s | file MB | header frames | header size | imported frames "
        "| session size | BMPs saved | BMP sizes right | session fps | import fps | grab fps |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]} | {r[4]} | {r[5]} | {r[6]} | {r[7]} "
            f"| {'yes' if r[8] else 'NO'} | {r[9]:.2f} | {r[10]:.0f} | {r[11]:.0f} |"
        )
    print()
    print(
        "Import and grab speeds are frames per second of wall time on this machine "
        "(decoding included); real time is 30."
    )


if __name__ == "__main__":
    main()
