"""``X.results.mcap``: the tracking and FAPs to view over the video in Foxglove
(`facecap.process.results`)."""

from __future__ import annotations

from pathlib import Path

from facecap.fap import FAP_NAMES
from facecap.outputs import TakeResults, Writer, register
from facecap.paths import printable


def write(result: TakeResults, path: Path) -> None:
    from facecap.process.results import write_results

    pose = result.pose3d
    write_results(
        path,
        names=result.names,
        frame=result.frame,
        time_ns=result.time_ns,
        xy_px=result.xy_px,
        found=result.found,
        rxy_px=result.rxy_px,
        fap_names=[FAP_NAMES[n] for n in result.fap_numbers],
        fap_values=result.fap_values,
        ypr_deg=result.ypr_deg if pose else None,
        shift_mm=result.shift_mm if pose else None,
        diameter_px=result.take.neutral.diameter,
        metadata={
            "session": printable(str(result.session_path)),
            "image_topic": result.take.image_topic,
            "layout": result.layout.name,
        },
    )


register(Writer("results", ".results.mcap", write, own_temp=True))
