"""``X.head.csv``: the head pose of every tracked frame (`facecap.process.export`'s format)."""

from __future__ import annotations

from pathlib import Path

from facecap.outputs import TakeResults, Writer, register
from facecap.process.export import write_head_pose


def write(result: TakeResults, path: Path) -> None:
    write_head_pose(
        path, result.frame, result.time_s, result.ypr_deg, result.shift_mm, result.pose_quality
    )


register(Writer("head", ".head.csv", write, pose3d_only=True))
