"""A synthetic camera: tags warped into an image of a plausible scene at known poses (tests,
simulator).

The scene is a floor seen from the robot, with texture so a detector has
something else to look at; each tag is its printed plate (the black 36h11
square on a white quiet zone) projected through the pinhole camera, then
bent by the lens's distortion if the intrinsics have one. Focus blur, a
motion streak, noise and lighting can be turned up to test what the detector
survives.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.intrinsics import CameraIntrinsics
from console.camera.tag_drawing import (
    CHARUCO_SQUARE_M,
    CHARUCO_SQUARES,
    QUIET_ZONE,
    charuco_board,
    plate_image,
)
from console.core.compensation import frame_in_link
from console.core.cylinders import link_frames
from console.core.model import LINK_NAMES, Attachment, RobotModel
from console.core.transforms import inverse_transform

UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SceneTag:
    tag_id: int
    size_m: float  # the black square's edge
    T_camera_tag: np.ndarray  # the OpenCV marker frame (Z out of the face) in the camera


@dataclass(frozen=True)
class Lighting:
    """What the light and the camera do to the picture, besides the lens's distortion (which
    is the intrinsics')."""

    gain: float = 1.0  # scales the whole image (dim < 1 < bright)
    blur_px: float = 0.0  # Gaussian sigma: focus
    noise: float = 0.0  # Gaussian sigma, grey levels
    seed: int = 0
    motion_px: float = 0.0  # a straight motion blur this long ...
    motion_deg: float = 0.0  # ... along this image direction (0: to the right, 90: down)


def _background(camera: CameraIntrinsics, rng: np.random.Generator) -> np.ndarray:
    h, w = camera.height_px, camera.width_px
    rows = np.linspace(70.0, 150.0, h)[:, None]  # darker far away, lighter near the floor in front
    image = np.repeat(rows, w, axis=1)
    blobs = cv2.resize(
        rng.normal(0.0, 12.0, (h // 16 + 1, w // 16 + 1)), (w, h), interpolation=cv2.INTER_CUBIC
    )
    return image + blobs


def motion_kernel(length_px: float, direction_deg: float) -> np.ndarray:
    """A straight streak of ``length_px`` along ``direction_deg``, antialiased, summing to 1."""
    size = (int(np.ceil(length_px)) | 1) + 2
    fine = 8
    kernel = np.zeros((size * fine, size * fine), np.float64)
    centre = (size * fine - 1) / 2
    d = np.array([np.cos(np.radians(direction_deg)), np.sin(np.radians(direction_deg))])
    ends = [centre - length_px * fine / 2 * d, centre + length_px * fine / 2 * d]
    start, end = (tuple(int(v) for v in np.round(p * 16)) for p in ends)
    cv2.line(kernel, start, end, 1.0, thickness=1, lineType=cv2.LINE_AA, shift=4)
    kernel = cv2.resize(kernel, (size, size), interpolation=cv2.INTER_AREA)
    return kernel / kernel.sum()


@functools.lru_cache(maxsize=4)
def _lens_maps(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, int]:
    """For each pixel of the distorted image, where the pinhole (undistorted) picture has it,
    and the margin (px) that picture needs around the frame to hold all of them."""
    h, w = camera.height_px, camera.width_px
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    points = np.c_[u.ravel(), v.ravel()].reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
    ideal = cv2.undistortPoints(
        points, camera.matrix, camera.distortion, None, None, camera.matrix, criteria=criteria
    ).reshape(h, w, 2)
    outside = max(
        0.0,
        -ideal[..., 0].min(),
        -ideal[..., 1].min(),
        ideal[..., 0].max() - (w - 1),
        ideal[..., 1].max() - (h - 1),
    )
    margin = int(np.ceil(outside)) + 2
    return (
        (ideal[..., 0] + margin).astype(np.float32),
        (ideal[..., 1] + margin).astype(np.float32),
        margin,
    )


def _pinhole(camera: CameraIntrinsics) -> tuple[CameraIntrinsics, int]:
    """The camera whose pinhole picture is drawn: the same one, or for a lens with distortion
    one without it, its frame grown by the margin the lens reaches beyond."""
    if not np.any(camera.distortion):
        return camera, 0
    margin = _lens_maps(camera)[2]
    return (
        dataclasses.replace(
            camera,
            width_px=camera.width_px + 2 * margin,
            height_px=camera.height_px + 2 * margin,
            cx_px=camera.cx_px + margin,
            cy_px=camera.cy_px + margin,
            distortion_coefficients=(0.0,) * len(camera.distortion_coefficients),
        ),
        margin,
    )


def _through_lens(image: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """The pinhole picture (drawn by _pinhole's camera) as the lens bends it."""
    if not np.any(camera.distortion):
        return image
    map_x, map_y, _ = _lens_maps(camera)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _finish(image: np.ndarray, lighting: Lighting, rng: np.random.Generator) -> np.ndarray:
    """The lighting applied (gain, blur, motion, then noise), as 8-bit BGR."""
    image = image * lighting.gain
    if lighting.blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), lighting.blur_px)
    if lighting.motion_px > 0:
        kernel = motion_kernel(lighting.motion_px, lighting.motion_deg)
        image = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    if lighting.noise > 0:
        image = image + rng.normal(0.0, lighting.noise, image.shape)
    return cv2.cvtColor(np.clip(image, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


# Tags are drawn at this many samples per pixel each way and averaged down: a
# plain warp aliases the tag's edges and biases its corners by tenths of a pixel.
SUPERSAMPLING = 4


def _draw_quad(image: np.ndarray, plate: np.ndarray, pixels: np.ndarray, shade: float) -> None:
    """Composite a picture whose outer corners land at ``pixels`` (4, 2), antialiased, in place."""
    h, w = image.shape
    x0, y0 = np.floor(pixels.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(pixels.max(axis=0)).astype(int) + 3
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return
    s = SUPERSAMPLING
    # image pixel u (centre at u, box [u - 0.5, u + 0.5)) -> supersampled s (u - x0 + 0.5) - 0.5
    to_fine = np.array(
        [[s, 0.0, s * (0.5 - x0) - 0.5], [0.0, s, s * (0.5 - y0) - 0.5], [0.0, 0.0, 1.0]]
    )
    fine = (to_fine @ np.c_[pixels, np.ones(4)].T).T[:, :2].astype(np.float32)
    # the picture's outer edges, not its corner pixels' centres
    right, bottom = plate.shape[1] - 0.5, plate.shape[0] - 0.5
    source = np.array(
        [[-0.5, -0.5], [right, -0.5], [right, bottom], [-0.5, bottom]], dtype=np.float32
    )
    homography = cv2.getPerspectiveTransform(source, fine)
    size = (s * (x1 - x0), s * (y1 - y0))
    warped = cv2.warpPerspective(plate.astype(np.float32), homography, size, flags=cv2.INTER_LINEAR)
    mask = cv2.warpPerspective(
        np.ones(plate.shape, np.float32), homography, size, flags=cv2.INTER_LINEAR
    )
    warped = cv2.resize(warped, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    mask = cv2.resize(mask, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    roi = image[y0:y1, x0:x1]
    roi[:] = roi * (1.0 - mask) + warped * shade


def render(
    camera: CameraIntrinsics, tags: list[SceneTag], lighting: Lighting = Lighting()
) -> np.ndarray:
    """An 8-bit BGR image of the scene with the tags, as the camera would see it, through its
    lens's distortion (drawn through the pinhole, then bent: resampled once)."""
    rng = np.random.default_rng(lighting.seed)
    lens = camera
    camera, _ = _pinhole(lens)
    image = _background(camera, rng)
    for tag in sorted(tags, key=lambda t: -t.T_camera_tag[2, 3]):  # far ones first
        half = tag.size_m * (0.5 + QUIET_ZONE)
        corners = np.array(
            [[-half, half, 0, 1], [half, half, 0, 1], [half, -half, 0, 1], [-half, -half, 0, 1]]
        )
        in_camera = (tag.T_camera_tag @ corners.T).T[:, :3]
        if (in_camera[:, 2] <= 0.05).any():
            continue  # behind the camera
        if float(tag.T_camera_tag[:3, 2] @ tag.T_camera_tag[:3, 3]) >= 0.0:
            continue  # its face turned away: the camera sees the plate's back
        projected = (camera.matrix @ in_camera.T).T
        # a plate facing the camera is lit fully
        shade = 0.75 + 0.25 * abs(float(tag.T_camera_tag[2, 2]))
        _draw_quad(image, plate_image(tag.tag_id), projected[:, :2] / projected[:, 2:], shade)
    return _finish(_through_lens(image, lens), lighting, rng)


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray = UP) -> np.ndarray:
    """T_frame_camera: a camera at ``position`` looking at ``target`` (both in one frame), as an
    OpenCV optical frame (Z along the view, X right, Y down)."""
    z = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T_frame_camera = np.eye(4)
    T_frame_camera[:3, :3] = np.c_[x, np.cross(z, x), z]
    T_frame_camera[:3, 3] = position
    return T_frame_camera


def docking_scene(
    robot: RobotModel,
    joints_rad: np.ndarray,
    attachments: list[tuple[Attachment, np.ndarray]],
    T_base_camera: np.ndarray,
) -> list[SceneTag]:
    """The tags a camera at ``T_base_camera`` sees: the quick-hitch's ({R}'s) at ``joints_rad``, and
    each attachment's tags, the attachments given as (attachment, T_base_tee). (render leaves out
    a tag whose face is turned away.)"""
    T_camera_base = inverse_transform(T_base_camera)
    frames = link_frames(robot.arm, joints_rad)
    tags = [
        SceneTag(
            plate.tag_id,
            plate.size_m,
            T_camera_base @ frames[LINK_NAMES.index(plate.frame.link)] @ frame_in_link(plate.frame),
        )
        for plate in robot.reference_tags
    ]
    for attachment, T_base_tee in attachments:
        for plate in attachment.tags:
            tags.append(
                SceneTag(
                    plate.tag_id,
                    plate.size_m,
                    T_camera_base @ T_base_tee @ frame_in_link(plate.frame),
                )
            )
    return tags


def render_board(
    camera: CameraIntrinsics, T_camera_board: np.ndarray, lighting: Lighting = Lighting()
) -> np.ndarray:
    """The ChArUco board (its corner 0 at the board frame's origin, X along its columns) as the
    camera sees it."""
    columns, rows = CHARUCO_SQUARES
    px_per_square = 80
    board = charuco_board().generateImage(
        (columns * px_per_square, rows * px_per_square), marginSize=0, borderBits=1
    )
    w, h = columns * CHARUCO_SQUARE_M, rows * CHARUCO_SQUARE_M
    # cv2's board frame: origin at the top-left corner, X right, Y down the image of the board
    corners = np.array([[0, 0, 0, 1], [w, 0, 0, 1], [w, h, 0, 1], [0, h, 0, 1]])
    in_camera = (T_camera_board @ corners.T).T[:, :3]
    projected = (camera.matrix @ in_camera.T).T
    rng = np.random.default_rng(lighting.seed)
    image = _background(camera, rng)
    _draw_quad(image, board, projected[:, :2] / projected[:, 2:], 1.0)
    return _finish(image, lighting, rng)
