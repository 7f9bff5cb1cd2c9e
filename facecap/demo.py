"""``facecap demo``: the whole job on the built-in synthetic face, scored against its truth.

A take of the synthetic face and its speech is recorded through the real-time recorder (the
synthetic camera and sound card stand in for hardware, paced in real time), processed as any
session is, and every stage is scored against the exact ground truth
(:mod:`facecap.synth.evaluate`). Into the demo folder go:

=====================  ===================================================================
``take.mcap``          the recorded session
``take.truth.npz``     its ground truth, row i for the session's frame i (format in
                       :mod:`facecap.synth.truth`)
``take.fap``, ...      the processing outputs (``facecap process``)
``accuracy.json``      the scores (:meth:`facecap.synth.evaluate.Accuracy.to_dict`)
``take.*.png``, ...    the report's plots and overlay video (:mod:`facecap.report`)
=====================  ===================================================================
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facecap.errors import FacecapError, ParameterError, SourceError
from facecap.jsonout import strict_json
from facecap.layout import load_layout
from facecap.process.fapfile import atomic_output
from facecap.process.pipeline import ProcessResult, process_session
from facecap.record import (
    RecordParams,
    RecordResult,
    RecordStatus,
    SourceParams,
    StopReason,
    open_sources,
    record,
)
from facecap.record.sources import SyntheticVideo
from facecap.session import open_session
from facecap.synth import SCENARIOS
from facecap.synth.evaluate import Accuracy, evaluate
from facecap.synth.scenarios import NEUTRAL_S, RAMP_S
from facecap.synth.truth import GroundTruth, truth_path

__all__ = ["DEFAULT_SCENARIO", "DemoParams", "DemoResult", "run_demo"]

#: Speech while the head turns ±30°: within the range where tracking keeps every identity.
DEFAULT_SCENARIO = "turn30"
TAKE_NAME = "take.mcap"
ACCURACY_NAME = "accuracy.json"


@dataclass(frozen=True)
class DemoParams:
    """What the demo records.

    Parameters
    ----------
    out_dir : Path
        Folder for everything it writes (created if missing; its earlier demo files are
        replaced).
    scenario : str
        Synthetic scenario (`facecap.synth.SCENARIOS`); it needs head motion and speech to show
        every stage.
    seconds : float
        Length of the take, recorded in real time: 3 s (the still start initialization needs,
        and a second of motion) to 600 s.
    seed : int
        The synthetic face's seed (subject shape, motion, noise).

    Raises
    ------
    ParameterError
        A value out of range; the message names the option.
    """

    out_dir: Path = field(default_factory=lambda: Path("facecap-demo"))
    scenario: str = DEFAULT_SCENARIO
    seconds: float = 20.0
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        if self.scenario not in SCENARIOS:
            raise ParameterError(
                f"--scenario {self.scenario!r}: choose one of {', '.join(SCENARIOS)}"
            )
        shortest = NEUTRAL_S + RAMP_S + 1.0
        if not (math.isfinite(self.seconds) and shortest <= self.seconds <= 600.0):
            raise ParameterError(
                f"--seconds {self.seconds:g}: must be {shortest:g} to 600 (the take starts with "
                f"{NEUTRAL_S:g} s of a still face)"
            )


@dataclass(frozen=True)
class DemoResult:
    """What the demo wrote and measured."""

    session_path: Path
    truth_path: Path
    accuracy_path: Path
    recording: RecordResult
    processing: ProcessResult
    accuracy: Accuracy
    plots: list[Path]


def run_demo(
    params: DemoParams | None = None,
    *,
    on_status: Callable[[RecordStatus], None] | None = None,
    on_event: Callable[[str], None] | None = None,
    on_frames: Callable[[str], Callable[[int, int | None], None]] | None = None,
    stop: threading.Event | None = None,
) -> DemoResult:
    """Record, process and score a synthetic take (see the module notes).

    Parameters
    ----------
    params : DemoParams
    on_status : callable, optional
        The recorder's status, about once a second (:func:`facecap.record.record`).
    on_event : callable, optional
        A line for the user at each step.
    on_frames : callable, optional
        ``on_frames(label)`` gives a ``progress(done, total)`` callback for the frames of the
        step `label` (processing, the overlay video).
    stop : threading.Event, optional
        Set it to stop the recording, as Ctrl-C does: the demo then ends there.

    Raises
    ------
    FacecapError
        The folder cannot be written, a stage fails (the message says which), or the recording
        was stopped (Ctrl-C, SIGTERM, `stop`): the take is kept, nothing is processed.
    """
    p = params or DemoParams()
    say = on_event or (lambda line: None)
    out = p.out_dir
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FacecapError(f"cannot create the demo folder {out}: {e.strerror}") from None
    session = out / TAKE_NAME
    source_params = SourceParams(
        video=f"synthetic:{p.scenario}", audio="synthetic", seed=p.seed, take_s=p.seconds + 1.0
    )
    sources = open_sources(source_params)
    video = sources.video
    if not isinstance(video, SyntheticVideo):  # open_sources gives it for synthetic:
        raise SourceError(f"synthetic:{p.scenario} did not open the synthetic camera")
    if video.notes:  # its advice, a smaller --size, is for `facecap record`
        video.notes = [
            "rendering the synthetic face is too slow for 30 fps on this machine now: some "
            "frames will be missed, and only the frames recorded are scored"
        ]
    recording = record(
        RecordParams(
            output=session,
            sources=source_params,
            duration_s=p.seconds,
            subject=f"synthetic face, seed {p.seed}",
            notes=f"facecap demo: {SCENARIOS[p.scenario].description}",
            overwrite=True,
        ),
        sources=sources,
        on_status=on_status,
        on_event=on_event,
        stop=stop,
    )
    say(recording.summary())
    if recording.stop_reason in (
        StopReason.INTERRUPTED,
        StopReason.TERMINATED,
        StopReason.REQUESTED,
    ):
        raise FacecapError(
            f"demo stopped ({recording.stop_detail}) after {recording.video_s:.1f} s of "
            f"recording; {session} is complete but was not processed"
        )
    truth = _recorded_truth(session, video)
    tpath = truth_path(session)
    truth.save(tpath)
    say(f"processing {session}")
    processing = process_session(session, out, progress=_frames(on_frames, "processing"))
    accuracy = evaluate(processing, truth, load_layout().rigid)
    accuracy_path = out / ACCURACY_NAME
    _write_json(
        accuracy_path,
        {
            "scenario": p.scenario,
            "seconds": p.seconds,
            "seed": p.seed,
            "session": session.name,
            "truth": tpath.name,
            "recorded_frames": recording.frames,
            "dropped_frames": recording.dropped + recording.missed,
            **accuracy.to_dict(),
        },
    )
    plots = _plots(session, out, say, _frames(on_frames, "overlay video"))
    return DemoResult(session, tpath, accuracy_path, recording, processing, accuracy, plots)


def _recorded_truth(session: Path, video: SyntheticVideo) -> GroundTruth:
    """The truth of the frames the session holds, matched by their timestamps."""
    with open_session(session) as reader:
        times = np.array([f.time_ns for f in reader.frames()], dtype=np.int64)
        first_audio = next(iter(reader.audio_blocks()), None)
    audio = (
        {"audio_start_ns": first_audio.time_ns, "audio_rate_hz": first_audio.sample_rate_hz}
        if first_audio is not None
        else {}
    )
    return video.truth(times, **audio)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    """Write `path` whole or not at all."""
    with atomic_output(path) as tmp:
        tmp.write_text(strict_json(data, indent=2) + "\n", encoding="utf-8")


def _frames(
    on_frames: Callable[[str], Callable[[int, int | None], None]] | None, label: str
) -> Callable[[int, int | None], None] | None:
    return None if on_frames is None else on_frames(label)


def _plots(
    session: Path,
    out: Path,
    say: Callable[[str], None],
    progress: Callable[[int, int | None], None] | None,
) -> list[Path]:
    """The report's plots and overlay video (``facecap report``)."""
    from facecap.report import write_report

    say(f"plotting {out / session.stem}")
    paths = write_report(out, session.stem, session_path=session, progress=progress)
    say(f"wrote {', '.join(p.name for p in paths)}")
    return paths
