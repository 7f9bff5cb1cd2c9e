"""``OUT/X.results.mcap``: what processing found, frame by frame, to view in Foxglove.

Open the session and its results file together in Foxglove (examples/foxglove-layout.json): the
Image panel draws the marker overlays over ``/camera/image``, Plot panels draw the FAPs,
quality and rectified points. Every message's log time, and every annotation's timestamp, is
the log time of the video frame it describes (a facecap session's image timestamp).

Topics
------
``/facecap/markers`` : ``foxglove.ImageAnnotations`` (protobuf)
    A circle round every marker: green where tracked; orange with a cross where lost, at its
    last tracked position. Positions follow Foxglove's convention (origin at the top-left
    corner of the top-left pixel): OpenCV's pixel-centre coordinates + 0.5.
``/facecap/labels`` : ``foxglove.ImageAnnotations`` (protobuf)
    Each marker's name beside it (``name (lost)`` in orange when lost); a topic of its own so
    that the names can be hidden in the Image panel.
``/facecap/rectified`` : JSON
    ``{"frame": k, "<marker>": {"x": px, "y": px} | null, ...}``: positions with head motion
    removed, in pixels of the neutral view (``rx, ry`` of ``X.tracks.csv``).
``/facecap/faps`` : JSON
    ``{"frame": k, "<fap name>": value | null, ...}``: the FAPs of that video frame in FAPU
    (head rotation 48-50 in AU), before the ``.fap`` file's resampling and rounding.
``/facecap/quality`` : JSON
    ``{"frame": k, "tracked": n, "lost": m, "tracked_share": f, "head_pose": bool,
    "lost_points": [names]}``.
``/facecap/head`` : JSON (pose3d takes)
    ``{"frame": k, "yaw": deg, "pitch": deg, "roll": deg, "tx": mm, "ty": mm, "tz": mm}``,
    null where unknown; the angles and axes of ``X.head.csv``.

A ``facecap.results`` metadata record names the session, its image topic, the layout and the
software version. ``null`` stands for an unknown value (JSON has no NaN).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from facecap import __version__
from facecap.fixedfmt import RowTemplate
from facecap.process.fapfile import atomic_output

__all__ = [
    "FAPS_TOPIC",
    "HEAD_TOPIC",
    "LABELS_TOPIC",
    "MARKERS_TOPIC",
    "METADATA_NAME",
    "QUALITY_TOPIC",
    "RECTIFIED_TOPIC",
    "hold_last",
    "write_results",
]

MARKERS_TOPIC = "/facecap/markers"
LABELS_TOPIC = "/facecap/labels"
RECTIFIED_TOPIC = "/facecap/rectified"
FAPS_TOPIC = "/facecap/faps"
QUALITY_TOPIC = "/facecap/quality"
HEAD_TOPIC = "/facecap/head"
METADATA_NAME = "facecap.results"

#: Overlay colours (RGBA 0-1): tracked green, lost orange (a different hue and a cross, so
#: the two differ without colour too).
TRACKED_RGBA = (0.2, 0.9, 0.3, 1.0)
LOST_RGBA = (1.0, 0.45, 0.0, 1.0)
LABEL_BACKGROUND_RGBA = (0.0, 0.0, 0.0, 0.55)
LABEL_FONT_PX = 9.0
#: Ring diameter = the marker's diameter + this (px), so the ring shows round the spot.
RING_MARGIN_PX = 6.0
#: Foxglove annotations have their origin at the top-left pixel's corner; facecap at its centre.
FOXGLOVE_OFFSET_PX = 0.5


def hold_last(xy: np.ndarray, found: np.ndarray) -> np.ndarray:
    """Each marker's position where found, else its last found position (NaN before any).

    Parameters
    ----------
    xy : (F, n, 2) float, NaN where not found.
    found : (F, n) bool.

    Returns
    -------
    (F, n, 2) float64, a new array.
    """
    f = np.asarray(found, dtype=bool)
    frames = np.arange(len(f))[:, None]
    last = np.maximum.accumulate(np.where(f, frames, -1), axis=0)
    held = np.asarray(xy, dtype=np.float64)[np.maximum(last, 0), np.arange(f.shape[1])[None, :]]
    held[last < 0] = np.nan
    return held


def _json_schema(title: str, description: str, properties: Mapping[str, object]) -> bytes:
    return json.dumps(
        {
            "title": title,
            "description": description,
            "type": "object",
            "properties": {"frame": {"type": "integer"}, **properties},
        }
    ).encode()


def _number() -> dict[str, object]:
    return {"type": ["number", "null"]}


class _JsonRows:
    """One JSON object per frame from a template of its keys (`facecap.fixedfmt`): NaN is
    written ``null``, and an object of nulls only (`null_object`) ``null``."""

    def __init__(self, keys: Sequence[str], value: str, null_object: str | None = None) -> None:
        self.template = RowTemplate(
            "{" + ",".join(['"frame":%d'] + [f'"{k}":{value}' for k in keys]) + "}", "null"
        )
        self.null_object = None if null_object is None else null_object.encode()

    def __call__(self, frame: np.ndarray, values: np.ndarray) -> list[bytes]:
        """Every frame's object: frame (F,) and values (F, slots - 1)."""
        f = len(frame)
        if f == 0:
            return []
        both = np.empty((f, self.template.slots))
        both[:, 0] = frame
        both[:, 1:] = np.asarray(values).reshape(f, -1)
        text, ends = self.template.rows(both)
        starts = [0, *ends[:-1].tolist()]
        rows = [text[a:b] for a, b in zip(starts, ends.tolist(), strict=True)]
        if self.null_object is not None:
            rows = [r.replace(self.null_object, b"null") for r in rows]
        return rows


def _finite(values: np.ndarray) -> np.ndarray:
    """A float64 copy with ±inf as NaN (JSON has neither; NaN is written null)."""
    v = np.asarray(values, dtype=np.float64)
    return np.where(np.isfinite(v), v, np.nan)


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


class _Overlays:
    """Reused ImageAnnotations for one frame after another: only positions, timestamps and
    the lost markers' styles change (through references to the sub-messages kept here), which
    keeps the per-frame cost at a few tens of µs."""

    def __init__(self, names: Sequence[str], diameter_px: np.ndarray) -> None:
        self.markers, self.labels = ImageAnnotations(), ImageAnnotations()
        self.names = list(names)
        self.radius = ((np.asarray(diameter_px, dtype=np.float64) + RING_MARGIN_PX) / 2.0).tolist()
        self.tracked, self.lost = _color(TRACKED_RGBA), _color(LOST_RGBA)
        for name, r in zip(self.names, self.radius, strict=True):
            c = self.markers.circles.add()
            c.diameter, c.thickness = 2.0 * r, 1.5
            c.outline_color.CopyFrom(self.tracked)
            t = self.labels.texts.add()
            t.text, t.font_size = name, LABEL_FONT_PX
            t.text_color.CopyFrom(self.tracked)
            t.background_color.CopyFrom(_color(LABEL_BACKGROUND_RGBA))
        circles, texts = list(self.markers.circles), list(self.labels.texts)
        self.stamps = [self.markers.timestamp, self.labels.timestamp]
        self.stamps += [c.timestamp for c in circles] + [t.timestamp for t in texts]
        self.places = [
            (c.position, t.position, r) for c, t, r in zip(circles, texts, self.radius, strict=True)
        ]
        self.state = np.ones(len(self.names), dtype=bool)

    def frame(self, time_ns: int, pos: list[list[float]], found: np.ndarray) -> tuple[bytes, bytes]:
        """Serialized (markers, labels) for one frame; `pos` in Foxglove pixel coordinates."""
        sec, nsec = divmod(time_ns, 1_000_000_000)
        for stamp in self.stamps:
            stamp.seconds = sec
            stamp.nanos = nsec
        for (ring, label, r), (x, y) in zip(self.places, pos, strict=True):
            ring.x = x
            ring.y = y
            label.x = x + r + 2.0
            label.y = y + 3.0
        for i in np.flatnonzero(found != self.state).tolist():
            colour = self.tracked if found[i] else self.lost
            self.markers.circles[i].outline_color.CopyFrom(colour)
            self.labels.texts[i].text_color.CopyFrom(colour)
            self.labels.texts[i].text = self.names[i] if found[i] else f"{self.names[i]} (lost)"
        self.state = found.copy()
        del self.markers.points[:]
        lost = np.flatnonzero(~found)
        if len(lost):
            cross = self.markers.points.add()
            cross.timestamp.seconds, cross.timestamp.nanos = sec, nsec
            cross.type = PointsAnnotation.Type.LINE_LIST
            cross.thickness = 1.5
            cross.outline_color.CopyFrom(self.lost)
            for i in lost.tolist():
                x, y = pos[i]
                d = self.radius[i] * 0.7
                for px, py in ((x - d, y - d), (x + d, y + d), (x - d, y + d), (x + d, y - d)):
                    p = cross.points.add()
                    p.x, p.y = px, py
        return self.markers.SerializeToString(), self.labels.SerializeToString()


def write_results(
    path: str | Path,
    *,
    names: Sequence[str],
    frame: np.ndarray,
    time_ns: np.ndarray,
    xy_px: np.ndarray,
    found: np.ndarray,
    rxy_px: np.ndarray,
    fap_names: Sequence[str],
    fap_values: np.ndarray,
    ypr_deg: np.ndarray | None = None,
    shift_mm: np.ndarray | None = None,
    diameter_px: np.ndarray | None = None,
    metadata: Mapping[str, str] | None = None,
) -> Path:
    """Write ``X.results.mcap`` (topics in the module docstring); a temporary file until done.

    Parameters
    ----------
    path : the output file.
    names : (n,) marker names, layout order.
    frame : (F,) int, session video-frame indices.
    time_ns : (F,) int, the frames' log times (ns).
    xy_px : (F, n, 2) image positions, pixel centres at integers; NaN where lost.
    found : (F, n) bool.
    rxy_px : (F, n, 2) positions with head motion removed (NaN where unknown).
    fap_names : (K,) names of the FAP columns.
    fap_values : (F, K) FAP values (FAPU; AU for head rotation), NaN where unknown.
    ypr_deg, shift_mm : (F, 3) head pose, or None (no ``/facecap/head`` topic).
    diameter_px : (n,) marker diameters (for the rings); default 6 px each.
    metadata : extra entries for the ``facecap.results`` record.

    Raises
    ------
    ExportError : the file cannot be written.
    """
    names = list(names)
    n, f = len(names), len(frame)
    frame = np.asarray(frame, dtype=np.int64)
    time_ns = np.asarray(time_ns, dtype=np.int64)
    found = np.asarray(found, dtype=bool)
    shapes = {
        "time_ns": (time_ns.shape, (f,)),
        "xy_px": (xy_px.shape, (f, n, 2)),
        "found": (found.shape, (f, n)),
        "rxy_px": (rxy_px.shape, (f, n, 2)),
        "fap_values": (fap_values.shape, (f, len(fap_names))),
    }
    for key, (got, want) in shapes.items():
        if got != want:
            raise ValueError(f"{key} has shape {got}, expected {want}")
    shown = hold_last(xy_px, found) + FOXGLOVE_OFFSET_PX
    overlays = _Overlays(names, np.full(n, 6.0) if diameter_px is None else diameter_px)

    rect_rows = _JsonRows(names, '{"x":%.3f,"y":%.3f}', null_object='{"x":null,"y":null}')
    fap_rows = _JsonRows(fap_names, "%.6f")
    has_head = ypr_deg is not None and shift_mm is not None and bool(np.isfinite(ypr_deg).any())
    head_keys = ("yaw", "pitch", "roll", "tx", "ty", "tz")
    head_rows = _JsonRows(head_keys, "%.4f")
    pose = (
        _finite(np.concatenate([np.asarray(ypr_deg), np.asarray(shift_mm)], axis=1))
        if has_head
        else np.empty((f, 6))
    )
    tracked = found.sum(axis=1)
    has_pose = np.isfinite(ypr_deg).all(axis=1) if ypr_deg is not None else np.zeros(f, dtype=bool)
    name_array = np.array(names)

    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        writer = Writer(fh, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"facecap/{__version__}")
        annotations = register_schema(writer, ImageAnnotations)
        markers_ch = writer.register_channel(MARKERS_TOPIC, "protobuf", annotations)
        labels_ch = writer.register_channel(LABELS_TOPIC, "protobuf", annotations)

        def json_channel(topic: str, title: str, text: str, props: Mapping[str, object]) -> int:
            schema = writer.register_schema(title, "jsonschema", _json_schema(title, text, props))
            return writer.register_channel(topic, "json", schema)

        xy_schema = {"type": ["object", "null"], "properties": {"x": _number(), "y": _number()}}
        rect_ch = json_channel(
            RECTIFIED_TOPIC,
            "facecap.Rectified",
            "Marker positions with head motion removed, px of the neutral view",
            {m: xy_schema for m in names},
        )
        fap_ch = json_channel(
            FAPS_TOPIC,
            "facecap.Faps",
            "MPEG-4 FAPs of this video frame, FAPU (AU for 48-50), unrounded",
            {m: _number() for m in fap_names},
        )
        quality_ch = json_channel(
            QUALITY_TOPIC,
            "facecap.Quality",
            "Tracking quality of this video frame",
            {
                "tracked": {"type": "integer"},
                "lost": {"type": "integer"},
                "tracked_share": {"type": "number"},
                "head_pose": {"type": "boolean"},
                "lost_points": {"type": "array", "items": {"type": "string"}},
            },
        )
        head_ch = (
            json_channel(
                HEAD_TOPIC,
                "facecap.HeadPose",
                "Head yaw, pitch, roll (deg) and translation (mm) relative to the neutral frame",
                {k: _number() for k in head_keys},
            )
            if has_head
            else None
        )
        writer.add_metadata(
            METADATA_NAME,
            {"software_version": __version__, "markers": ",".join(names), **(metadata or {})},
        )
        positions = shown.tolist()
        rect_text = rect_rows(frame, _finite(rxy_px))
        fap_text = fap_rows(frame, _finite(fap_values))
        head_text = head_rows(frame, pose) if has_head else []
        # A frame's quality object after its frame number, made once per pattern of lost points.
        quality_tails: dict[tuple[bytes, bool], str] = {}
        for k in range(f):
            t = int(time_ns[k])
            seq = int(frame[k])
            markers, labels = overlays.frame(t, positions[k], found[k])
            writer.add_message(markers_ch, t, markers, t, seq)
            writer.add_message(labels_ch, t, labels, t, seq)
            writer.add_message(rect_ch, t, rect_text[k], t, seq)
            writer.add_message(fap_ch, t, fap_text[k], t, seq)
            pattern = (found[k].tobytes(), bool(has_pose[k]))
            tail = quality_tails.get(pattern)
            if tail is None:
                quality = {
                    "tracked": int(tracked[k]),
                    "lost": int(n - tracked[k]),
                    "tracked_share": float(tracked[k]) / n,
                    "head_pose": bool(has_pose[k]),
                    "lost_points": name_array[~found[k]].tolist(),
                }
                tail = quality_tails[pattern] = json.dumps(quality, allow_nan=False)[1:]
            writer.add_message(quality_ch, t, f'{{"frame": {seq}, {tail}'.encode(), t, seq)
            if head_ch is not None:
                writer.add_message(head_ch, t, head_text[k], t, seq)
        writer.finish()
    return Path(path)
