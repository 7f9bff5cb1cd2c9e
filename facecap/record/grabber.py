"""The frame grabber: save the frames of a session, or of a video file, as images.

The original design's first validation step parsed every frame of an AVI and saved it as a
bitmap, checking the count against the container's header and the frame size. ``grab_frames``
does that for any video OpenCV reads and for session files (told apart by the MCAP magic).
Images are named ``frame_NNNNNN.png`` (or ``.bmp``) by the frame's 0-based index.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import MCAP0_MAGIC

from facecap.errors import ParameterError, SessionError, SourceError
from facecap.record.sources import VideoFileInfo, open_video_file, read_frame
from facecap.session import open_session

__all__ = ["GrabParams", "GrabResult", "ImageFormat", "grab_frames"]


class ImageFormat(enum.Enum):
    """Image file formats the grabber writes."""

    PNG = "png"  #: lossless, 8 or 16 bits
    BMP = "bmp"  #: the original design's bitmaps, 8 bits


@dataclass(frozen=True)
class GrabParams:
    """Options of ``facecap frames``.

    Parameters
    ----------
    source : Path
        A session file, or a video file.
    out_dir : Path
        Folder for the images; created if missing (its parent must exist).
    format : ImageFormat
    start : int
        First frame index to save (>= 0).
    stop : int, optional
        Save frames before this index only.
    every : int
        Save every n-th frame (>= 1).
    overwrite : bool
        Replace images already in ``out_dir``.
    image_topic : str, optional
        Image channel of a session with several.

    Raises
    ------
    ParameterError
        A value is out of range; the message names the option.
    """

    source: Path
    out_dir: Path
    format: ImageFormat = ImageFormat.PNG
    start: int = 0
    stop: int | None = None
    every: int = 1
    overwrite: bool = False
    image_topic: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", Path(self.source))
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        if self.start < 0:
            raise ParameterError(f"--start {self.start}: must be >= 0")
        if self.stop is not None and self.stop <= self.start:
            raise ParameterError(f"--stop {self.stop}: must be after --start {self.start}")
        if self.every < 1:
            raise ParameterError(f"--every {self.every}: must be >= 1")


@dataclass(frozen=True)
class GrabResult:
    """What ``grab_frames`` saved.

    ``frames_read`` counts every frame of the source read (up to ``stop``);
    ``container_frames`` is the count a video container states (None for a session, 0 when a
    container states none): the original check is that the two agree.
    """

    out_dir: Path
    saved: int
    frames_read: int
    container_frames: int | None
    width: int
    height: int
    seconds_taken: float

    def summary(self) -> str:
        """One line for the terminal."""
        stated = (
            f"; the container states {self.container_frames}"
            if self.container_frames is not None
            else ""
        )
        return (
            f"saved {self.saved} of {self.frames_read} frames ({self.width}x{self.height}) to "
            f"{self.out_dir}{stated}, in {self.seconds_taken:.1f} s"
        )


def grab_frames(params: GrabParams) -> GrabResult:
    """Save frames of ``params.source`` as images in ``params.out_dir``.

    Raises
    ------
    SessionError
        The session cannot be read (see :func:`facecap.session.open_session`).
    SourceError
        The video cannot be read or is empty.
    ParameterError
        ``out_dir`` already holds a frame image (without ``overwrite``), or its parent does
        not exist, or BMP was asked for 16-bit frames.
    """
    started = time.perf_counter()
    out = params.out_dir
    if not out.parent.is_dir():
        raise ParameterError(f"--output {out}: folder {out.parent} does not exist; create it first")
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--output {out} is a file; pass a folder")
    out.mkdir(exist_ok=True)
    suffix = params.format.value
    saved = read = 0
    width = height = 0
    with _open_frames(params) as (frames, container):
        for index, image in frames:
            if params.stop is not None and index >= params.stop:
                break
            read = index + 1
            height, width = image.shape
            if index < params.start or (index - params.start) % params.every:
                continue
            if image.dtype != np.uint8 and params.format is ImageFormat.BMP:
                raise ParameterError(
                    f"{params.source} has 16-bit frames; BMP holds 8 bits: use --format png"
                )
            path = out / f"frame_{index:06d}.{suffix}"
            if path.exists() and not params.overwrite:
                raise ParameterError(
                    f"{path} exists; pass --overwrite or choose another --output folder"
                )
            if not cv2.imwrite(str(path), image):
                raise ParameterError(f"cannot write {path}; is the folder writable?")
            saved += 1
    return GrabResult(out, saved, read, container, width, height, time.perf_counter() - started)


@contextmanager
def _open_frames(
    params: GrabParams,
) -> Iterator[tuple[Iterator[tuple[int, np.ndarray]], int | None]]:
    """``(frames as (index, image), the container's frame count or None)`` of the source."""
    if _is_mcap(params.source):
        with open_session(params.source, image_topic=params.image_topic) as session:
            yield ((f.index, f.image) for f in session.frames()), None
        return
    info = open_video_file(params.source)
    try:
        yield _video_frames(info, params.source), info.frame_count
    finally:
        info.capture.release()


def _is_mcap(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP0_MAGIC)) == MCAP0_MAGIC
    except FileNotFoundError:
        raise SourceError(f"{path} does not exist; check the name and folder") from None
    except IsADirectoryError:
        raise SessionError(f"{path} is a folder; pass a session or video file") from None


def _video_frames(info: VideoFileInfo, path: Path) -> Iterator[tuple[int, np.ndarray]]:
    image: np.ndarray | None = info.first
    index = 0
    while image is not None:
        yield index, image
        index += 1
        image = read_frame(info.capture, path, (info.height, info.width))
