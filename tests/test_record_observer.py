"""The recorder's observer hook: what a live view or an LSL outlet sees is what the file holds."""

import numpy as np
import pytest
from record_fakes import FakeCamera, FakeSoundCard

from facecap.errors import SourceError
from facecap.record import RecordObserver, RecordParams, Sources, record
from facecap.session import open_session


class Tally(RecordObserver):
    def __init__(self) -> None:
        self.calls: list[str] = []
        self.frames: list[tuple[int, int, np.ndarray]] = []
        self.audio_blocks: list[tuple[int, np.ndarray]] = []
        self.statuses: list = []
        self.meta = None

    def start(self, meta) -> None:
        self.calls.append("start")
        self.meta = meta

    def frame(self, sequence, time_ns, image) -> None:
        self.frames.append((sequence, time_ns, image.copy()))

    def audio(self, time_ns, samples) -> None:
        self.audio_blocks.append((time_ns, samples.copy()))

    def status(self, status) -> None:
        self.statuses.append(status)

    def close(self) -> None:
        self.calls.append("close")


def test_an_observer_sees_every_frame_and_block_the_file_holds(tmp_path):
    out = tmp_path / "take.mcap"
    tally = Tally()
    sources = Sources(FakeCamera(fps=50, frames=60), FakeSoundCard())
    result = record(RecordParams(out, duration_s=2.0), sources=sources, observers=[tally])
    with open_session(out) as session:
        frames = list(session.frames())
        blocks = list(session.audio_blocks())
        meta = session.meta
    assert tally.calls == ["start", "close"]
    assert (tally.meta.width, tally.meta.height, tally.meta.fps) == (64, 48, 50)
    assert tally.meta.clock_origin_ns == meta.clock_origin_ns
    assert [(s, t) for s, t, _ in tally.frames] == [(f.sequence, f.time_ns) for f in frames]
    pairs = zip(tally.frames, frames, strict=True)
    assert all(np.array_equal(img, f.image) for (_, _, img), f in pairs)
    assert [t for t, _ in tally.audio_blocks] == [b.time_ns for b in blocks]
    assert sum(len(s) for _, s in tally.audio_blocks) == result.audio_samples
    assert tally.statuses and tally.statuses[-1].frames == result.frames


def test_an_observer_that_cannot_start_stops_the_take_before_a_file(tmp_path):
    class Busy(Tally):
        def start(self, meta) -> None:
            super().start(meta)
            raise SourceError("port 8765 is in use; pass --live-port")

    out = tmp_path / "take.mcap"
    busy = Busy()
    with pytest.raises(SourceError, match="port 8765"):
        record(
            RecordParams(out, duration_s=1.0),
            sources=Sources(FakeCamera(fps=50, frames=10), None),
            observers=[busy],
        )
    assert busy.calls == ["start", "close"] and not out.exists()
