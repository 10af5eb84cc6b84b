"""Forward and inverse kinematics of the demolition robot (SPEC 2.1, 2.2).

Forward kinematics composes the explicit matrices of the paper's eq. (1)-(2),
vectorised over any number of configurations. Inverse kinematics solves the
arm plane (theta1 = 0) for a joint-{4} position and pitch, and says what is
wrong when the target cannot be reached.

Angles are radians and lengths metres throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from console.core.model import JOINT_NAMES, RANGE_TOLERANCE_RAD, ArmGeometry, RobotModel
from console.core.numerics import wrap_angle

FRAME_NAMES: tuple[str, ...] = ("1", "2", "3", "4", "5", "W")


def _rz_translate(theta: np.ndarray, x: float) -> np.ndarray:
    """[[c, -s, 0, x], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]: the form of T_2_3, T_3_4 and
    T_4_5 (the paper's 2_3T, 3_4T, 4_5T)."""
    c, s = np.cos(theta), np.sin(theta)
    t = np.zeros(theta.shape + (4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 3] = c, -s, x
    t[..., 1, 0], t[..., 1, 1] = s, c
    t[..., 2, 2] = t[..., 3, 3] = 1.0
    return t


def joint1_in_base(arm: ArmGeometry, theta1: np.ndarray) -> np.ndarray:
    """T_base_1 (the paper's B_1T): slew about {B}'s Z, raised by l1."""
    t = _rz_translate(theta1, 0.0)
    t[..., 2, 3] = arm.l1_m
    return t


def joint2_in_joint1(arm: ArmGeometry, theta2: np.ndarray) -> np.ndarray:
    """T_1_2 (the paper's 1_2T): the arm plane is {1}'s X-Z plane; {2}'s Z axis is -Y of {1}."""
    c, s = np.cos(theta2), np.sin(theta2)
    t = np.zeros(theta2.shape + (4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 3] = c, -s, arm.l2_m
    t[..., 1, 2] = -1.0
    t[..., 2, 0], t[..., 2, 1] = s, c
    t[..., 3, 3] = 1.0
    return t


def hitch_in_joint5(arm: ArmGeometry, shape: tuple[int, ...]) -> np.ndarray:
    """T_5_hitch (the paper's 5_WT): {W} at (wx, -wy, 0) in {5}, same orientation."""
    t = np.broadcast_to(np.eye(4), shape + (4, 4)).copy()
    t[..., 0, 3], t[..., 1, 3] = arm.wx_m, -arm.wy_m
    return t


def forward_kinematics(arm: ArmGeometry, joints_rad: np.ndarray) -> np.ndarray:
    """T_base_i (the paper's B_iT) of frames {1}..{5} and {W} for configurations of shape (..., 5).

    Returns shape (..., 6, 4, 4), frames in ``FRAME_NAMES`` order.
    """
    q = np.asarray(joints_rad, dtype=float)
    if q.shape[-1] != 5:
        raise ValueError(f"joints must have 5 angles on the last axis, got shape {q.shape}")
    if q.ndim == 1:
        return _one_configuration(arm, q)
    steps = (
        joint1_in_base(arm, q[..., 0]),
        joint2_in_joint1(arm, q[..., 1]),
        _rz_translate(q[..., 2], arm.l3_m),
        _rz_translate(q[..., 3], arm.l4_m),
        _rz_translate(q[..., 4], arm.l5_m),
        hitch_in_joint5(arm, q.shape[:-1]),
    )
    frames = np.empty(q.shape[:-1] + (6, 4, 4))
    pose = steps[0]
    frames[..., 0, :, :] = pose
    for i, step in enumerate(steps[1:], start=1):
        pose = pose @ step
        frames[..., i, :, :] = pose
    return frames


def _one_configuration(arm: ArmGeometry, q: np.ndarray) -> np.ndarray:
    """forward_kinematics of one configuration, shape (6, 4, 4): the same matrices, written out
    from Python floats (the batched form's array set-up is most of its time for one: about half
    as long here, 27 against 48 us, and the console's 100 Hz tick runs it several times)."""
    (c1, c2, c3, c4, c5), (s1, s2, s3, s4, s5) = (
        [math.cos(float(a)) for a in q],
        [math.sin(float(a)) for a in q],
    )
    steps = np.array(
        [
            [[c1, -s1, 0.0, 0.0], [s1, c1, 0.0, 0.0], [0.0, 0.0, 1.0, arm.l1_m], _LAST_ROW],
            [[c2, -s2, 0.0, arm.l2_m], [0.0, 0.0, -1.0, 0.0], [s2, c2, 0.0, 0.0], _LAST_ROW],
            [[c3, -s3, 0.0, arm.l3_m], [s3, c3, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], _LAST_ROW],
            [[c4, -s4, 0.0, arm.l4_m], [s4, c4, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], _LAST_ROW],
            [[c5, -s5, 0.0, arm.l5_m], [s5, c5, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], _LAST_ROW],
            [
                [1.0, 0.0, 0.0, arm.wx_m],
                [0.0, 1.0, 0.0, -arm.wy_m],
                [0.0, 0.0, 1.0, 0.0],
                _LAST_ROW,
            ],
        ]
    )
    frames = np.empty((6, 4, 4))
    pose = frames[0] = steps[0]
    for i in range(1, 6):
        pose = frames[i] = pose @ steps[i]
    return frames


_LAST_ROW = (0.0, 0.0, 0.0, 1.0)


def joint4_in_arm_plane(arm: ArmGeometry, joints_rad: np.ndarray) -> np.ndarray:
    """(X4, Z4, RZ4) of SPEC 2.1 for theta1 = 0, shape (..., 3); RZ4 = theta2 + theta3 + theta4."""
    q = np.asarray(joints_rad, dtype=float)
    t2, t23 = q[..., 1], q[..., 1] + q[..., 2]
    x4 = arm.l2_m + arm.l3_m * np.cos(t2) + arm.l4_m * np.cos(t23)
    z4 = arm.l1_m + arm.l3_m * np.sin(t2) + arm.l4_m * np.sin(t23)
    return np.stack([x4, z4, t23 + q[..., 3]], axis=-1)


@dataclass(frozen=True)
class Violation:
    """Why a target is not reachable: a joint out of its range, or out of the arm's reach."""

    joint: str | None  # a JOINT_NAMES entry, or None for the arm's reach
    excess: float  # radians beyond the range (signed: >0 above max), or metres beyond reach
    message: str


@dataclass(frozen=True)
class IKSolution:
    """Joint angles for a joint-{4} target, or why there are none.

    ``joints_rad`` is set only when the target is reachable: an unreachable
    target never comes with angles that someone might drive to.
    """

    joints_rad: tuple[float, float, float, float, float] | None
    violations: tuple[Violation, ...]

    @property
    def reachable(self) -> bool:
        return self.joints_rad is not None


def _reach_violation(distance_m: float, arm: ArmGeometry) -> Violation:
    far, near = arm.l3_m + arm.l4_m, abs(arm.l3_m - arm.l4_m)
    if distance_m > far:
        excess = distance_m - far
        text = (
            f"target is out of the arm's reach: {excess * 1000:.0f} mm beyond the fully "
            "stretched arm"
        )
    else:
        excess = distance_m - near
        text = f"target is out of the arm's reach: {-excess * 1000:.0f} mm too close to joint 2"
    return Violation(joint=None, excess=excess, message=text)


def _range_violation(name: str, angle: float, excess: float, robot: RobotModel) -> Violation:
    joint = robot.joint_range(name)
    side, limit = (
        ("above its maximum", joint.upper_rad)
        if excess > 0
        else ("below its minimum", joint.lower_rad)
    )
    text = (
        f"{name} = {math.degrees(angle):.1f} deg is {side} {math.degrees(limit):.1f} deg "
        f"by {math.degrees(abs(excess)):.1f} deg"
    )
    return Violation(joint=name, excess=excess, message=text)


def inverse_kinematics(robot: RobotModel, x4_m: float, z4_m: float, rz4_rad: float) -> IKSolution:
    """Joint angles for joint {4} at (x4, z4) with link-4 pitch rz4 in the arm plane (eq. 10-24).

    Scalar twin of :func:`inverse_kinematics_batch` written with ``math``: one
    target must cost microseconds (SPEC 7), which numpy's per-call overhead
    does not allow. A test keeps the two in agreement.
    """
    arm = robot.arm
    if not (math.isfinite(x4_m) and math.isfinite(z4_m) and math.isfinite(rz4_rad)):
        return IKSolution(
            None,
            (
                Violation(
                    None, math.nan, f"target is not a finite pose: ({x4_m}, {z4_m}, {rz4_rad})"
                ),
            ),
        )
    dx, dz = x4_m - arm.l2_m, z4_m - arm.l1_m
    c3 = (dx * dx + dz * dz - arm.l3_m**2 - arm.l4_m**2) / (2.0 * arm.l3_m * arm.l4_m)
    if not -1.0 <= c3 <= 1.0:
        return IKSolution(None, (_reach_violation(math.hypot(dx, dz), arm),))
    s3 = -math.sqrt(1.0 - c3 * c3)  # the elbow root theta3 < 0 is the one inside the range
    theta3 = math.atan2(s3, c3)
    theta2 = wrap_angle(math.atan2(dz, dx) - math.atan2(arm.l4_m * s3, arm.l3_m + arm.l4_m * c3))
    theta4 = wrap_angle(rz4_rad - theta2 - theta3)
    joints = (0.0, theta2, theta3, theta4, robot.hitch.docking_angle_rad)
    violations = tuple(
        _range_violation(name, angle, excess, robot)
        for name, angle, joint in zip(JOINT_NAMES, joints, robot.joint_ranges)
        if (excess := joint.excess_rad(angle)) != 0.0
    )
    return IKSolution(None if violations else joints, violations)


@dataclass(frozen=True)
class IKBatch:
    """Inverse kinematics of many targets at once.

    ``joints_rad`` (N, 5) is NaN where the target is out of reach;
    ``range_excess_rad`` (N, 5) is the signed excess per joint (0 inside);
    ``reach_excess_m`` (N,) is 0 inside the reach, else metres beyond it
    (+inf for a target that is not finite).
    """

    joints_rad: np.ndarray
    range_excess_rad: np.ndarray
    reach_excess_m: np.ndarray

    @property
    def reachable(self) -> np.ndarray:
        return (self.reach_excess_m == 0.0) & np.all(self.range_excess_rad == 0.0, axis=-1)


def inverse_kinematics_batch(
    robot: RobotModel, x4_m: np.ndarray, z4_m: np.ndarray, rz4_rad: np.ndarray
) -> IKBatch:
    """:func:`inverse_kinematics` over arrays of targets (any broadcastable shapes)."""
    arm = robot.arm
    dx = np.asarray(x4_m, dtype=float) - arm.l2_m
    dz = np.asarray(z4_m, dtype=float) - arm.l1_m
    rz4 = np.asarray(rz4_rad, dtype=float)
    dx, dz, rz4 = np.broadcast_arrays(dx, dz, rz4)
    finite = np.isfinite(dx) & np.isfinite(dz) & np.isfinite(rz4)
    if not finite.all():  # keep NaN and inf out of the arithmetic; they are unreachable
        dx, dz, rz4 = (np.where(finite, v, 0.0) for v in (dx, dz, rz4))
    c3 = (dx * dx + dz * dz - arm.l3_m**2 - arm.l4_m**2) / (2.0 * arm.l3_m * arm.l4_m)
    inside = np.abs(c3) <= 1.0
    distance = np.hypot(dx, dz)
    far, near = arm.l3_m + arm.l4_m, abs(arm.l3_m - arm.l4_m)
    reach_excess = np.where(inside, 0.0, np.where(c3 > 1.0, distance - far, distance - near))
    reach_excess = np.where(finite, reach_excess, np.inf)
    inside &= finite
    c3 = np.where(inside, c3, np.nan)
    s3 = -np.sqrt(1.0 - c3 * c3)
    theta3 = np.arctan2(s3, c3)
    theta2 = wrap_angle(np.arctan2(dz, dx) - np.arctan2(arm.l4_m * s3, arm.l3_m + arm.l4_m * c3))
    theta4 = wrap_angle(rz4 - theta2 - theta3)
    theta1 = np.where(inside, 0.0, np.nan)
    theta5 = np.where(inside, robot.hitch.docking_angle_rad, np.nan)
    joints = np.stack([theta1, theta2, theta3, theta4, theta5], axis=-1)
    lower = np.array([j.lower_rad for j in robot.joint_ranges])
    upper = np.array([j.upper_rad for j in robot.joint_ranges])
    above, below = joints > upper + RANGE_TOLERANCE_RAD, joints < lower - RANGE_TOLERANCE_RAD
    excess = np.where(above, joints - upper, np.where(below, joints - lower, 0.0))
    return IKBatch(joints_rad=joints, range_excess_rad=excess, reach_excess_m=reach_excess)
