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


# Edge refinement (see refine_corners): samples per edge, half-width of the profile across it (px), step (px).
_EDGE_SAMPLES = 16
_PROFILE_HALF_PX = 2.5
_PROFILE_STEP_PX = 0.25
_MAX_CORNER_MOVE_PX = 1.5


def refine_corners(gray: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
    """Corners as the intersections of lines fitted to each edge's subpixel gradient peaks.

    cv2's SUBPIX refinement is made for X-corners; on a tag's L-shaped corners
    it pulls them inwards by a few tenths of a pixel, which at 3 m is
    centimetres of depth. Its APRILTAG refinement fits the edges properly but
    costs ~0.2 s a frame. This fits them in one remap: profiles across each
    edge, the gradient's peak on each (parabola through the top three), a
    line through the peaks, and the lines' intersections. A corner that would
    move more than 1.5 px keeps cv2's value.
    """
    c = corners_px.astype(np.float64)
    starts, ends = c, np.roll(c, -1, axis=0)
    along = ends - starts
    length = np.linalg.norm(along, axis=1, keepdims=True)
    tangent = along / length
    normal = np.c_[-tangent[:, 1], tangent[:, 0]]
    s = np.linspace(0.15, 0.85, _EDGE_SAMPLES)
    offsets = np.arange(-_PROFILE_HALF_PX, _PROFILE_HALF_PX + 1e-9, _PROFILE_STEP_PX)
    base = starts[:, None, :] + s[None, :, None] * along[:, None, :]  # (4, K, 2)
    points = base[:, :, None, :] + offsets[None, None, :, None] * normal[:, None, None, :]  # (4, K, M, 2)
    flat = points.reshape(-1, 2).astype(np.float32)
    values = cv2.remap(gray, flat[:, 0].reshape(1, -1), flat[:, 1].reshape(1, -1), cv2.INTER_LINEAR)
    profiles = values.reshape(points.shape[:3]).astype(np.float64)
    gradient = np.abs(np.diff(profiles, axis=2))  # (4, K, M - 1), at mid-steps
    k = np.clip(np.argmax(gradient, axis=2), 1, gradient.shape[2] - 2)
    g0, g1, g2 = (np.take_along_axis(gradient, (k + d)[..., None], axis=2)[..., 0] for d in (-1, 0, 1))
    denominator = g0 - 2 * g1 + g2
    shift = np.where(np.abs(denominator) > 1e-9, 0.5 * (g0 - g2) / np.where(denominator == 0, 1, denominator), 0.0)
    peak = offsets[0] + (k + 0.5 + np.clip(shift, -0.5, 0.5)) * _PROFILE_STEP_PX  # offset along the normal
    edge_points = base + peak[..., None] * normal[:, None, :]  # (4, K, 2)
    centroid = edge_points.mean(axis=1)
    directions = np.array([np.linalg.svd(edge_points[i] - centroid[i])[2][0] for i in range(4)])
    refined = c.copy()
    for i in range(4):  # corner i joins edge i - 1 (into it) and edge i (out of it)
        p, d = centroid[i - 1], directions[i - 1]
        q, e = centroid[i], directions[i]
        matrix = np.array([d, -e]).T
        if abs(np.linalg.det(matrix)) < 1e-6:
            continue
        t = np.linalg.solve(matrix, q - p)
        corner = p + t[0] * d
        if np.linalg.norm(corner - c[i]) <= _MAX_CORNER_MOVE_PX:
            refined[i] = corner
    return refined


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
        points = refine_corners(gray, tag_corners.reshape(4, 2))
        size = sizes_m.get(int(tag_id))
        if size is None:
            observations.append(TagObservation(int(tag_id), points, None, float("nan"), float("nan"), float("nan")))
            continue
        pose, error, ambiguity = tag_pose(points, size, camera)
        to_tag = pose[:3, 3] / np.linalg.norm(pose[:3, 3])
        view = float(np.arccos(np.clip(-(pose[:3, 2] @ to_tag), -1.0, 1.0)))
        observations.append(TagObservation(int(tag_id), points, pose, error, ambiguity, view))
    return observations
