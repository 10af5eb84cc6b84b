"""Tag scenes rendered by ray casting, for the camera tests: independent of the console's own
synthetic camera (console.camera.synthetic), so that the detector is not tuned to one renderer.

Each pixel is the mean of n x n stratified, jittered rays; each ray is cast
through the lens (with its distortion, if any) onto the tags' planes and takes
the printed value where it lands: the 36h11 cell, the white quiet zone, or the
background behind. That is area sampling, as a sensor's pixel integrates
light, with no resampling of a picture (the console's renderer warps one).
Then the camera's faults are applied: a Gaussian blur (focus), a motion blur
(a line along the travel), an occluder, light and noise, and JPEG.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.detect import DICTIONARY
from console.camera.intrinsics import CameraIntrinsics
from console.camera.synthetic import motion_kernel
from console.camera.tag_drawing import QUIET_ZONE

BLACK, WHITE = 25.0, 225.0  # the print's grey levels under full light


@dataclass(frozen=True)
class Tag:
    tag_id: int
    size_m: float  # the black square's edge
    T_camera_tag: np.ndarray  # OpenCV's marker frame (Z out of the face), in the camera


@dataclass(frozen=True)
class Faults:
    """What a real camera adds (all off by default)."""

    blur_px: float = 0.0  # Gaussian sigma (focus)
    motion_px: float = 0.0  # length of a straight motion blur ...
    motion_deg: float = 0.0  # ... along this image direction (0: to the right)
    gain: float = 1.0  # light: < 1 is dim
    noise: float = 0.0  # Gaussian sigma, grey levels, after the gain
    jpeg_quality: int | None = None
    seed: int = 0


def cells(tag_id: int) -> np.ndarray:
    """The 8 x 8 cells of a 36h11 tag (its black border included), 0 black and 1 white, row 0 at
    the top as printed."""
    marker = cv2.aruco.generateImageMarker(
        cv2.aruco.getPredefinedDictionary(DICTIONARY), tag_id, 8, borderBits=1
    )
    return (marker > 127).astype(np.float64)


def _background(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A smooth, textured floor: no edge near a tag's to confuse it with."""
    return 90.0 + 40.0 * np.sin(u / 97.0) * np.cos(v / 71.0) + 0.04 * v


def _rays(camera: CameraIntrinsics, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Normalised image coordinates (x, y) of pixel positions, through the lens."""
    points = np.c_[u.ravel(), v.ravel()].astype(np.float64).reshape(-1, 1, 2)
    if np.any(camera.distortion):
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        normalised = cv2.undistortPoints(
            points, camera.matrix, camera.distortion, None, None, criteria=criteria
        )
    else:
        normalised = cv2.undistortPoints(points, camera.matrix, np.zeros(5))
    return normalised.reshape(-1, 2)


def _tag_values(tag: Tag, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth along the ray, printed value) where rays (x, y, 1) meet the tag's plate; depth inf
    where they miss it."""
    rotation, origin = tag.T_camera_tag[:3, :3], tag.T_camera_tag[:3, 3]
    normal = rotation[:, 2]
    rays = np.c_[xy, np.ones(len(xy))]
    facing = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (origin @ normal) / facing
    on_plane = depth[:, None] * rays - origin
    x, y = (on_plane @ rotation[:, 0]), (on_plane @ rotation[:, 1])
    s = tag.size_m
    plate = (np.abs(x) <= s * (0.5 + QUIET_ZONE)) & (np.abs(y) <= s * (0.5 + QUIET_ZONE))
    hit = plate & (depth > 0) & np.isfinite(depth)
    column = np.floor((x + s / 2) / (s / 8)).astype(int)
    row = np.floor((s / 2 - y) / (s / 8)).astype(int)  # Y up on the print, rows down
    inside = hit & (column >= 0) & (column < 8) & (row >= 0) & (row < 8)
    values = np.ones(len(xy))
    grid = cells(tag.tag_id)
    values[inside] = grid[row[inside], column[inside]]
    value = BLACK + (WHITE - BLACK) * values
    return np.where(hit, depth, np.inf), value


def _tag_box(camera: CameraIntrinsics, tag: Tag) -> tuple[int, int, int, int] | None:
    """The pixels the tag's plate may cover, (x0, y0, x1, y1), with a margin for the lens."""
    half = tag.size_m * (0.5 + QUIET_ZONE)
    edge = np.linspace(-half, half, 9)
    outline = np.concatenate(
        [np.c_[edge, np.full(9, half)], np.c_[edge, np.full(9, -half)]]
        + [np.c_[np.full(9, half), edge], np.c_[np.full(9, -half), edge]]
    )
    points = (tag.T_camera_tag @ np.c_[outline, np.zeros(len(outline)), np.ones(len(outline))].T).T
    if (points[:, 2] <= 0.05).any():
        return None
    projected, _ = cv2.projectPoints(
        points[:, :3], np.zeros(3), np.zeros(3), camera.matrix, camera.distortion
    )
    projected = projected.reshape(-1, 2)
    x0, y0 = np.floor(projected.min(axis=0)).astype(int) - 3
    x1, y1 = np.ceil(projected.max(axis=0)).astype(int) + 4
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width_px), min(y1, camera.height_px)
    return None if x1 <= x0 or y1 <= y0 else (x0, y0, x1, y1)


def render(
    camera: CameraIntrinsics,
    tags: list[Tag],
    faults: Faults = Faults(),
    samples: int = 8,
    occluder: np.ndarray | None = None,
) -> np.ndarray:
    """An 8-bit BGR image of the tags; ``occluder`` is a polygon (N, 2) in pixels painted dark
    over them (the arm in front of a tag)."""
    rng = np.random.default_rng(faults.seed)
    h, w = camera.height_px, camera.width_px
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    image = _background(u, v)
    for tag in tags:
        if float(tag.T_camera_tag[:3, 2] @ tag.T_camera_tag[:3, 3]) >= 0.0:
            continue  # its face turned away: the plate's back
        box = _tag_box(camera, tag)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        pv, pu = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        # stratified, jittered positions within each pixel's box [u - 0.5, u + 0.5)
        grid = (np.arange(samples) + 0.5) / samples - 0.5
        su = pu[..., None, None] + grid[None, None, None, :]
        sv = pv[..., None, None] + grid[None, None, :, None]
        jitter = rng.uniform(-0.5, 0.5, (2,) + su.shape[:2] + (samples, samples)) / samples
        su, sv = su + jitter[0], sv + jitter[1]
        depth, value = _tag_values(tag, _rays(camera, su, sv))
        behind = _background(su.ravel(), sv.ravel())
        # a nearer tag drawn earlier stays in front: compare with what is there
        sample = np.where(np.isfinite(depth), value, behind).reshape(su.shape)
        covered = np.isfinite(depth).reshape(su.shape).mean(axis=(2, 3))
        patch = sample.mean(axis=(2, 3))
        region = image[y0:y1, x0:x1]
        region[:] = np.where(covered > 0, patch, region)
    if occluder is not None:
        mask = np.zeros((h * 4, w * 4), np.uint8)
        cv2.fillPoly(mask, [np.round(occluder * 4 + 1.5).astype(np.int32)], 255)
        coverage = cv2.resize(mask.astype(np.float64) / 255, (w, h), interpolation=cv2.INTER_AREA)
        image = image * (1 - coverage) + 45.0 * coverage
    if faults.blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), faults.blur_px)
    if faults.motion_px > 0:  # the streak's kernel is the simulator's (a filter, not a renderer)
        kernel = motion_kernel(faults.motion_px, faults.motion_deg)
        image = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    image = image * faults.gain
    if faults.noise > 0:
        image = image + rng.normal(0.0, faults.noise, image.shape)
    gray = np.clip(np.round(image), 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if faults.jpeg_quality is not None:
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, faults.jpeg_quality])
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return bgr


def facing(distance_m: float, tilt_deg: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    """T_camera_tag: a tag ``distance_m`` ahead on the optical axis, its face towards the camera,
    turned by ``tilt_deg`` about its X axis and ``yaw_deg`` about its Y axis."""
    a, b = np.radians(tilt_deg), np.radians(yaw_deg)
    flip = np.diag([1.0, -1.0, -1.0])  # marker Z towards the camera, Y up in the image
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    T_camera_tag = np.eye(4)
    T_camera_tag[:3, :3] = flip @ rx @ ry
    T_camera_tag[:3, 3] = (0.0, 0.0, distance_m)
    return T_camera_tag
