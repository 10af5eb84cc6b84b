"""A synthetic camera: tags warped into an image of a plausible scene at known poses (tests, simulator).

The scene is a floor seen from the robot, with texture so a detector has
something else to look at; each tag is its printed plate (the black 36h11
square on a white quiet zone) projected through the pinhole camera. Blur,
noise and lighting can be turned up to test what the detector survives.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.detect import DICTIONARY
from console.camera.intrinsics import CameraIntrinsics

QUIET_ZONE = 0.2  # white border on each side, as a fraction of the tag's edge (the printed plates)
_CELLS = 10  # 36h11: 6 x 6 data cells, a black border cell and a white one around each side


@dataclass(frozen=True)
class SceneTag:
    tag_id: int
    size_m: float  # the black square's edge
    camera_to_tag: np.ndarray  # C_T_tag, OpenCV marker frame (Z out of the face)


@dataclass(frozen=True)
class Lighting:
    gain: float = 1.0  # scales the whole image (dim < 1 < bright)
    blur_px: float = 0.0  # Gaussian sigma: focus or motion
    noise: float = 0.0  # Gaussian sigma, grey levels
    seed: int = 0


def plate_image(tag_id: int, cell_px: int = 24) -> np.ndarray:
    """The printed plate: the tag (with its black border) on a white quiet zone, grey levels."""
    marker_px = 8 * cell_px  # 6 data cells and a black border cell on each side
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(DICTIONARY), tag_id, marker_px, borderBits=1)
    margin = int(round(QUIET_ZONE * marker_px))
    return cv2.copyMakeBorder(marker, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)


def _background(camera: CameraIntrinsics, rng: np.random.Generator) -> np.ndarray:
    h, w = camera.height_px, camera.width_px
    rows = np.linspace(70.0, 150.0, h)[:, None]  # darker far away, lighter near the floor in front
    image = np.repeat(rows, w, axis=1)
    blobs = cv2.resize(rng.normal(0.0, 12.0, (h // 16 + 1, w // 16 + 1)), (w, h), interpolation=cv2.INTER_CUBIC)
    return image + blobs


def render(camera: CameraIntrinsics, tags: list[SceneTag], lighting: Lighting = Lighting()) -> np.ndarray:
    """An 8-bit BGR image of the scene with the tags, as the camera would see it (no lens distortion)."""
    rng = np.random.default_rng(lighting.seed)
    image = _background(camera, rng)
    for tag in sorted(tags, key=lambda t: -t.camera_to_tag[2, 3]):  # far ones first
        plate = plate_image(tag.tag_id)
        half = tag.size_m * (0.5 + QUIET_ZONE)
        corners = np.array([[-half, half, 0, 1], [half, half, 0, 1], [half, -half, 0, 1], [-half, -half, 0, 1]])
        in_camera = (tag.camera_to_tag @ corners.T).T[:, :3]
        if (in_camera[:, 2] <= 0.05).any():
            continue  # behind the camera
        projected = (camera.matrix @ in_camera.T).T
        pixels = (projected[:, :2] / projected[:, 2:]).astype(np.float32)
        n = plate.shape[0] - 1
        source = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float32)
        homography = cv2.getPerspectiveTransform(source, pixels)
        size = (camera.width_px, camera.height_px)
        warped = cv2.warpPerspective(plate.astype(np.float64), homography, size, flags=cv2.INTER_LINEAR)
        mask = cv2.warpPerspective(np.ones_like(plate, dtype=np.float64), homography, size, flags=cv2.INTER_LINEAR)
        shade = 0.75 + 0.25 * abs(float(tag.camera_to_tag[2, 2]))  # a plate facing the camera is lit fully
        image = image * (1.0 - mask) + warped * shade * mask
    image *= lighting.gain
    if lighting.blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), lighting.blur_px)
    if lighting.noise > 0:
        image = image + rng.normal(0.0, lighting.noise, image.shape)
    gray = np.clip(image, 0, 255).astype(np.uint8)
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
