"""The attachment's pose from the two tags, independent of the camera's mounting (SPEC 2.7, eq. 3).

The camera sees the reference tag {R} on the quick-hitch and the positioning
tag on the attachment. T_hitch_tee = T_hitch_reference . T_camera_reference^-1
. T_camera_tee, where T_hitch_reference is a calibrated constant of the
quick-hitch and T_camera_reference, T_camera_tee come from the camera (each
tag's pose times the tag's constant offset on its part). Then
T_base_tee = T_base_hitch(theta) . T_hitch_tee: the camera's own mounting
never enters.

Transforms are named T_a_b (the pose of b in a) and functions that return
one <b>_in_<a>.
"""

from __future__ import annotations

import numpy as np

from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import LINK_NAMES, MountedFrame, RobotModel, TagPlate
from console.core.transforms import inverse_transform, rpy_matrix


def frame_in_link(frame: MountedFrame) -> np.ndarray:
    """T_link_frame: a fixed frame in its link's frame, 4x4."""
    T_link_frame = np.eye(4)
    T_link_frame[:3, :3] = rpy_matrix(*frame.rpy_rad)
    T_link_frame[:3, 3] = frame.position_m
    return T_link_frame


def reference_in_hitch(robot: RobotModel) -> np.ndarray:
    """T_hitch_reference: the reference tag {R} in {W}, from the config (a calibrated constant of
    the quick-hitch)."""
    if robot.reference_tag.frame.link != LINK_NAMES[5]:
        raise ValueError("the reference tag must be on the quick-hitch for W_T_R to be constant")
    frames = forward_kinematics(robot.arm, np.zeros(5))  # any pose: {W} is fixed on {5}
    T_five_hitch = (
        inverse_transform(frames[FRAME_NAMES.index("5")]) @ frames[FRAME_NAMES.index("W")]
    )
    return inverse_transform(T_five_hitch) @ frame_in_link(robot.reference_tag.frame)


def part_in_camera(T_camera_tag: np.ndarray, tag: TagPlate) -> np.ndarray:
    """T_camera_part from the tag's pose in the camera and the tag's constant place on its
    part."""
    return T_camera_tag @ inverse_transform(frame_in_link(tag.frame))


def tee_in_hitch(
    T_hitch_reference: np.ndarray, T_camera_reference: np.ndarray, T_camera_tee: np.ndarray
) -> np.ndarray:
    """Eq. (3): T_hitch_tee = T_hitch_reference . T_camera_reference^-1 . T_camera_tee."""
    return T_hitch_reference @ inverse_transform(T_camera_reference) @ T_camera_tee


def tee_in_base(robot: RobotModel, joints_rad: np.ndarray, T_hitch_tee: np.ndarray) -> np.ndarray:
    """T_base_tee = T_base_hitch(theta) . T_hitch_tee."""
    return forward_kinematics(robot.arm, joints_rad)[FRAME_NAMES.index("W")] @ T_hitch_tee
