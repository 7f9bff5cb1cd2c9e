"""What a person looks at: X.results.mcap (read back with mcap's own reader) and facecap report."""

import json

import numpy as np
import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader

from facecap.process.export import read_tracks
from facecap.process.fapfile import read_fap, resample_faps, write_fap
from facecap.process.pipeline import process_session
from facecap.process.results import LOST_RGBA, TRACKED_RGBA, hold_last
from facecap.synth import SynthParams, synthesize


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A 4 s head turn to 45°: some markers go behind the nose and are lost."""
    root = tmp_path_factory.mktemp("view")
    r = synthesize("turn45", root / "turn.mcap", SynthParams(seconds=4.0, seed=1234))
    res = process_session(r.session_path, root / "out")
    return r.session_path, root / "out", res


def messages(path, topic):
    with open(path, "rb") as f:
        return [(m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_hold_last_keeps_the_last_found_position():
    xy = np.array([[[1.0, 2.0]], [[np.nan, np.nan]], [[np.nan, np.nan]], [[5.0, 6.0]]])
    found = ~np.isnan(xy[..., 0])
    held = hold_last(xy, found)
    assert held[:, 0].tolist() == [[1, 2], [1, 2], [1, 2], [5, 6]]
    assert np.isnan(hold_last(xy[1:], found[1:])[0]).all()  # never seen yet: unknown


def test_results_mcap_overlays_sit_on_the_tracks_at_the_image_timestamps(take):
    session, out, res = take
    results = out / "turn.results.mcap"
    assert "turn.results.mcap" in res.report["outputs"]
    t = read_tracks(res.tracks_path)
    names = list(dict.fromkeys(t["point"]))
    n = len(names)
    status = t["status"].reshape(-1, n)
    x, y = t["x"].reshape(-1, n), t["y"].reshape(-1, n)
    assert (status == "lost").sum() > 20  # the take does lose markers

    images = messages(session, "/camera/image")
    stamps = []
    for _, data in images:
        image = RawImage()
        image.ParseFromString(data)
        stamps.append(image.timestamp.ToNanoseconds())
    frames = t["frame"].reshape(-1, n)[:, 0]
    markers = messages(results, "/facecap/markers")
    labels = messages(results, "/facecap/labels")
    assert len(markers) == len(labels) == len(frames)

    lost_seen = 0
    last = np.stack([x[0], y[0]], axis=1)
    for k, ((log_time, data), (_, label_data)) in enumerate(zip(markers, labels, strict=True)):
        stamp = stamps[frames[k]]
        assert log_time == images[frames[k]][0] == stamp
        m, lab = ImageAnnotations(), ImageAnnotations()
        m.ParseFromString(data)
        lab.ParseFromString(label_data)
        assert m.timestamp.ToNanoseconds() == stamp
        assert {c.timestamp.ToNanoseconds() for c in m.circles} == {stamp}
        assert {a.timestamp.ToNanoseconds() for a in lab.texts} == {stamp}
        assert [a.text.split()[0] for a in lab.texts] == names
        lost = status[k] == "lost"
        here = np.stack([x[k], y[k]], axis=1)
        last = np.where(lost[:, None], last, here)
        pos = np.array([[c.position.x, c.position.y] for c in m.circles])
        # Foxglove's origin is the top-left pixel's corner: OpenCV's centres + 0.5; the tracks
        # have 3 decimals.
        np.testing.assert_allclose(pos, last + 0.5, atol=6e-4)
        colours = [(c.outline_color.r, c.outline_color.g, c.outline_color.b) for c in m.circles]
        expected = [LOST_RGBA[:3] if lo else TRACKED_RGBA[:3] for lo in lost]
        np.testing.assert_allclose(colours, expected, atol=1e-6)
        assert [a.text.endswith(" (lost)") for a in lab.texts] == lost.tolist()
        crosses = [p for p in m.points]
        if lost.any():
            lost_seen += 1
            assert len(crosses) == 1 and len(crosses[0].points) == 4 * lost.sum()
            centres = np.array([[p.x, p.y] for p in crosses[0].points]).reshape(-1, 4, 2).mean(1)
            np.testing.assert_allclose(centres, last[lost] + 0.5, atol=6e-4)
        else:
            assert not crosses
    assert lost_seen == int((status == "lost").any(axis=1).sum())


def test_results_mcap_faps_quality_rectified_and_head_match_the_other_outputs(take, tmp_path):
    session, out, res = take
    results = out / "turn.results.mcap"
    t = read_tracks(res.tracks_path)
    names = list(dict.fromkeys(t["point"]))
    n = len(names)
    frames = t["frame"].reshape(-1, n)[:, 0]

    rect = [json.loads(d) for _, d in messages(results, "/facecap/rectified")]
    assert [r["frame"] for r in rect] == frames.tolist()
    rx, ry = t["rx"].reshape(-1, n), t["ry"].reshape(-1, n)
    for k, r in enumerate(rect):
        for i, name in enumerate(names):
            if np.isnan(rx[k, i]):
                assert r[name] is None
            else:
                assert r[name]["x"] == pytest.approx(rx[k, i], abs=1.1e-3)
                assert r[name]["y"] == pytest.approx(ry[k, i], abs=1.1e-3)

    quality = [json.loads(d) for _, d in messages(results, "/facecap/quality")]
    status = t["status"].reshape(-1, n)
    assert [q["tracked"] for q in quality] == (status == "tracked").sum(axis=1).tolist()
    assert [q["lost_points"] for q in quality] == [
        [m for m, s in zip(names, row, strict=True) if s == "lost"] for row in status
    ]

    # The per-frame FAPs, resampled and rounded as process does, are the .fap file exactly.
    fap = read_fap(out / "turn.fap")
    fap_messages = messages(results, "/facecap/faps")
    faps = [json.loads(d) for _, d in fap_messages]
    keys = [k for k in faps[0] if k != "frame"]
    assert len(keys) == len(fap.numbers)
    values = np.array([[np.nan if f[k] is None else f[k] for k in keys] for f in faps])
    first_ns = messages(session, "/camera/image")[0][0]
    times = (np.array([log_time for log_time, _ in fap_messages]) - first_ns) / 1e9
    if times[0] > 0:
        times = np.concatenate([[0.0], times])
        values = np.vstack([np.full((1, values.shape[1]), np.nan), values])
    grid, _ = resample_faps(values, times, fap.fps)
    write_fap(tmp_path / "again.fap", "turn", fap.fps, fap.numbers.tolist(), grid)
    assert np.array_equal(read_fap(tmp_path / "again.fap").values, fap.values)

    head = np.genfromtxt(out / "turn.head.csv", delimiter=",", names=True)
    pose = [json.loads(d) for _, d in messages(results, "/facecap/head")]
    for key in ("yaw", "pitch", "roll", "tx", "ty", "tz"):
        ours = np.array([np.nan if p[key] is None else p[key] for p in pose])
        np.testing.assert_allclose(ours, head[key], atol=1.1e-3)


def ring_share(image, centre, radius, colour_test):
    """Share of 48 points on a circle round `centre` whose pixel passes `colour_test`."""
    angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    xs = np.round(centre[0] + radius * np.cos(angles)).astype(int)
    ys = np.round(centre[1] + radius * np.sin(angles)).astype(int)
    ok = (xs >= 0) & (ys >= 0) & (xs < image.shape[1]) & (ys < image.shape[0])
    b, g, r = (image[ys[ok], xs[ok], c].astype(int) for c in range(3))
    return float(np.mean(colour_test(b, g, r)))


def green(b, g, r):
    return (g > 150) & (r < 150) & (g > b + 40)


def orange(b, g, r):
    return (r > 170) & (b < 100) & (r > g + 40)


def test_report_writes_plots_and_an_overlay_video_with_the_tracks_drawn(take):
    import cv2

    from facecap.report import RING_PX, write_report

    session, out, res = take
    paths = write_report(out, "turn", session_path=session)
    assert [p.name for p in paths] == [
        "turn.faps.png",
        "turn.tracking.png",
        "turn.head.png",
        "turn.overlay.mp4",
    ]
    for p in paths[:3]:
        image = cv2.imread(str(p))
        assert image.shape[1] == 1400 and image.shape[0] >= 400, p.name
        ink = (image < 200).any(axis=2).mean()  # not blank, not a black square either
        assert 0.01 < ink < 0.5, (p.name, ink)
        assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50, p.name  # lines in colours
    assert not list(out.glob(".*"))  # no temporary files left

    t = read_tracks(res.tracks_path)
    names = list(dict.fromkeys(t["point"]))
    n = len(names)
    xy = np.stack([t["x"], t["y"]], axis=1).reshape(-1, n, 2)
    lost = (t["status"] == "lost").reshape(-1, n)
    video = cv2.VideoCapture(str(paths[3]))
    frames = []
    while True:
        ok, image = video.read()
        if not ok:
            break
        frames.append(image)
    assert len(frames) == res.frames == len(xy)
    assert frames[0].shape == (960, 1280, 3)  # 640×480 shown at twice the size
    k = int(np.argmax(lost.sum(axis=1)))  # the frame with the most markers lost
    assert lost[k].sum() >= 2
    held = hold_last(xy, ~lost)[k]
    for i in range(n):
        centre = (held[i] + 0.5) * 2 - 0.5
        want, other = (orange, green) if lost[k, i] else (green, orange)
        assert ring_share(frames[k], centre, 2 * RING_PX, want) > 0.5, names[i]
        # Not the other colour, unless a marker of the other kind has its ring close by.
        unlike = lost[k] != lost[k, i]
        if not unlike.any() or np.hypot(*(held[unlike] - held[i]).T).min() > 3 * RING_PX:
            assert ring_share(frames[k], centre, 2 * RING_PX, other) < 0.1, names[i]
    # Where no marker is, no ring: the frame's top-left corner holds only the caption.
    assert ring_share(frames[k], (600, 900), 2 * RING_PX, green) == 0


def test_cli_report_names_what_it_wrote_and_refuses_a_missing_take(take, tmp_path):
    from click.testing import CliRunner

    from facecap.cli import main

    _, out, _ = take
    r = CliRunner().invoke(main, ["report", str(out / "turn.report.json"), "--no-video"])
    assert r.exit_code == 0, r.output
    assert "turn.faps.png, turn.tracking.png, turn.head.png" in r.output
    assert "overlay" not in r.output
    r = CliRunner().invoke(main, ["report", str(tmp_path)])
    assert r.exit_code == 1 and "no *.report.json in" in r.output
    assert r.output.strip().count("\n") == 0


def test_the_foxglove_layout_names_topics_and_fields_results_mcap_has(take):
    from pathlib import Path

    session, out, _ = take
    layout = json.loads((Path(__file__).parents[1] / "examples/foxglove-layout.json").read_text())
    panels = layout["configById"]
    image = panels["Image!facecap"]["imageMode"]
    assert image["imageTopic"] == "/camera/image"
    results = out / "turn.results.mcap"
    with open(results, "rb") as f:
        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    for topic in image["annotations"]:
        assert channels[topic].message_encoding == "protobuf", topic
    paths = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert len(paths) >= 10
    for path in paths:
        topic, _, field = path.partition(".")
        first = json.loads(messages(results, topic)[0][1])
        for key in field.split("."):
            first = first[key]
        assert isinstance(first, (int, float)), path
    with open(session, "rb") as f:
        session_topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert panels["Audio!facecap"]["topic"] in session_topics
