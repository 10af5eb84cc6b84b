"""The attachment's pose from the two tags, independent of the camera's mounting (SPEC 2.7, eq. 3).

The camera sees the reference tag {R} on the quick-hitch and the positioning
tag on the attachment. W_T_T = W_T_R . (C_T_R)^-1 . C_T_T, where W_T_R is a
calibrated constant of the quick-hitch and C_T_R, C_T_T come from the camera
(each tag's pose times the tag's constant offset on its part). Then
B_T_T = B_T_W(theta) . W_T_T: the camera's own mounting never enters.
"""

from __future__ import annotations

import math

import numpy as np

from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import LINK_NAMES, MountedFrame, RobotModel, TagPlate


def rpy_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """URDF's rpy: R = Rz(yaw) Ry(pitch) Rx(roll), about fixed axes."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def mounted_transform(frame: MountedFrame) -> np.ndarray:
    """A fixed frame in its link's frame, 4x4."""
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*frame.rpy_rad)
    t[:3, 3] = frame.position_m
    return t


def inverse_transform(t: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4x4 transform: (R, p) -> (R^T, -R^T p)."""
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def hitch_to_reference(robot: RobotModel) -> np.ndarray:
    """W_T_R: the reference tag in {W}, from the config (a calibrated constant of the quick-hitch)."""
    if robot.reference_tag.frame.link != LINK_NAMES[5]:
        raise ValueError("the reference tag must be on the quick-hitch for W_T_R to be constant")
    five_to_hitch = forward_kinematics(robot.arm, np.zeros(5))
    hitch_in_five = (
        inverse_transform(five_to_hitch[FRAME_NAMES.index("5")])
        @ five_to_hitch[FRAME_NAMES.index("W")]
    )
    return inverse_transform(hitch_in_five) @ mounted_transform(robot.reference_tag.frame)


def part_from_tag(camera_to_tag: np.ndarray, tag: TagPlate) -> np.ndarray:
    """C_T_part from the tag's pose in the camera and the tag's constant place on its part."""
    return camera_to_tag @ inverse_transform(mounted_transform(tag.frame))


def tee_in_hitch(
    hitch_to_ref: np.ndarray, camera_to_ref: np.ndarray, camera_to_tee: np.ndarray
) -> np.ndarray:
    """Eq. (3): W_T_T = W_T_R . (C_T_R)^-1 . C_T_T."""
    return hitch_to_ref @ inverse_transform(camera_to_ref) @ camera_to_tee


def tee_in_base(robot: RobotModel, joints_rad: np.ndarray, hitch_to_tee: np.ndarray) -> np.ndarray:
    """B_T_T = B_T_W(theta) . W_T_T."""
    return forward_kinematics(robot.arm, joints_rad)[FRAME_NAMES.index("W")] @ hitch_to_tee


def rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """The inverse of :func:`rpy_matrix` (pitch in [-pi/2, pi/2])."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: put all the turn in yaw
        return 0.0, pitch, math.atan2(-float(r[0, 1]), float(r[1, 1]))
    return (
        math.atan2(float(r[2, 1]), float(r[2, 2])),
        pitch,
        math.atan2(float(r[1, 0]), float(r[0, 0])),
    )
