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
    calls: list[tuple[int, int | None]] = []
    paths = write_report(
        out, "turn", session_path=session, progress=lambda d, n: calls.append((d, n))
    )
    assert calls == [(k + 1, res.frames) for k in range(res.frames)]  # the video's frames
    assert [p.name for p in paths] == [
        "turn.faps.png",
        "turn.tracking.png",
        "turn.head.png",
        "turn.overlay.mp4",
    ]
    # The FAP figure has two columns (FAPU, mm) of 1000 px; the others one of 1400.
    for p, width in zip(paths[:3], (2000, 1400, 1400), strict=True):
        image = cv2.imread(str(p))
        assert image.shape[1] == width and image.shape[0] >= 400, p.name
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


# --- facecap report's FAP figure on outputs written by hand ------------------------------------

#: One FAPU of each kind in mm, by hand from FAP.md: the neutral-face distance / 1024.
FAPU_MM = {"es0_mm": 64.0, "ens0_mm": 45.0, "mns0_mm": 17.0, "mw0_mm": 55.0, "irisd0_mm": 12.0}
#: The take's FAPs (FAP.md): open_jaw MNS, shift_jaw MW, raise_l_i_eyebrow ENS, puff_l_cheek ES,
#: head_yaw AU; and each one's constant value in FAPU (AU).
HAND_FAPS = {3: 100.0, 15: -50.0, 31: 0.4, 39: 25.0, 49: 17453.2925}
#: The same in mm (degrees for 49), by hand: value × distance / 1024; 1 AU = 1e-5 rad.
HAND_MM = {
    3: 100.0 * 17.0 / 1024,
    15: -50.0 * 55.0 / 1024,
    31: 0.4 * 45.0 / 1024,
    39: 25.0 * 64.0 / 1024,
    49: 17453.2925e-5 * 180 / np.pi,  # 10 degrees
}
BROW_GAP = range(20, 30)  # FAP 31 not measured on these frames
DROPPED = range(40, 45)  # frames the camera dropped: no rows at all


@pytest.fixture
def hand_take(tmp_path):
    """A 2 s take's outputs (30 fps, 2 markers) written by hand: X.faps.csv, the .fap the
    pipeline rounds from it, a WAV of a 0.5 full-scale tone, X.tracks.csv and X.report.json."""
    import soundfile

    from facecap.fap import FAP_NAMES
    from facecap.process.export import write_tracks

    out = tmp_path / "out"
    out.mkdir()
    frames = np.array([f for f in range(60) if f not in DROPPED])
    numbers = sorted(HAND_FAPS)
    values = np.tile([HAND_FAPS[n] for n in numbers], (len(frames), 1))
    values[np.isin(frames, BROW_GAP), numbers.index(31)] = np.nan
    lines = ["frame,time," + ",".join(f"{n}_{FAP_NAMES[n]}" for n in numbers)]
    for f, row in zip(frames, values, strict=True):
        cells = ["" if np.isnan(v) else f"{v:.4f}" for v in row]
        lines.append(f"{f},{f / 30:.6f}," + ",".join(cells))
    (out / "h.faps.csv").write_text("\n".join(lines) + "\n")
    grid = np.tile([HAND_FAPS[n] for n in numbers], (60, 1))
    grid[BROW_GAP.start : BROW_GAP.stop, numbers.index(31)] = np.nan
    write_fap(out / "h.fap", "h", 30, numbers, grid)
    tone = 0.5 * np.sin(2 * np.pi * 220 * np.arange(32000) / 16000)
    soundfile.write(out / "h.wav", tone, 16000)
    xy = np.tile([[[300.0, 200.0], [340.0, 200.0]]], (len(frames), 1, 1))
    found = np.ones((len(frames), 2), bool)
    write_tracks(out / "h.tracks.csv", ["a", "b"], frames, frames / 30, xy, xy, found)
    report = {
        "tracked_share": {"a": 1.0, "b": 1.0},
        "fapu_mm": FAPU_MM,
        "faps": {
            "numbers": numbers,
            "fps": 30,
            "frames": 60,
            "not_measured": {"31": [[BROW_GAP.start, BROW_GAP.stop - 1]]},
        },
    }
    (out / "h.report.json").write_text(json.dumps(report))
    return out


def panel(figure, title):
    """The row of the figure whose FAPU chart's title has `title`."""
    (row,) = [r for r in figure.rows if f": {title}," in r[0].title]
    return row


def test_fap_panels_draw_the_unrounded_values_with_gaps_where_not_measured(hand_take):
    from facecap.report import fap_charts, load_outputs

    t = load_outputs(hand_take, "h")
    assert t.faps.path.name == "h.faps.csv" and not t.faps.rounded
    fig = fap_charts(t)
    assert [r[0].title.split(": ")[1].split(",")[0] for r in fig.rows] == [
        "Jaw and mid-lips",
        "Eyebrows",
        "Cheeks and nose",
        "Head rotation",
    ]
    brow, _ = panel(fig, "Eyebrows")
    (s,) = brow.series
    assert s.label == "raise_l_i_eyebrow" and brow.ylabel == "FAPU (ENS)"
    # 0.4 FAPU, not the .fap's 0; no value held over the frames not measured, and a break
    # across the dropped frames rather than a line drawn over them.
    time_of = dict(zip(np.round(s.x * 30, 3).tolist(), s.y.tolist(), strict=True))
    for f in range(60):
        if f in DROPPED:
            assert np.isnan(time_of.get(f, np.nan))
        elif f in BROW_GAP:
            assert np.isnan(time_of[f])
        else:
            assert time_of[f] == 0.4
    assert np.isnan(s.y[np.flatnonzero((s.x > 39 / 30) & (s.x < 45 / 30))]).all()
    assert len(s.y[np.flatnonzero((s.x > 39 / 30) & (s.x < 45 / 30))]) == 1  # one break


def test_the_fap_png_draws_the_brow_at_0_4_fapu_and_nothing_in_its_gap(hand_take):
    from facecap.plot import AMPLITUDE, BOTTOM, LEFT, PALETTE, RIGHT, TOP, draw
    from facecap.report import fap_charts, load_outputs

    fig = fap_charts(load_outputs(hand_take, "h"))
    image = draw(fig)
    brow = panel(fig, "Eyebrows")[0]
    k = next(i for i, r in enumerate(fig.rows) if r[0] is brow)
    width, height = brow.size
    top = sum(r[0].size[1] for r in fig.rows[:k])
    (xmin, xmax), (ymin, ymax) = brow.limits()
    assert ymin < 0 < 0.4 < ymax
    x0, x1, y0, y1 = LEFT, width - RIGHT - AMPLITUDE, top + TOP, top + height - BOTTOM
    want = y1 - (0.4 - ymin) / (ymax - ymin) * (y1 - y0)
    zero = y1 - (0.0 - ymin) / (ymax - ymin) * (y1 - y0)
    assert abs(want - zero) > 10
    b, g, r = (image[y0:y1, :, c].astype(int) for c in range(3))
    line = (abs(b - PALETTE[0][0]) < 40) & (abs(g - PALETTE[0][1]) < 40) & (r < 60)

    def column(t):
        return int(round(x0 + (t - xmin) / (xmax - xmin) * (x1 - x0)))

    for t in (0.2, 0.5, 1.1, 1.8):  # measured
        rows = np.flatnonzero(line[:, column(t)]) + y0
        assert len(rows) and abs(np.median(rows) - want) <= 1.0, t
    for t in (0.72, 0.8, 0.9, 1.38, 1.42):  # not measured, dropped
        assert not line[:, column(t)].any(), t


def test_the_mm_view_is_each_fap_times_its_fapu_and_head_rotation_in_degrees(hand_take):
    from facecap.fap import FAP_NAMES
    from facecap.report import fap_charts, fap_physical, load_outputs

    numbers = sorted(HAND_FAPS)
    values, units = fap_physical(numbers, np.array([[HAND_FAPS[n] for n in numbers]]), FAPU_MM)
    np.testing.assert_allclose(values[0], [HAND_MM[n] for n in numbers], rtol=1e-12)
    assert units == ["mm", "mm", "mm", "mm", "degrees"]
    assert HAND_MM[49] == pytest.approx(10.0, abs=1e-6)

    fig = fap_charts(load_outputs(hand_take, "h"))
    for title, fap, unit in (
        ("Jaw and mid-lips", 3, "mm"),
        ("Jaw and mid-lips", 15, "mm"),
        ("Eyebrows", 31, "mm"),
        ("Cheeks and nose", 39, "mm"),
        ("Head rotation", 49, "degrees"),
    ):
        fapu_chart, mm_chart = panel(fig, title)
        assert mm_chart.ylabel == unit and mm_chart.title.endswith(f", {unit}")
        assert [s.label for s in mm_chart.series] == [s.label for s in fapu_chart.series]
        (y,) = [s.y for s in mm_chart.series if s.label == FAP_NAMES[fap]]
        assert np.isfinite(y).sum() >= 45
        np.testing.assert_allclose(y[np.isfinite(y)], HAND_MM[fap], rtol=1e-4)  # 4 decimals
    assert panel(fig, "Head rotation")[0].ylabel == "AU (1e-5 rad)"
    assert panel(fig, "Jaw and mid-lips")[0].ylabel == "FAPU (MNS, MW)"


def test_without_faps_csv_the_fap_file_is_drawn_rounded_and_blank_where_held(hand_take):
    from facecap.report import fap_charts, load_outputs

    (hand_take / "h.faps.csv").unlink()
    t = load_outputs(hand_take, "h")
    assert t.faps.path.name == "h.fap" and t.faps.rounded
    assert t.fap.fps == 30 and len(t.fap.values) == 60  # the file as written
    brow, _ = panel(fap_charts(t), "Eyebrows")
    assert "h.fap, rounded: no h.faps.csv" in brow.title
    (s,) = brow.series
    # At each tracked frame (.fap frame k is video frame k here), a break across the dropped.
    time_of = dict(zip(np.round(s.x * 30, 3).tolist(), s.y.tolist(), strict=True))
    for f in range(60):
        if f in DROPPED:
            assert np.isnan(time_of.get(f, np.nan))
        elif f in BROW_GAP:
            assert np.isnan(time_of[f])  # the .fap holds 0 there
        else:
            assert time_of[f] == 0  # 0.4 rounded
    (gap,) = s.y[(s.x > 39 / 30) & (s.x < 45 / 30)]
    assert np.isnan(gap)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("frame,time,jaw\n0,0.0,1\n", r"h\.faps\.csv: column 'jaw' is not <number>_<name>"),
        ("frame,t,3_open_jaw\n0,0.0,1\n", r"h\.faps\.csv: header must start frame,time, not"),
        ("frame,time,3_open_jaw\n0,0.0\n", r"h\.faps\.csv, line 2: 2 fields where the header"),
        ("frame,time,3_open_jaw\n0,0,1\n1,0.1\n", r"h\.faps\.csv, line 3: 2 fields where"),
        ("frame,time,3_open_jaw\n0,0,x\n", r"h\.faps\.csv, line 2: 3_open_jaw = 'x' is not a"),
        ("frame,time,3_open_jaw\n0,0,1\n", r"h\.faps\.csv has 1 frames .* not of one run"),
    ],
)
def test_a_broken_faps_csv_is_refused_by_name_in_one_line(hand_take, text, message):
    from facecap.report import ReportError, load_outputs

    (hand_take / "h.faps.csv").write_text(text)
    with pytest.raises(ReportError, match=message) as e:
        load_outputs(hand_take, "h")
    assert "\n" not in str(e.value) and str(e.value).endswith("process the take again")


def test_missing_or_broken_outputs_are_refused_by_name_in_one_line(hand_take):
    from facecap.report import ReportError, load_outputs

    (hand_take / "h.fap").write_text("not a fap file\n")
    with pytest.raises(ReportError, match=r"h\.fap") as e:
        load_outputs(hand_take, "h")
    assert "\n" not in str(e.value)
    (hand_take / "h.tracks.csv").unlink()
    with pytest.raises(ReportError, match=r"h\.tracks\.csv not found") as e:
        load_outputs(hand_take, "h")
    assert "\n" not in str(e.value)
    (hand_take / "h.report.json").unlink()
    with pytest.raises(ReportError, match=r"h\.report\.json not found; run `facecap process`"):
        load_outputs(hand_take, "h")


def test_a_faps_csv_of_no_faps_has_no_fap_figure(hand_take):
    from facecap.report import fap_charts, load_outputs, write_report

    rows = (hand_take / "h.faps.csv").read_text().splitlines()
    (hand_take / "h.faps.csv").write_text("".join(",".join(r.split(",")[:2]) + "\n" for r in rows))
    t = load_outputs(hand_take, "h")
    assert t.faps.values.shape == (len(t.frame) + 1, 0)  # a break row at the dropped frames
    assert fap_charts(t) is None
    assert [p.name for p in write_report(hand_take, "h", video=False)] == ["h.tracking.png"]


def svg_panels(path):
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    ids = [g.get("id", "") for g in root.iter("{http://www.w3.org/2000/svg}g")]
    return sorted(i for i in ids if i.startswith("panel")), [i for i in ids if "amplitude" in i]


def test_report_writes_svg_and_pdf_with_a_panel_per_chart(hand_take):
    pytest.importorskip("matplotlib")
    from facecap.plot import PlotFormat
    from facecap.report import write_report

    paths = write_report(
        hand_take, "h", video=False, formats=(PlotFormat.SVG, PlotFormat.PDF, PlotFormat.SVG)
    )
    assert [p.name for p in paths] == [
        "h.faps.svg",
        "h.faps.pdf",
        "h.tracking.svg",
        "h.tracking.pdf",
    ]
    panels, amplitude = svg_panels(hand_take / "h.faps.svg")
    # Four regions with FAPs (no lip corners), each in FAPU and in mm, each over the audio.
    assert panels == [f"panel{r}.{c}" for r in range(1, 5) for c in (1, 2)]
    assert len(amplitude) == 8
    assert svg_panels(hand_take / "h.tracking.svg")[0] == ["panel1.1", "panel2.1"]
    assert (hand_take / "h.faps.pdf").read_bytes().startswith(b"%PDF-")
    assert not (hand_take / "h.faps.png").exists()


def test_cli_report_format_and_its_error_without_matplotlib(hand_take, monkeypatch):
    import importlib.util
    import sys

    from click.testing import CliRunner

    from facecap.cli import main

    target = str(hand_take / "h.report.json")
    if importlib.util.find_spec("matplotlib") is not None:
        r = CliRunner().invoke(main, ["report", target, "--no-video", "--format", "svg"])
        assert r.exit_code == 0, r.output
        assert "wrote h.faps.svg, h.tracking.svg" in r.output
        assert not (hand_take / "h.faps.png").exists()
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib fails
    r = CliRunner().invoke(
        main, ["report", target, "--no-video", "--format", "png", "--format", "pdf"]
    )
    assert r.exit_code == 1
    assert r.output.strip() == (
        "error: PDF charts need matplotlib: pip install 'facecap[plots]' (PNG works without it)"
    )
    assert not list(hand_take.glob("h.*.p[dn][fg]"))  # nothing written, not even the PNG
    r = CliRunner().invoke(main, ["report", target, "--no-video"])
    assert r.exit_code == 0 and "wrote h.faps.png, h.tracking.png" in r.output
    r = CliRunner().invoke(main, ["report", target, "--no-video", "--format", "jpg"])
    assert r.exit_code == 2 and "'jpg' is not one of 'png', 'svg', 'pdf'" in r.output
