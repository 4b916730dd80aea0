"""Zhang calibration on checkerboard views rendered through a known camera, and its file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from labd.cli import main
from labd.vision import CalibrationError, CameraCalibration, calibrate_camera
from labd.vision.calibration import board_points, find_corners

SIZE = (960, 600)  # width, height
K_TRUE = np.array([[820.0, 0.0, 478.0], [0.0, 818.0, 303.0], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.18, 0.06, 0.0008, -0.0005, 0.0])
BOARD = (9, 6)  # inner corners
SQUARE = 0.02  # m
TEXTURE_PX = 60  # texture pixels per square
FRONTAL_DISTANCE = 0.40  # m, the reference view


def board_texture() -> np.ndarray:
    """The board as a texture: (cols+1)×(rows+1) squares and a one-square white margin."""
    cols, rows = BOARD[0] + 1, BOARD[1] + 1
    squares = (np.add.outer(np.arange(rows), np.arange(cols)) % 2 == 0)
    image = np.where(squares, 20, 235).astype(np.uint8)
    image = np.kron(image, np.ones((TEXTURE_PX, TEXTURE_PX), dtype=np.uint8))
    image = cv2.copyMakeBorder(image, TEXTURE_PX, TEXTURE_PX, TEXTURE_PX, TEXTURE_PX,
                               cv2.BORDER_CONSTANT, value=235)
    return cv2.GaussianBlur(image, (0, 0), 1.0)  # so the resampling does not alias


def render_view(rvec: np.ndarray, tvec: np.ndarray, seed: int) -> np.ndarray:
    """What the camera (K_TRUE, DIST_TRUE) sees of the board at pose (rvec, tvec): for each
    pixel, undo the lens, intersect the ray with the board plane and sample the texture."""
    width, height = SIZE
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pixels = np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(pixels, K_TRUE, DIST_TRUE).reshape(-1, 2)
    rotation, _ = cv2.Rodrigues(rvec)
    plane_to_ray = np.column_stack([rotation[:, 0], rotation[:, 1], tvec.ravel()])
    board_xy = np.linalg.solve(plane_to_ray, np.column_stack([rays, np.ones(len(rays))]).T)
    board_xy = board_xy[:2] / board_xy[2]
    # The first inner corner sits one square plus the margin into the texture.
    scale = TEXTURE_PX / SQUARE
    map_x = (board_xy[0] * scale + 2 * TEXTURE_PX - 0.5).reshape(height, width).astype(np.float32)
    map_y = (board_xy[1] * scale + 2 * TEXTURE_PX - 0.5).reshape(height, width).astype(np.float32)
    view = cv2.remap(board_texture(), map_x, map_y, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    view = cv2.GaussianBlur(view, (0, 0), 0.8).astype(np.float64)
    view += np.random.default_rng(seed).normal(0, 2.0, view.shape)
    return np.clip(np.rint(view), 0, 255).astype(np.uint8)


def poses() -> list[tuple[np.ndarray, np.ndarray]]:
    """A frontal reference view, then tilted views spread over the field."""
    centre = np.array([(BOARD[0] - 1) * SQUARE / 2, (BOARD[1] - 1) * SQUARE / 2, 0.0])
    result = []
    tilts = [(0, 0, 0), (0.35, 0, 0), (-0.35, 0.1, 0), (0, 0.4, 0.1), (0.1, -0.4, -0.1),
             (0.3, 0.3, 0.2), (-0.3, -0.25, 0.3), (0.2, -0.2, -0.3)]
    shifts = [(0, 0), (0.03, 0.02), (-0.04, -0.02), (0.05, -0.03), (-0.05, 0.03),
              (0.02, 0.04), (-0.02, -0.04), (0.04, 0.0)]
    for (rx, ry, rz), (sx, sy) in zip(tilts, shifts, strict=True):
        rvec = np.array([rx, ry, rz], dtype=np.float64)
        rotation, _ = cv2.Rodrigues(rvec)
        distance = FRONTAL_DISTANCE if (rx, ry, rz) == (0, 0, 0) else 0.36
        tvec = np.array([sx, sy, distance]) - rotation @ centre
        result.append((rvec.reshape(3, 1), tvec.reshape(3, 1)))
    return result


@pytest.fixture(scope="module")
def views() -> list[tuple[np.ndarray, np.ndarray]]:
    """(image, true corner positions) for each pose."""
    out = []
    for i, (rvec, tvec) in enumerate(poses()):
        truth, _ = cv2.projectPoints(board_points(BOARD, SQUARE).astype(np.float64), rvec, tvec,
                                     K_TRUE, DIST_TRUE)
        out.append((render_view(rvec, tvec, seed=i), truth.reshape(-1, 2)))
    return out


def test_rendered_corners_are_found_where_the_camera_projects_them(views) -> None:
    medians = []
    for image, truth in views:
        corners = find_corners(image, BOARD)
        assert corners is not None
        found = corners.reshape(-1, 2)
        # The detector may start from either end of the board (a 180° turn of the same grid).
        error = min((np.linalg.norm(order - truth, axis=1) for order in (found, found[::-1])),
                    key=lambda e: float(e.mean()))
        # Axis-aligned views come out worst (~0.3 px): the detector's own limit, not the lens.
        assert np.median(error) < 0.35 and error.max() < 0.8
        medians.append(np.median(error))
    assert np.median(medians) < 0.1


@pytest.fixture(scope="module")
def calibration(views) -> CameraCalibration:
    return calibrate_camera([image for image, _ in views], BOARD, SQUARE)


def test_calibration_recovers_the_camera(calibration: CameraCalibration) -> None:
    k = calibration.matrix
    assert calibration.rms_px < 0.2
    assert k[0, 0] == pytest.approx(K_TRUE[0, 0], rel=5e-3)
    assert k[1, 1] == pytest.approx(K_TRUE[1, 1], rel=5e-3)
    assert k[0, 2] == pytest.approx(K_TRUE[0, 2], abs=3.0)
    assert k[1, 2] == pytest.approx(K_TRUE[1, 2], abs=3.0)
    k1, k2, p1, p2, k3 = calibration.dist_coeffs
    assert k1 == pytest.approx(DIST_TRUE[0], abs=0.02)
    assert k2 == pytest.approx(DIST_TRUE[1], abs=0.05)
    assert p1 == pytest.approx(DIST_TRUE[2], abs=5e-4)
    assert p2 == pytest.approx(DIST_TRUE[3], abs=5e-4)
    assert k3 == 0.0  # held fixed
    assert calibration.views_used == calibration.views_total == len(poses())


def test_undistortion_matches_the_true_lens(calibration: CameraCalibration) -> None:
    rays = np.array([[-0.5, -0.3, 1.0], [0.45, 0.3, 1.0], [0.0, 0.0, 1.0], [0.3, -0.2, 1.0]])
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K_TRUE, DIST_TRUE)
    ux, uy = calibration.undistort_points(distorted[:, 0, 0], distorted[:, 0, 1])
    recovered = np.linalg.solve(calibration.matrix, np.vstack([ux, uy, np.ones(len(ux))])).T
    np.testing.assert_allclose(recovered[:, :2], rays[:, :2], atol=4e-3)


def test_reference_view_gives_the_object_plane_pixel(calibration: CameraCalibration) -> None:
    # The frontal board at distance Z images one metre as f/Z pixels.
    expected = FRONTAL_DISTANCE / K_TRUE[0, 0]
    assert calibration.pixel_size_m == pytest.approx(expected, rel=5e-3)


def test_too_few_usable_views_are_refused(views) -> None:
    blank = np.full((SIZE[1], SIZE[0]), 128, dtype=np.uint8)
    images = [image for image, _ in views[:3]] + [blank] * 3
    with pytest.raises(CalibrationError, match=r"only 3 of 6 views .* min_views = 5"):
        calibrate_camera(images, BOARD, SQUARE)


def test_bad_calibration_input_names_the_problem(views) -> None:
    image = views[0][0]
    with pytest.raises(CalibrationError, match="Mono8"):
        calibrate_camera([image.astype(np.float32)] * 5, BOARD, SQUARE)
    with pytest.raises(CalibrationError, match="same size"):
        calibrate_camera([image, image[:-10]] * 3, BOARD, SQUARE)
    with pytest.raises(CalibrationError, match="square"):
        calibrate_camera([image] * 5, BOARD, 0.0)
    with pytest.raises(CalibrationError, match="reference_view"):
        calibrate_camera([image] * 5, BOARD, SQUARE, reference_view=9)


def test_file_round_trip(calibration: CameraCalibration, tmp_path: Path) -> None:
    path = tmp_path / "cal.json"
    calibration.save(path)
    assert json.loads(path.read_text())["schema"] == "labd.camera-calibration/1"
    assert CameraCalibration.load(path) == calibration


def test_malformed_file_is_refused(calibration: CameraCalibration, tmp_path: Path) -> None:
    data = json.loads(calibration.model_dump_json(by_alias=True))
    data["camera_matrix"] = [[1.0, 0.0], [0.0, 1.0]]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValidationError, match="camera_matrix"):
        CameraCalibration.load(path)


def test_cli_calibrates_from_image_files(views, tmp_path: Path, capsys) -> None:
    paths = []
    for i, (image, _) in enumerate(views[:5]):
        paths.append(tmp_path / f"view{i}.png")
        cv2.imwrite(str(paths[-1]), image)
    output = tmp_path / "camera.json"
    code = main(["calibrate", "camera", *map(str, paths), "--board", "9x6", "--square", "20",
                 "-o", str(output)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["views_used"] == 5
    assert summary["pixel_size_mm"] == pytest.approx(FRONTAL_DISTANCE / K_TRUE[0, 0] * 1e3,
                                                     rel=1e-2)
    assert CameraCalibration.load(output).rms_px == pytest.approx(summary["rms_px"])


def test_cli_refuses_too_few_views(views, tmp_path: Path, capsys) -> None:
    path = tmp_path / "one.png"
    cv2.imwrite(str(path), views[0][0])
    assert main(["calibrate", "camera", str(path), "--board", "9x6", "--square", "20",
                 "-o", str(tmp_path / "c.json")]) == 2
    assert "min_views" in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()
