"""Fiducial tags in a camera image: AprilTag 36h11 through cv2.aruco, each tag's pose by
IPPE_SQUARE.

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
    T_camera_tag: np.ndarray | None  # 4x4; None for an id of unknown size
    reprojection_px: float  # RMS of the chosen pose
    # best / second-best reprojection error: near 1 means the pose may be the mirror one
    ambiguity: float
    view_angle_rad: float  # between the tag's normal and the line of sight: near pi/2 is grazing
    # IPPE's other solution, T_camera_tag too: a small tag far away may be this one
    T_camera_mirror: np.ndarray | None = None


# Edge refinement (see refine_corners): samples per edge; the profile across an
# edge reaches this far each side, but never past 40 % of a tag cell (where the
# next, inner edge begins); its step; the most a corner may move, and the
# largest RMS distance of an edge's points from its fitted line (px).
_EDGE_SAMPLES = 16
_PROFILE_HALF_PX = 2.5
_PROFILE_STEP_PX = 0.125
_MAX_CORNER_MOVE_PX = 3.0
_MAX_EDGE_RESIDUAL_PX = 0.25


def refine_corners(gray: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
    """Corners as the intersections of lines fitted to each edge's subpixel crossings.

    cv2's SUBPIX refinement is made for X-corners; on a tag's L-shaped corners
    it pulls them inwards by a few tenths of a pixel, which at 3 m is
    centimetres of depth. Its APRILTAG refinement fits the edges properly but
    costs ~0.15 s a frame. This fits them in one remap: profiles across each
    edge, on each the point where the intensity crosses halfway between the
    dark tag and the light quiet zone (exact for a symmetric blur, and under
    bilinear sampling, unlike a gradient peak, which a pixel-wide flat top
    leaves undecided), a line through those points, and the lines'
    intersections. A corner keeps cv2's value unless both of its edges fit
    their lines closely.
    """
    c = corners_px.astype(np.float64)
    starts, ends = c, np.roll(c, -1, axis=0)
    along = ends - starts
    length = np.linalg.norm(along, axis=1, keepdims=True)
    if not np.isfinite(length).all() or length.min() < 8.0:
        return c
    tangent = along / length
    normal = np.c_[-tangent[:, 1], tangent[:, 0]]
    half = min(_PROFILE_HALF_PX, 0.4 * float(length.min()) / 8.0)  # 8 cells across the black square
    s = np.linspace(0.15, 0.85, _EDGE_SAMPLES)
    offsets = np.arange(-half, half + 1e-9, _PROFILE_STEP_PX)
    base = starts[:, None, :] + s[None, :, None] * along[:, None, :]  # (4, K, 2)
    # (4, K, M, 2)
    points = base[:, :, None, :] + offsets[None, None, :, None] * normal[:, None, None, :]
    flat = points.reshape(-1, 2).astype(np.float32)
    values = cv2.remap(
        gray,
        flat[:, 0].reshape(1, -1),
        flat[:, 1].reshape(1, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    profiles = values.reshape(points.shape[:3]).astype(np.float64)
    m = profiles.shape[2]
    levels = 0.5 * (profiles.min(axis=2) + profiles.max(axis=2))  # (4, K)
    above = profiles > levels[..., None]
    crossing = np.argmax(above != above[..., :1], axis=2)  # first sample past the halfway level
    ok = (crossing > 0) & (profiles.max(axis=2) - profiles.min(axis=2) > 20.0)
    k = np.clip(crossing, 1, m - 1)
    v0 = np.take_along_axis(profiles, (k - 1)[..., None], axis=2)[..., 0]
    v1 = np.take_along_axis(profiles, k[..., None], axis=2)[..., 0]
    fraction = np.where(
        np.abs(v1 - v0) > 1e-9, (levels - v0) / np.where(v1 == v0, 1.0, v1 - v0), 0.5
    )
    offset = offsets[0] + (k - 1 + np.clip(fraction, 0.0, 1.0)) * _PROFILE_STEP_PX
    edge_points = base + offset[..., None] * normal[:, None, :]  # (4, K, 2)
    refined = c.copy()
    fits = []
    for i in range(4):
        pts = edge_points[i][ok[i]]
        if len(pts) < _EDGE_SAMPLES // 2:
            fits.append(None)
            continue
        centre = pts.mean(axis=0)
        _, sv, vt = np.linalg.svd(pts - centre)
        residual = sv[1] / np.sqrt(len(pts))  # RMS distance from the line
        fits.append((centre, vt[0]) if residual <= _MAX_EDGE_RESIDUAL_PX else None)
    for i in range(4):  # corner i joins edge i - 1 (into it) and edge i (out of it)
        if fits[i - 1] is None or fits[i] is None:
            continue
        (p, d), (q, e) = fits[i - 1], fits[i]
        matrix = np.array([d, -e]).T
        if abs(np.linalg.det(matrix)) < 1e-6:
            continue
        corner = p + np.linalg.solve(matrix, q - p)[0] * d
        if np.isfinite(corner).all() and np.linalg.norm(corner - c[i]) <= _MAX_CORNER_MOVE_PX:
            refined[i] = corner
    return refined


def make_detector() -> cv2.aruco.ArucoDetector:
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), parameters)


def _transform(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """T_camera_tag from solvePnP's rotation vector and translation."""
    T_camera_tag = np.eye(4)
    T_camera_tag[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_camera_tag[:3, 3] = tvec.ravel()
    return T_camera_tag


def tag_pose(
    corners_px: np.ndarray, size_m: float, camera: CameraIntrinsics
) -> tuple[np.ndarray, float, float, np.ndarray | None] | None:
    """(T_camera_tag, RMS reprojection px, ambiguity, the mirror solution) from IPPE_SQUARE, or
    None if it fails.

    Ambiguity is 1 (fully ambiguous) when the second solution cannot be
    compared; a pose that is not finite is no pose.
    """
    try:
        found, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            tag_corners_m(size_m),
            corners_px.astype(np.float64),
            camera.matrix,
            camera.distortion,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
    except cv2.error:
        return None
    errors = np.asarray(errors, dtype=float).ravel()
    if not found or len(errors) == 0:
        return None
    poses = [_transform(r, t) for r, t in zip(rvecs, tvecs)]
    order = np.argsort(np.where(np.isfinite(errors), errors, np.inf))
    best = int(order[0])
    if not (np.isfinite(errors[best]) and np.isfinite(poses[best]).all()):
        return None
    mirror, ambiguity = None, 1.0
    if len(poses) > 1:
        second = int(order[1])
        if np.isfinite(errors[second]) and errors[second] > 0 and np.isfinite(poses[second]).all():
            mirror, ambiguity = poses[second], float(errors[best] / errors[second])
    return poses[best], float(errors[best]), ambiguity, mirror


def detect_tags(
    image: np.ndarray,
    camera: CameraIntrinsics,
    sizes_m: dict[int, float],
    detector: cv2.aruco.ArucoDetector | None = None,
) -> list[TagObservation]:
    """Every 36h11 tag in the image; those whose id has a size get a pose."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = (detector or make_detector()).detectMarkers(gray)
    observations = []
    for tag_corners, tag_id in zip(corners, [] if ids is None else ids.ravel()):
        points = refine_corners(gray, tag_corners.reshape(4, 2))
        size = sizes_m.get(int(tag_id))
        if size is None:
            observations.append(
                TagObservation(int(tag_id), points, None, float("nan"), float("nan"), float("nan"))
            )
            continue
        solved = tag_pose(points, size, camera)
        if solved is None:
            observations.append(
                TagObservation(int(tag_id), points, None, float("nan"), 1.0, float("nan"))
            )
            continue
        pose, error, ambiguity, mirror = solved
        to_tag = pose[:3, 3] / np.linalg.norm(pose[:3, 3])
        view = float(np.arccos(np.clip(-(pose[:3, 2] @ to_tag), -1.0, 1.0)))
        observations.append(
            TagObservation(int(tag_id), points, pose, error, ambiguity, view, mirror)
        )
    return observations
