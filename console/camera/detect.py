"""Fiducial tags in a camera image: AprilTag 36h11 through cv2.aruco, each tag's pose by IPPE_SQUARE.

A tag's frame is OpenCV's marker frame: origin at the tag's centre, X to the
right and Y up as printed, Z out of its face towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.intrinsics import CameraIntrinsics

DICTIONARY = cv2.aruco.DICT_APRILTAG_36h11


def tag_corners_m(size_m: float) -> np.ndarray:
    """The tag's corners in its own frame, in the order cv2.aruco and IPPE_SQUARE use."""
    h = size_m / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class TagObservation:
    """One tag seen in one image: its corners, and its pose in the camera if its size is known."""

    tag_id: int
    corners_px: np.ndarray  # (4, 2), subpixel
    camera_to_tag: np.ndarray | None  # 4x4, C_T_tag
    reprojection_px: float  # RMS of the chosen pose
    ambiguity: float  # second-best / best reprojection error: near 1 means the pose may be flipped
    view_angle_rad: float  # between the tag's normal and the line of sight: near pi/2 is grazing


def make_detector() -> cv2.aruco.ArucoDetector:
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), parameters)


def _transform(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return t


def tag_pose(corners_px: np.ndarray, size_m: float, camera: CameraIntrinsics) -> tuple[np.ndarray, float, float]:
    """(C_T_tag, RMS reprojection px, ambiguity) from IPPE_SQUARE's two solutions, the better one."""
    found, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        tag_corners_m(size_m), corners_px.astype(np.float64), camera.matrix, camera.distortion,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    errors = np.asarray(errors, dtype=float).ravel()
    order = np.argsort(errors)
    best = int(order[0])
    ambiguity = float(errors[best] / errors[order[1]]) if len(errors) > 1 and errors[order[1]] > 0 else 0.0
    return _transform(rvecs[best], tvecs[best]), float(errors[best]), ambiguity


def detect_tags(
    image: np.ndarray, camera: CameraIntrinsics, sizes_m: dict[int, float], detector: cv2.aruco.ArucoDetector | None = None
) -> list[TagObservation]:
    """Every 36h11 tag in the image; those whose id has a size get a pose."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = (detector or make_detector()).detectMarkers(gray)
    observations = []
    for tag_corners, tag_id in zip(corners, [] if ids is None else ids.ravel()):
        points = tag_corners.reshape(4, 2)
        size = sizes_m.get(int(tag_id))
        if size is None:
            observations.append(TagObservation(int(tag_id), points, None, float("nan"), float("nan"), float("nan")))
            continue
        pose, error, ambiguity = tag_pose(points, size, camera)
        to_tag = pose[:3, 3] / np.linalg.norm(pose[:3, 3])
        view = float(np.arccos(np.clip(-(pose[:3, 2] @ to_tag), -1.0, 1.0)))
        observations.append(TagObservation(int(tag_id), points, pose, error, ambiguity, view))
    return observations
