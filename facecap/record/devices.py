"""The cameras and audio inputs of this machine (``facecap devices``).

Cameras: on Linux every ``/dev/videoN`` that captures video, with the formats, sizes and rates
its driver offers (:mod:`facecap.record.v4l2`); elsewhere the OpenCV camera indexes that open
(OpenCV cannot list modes). Audio inputs: through sounddevice (the ``live`` extra), with their
channels and default rate; without it, a line says how to get the list.
"""

from __future__ import annotations

import glob
import importlib
import re
import sys
from dataclasses import dataclass, field
from typing import Any

from facecap.record.v4l2 import CameraModes, query_camera

__all__ = ["AudioInput", "Devices", "list_devices"]


@dataclass(frozen=True)
class AudioInput:
    """A sound card input as sounddevice numbers it (``--audio mic:INDEX``)."""

    index: int
    name: str
    channels: int
    default_rate_hz: float


@dataclass(frozen=True)
class Devices:
    """What :func:`list_devices` found.

    Attributes
    ----------
    cameras : tuple[CameraModes, ...]
        Video capture devices (modes empty where the system cannot list them).
    audio_inputs : tuple[AudioInput, ...] or None
        None when they could not be listed (``audio_note`` says why).
    notes : tuple[str, ...]
        Devices that could not be asked, and what to do.
    """

    cameras: tuple[CameraModes, ...]
    audio_inputs: tuple[AudioInput, ...] | None
    audio_note: str = ""
    notes: tuple[str, ...] = field(default=())

    def lines(self) -> list[str]:
        """The listing for a terminal."""
        out = []
        if not self.cameras:
            out.append("no cameras found")
        for camera in self.cameras:
            where = ", ".join(part for part in (camera.driver, camera.bus_info) if part)
            out.append("  ".join(part for part in (_spec(camera.path), camera.card) if part))
            out[-1] += f" ({where})" if where else ""
            if not camera.formats:
                out.append("    modes: not listed on this system")
            for fmt in camera.formats:
                join = " ... " if fmt.size_range else ", "
                out.append(f"    {fmt.fourcc} ({fmt.description}): ")
                out[-1] += join.join(str(size) for size in fmt.sizes) or "no sizes listed"
            if camera.controls:
                out.append("    controls: " + ", ".join(str(c) for c in camera.controls))
        out += [f"note: {note}" for note in self.notes]
        if self.audio_inputs is None:
            out.append(f"audio inputs: not listed: {self.audio_note}")
        elif not self.audio_inputs:
            out.append("no audio inputs found")
        for mic in self.audio_inputs or ():
            rate = f", {mic.default_rate_hz:g} Hz" if mic.default_rate_hz > 0 else ""
            out.append(f"mic:{mic.index}  {mic.name}  ({mic.channels} ch{rate})")
        return out


def _spec(path: str) -> str:
    """``/dev/video2`` -> ``camera:2`` (what --source takes); other paths as they are."""
    match = re.fullmatch(r"/dev/video(\d+)", path)
    return f"camera:{match.group(1)}" if match else path


def _video_nodes() -> list[str]:
    def number(path: str) -> int:
        return int(path[len("/dev/video") :])

    return sorted((p for p in glob.glob("/dev/video*") if p[10:].isdigit()), key=number)


def list_cameras() -> tuple[tuple[CameraModes, ...], tuple[str, ...]]:
    """The video capture devices, and notes on those that could not be asked."""
    if not sys.platform.startswith("linux"):
        from facecap.record.camera import openable_cameras

        found = [CameraModes(spec, "", "OpenCV", "", True) for spec in openable_cameras()]
        return tuple(found), ()
    cameras, notes = [], []
    for path in _video_nodes():
        try:
            camera = query_camera(path)
        except OSError as error:
            notes.append(
                f"{path}: cannot be asked ({error.strerror}); check its permissions (the "
                "video group)"
            )
            continue
        if camera.captures_video:  # not a UVC camera's metadata node
            cameras.append(camera)
    return tuple(cameras), tuple(notes)


def list_audio_inputs(sounddevice: Any = None) -> tuple[tuple[AudioInput, ...] | None, str]:
    """The sound card inputs, or None and why not (``sounddevice``: a stand-in for tests)."""
    sd = sounddevice
    if sd is None:
        try:
            sd = importlib.import_module("sounddevice")  # the `live` extra
        except ImportError:
            return None, "the sounddevice package is not installed: pip install 'facecap[live]'"
        except OSError as error:  # PortAudio missing
            return None, f"sounddevice cannot load PortAudio ({error}): apt install libportaudio2"
    try:
        devices = sd.query_devices()
    except sd.PortAudioError as error:
        return None, f"PortAudio cannot list devices ({error})"
    inputs = tuple(
        AudioInput(
            i, str(d["name"]), int(d["max_input_channels"]), float(d.get("default_samplerate", 0))
        )
        for i, d in enumerate(devices)
        if d.get("max_input_channels", 0) > 0
    )
    return inputs, ""


def list_devices() -> Devices:
    """The cameras and audio inputs of this machine."""
    cameras, notes = list_cameras()
    inputs, why = list_audio_inputs()
    return Devices(cameras, inputs, why, notes)
