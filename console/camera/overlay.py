"""The guidance drawn on the camera image (issue 16): what the 3D scene shows, where the camera
sees it.

Points the planner gives in the base frame {B} are projected through the
camera's pose {C} in {B}, worked out from the reference tag on the
quick-hitch and the joints (eq. 3's chain: {B} -> {W} by the kinematics,
{W} -> {R} by the hitch's geometry, {R} -> {C} by the tag's pose), and its
intrinsics. It needs no calibration of where the camera is mounted, and it
follows a camera that was knocked. Per stage: the assistance wireframe on
the floor (initialization); the joint 3 and 4 targets (preparation); {W}'s
path to {T} (range and angle alignment); and {T}, the docking spot, always.
Drawn where the camera's work runs, on the full image, before it is scaled
for the panel.
"""

from __future__ import annotations

import cv2
import numpy as np

from console.camera.intrinsics import CameraIntrinsics
from console.camera.labels import Label
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import RobotModel
from console.core.planner import DockingSolution
from console.core.stages import ALIGNING, Stage
from console.core.transforms import inverse_transform

NEAREST_M = 0.05  # points closer to the camera than this (or behind it) are not drawn
# BGR, as the 3D scene's (console/view/console_view.py): white wireframe, purple targets, cyan
# path, pink {T}
WIREFRAME_BGR = (255, 255, 255)
TARGET_BGR = (220, 60, 160)
PATH_BGR = (255, 200, 60)
TEE_BGR = (170, 90, 255)
TARGET_RADIUS_M = 0.09  # the 3D scene's spheres
# the labels' ranks (console.camera.labels): the docking spot's before the targets'
TEE_RANK, TARGET_RANK = 0, 1


def project(
    points_base: np.ndarray, T_base_camera: np.ndarray, camera: CameraIntrinsics
) -> np.ndarray:
    """Pixels (N, 2) of points (N, 3) of {B}, through the lens (its distortion too); NaN where
    a point is behind the camera or within NEAREST_M of it."""
    points = np.asarray(points_base, float).reshape(-1, 3)
    T_camera_base = inverse_transform(T_base_camera)
    in_camera = points @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
    pixels, _ = cv2.projectPoints(
        in_camera, np.zeros(3), np.zeros(3), camera.matrix, camera.distortion
    )
    pixels = pixels.reshape(-1, 2)
    pixels[in_camera[:, 2] < NEAREST_M] = np.nan
    return pixels


def _polyline(out: np.ndarray, pixels: np.ndarray, colour, width: int, closed: bool) -> None:
    """The segments whose both ends are in front of the camera."""
    n = len(pixels)
    for i in range(n if closed else n - 1):
        a, b = pixels[i], pixels[(i + 1) % n]
        if np.isfinite(a).all() and np.isfinite(b).all():
            cv2.line(out, _px(a), _px(b), colour, width, cv2.LINE_AA)


def _px(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def arm_plane_points(T_base_target: np.ndarray, points_xz: np.ndarray) -> np.ndarray:
    """(x, z) of the target base's arm plane as points (N, 3) of {B}."""
    local = np.c_[points_xz[:, 0], np.zeros(len(points_xz)), points_xz[:, 1]]
    return local @ T_base_target[:3, :3].T + T_base_target[:3, 3]


def draw_guidance(
    out: np.ndarray,
    camera: CameraIntrinsics,
    T_base_camera: np.ndarray,
    robot: RobotModel,
    stage: Stage | None,
    solution: DockingSolution | None,
    T_base_tee: np.ndarray | None,
    line: int = 1,
) -> list[Label]:
    """The stage's guidance on the BGR image ``out``, in place (``line``: the stroke's unit, px),
    and the labels of what it drew, for the caller to lay out with the image's others
    (console.camera.labels). Nothing where the camera's pose or the plan is not known."""
    labels: list[Label] = []
    target = None if solution is None else solution.base_target
    reachable = target is not None and target.reachable
    if stage is Stage.INITIALIZATION and reachable and target.footprint_m is not None:
        corners = project(target.footprint_m, T_base_camera, camera)
        _polyline(out, corners, WIREFRAME_BGR, 3 * line, closed=True)
    if (
        stage is Stage.PREPARATION
        and reachable
        and solution.ik is not None
        and solution.ik.reachable
    ):
        frames = forward_kinematics(robot.arm, np.array(solution.ik.joints_rad))
        for name in ("3", "4"):
            centre_target = frames[FRAME_NAMES.index(name), :3, 3]
            centre = target.T_base_target[:3, :3] @ centre_target + target.T_base_target[:3, 3]
            (pixel,) = project(centre[None, :], T_base_camera, camera)
            if not np.isfinite(pixel).all():
                continue
            depth = float((inverse_transform(T_base_camera) @ np.r_[centre, 1.0])[2])
            radius = max(4, int(round(camera.fx_px * TARGET_RADIUS_M / depth)))
            cv2.circle(out, _px(pixel), radius, TARGET_BGR, 2 * line, cv2.LINE_AA)
            at = pixel + radius * np.sqrt(0.5)  # the circle's lower right
            labels.append(Label(f"joint {name} target", tuple(at), TARGET_BGR, TARGET_RANK))
    if stage in ALIGNING and reachable and solution.plan is not None:
        path = arm_plane_points(target.T_base_target, solution.plan.hitch_path_m)
        _polyline(out, project(path, T_base_camera, camera), PATH_BGR, 2 * line, closed=False)
    if T_base_tee is not None:
        (tee,) = project(T_base_tee[:3, 3][None, :], T_base_camera, camera)
        if np.isfinite(tee).all():
            size = 10 * line
            x, y = _px(tee)
            cv2.line(out, (x - size, y), (x + size, y), TEE_BGR, 2 * line, cv2.LINE_AA)
            cv2.line(out, (x, y - size), (x, y + size), TEE_BGR, 2 * line, cv2.LINE_AA)
            cv2.circle(out, (x, y), size // 2, TEE_BGR, line, cv2.LINE_AA)
            # Hershey has no braces
            labels.append(Label("T: docking spot", (float(x), float(y)), TEE_BGR, TEE_RANK))
    return labels
