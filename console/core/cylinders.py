"""Where the hydraulic cylinders are: their pivots and pin-to-pin lengths for a configuration.

The pivots are defined once, in the robot config; the meshes, the view (which
stretches each cylinder between its pivots) and the sensor adapter (which
turns a measured length back into a joint angle) all use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from console.core.kinematics import forward_kinematics
from console.core.model import JOINT_NAMES, LINK_NAMES, ArmGeometry, Cylinder, RobotModel
from console.core.transforms import inverse_transform


def link_frames(arm: ArmGeometry, joints_rad: np.ndarray) -> np.ndarray:
    """T_base_link of every link in ``LINK_NAMES`` order ({B} itself, then {1}..{5}); shape
    (..., 6, 4, 4)."""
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


def cylinder_poses(
    robot: RobotModel, joints_rad: np.ndarray, frames: np.ndarray | None = None
) -> tuple[CylinderPose, ...]:
    """Every cylinder's pins in {B} for configurations of shape (..., 5) (``frames``: their
    link_frames, if known)."""
    frames = link_frames(robot.arm, joints_rad) if frames is None else frames
    return tuple(
        CylinderPose(
            c,
            _point_on(frames, c.barrel_link, c.barrel_pivot_m),
            _point_on(frames, c.rod_link, c.rod_pivot_m),
        )
        for c in robot.cylinders
    )


def segment_frames(
    barrel_pin_m: np.ndarray, rod_pin_m: np.ndarray, plane_normal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """4x4 frames of barrels and their rods (pins of shape (..., 3)), each at its own pin with X
    towards the other.

    The barrel and rod meshes lie along +X from their pin, so these frames
    stretch a cylinder to its measured length. Z is the arm-plane normal
    (made orthogonal to X), which keeps the pair from spinning about its axis.
    Every cylinder in one go: the view poses them all on every sensor tick.
    """
    barrel_pin_m, rod_pin_m = (
        np.asarray(barrel_pin_m, dtype=float),
        np.asarray(rod_pin_m, dtype=float),
    )
    axis = rod_pin_m - barrel_pin_m
    x = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    normal = np.asarray(plane_normal, dtype=float)
    z = normal - np.sum(normal * x, axis=-1, keepdims=True) * x
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    barrel = np.zeros(x.shape[:-1] + (4, 4))
    barrel[..., :3, 0], barrel[..., :3, 1], barrel[..., :3, 2] = x, y, z
    barrel[..., :3, 3], barrel[..., 3, 3] = barrel_pin_m, 1.0
    rod = barrel.copy()
    rod[..., :3, 0], rod[..., :3, 1] = -x, -y  # z x (-x) = -y
    rod[..., :3, 3] = rod_pin_m
    return barrel, rod


@dataclass(frozen=True)
class CylinderTriangle:
    """The triangle of a cylinder's two pins and its joint's axis, in the joint's own frame.

    With the pin on the joint's parent link at (rho_p, psi_p) and the pin on
    its child link at (rho_c, psi_c), polar about the axis at theta = 0, and
    dz their offset along the axis, the pin-to-pin length is
    L^2 = A - B cos(theta - phase), A = rho_p^2 + rho_c^2 + dz^2,
    B = 2 rho_p rho_c, phase = psi_p - psi_c (law of cosines).
    """

    cylinder: Cylinder
    joint_index: int  # 1..4 for theta2..theta5
    a_m2: float
    b_m2: float
    phase_rad: float
    branch: float  # +1 or -1: which side of the axis the pins keep over the joint's range
    range_mid_rad: float


def cylinder_triangle(robot: RobotModel, cylinder: Cylinder) -> CylinderTriangle:
    index = JOINT_NAMES.index(cylinder.joint)
    parent, child = LINK_NAMES[index], LINK_NAMES[index + 1]
    zero = link_frames(robot.arm, np.zeros(5))
    # the joint's fixed part, theta = 0
    T_parent_child = inverse_transform(zero[index]) @ zero[index + 1]
    pins = {cylinder.barrel_link: cylinder.barrel_pivot_m, cylinder.rod_link: cylinder.rod_pivot_m}
    p = inverse_transform(T_parent_child) @ np.array([*pins[parent], 1.0])
    c = np.array(pins[child])
    rho_p, rho_c = float(np.hypot(p[0], p[1])), float(np.hypot(c[0], c[1]))
    phase = math.atan2(p[1], p[0]) - math.atan2(c[1], c[0])
    joint = robot.joint_ranges[index]
    mid = 0.5 * (joint.lower_rad + joint.upper_rad)
    # Length and angle map one to one only while the triangle does not fold flat inside the range.
    sides = {math.sin(a - phase) > 0.0 for a in np.linspace(joint.lower_rad, joint.upper_rad, 721)}
    if len(sides) > 1:
        raise ValueError(
            f"cylinder {cylinder.name}: its pins pass through the joint axis line within "
            f"{cylinder.joint}'s range, "
            "so one length means two angles; move a pivot"
        )
    return CylinderTriangle(
        cylinder=cylinder,
        joint_index=index,
        a_m2=rho_p**2 + rho_c**2 + float(p[2] - c[2]) ** 2,
        b_m2=2.0 * rho_p * rho_c,
        phase_rad=phase,
        branch=1.0 if math.sin(mid - phase) >= 0.0 else -1.0,
        range_mid_rad=mid,
    )


def cylinder_length_m(triangle: CylinderTriangle, theta_rad: float) -> float:
    """Pin-to-pin length for a joint angle (the inverse of :func:`joint_angle_rad`; the
    simulator's)."""
    return math.sqrt(triangle.a_m2 - triangle.b_m2 * math.cos(theta_rad - triangle.phase_rad))


def joint_angle_rad(triangle: CylinderTriangle, length_m: float) -> float | None:
    """The joint angle for a pin-to-pin length, on the branch of the joint's range; None if no
    triangle closes."""
    c = (triangle.a_m2 - length_m * length_m) / triangle.b_m2
    if not -1.0 <= c <= 1.0:
        return None
    theta = triangle.phase_rad + triangle.branch * math.acos(c)
    # the joint's own turn: nearest to the middle of its range
    return triangle.range_mid_rad + math.remainder(theta - triangle.range_mid_rad, 2 * math.pi)
