"""Camera calibration against synthetic checkerboard views of a known camera.

The renderer below draws a 9 × 6 board (25 mm squares) in front of a camera with fx = fy = 800,
cx = 319.5, cy = 239.5 (640 × 480, pixel centres at integer coordinates) and radial distortion
k1 = -0.05: each output pixel is sampled, 2 × 2 supersampled, from a checkerboard texture through
the inverse of distortion and of the board's homography, then blurred and given noise. The
board's true corners come from ``cv2.projectPoints``.
"""

import json
import re

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from facecap.cli import main
from facecap.errors import ParameterError
from facecap.process.calibrate import (
    CalibrationError,
    CameraModel,
    calibrate,
    find_board,
    parse_board,
)
from facecap.session import SessionMeta, SessionWriter

W, H = 640, 480
K_TRUE = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.05, 0.0, 0.0, 0.0, 0.0])
BOARD = (9, 6)
SQUARE_MM = 25.0
VIEWS = 15
TEXTURE_PX_PER_MM = 4.0
SUPERSAMPLE = 2
BACKGROUND = 90


def _board_grid() -> np.ndarray:
    cols, rows = BOARD
    grid = np.zeros((rows * cols, 3))
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * SQUARE_MM
    return grid


def _texture() -> tuple[np.ndarray, np.ndarray]:
    """The board (10 × 7 squares, one white square of margin) as a float32 image, and the 3×3
    map from board mm (x, y, 1) to its pixels (centres at integers)."""
    cols, rows = BOARD
    lo_x, lo_y = -2 * SQUARE_MM, -2 * SQUARE_MM
    hi_x, hi_y = (cols + 1) * SQUARE_MM, (rows + 1) * SQUARE_MM
    ppm = TEXTURE_PX_PER_MM
    x = lo_x + (np.arange(int((hi_x - lo_x) * ppm)) + 0.5) / ppm
    y = lo_y + (np.arange(int((hi_y - lo_y) * ppm)) + 0.5) / ppm
    ix, iy = np.floor(x / SQUARE_MM).astype(int), np.floor(y / SQUARE_MM).astype(int)
    black = (ix[None, :] + iy[:, None]) % 2 == 0
    inside = ((ix >= -1) & (ix < cols))[None, :] & ((iy >= -1) & (iy < rows))[:, None]
    texture = np.where(black & inside, 25.0, 225.0).astype(np.float32)
    to_texture = np.array([[ppm, 0, -lo_x * ppm - 0.5], [0, ppm, -lo_y * ppm - 0.5], [0, 0, 1]])
    return texture, to_texture


def _undistorted_grid() -> np.ndarray:
    """(H·s, W·s, 2): for each supersampled output pixel, where it lies without distortion."""
    s = SUPERSAMPLE
    u, v = np.meshgrid(np.arange(W * s), np.arange(H * s))
    # Sub-pixel (u, v) of an s × s block covers output pixel u // s: centre offset (s - 1) / 2.
    distorted = np.stack([(u - (s - 1) / 2) / s, (v - (s - 1) / 2) / s], axis=-1)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
    und = cv2.undistortPoints(
        distorted.reshape(-1, 1, 2), K_TRUE, DIST_TRUE, None, K_TRUE, criteria=criteria
    )
    return und.reshape(H * s, W * s, 2)


def _poses(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """n board poses (rvec, tvec mm): tilted up to ±35° about x and y (±17.5° about z),
    400-700 mm away, the whole board and its margin inside the frame."""
    cols, rows = BOARD
    outline = np.array([[-2, -2, 0], [cols + 1, -2, 0], [cols + 1, rows + 1, 0], [-2, rows + 1, 0]])
    centre = np.array([(cols - 1) / 2, (rows - 1) / 2, 0.0]) * SQUARE_MM
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    while len(poses) < n:
        ax, ay, az = np.radians(rng.uniform(-35, 35, 3) * [1.0, 1.0, 0.5])
        r = (
            cv2.Rodrigues(np.array([ax, 0.0, 0.0]))[0]
            @ cv2.Rodrigues(np.array([0.0, ay, 0.0]))[0]
            @ cv2.Rodrigues(np.array([0.0, 0.0, az]))[0]
        )
        z = rng.uniform(400, 700)
        offset = rng.uniform(-0.25, 0.25, 2) * z * np.array([W, H]) / 800.0
        tvec = np.array([*offset, z]) - r @ centre
        rvec = cv2.Rodrigues(r)[0].ravel()
        p = cv2.projectPoints(outline * SQUARE_MM, rvec, tvec, K_TRUE, DIST_TRUE)[0].reshape(-1, 2)
        if (p >= 5).all() and (p[:, 0] <= W - 6).all() and (p[:, 1] <= H - 6).all():
            poses.append((rvec, tvec))
    return poses


class _Renderer:
    def __init__(self) -> None:
        self.texture, self.to_texture = _texture()
        self.undistorted = _undistorted_grid()

    def view(self, rvec: np.ndarray, tvec: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W) uint8 image of the board at pose (rvec, tvec)."""
        r = cv2.Rodrigues(rvec)[0]
        board_to_image = K_TRUE @ np.column_stack([r[:, 0], r[:, 1], tvec])
        m = self.to_texture @ np.linalg.inv(board_to_image)
        q = self.undistorted @ m[:, :2].T + m[:, 2]
        mx, my = (q[..., :2] / q[..., 2:]).astype(np.float32).transpose(2, 0, 1)
        big = cv2.remap(
            self.texture, mx, my, cv2.INTER_LINEAR, cv2.BORDER_CONSTANT, borderValue=BACKGROUND
        )
        return self._finish(cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA), rng)

    @staticmethod
    def blank(rng: np.random.Generator) -> np.ndarray:
        return _Renderer._finish(np.full((H, W), BACKGROUND, np.float32), rng)

    @staticmethod
    def _finish(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        image = cv2.GaussianBlur(image, (0, 0), 0.6) + rng.normal(0.0, 2.0, image.shape)
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scene():
    """The take: 2 empty frames, the 15 views (the first 4 held for a second, near-duplicate
    frame), 2 empty frames; with each view's true corners."""
    rng = np.random.default_rng(1234)
    renderer = _Renderer()
    poses = _poses(rng, VIEWS)
    grid = _board_grid()
    truths, at, frames = [], [], [renderer.blank(rng), renderer.blank(rng)]
    for i, (rvec, tvec) in enumerate(poses):
        truths.append(cv2.projectPoints(grid, rvec, tvec, K_TRUE, DIST_TRUE)[0].reshape(-1, 2))
        at.append(len(frames))
        frames.append(renderer.view(rvec, tvec, rng))
        if i < 4:  # the same pose, new noise
            frames.append(renderer.view(rvec, tvec, rng))
    frames += [renderer.blank(rng), renderer.blank(rng)]
    return {"frames": frames, "truths": truths, "at": at}


def _write_session(path, frames) -> None:
    with SessionWriter(path, SessionMeta(width=W, height=H, fps=30.0)) as writer:
        for i, image in enumerate(frames):
            writer.write_frame(image, 1_000_000_000 + i * 33_333_333, i)


@pytest.fixture(scope="module")
def take(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("calibrate") / "board.mcap"
    _write_session(path, scene["frames"])
    return path


@pytest.fixture(scope="module")
def model(take):
    return calibrate(take, board=BOARD, square_mm=SQUARE_MM)


def test_find_board_matches_the_true_corners(scene):
    frames = scene["frames"]
    for view in range(VIEWS):
        image, truth = frames[scene["at"][view]], scene["truths"][view]
        before = image.copy()
        found = find_board(image, BOARD)
        assert np.array_equal(image, before)
        assert found.shape == (54, 2) and found.dtype == np.float64
        # The detector may start from either end of the (symmetric-looking) board.
        err = min(np.abs(found - truth).max(), np.abs(found[::-1] - truth).max())
        assert err < 0.35, view
    empty = find_board(frames[0], BOARD)
    assert empty.shape == (0, 2)


def test_find_board_reads_16_bit_frames(scene):
    image16 = scene["frames"][scene["at"][0]].astype(np.uint16) * 64  # a 14-bit camera's range
    assert np.allclose(
        find_board(image16, BOARD), find_board(scene["frames"][scene["at"][0]], BOARD), atol=0.05
    )


def test_calibrate_session_recovers_the_camera(model):
    assert (model.width, model.height) == (W, H)
    assert model.frames_used == VIEWS  # the 4 held views counted once, empty frames skipped
    np.testing.assert_allclose([model.fx, model.fy], [800.0, 800.0], rtol=0.01)
    np.testing.assert_allclose([model.cx, model.cy], [319.5, 239.5], atol=3.0)
    assert model.rms_px < 0.5
    assert model.camera_matrix.shape == (3, 3) and model.dist_coeffs.shape == (5,)
    # The lens model as a whole: each pixel's ray, recovered vs true, over the central 80 % of
    # the frame (the boards' reach), in px at f = 800.
    u, v = np.meshgrid(np.linspace(0.1 * W, 0.9 * W, 17), np.linspace(0.1 * H, 0.9 * H, 13))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    true_rays = cv2.undistortPoints(pixels, K_TRUE, DIST_TRUE, None, K_TRUE)
    rays = cv2.undistortPoints(pixels, model.camera_matrix, model.dist_coeffs, None, K_TRUE)
    assert np.linalg.norm(rays - true_rays, axis=2).max() < 0.5


def test_calibrate_folder_of_images_matches_the_session(scene, model, tmp_path):
    for i, image in enumerate(scene["frames"]):
        assert cv2.imwrite(str(tmp_path / f"img_{i:03d}.png"), image)
    (tmp_path / "notes.txt").write_text("not an image")
    assert calibrate(tmp_path, board=BOARD, square_mm=SQUARE_MM) == model


def test_calibrate_video(scene, tmp_path):
    path = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (W, H), False)
    for image in scene["frames"]:
        writer.write(image)
    writer.release()
    cam = calibrate(path, board=BOARD, square_mm=SQUARE_MM)
    assert cam.frames_used == VIEWS
    np.testing.assert_allclose([cam.fx, cam.fy], [800.0, 800.0], rtol=0.01)
    np.testing.assert_allclose([cam.cx, cam.cy], [319.5, 239.5], atol=3.0)
    assert cam.rms_px < 0.5


def test_max_frames_keeps_views_spread_over_the_take(take):
    cam = calibrate(take, board=BOARD, max_frames=6)
    assert cam.frames_used == 6
    np.testing.assert_allclose([cam.fx, cam.fy], [800.0, 800.0], rtol=0.03)


def test_no_board_names_the_source_and_the_fix(tmp_path):
    rng = np.random.default_rng(7)
    path = tmp_path / "empty.mcap"
    _write_session(path, [_Renderer.blank(rng) for _ in range(6)])
    with pytest.raises(CalibrationError) as caught:
        calibrate(path)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: the 9x6 board is in 0 distinct views of 6 frames searched")
    assert "--board" in message and "light" in message


def test_missing_source_and_empty_folder(tmp_path):
    with pytest.raises(CalibrationError, match="does not exist"):
        calibrate(tmp_path / "nothing.mcap")
    with pytest.raises(CalibrationError, match=r"holds no \.png"):
        calibrate(tmp_path)
    (tmp_path / "clip.avi").write_bytes(b"not a video at all")
    with pytest.raises(CalibrationError, match="neither a session nor a video"):
        calibrate(tmp_path / "clip.avi")


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"board": (1, 6)}, "board"), ({"square_mm": 0.0}, "square_mm"), ({"max_frames": 4}, "max")],
)
def test_bad_parameters(take, kw, field):
    with pytest.raises(ParameterError, match=field):
        calibrate(take, **kw)


def test_save_load_round_trip(model, tmp_path):
    path = tmp_path / "camera.json"
    model.save(path)
    loaded = CameraModel.load(path)
    assert loaded == model
    assert np.array_equal(loaded.camera_matrix, model.camera_matrix)
    assert np.array_equal(loaded.dist_coeffs, model.dist_coeffs)
    data = json.loads(path.read_text())
    assert set(data) >= {"width", "height", "fx", "fy", "cx", "cy", "dist"}
    assert data["cx"] == model.camera_matrix[0, 2]
    assert loaded != CameraModel(W, H, K_TRUE, DIST_TRUE)


def test_hand_written_camera_file(tmp_path):
    path = tmp_path / "camera.json"
    path.write_text(
        '{"width": 640, "height": 480, "fx": 800, "fy": 801, "cx": 319.5, '
        '"cy": 239.5, "dist": [0, 0, 0, 0, 0]}'
    )
    cam = CameraModel.load(path)
    assert (cam.fy, cam.frames_used, np.isnan(cam.rms_px)) == (801.0, 0, True)
    cam.save(path)
    assert CameraModel.load(path) == cam  # NaN RMS survives as null


def test_corrupted_camera_files(model, tmp_path):
    path = tmp_path / "camera.json"
    model.save(path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(CalibrationError, match="is not JSON"):
        CameraModel.load(path)
    data = json.loads(text)
    del data["fx"]
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="lacks fx"):
        CameraModel.load(path)
    path.write_text(json.dumps({**json.loads(text), "dist": [0.1, 0.0]}))
    with pytest.raises(CalibrationError, match="dist_coeffs must be 5"):
        CameraModel.load(path)
    with pytest.raises(CalibrationError, match="cannot read"):
        CameraModel.load(tmp_path / "missing.json")


def test_camera_model_validates():
    skewed = K_TRUE.copy()
    skewed[0, 1] = 1.0
    with pytest.raises(ParameterError, match="camera_matrix"):
        CameraModel(W, H, skewed, DIST_TRUE)
    with pytest.raises(ParameterError, match="dist_coeffs"):
        CameraModel(W, H, K_TRUE, DIST_TRUE[:4])


def test_rectify_params_use_the_measured_camera(model):
    params = model.rectify_params(refine_depth=False)
    assert not params.refine_depth
    assert np.array_equal(params.intrinsics(W, H), model.camera_matrix)


def test_parse_board():
    assert parse_board("9x6") == (9, 6)
    assert parse_board("7X5") == (7, 5)
    for bad in ("9", "9x", "axb", "1x6", "9x6x2"):
        with pytest.raises(ParameterError, match="COLUMNSxROWS"):
            parse_board(bad)


def test_cli_calibrate(take, model, tmp_path):
    out = tmp_path / "camera.json"
    result = CliRunner().invoke(main, ["calibrate", str(take), "-o", str(out), "--board", "9x6"])
    assert result.exit_code == 0, result.output
    line = result.output.strip()
    assert "\n" not in line
    assert re.fullmatch(
        r"640x480 from 15 frames: fx 8\d\d\.\d px, fy 8\d\d\.\d px, cx 3\d\d\.\d px, "
        r"cy 2\d\d\.\d px, RMS reprojection error 0\.\d{3} px → .*camera\.json",
        line,
    ), line
    assert CameraModel.load(out) == model


def test_cli_bad_board_is_a_usage_error(take, tmp_path):
    args = ["calibrate", str(take), "-o", str(tmp_path / "c.json"), "--board", "nine"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    assert "COLUMNSxROWS" in result.output
    assert not (tmp_path / "c.json").exists()


def test_cli_no_board_is_one_line_and_exit_1(tmp_path):
    rng = np.random.default_rng(8)
    path = tmp_path / "empty.mcap"
    _write_session(path, [_Renderer.blank(rng) for _ in range(5)])
    result = CliRunner().invoke(main, ["calibrate", str(path), "-o", str(tmp_path / "c.json")])
    assert result.exit_code == 1
    assert result.output.startswith("error: ") and result.output.count("\n") == 1
