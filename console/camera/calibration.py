"""Camera calibration from images of the printed ChArUco board (assets/print/charuco_board.png)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.intrinsics import CameraIntrinsics
from console.camera.tag_drawing import charuco_board

MIN_CORNERS = 8  # per view: fewer say little about the lens
MIN_VIEWS = 4


class CalibrationError(ValueError):
    """Not enough usable views, or views of different sizes."""


@dataclass(frozen=True)
class CalibrationResult:
    intrinsics: CameraIntrinsics
    views_used: int
    corners_per_view: tuple[int, ...]  # 0 for a view that was not used


def calibrate(images: list[np.ndarray]) -> CalibrationResult:
    """Intrinsics and distortion by cv2.calibrateCamera from the board's corners in every image."""
    if not images:
        raise CalibrationError("no images")
    sizes = {image.shape[:2] for image in images}
    if len(sizes) > 1:
        raise CalibrationError(f"the images are not all the same size: {sorted(sizes)}")
    board = charuco_board()
    detector = cv2.aruco.CharucoDetector(board)
    objects, points, counts = [], [], []
    for image in images:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < MIN_CORNERS:
            counts.append(0)
            continue
        object_points, image_points = board.matchImagePoints(corners, ids)
        objects.append(object_points)
        points.append(image_points)
        counts.append(len(ids))
    if len(objects) < MIN_VIEWS:
        raise CalibrationError(
            f"only {len(objects)} of {len(images)} images show the board well enough "
            f"(>= {MIN_CORNERS} corners); "
            f"need {MIN_VIEWS}: fill the frame, tilt the board, vary the distance"
        )
    height, width = images[0].shape[:2]
    rms, matrix, distortion, _, _ = cv2.calibrateCamera(
        objects, points, (width, height), None, None
    )
    intrinsics = CameraIntrinsics(
        width,
        height,
        float(matrix[0, 0]),
        float(matrix[1, 1]),
        float(matrix[0, 2]),
        float(matrix[1, 2]),
        tuple(float(v) for v in distortion.ravel()[:5]),
        float(rms),
    )
    return CalibrationResult(intrinsics, len(objects), tuple(counts))
