"""Where the hydraulic cylinders are: their pivots and pin-to-pin lengths for a configuration.

The pivots are defined once, in the robot config; the meshes, the view (which
stretches each cylinder between its pivots) and the sensor adapter (which
turns a measured length back into a joint angle) all use them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.core.kinematics import forward_kinematics
from console.core.model import LINK_NAMES, ArmGeometry, Cylinder, RobotModel


def link_frames(arm: ArmGeometry, joints_rad: np.ndarray) -> np.ndarray:
    """B_T of every link in ``LINK_NAMES`` order ({B} itself, then {1}..{5}); shape (..., 6, 4, 4)."""
    q = np.asarray(joints_rad, dtype=float)
    frames = np.empty(q.shape[:-1] + (len(LINK_NAMES), 4, 4))
    frames[..., 0, :, :] = np.eye(4)
    frames[..., 1:, :, :] = forward_kinematics(arm, q)[..., :5, :, :]
    return frames


@dataclass(frozen=True)
class CylinderPose:
    """A cylinder's two pins in {B} (metres) and the length between them."""

    cylinder: Cylinder
    barrel_pin_m: np.ndarray  # (..., 3)
    rod_pin_m: np.ndarray  # (..., 3)

    @property
    def length_m(self) -> np.ndarray:
        return np.linalg.norm(self.rod_pin_m - self.barrel_pin_m, axis=-1)


def _point_on(frames: np.ndarray, link: str, point_m: tuple[float, float, float]) -> np.ndarray:
    frame = frames[..., LINK_NAMES.index(link), :, :]
    return frame[..., :3, :3] @ np.asarray(point_m) + frame[..., :3, 3]


def cylinder_poses(robot: RobotModel, joints_rad: np.ndarray) -> tuple[CylinderPose, ...]:
    """Every cylinder's pins in {B} for configurations of shape (..., 5)."""
    frames = link_frames(robot.arm, joints_rad)
    return tuple(
        CylinderPose(c, _point_on(frames, c.barrel_link, c.barrel_pivot_m), _point_on(frames, c.rod_link, c.rod_pivot_m))
        for c in robot.cylinders
    )


def segment_frames(barrel_pin_m: np.ndarray, rod_pin_m: np.ndarray, plane_normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 frames of a barrel and its rod, each at its own pin with X towards the other pin.

    The barrel and rod meshes lie along +X from their pin, so these frames
    stretch a cylinder to its measured length. Z is the arm-plane normal
    (made orthogonal to X), which keeps the pair from spinning about its axis.
    """
    axis = np.asarray(rod_pin_m, dtype=float) - np.asarray(barrel_pin_m, dtype=float)
    x = axis / np.linalg.norm(axis)
    z = np.asarray(plane_normal, dtype=float) - (np.asarray(plane_normal) @ x) * x
    z /= np.linalg.norm(z)
    barrel = np.eye(4)
    barrel[:3, :3] = np.c_[x, np.cross(z, x), z]
    barrel[:3, 3] = barrel_pin_m
    rod = np.eye(4)
    rod[:3, :3] = np.c_[-x, np.cross(z, -x), z]
    rod[:3, 3] = rod_pin_m
    return barrel, rod
