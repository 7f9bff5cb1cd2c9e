"""What ``facecap inspect`` shows: :class:`SessionSummary`."""

import dataclasses
from dataclasses import dataclass
from typing import Any

from facecap.session.meta import METADATA_NAME


@dataclass(frozen=True)
class SessionSummary:
    """Counts and timing of a session, as ``facecap inspect`` shows them.

    Times are MCAP log times in ns; a sequence gap ``(s, k)`` means the frame after sequence
    ``s`` has sequence ``s + k + 1``: k frames were dropped. ``av_offset_ms`` is the first audio
    block's time minus the first frame's; None without audio or frames.

    ``audio_sample_rate_hz`` and ``audio_channels`` are the first block's;
    ``audio_sample_rates_hz`` and ``audio_channel_counts`` list every value met, in order
    (more than one: mixed blocks, and ``audio_duration_s`` sums each block at its own rate).
    ``damage`` says, one line each, which chunks or frames could not be read and why.
    """

    path: str
    frames: int
    first_time_ns: int | None
    last_time_ns: int | None
    duration_s: float
    measured_fps: float
    nominal_fps: float | None
    width: int | None
    height: int | None
    encoding: str
    image_topic: str
    sequence_gaps: tuple[tuple[int, int], ...]
    dropped_frames: int
    audio_topic: str | None
    audio_samples: int
    audio_sample_rate_hz: int
    audio_channels: int
    audio_duration_s: float
    av_offset_ms: float | None
    truncated: bool
    metadata: dict[str, dict[str, str]]
    audio_sample_rates_hz: tuple[int, ...] = ()
    audio_channel_counts: tuple[int, ...] = ()
    damage: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a JSON-serialisable dict (gaps as lists of pairs)."""
        out = dataclasses.asdict(self)
        out["sequence_gaps"] = [list(gap) for gap in self.sequence_gaps]
        return out

    def to_text(self) -> str:
        """Return a short multi-line report for a terminal."""
        lines = [
            f"{self.path}"
            + ("  (truncated: no index; `facecap repair` rewrites it)" if self.truncated else "")
        ]
        size = f"{self.width}x{self.height}" if self.width is not None else "size unknown"
        nominal = f", {self.nominal_fps:g} nominal" if self.nominal_fps is not None else ""
        lines.append(
            f"video    {self.image_topic}  {self.encoding or '-'} {size}  {self.frames} frames  "
            f"{self.duration_s:.2f} s  {self.measured_fps:.2f} fps measured{nominal}"
        )
        if self.sequence_gaps:
            gaps = "; ".join(f"after {seq}: {n}" for seq, n in self.sequence_gaps[:5])
            more = f"; ... ({len(self.sequence_gaps)} gaps)" if len(self.sequence_gaps) > 5 else ""
            lines.append(f"         dropped {self.dropped_frames} frames ({gaps}{more})")
        if self.audio_topic is None:
            lines.append("audio    none")
        else:
            offset = (
                f"  A/V offset {self.av_offset_ms:+.2f} ms" if self.av_offset_ms is not None else ""
            )
            rates = self.audio_sample_rates_hz or (self.audio_sample_rate_hz,)
            counts = self.audio_channel_counts or (self.audio_channels,)
            rate = "/".join(map(str, rates)) + " Hz x" + "/".join(map(str, counts))
            if len(rates) > 1 or len(counts) > 1:
                rate += " (mixed blocks)"
            lines.append(
                f"audio    {self.audio_topic}  {rate}  {self.audio_samples} samples  "
                f"{self.audio_duration_s:.2f} s{offset}"
            )
        session = self.metadata.get(METADATA_NAME)
        if session is None:
            lines.append(f"session  no {METADATA_NAME} record (not written by facecap record)")
        else:
            keys = ("format", "created", "software_version", "subject")
            lines.append(
                "session  " + "  ".join(f"{k} {session[k]}" for k in keys if session.get(k))
            )
        for line in self.damage[:20]:
            lines.append(f"DAMAGED  {line}")
        if len(self.damage) > 20:
            lines.append(f"DAMAGED  ... {len(self.damage) - 20} more")
        return "\n".join(lines)
