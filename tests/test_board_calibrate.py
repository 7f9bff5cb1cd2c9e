"""``facecap calibrate`` on rendered checkerboard takes (`facecap.synth.board`) of a known lens.

The truth is the `Camera` each take was rendered through: its intrinsics, and where its
``project`` puts points seen anywhere in the frame, corners included. The lens is the one a
synthetic take with ``--artefacts distortion`` uses (`facecap.synth.artefacts.lens`).
"""

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import ParameterError, SessionError
from facecap.process.calibrate import CameraModel, find_board
from facecap.session import open_session
from facecap.synth.artefacts import lens
from facecap.synth.board import BOARD_SOURCE, board_poses, synthesize_board
from facecap.synth.render import Camera

SEED = 0
BOARD, SQUARE_MM = (9, 6), 25.0


def _calibrate(take, tmp_path) -> CameraModel:
    out = tmp_path / "camera.json"
    args = ["calibrate", str(take), "-o", str(out), "--board", "9x6", "--square-mm", "25"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "RMS reprojection error" in result.output
    return CameraModel.load(out)


def _points_across_frame(camera: Camera) -> np.ndarray:
    """(13·17, 3) camera-coordinate points, 500 mm away, that `camera` images on a 17 × 13 grid
    from corner to corner of the frame (back-projected through its own lens)."""
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 17), np.linspace(0, camera.height - 1, 13))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    dist = np.array((tuple(camera.dist) + (0.0,) * 5)[:5])
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    xy = cv2.undistortPoints(pixels, camera.matrix, dist, None, None, None, criteria).reshape(-1, 2)
    return np.column_stack([xy, np.ones(len(xy))]) * 500.0


def _project(model: CameraModel, xyz: np.ndarray, *, dist: np.ndarray | None = None) -> np.ndarray:
    coeffs = model.dist_coeffs if dist is None else dist
    zero = np.zeros(3)
    return cv2.projectPoints(xyz, zero, zero, model.camera_matrix, coeffs)[0].reshape(-1, 2)


@pytest.fixture(scope="module")
def distorted(tmp_path_factory):
    """The lens of `SEED` and what calibrate makes of a board take through it (8 s, 10 fps)."""
    folder = tmp_path_factory.mktemp("board")
    camera = Camera(dist=lens(SEED))
    take = synthesize_board(folder / "board.mcap", camera, seconds=8.0, fps=10.0, seed=SEED)
    return camera, _calibrate(take, folder)


def test_calibrate_recovers_the_intrinsics(distorted):
    camera, model = distorted
    assert (model.width, model.height) == (camera.width, camera.height)
    assert model.frames_used >= 30  # the take's distinct views (calibrate keeps 40 at most)
    np.testing.assert_allclose([model.fx, model.fy], [camera.focal_px] * 2, rtol=0.01)
    np.testing.assert_allclose([model.cx, model.cy], camera.matrix[:2, 2], atol=2.0)
    assert model.rms_px < 0.15


def test_calibrate_recovers_the_lens_across_the_whole_frame(distorted):
    camera, model = distorted
    xyz = _points_across_frame(camera)
    truth = camera.project(xyz)
    off = _project(model, xyz) - truth
    # The principal point is a calibration's least certain figure, and its error shifts every
    # point alike: the whole is held to a looser bound than the lens's shape.
    assert np.linalg.norm(off, axis=1).max() < 1.0
    # The lens's shape, that common shift aside.
    assert np.linalg.norm(off - off.mean(axis=0), axis=1).max() < 0.4
    # The test can fail: the same camera without its distortion misses the frame's corners.
    pinhole = _project(model, xyz, dist=np.zeros(5)) - truth
    corners = [0, 16, 12 * 17, 12 * 17 + 16]
    assert np.linalg.norm(pinhole[corners], axis=1).min() > 5.0


def test_calibrate_finds_no_distortion_in_an_undistorted_lens(tmp_path):
    camera = Camera()
    take = synthesize_board(tmp_path / "board.mcap", camera, seconds=8.0, fps=5.0, seed=1)
    model = _calibrate(take, tmp_path)
    np.testing.assert_allclose([model.fx, model.fy], [camera.focal_px] * 2, rtol=0.01)
    assert abs(model.dist_coeffs[0]) < 0.01  # the lenses of `lens` have |k1| ≥ 0.1
    # Nowhere in the frame does the fitted distortion move a point by much.
    xyz = _points_across_frame(camera)
    bend = _project(model, xyz) - _project(model, xyz, dist=np.zeros(5))
    assert np.linalg.norm(bend, axis=1).max() < 0.5


SMALL = Camera(width=320, height=240, focal_px=400.0, dist=(-0.2, 0.05, 0.0005, -0.0005, 0.0))


def test_board_take_is_a_session_of_the_board(tmp_path):
    path = synthesize_board(tmp_path / "b.mcap", SMALL, seconds=1.0, fps=6.0, seed=3)
    poses = board_poses(SMALL, np.arange(6) / 6.0, seed=3)
    grid = np.zeros((BOARD[0] * BOARD[1], 3))
    grid[:, :2] = np.mgrid[0 : BOARD[0], 0 : BOARD[1]].T.reshape(-1, 2) * SQUARE_MM
    with open_session(path) as session:
        meta, summary = session.meta, session.summary()
        frames = list(session.frames())
    assert meta is not None
    assert (meta.video_source, meta.audio_channels, meta.fps) == (BOARD_SOURCE, 0, 6.0)
    assert meta.extra["synth.board"] == "9x6" and meta.extra["synth.seed"] == "3"
    assert (summary.frames, summary.width, summary.height) == (6, 320, 240)
    assert summary.encoding == "mono8" and summary.audio_topic is None
    np.testing.assert_allclose(np.diff([f.time_ns for f in frames]), 1e9 / 6.0, atol=1)
    for frame, rotation, t_mm in zip(frames, poses.rotation, poses.translation_mm, strict=True):
        # The printed levels, and the inner corners where the lens puts them.
        assert np.percentile(frame.image, 99.5) == pytest.approx(200, abs=12)
        found = find_board(frame.image, BOARD)
        truth = SMALL.project(grid @ rotation.T + t_mm)
        assert found.shape == truth.shape, frame.index
        err = min(np.abs(found - truth).max(), np.abs(found[::-1] - truth).max())
        assert err < 0.3, frame.index
    again = tmp_path / "again.mcap"
    synthesize_board(again, SMALL, seconds=1.0, fps=6.0, seed=3)
    with open_session(again) as session:
        assert all(
            np.array_equal(a.image, b.image) for a, b in zip(frames, session.frames(), strict=True)
        )


def test_board_take_refuses_bad_options_and_existing_files(tmp_path):
    path = tmp_path / "b.mcap"
    with pytest.raises(ParameterError, match="square_mm"):
        synthesize_board(path, SMALL, square_mm=0.0)
    with pytest.raises(ParameterError, match="board"):
        synthesize_board(path, SMALL, board=(1, 6))
    with pytest.raises(ParameterError, match="smaller squares"):
        synthesize_board(path, SMALL, square_mm=80.0)
    assert not path.exists()
    synthesize_board(path, SMALL, seconds=0.5, fps=2.0)
    with pytest.raises(SessionError):
        synthesize_board(path, SMALL, seconds=0.5, fps=2.0)
    synthesize_board(path, SMALL, seconds=0.5, fps=2.0, overwrite=True)
