"""Where to park the base (SPEC 2.6, the paper's section 3.3 and Figure 7).

The docking point relative to {T} depends only on RZ_T and the attachment, so
one docking solve gives joint {4}'s target for every {T} position; the map is
then one batched inverse kinematics. A {T} position is feasible when those
joint angles are inside their ranges, and recommended when, in addition,
theta2 is high enough for the camera to see {T} well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from console.core.docking import ArmPlanePose, DockingPlan, solve_docking_point
from console.core.kinematics import inverse_kinematics_batch
from console.core.model import Attachment, RobotModel

# Sampling step of X_T before each feasibility boundary is bisected (metres).
# Only features narrower than this could be missed; the joint-range limits
# are smooth in X_T.
_INTERVAL_SCAN_STEP_M = 0.005
_BISECTION_STEPS = 40  # 5 mm / 2**40: far below a micrometre


@dataclass(frozen=True)
class PlacementMap:
    """theta2 over a grid of {T} positions in {B} (the paper's Figure 7).

    Arrays are indexed [z, x]; ``theta2_rad`` is NaN where infeasible.
    """

    x_t_m: np.ndarray
    z_t_m: np.ndarray
    rz_t_rad: float
    theta2_rad: np.ndarray
    feasible: np.ndarray
    recommended: np.ndarray
    docking: DockingPlan  # solved with {T} at the origin: the offset applied to every cell


def docking_offset(robot: RobotModel, attachment: Attachment, rz_t_rad: float) -> DockingPlan:
    """The docking plan for {T} at the origin: joint {4} relative to {T}."""
    return solve_docking_point(robot, attachment, ArmPlanePose(0.0, 0.0, rz_t_rad))


def _feasibility(
    robot: RobotModel, offset: DockingPlan, x_t: np.ndarray, z_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta2, feasible, recommended) for {T} at (x_t, z_t); arrays broadcast."""
    ik = inverse_kinematics_batch(
        robot, x_t + offset.joint4.x_m, z_t + offset.joint4.z_m, offset.joint4.rz_rad
    )
    feasible = ik.reachable & offset.dockable
    theta2 = ik.joints_rad[..., 1]
    recommended = feasible & (theta2 >= robot.placement.recommended_min_theta2_rad)
    return np.where(feasible, theta2, np.nan), feasible, recommended


def placement_map(
    robot: RobotModel,
    attachment: Attachment,
    rz_t_rad: float,
    x_range_m: tuple[float, float] | None = None,
    z_range_m: tuple[float, float] | None = None,
    points: int | None = None,
) -> PlacementMap:
    """The Figure 7 map over a points x points grid (defaults from the robot config)."""
    settings = robot.placement
    x_range_m = x_range_m or settings.x_t_range_m
    z_range_m = z_range_m or settings.z_t_range_m
    points = points or settings.grid_points
    x_t = np.linspace(*x_range_m, points)
    z_t = np.linspace(*z_range_m, points)
    offset = docking_offset(robot, attachment, rz_t_rad)
    theta2, feasible, recommended = _feasibility(robot, offset, x_t[None, :], z_t[:, None])
    return PlacementMap(x_t, z_t, rz_t_rad, theta2, feasible, recommended, offset)


def tee_x_intervals(
    robot: RobotModel,
    attachment: Attachment,
    rz_t_rad: float,
    z_t_m: float,
    *,
    recommended: bool,
    offset: DockingPlan | None = None,
) -> list[tuple[float, float]]:
    """The X_T intervals (metres, ascending) where docking is feasible, or recommended, at height
    Z_T.

    Searched for {T} in front of {B} (X_T >= 0) up to the fully stretched
    arm, with every boundary bisected to well below a micrometre.
    """
    offset = offset or docking_offset(robot, attachment, rz_t_rad)
    arm = robot.arm
    x_max = arm.l2_m + arm.l3_m + arm.l4_m - offset.joint4.x_m
    if x_max <= 0.0:
        return []
    x = np.linspace(0.0, x_max, int(math.ceil(x_max / _INTERVAL_SCAN_STEP_M)) + 1)

    def inside(x_t: np.ndarray) -> np.ndarray:
        _, feasible, good = _feasibility(robot, offset, x_t, np.asarray(z_t_m))
        return good if recommended else feasible

    ok = inside(x)
    change = np.flatnonzero(ok[1:] != ok[:-1])
    a, b = x[change], x[change + 1]
    ok_a = ok[change]
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (a + b)
        same = inside(mid) == ok_a
        a, b = np.where(same, mid, a), np.where(same, b, mid)
    edges = 0.5 * (a + b)

    intervals: list[tuple[float, float]] = []
    start = 0.0 if ok[0] else None
    for edge, entering in zip(edges, ~ok_a):
        if entering:
            start = float(edge)
        elif start is not None:
            intervals.append((start, float(edge)))
            start = None
    if start is not None:
        intervals.append((start, float(x[-1])))
    return intervals


def widest(intervals: list[tuple[float, float]]) -> tuple[float, float] | None:
    return max(intervals, key=lambda iv: iv[1] - iv[0]) if intervals else None


class Band(StrEnum):
    """Which X_T band the base target is in the middle of."""

    RECOMMENDED = "recommended"  # the camera sees {T} well (theta2 high enough)
    FEASIBLE = "feasible"  # the change is possible, but no recommended band exists at this height


@dataclass(frozen=True)
class BaseTarget:
    """Where the base must be parked for a measured {T}, and how far it still is.

    ``T_base_target`` is the target base frame {B*} in the present {B}
    (4x4); the offsets are that pose's forward (+X), sideways (+Y) and yaw
    (about +Z) from the present pose. ``tee_target`` is {T} in the arm plane of
    {B*}. When no base position can dock, ``reachable`` is False, ``reason``
    says why and the pose fields are None.
    """

    reachable: bool
    reason: str | None
    tee_height_m: float  # Z_T: the floor does not let the base change it
    rz_t_rad: float | None  # {T}'s rotation about its Z axis, seen in {B*}'s arm plane
    tilt_rad: float  # {T}'s Z axis out of the floor plane: the base cannot correct this
    band: Band | None
    band_x_m: tuple[float, float] | None
    tee_target: ArmPlanePose | None
    T_base_target: np.ndarray | None
    forward_m: float | None
    sideways_m: float | None
    yaw_rad: float | None
    footprint_m: np.ndarray | None  # (4, 3) corners of the base footprint at {B*}, in {B}


def _unreachable(reason: str, height: float, rz: float | None, tilt: float) -> BaseTarget:
    return BaseTarget(
        False, reason, height, rz, tilt, None, None, None, None, None, None, None, None
    )


def base_target(robot: RobotModel, attachment: Attachment, T_base_tee: np.ndarray) -> BaseTarget:
    """Target base pose for a measured {T} in {B} (4x4), any slew angle, any yaw.

    The target {B*} puts {T} in its arm plane (y = 0) in the middle of the
    recommended X_T band, with {T}'s Z axis along -Y of {B*}: that is the
    direction of {W}'s Z axis (eq. 2), so {W} = {T} is possible there. {B*}
    stays on the floor ({B}'s X-Y plane), so Z_T does not change.
    """
    T_base_tee = np.asarray(T_base_tee, dtype=float)
    if T_base_tee.shape != (4, 4) or not np.isfinite(T_base_tee).all():
        raise ValueError(
            f"a measured {{T}} must be a finite 4x4 transform, got {T_base_tee.shape} "
            f"{T_base_tee.tolist()}"
        )
    position, x_axis, z_axis = T_base_tee[:3, 3], T_base_tee[:3, 0], T_base_tee[:3, 2]
    height = float(position[2])
    horizontal = math.hypot(z_axis[0], z_axis[1])
    tilt = math.atan2(abs(z_axis[2]), horizontal)
    if horizontal < 1e-9:
        return _unreachable(
            "{T}'s Z axis is vertical: the attachment is not lying on its side", height, None, tilt
        )

    # -Y of {B*} along the floor projection of {T}'s Z: (sin yaw, -cos yaw) = z_xy / |z_xy|.
    yaw = math.atan2(z_axis[0], -z_axis[1])
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    rz_t = math.atan2(x_axis[2], float(x_axis @ forward))

    offset = docking_offset(robot, attachment, rz_t)
    band, kind = (
        widest(tee_x_intervals(robot, attachment, rz_t, height, recommended=True, offset=offset)),
        Band.RECOMMENDED,
    )
    if band is None:
        band, kind = (
            widest(
                tee_x_intervals(robot, attachment, rz_t, height, recommended=False, offset=offset)
            ),
            Band.FEASIBLE,
        )
    if band is None:
        reason = (
            f"no base position can dock: {{T}} at height {height:.3f} m with RZ_T = "
            f"{math.degrees(rz_t):.1f} deg is out of the arm's range"
        )
        return _unreachable(reason, height, rz_t, tilt)

    x_target = 0.5 * (band[0] + band[1])
    origin = position[:2] - x_target * forward[:2]
    T_base_target = np.eye(4)
    T_base_target[:2, 0] = forward[:2]
    T_base_target[:2, 1] = (-math.sin(yaw), math.cos(yaw))
    T_base_target[:2, 3] = origin
    half_l, half_w = robot.placement.footprint_length_m / 2, robot.placement.footprint_width_m / 2
    corners = np.array(
        [
            [half_l, half_w, 0, 1],
            [half_l, -half_w, 0, 1],
            [-half_l, -half_w, 0, 1],
            [-half_l, half_w, 0, 1],
        ]
    )
    return BaseTarget(
        reachable=True,
        reason=None,
        tee_height_m=height,
        rz_t_rad=rz_t,
        tilt_rad=tilt,
        band=kind,
        band_x_m=band,
        tee_target=ArmPlanePose(x_target, height, rz_t),
        T_base_target=T_base_target,
        forward_m=float(origin[0]),
        sideways_m=float(origin[1]),
        yaw_rad=yaw,
        footprint_m=(corners @ T_base_target.T)[:, :3],
    )


def tee_at_rest_in_world(attachment: Attachment) -> np.ndarray:
    """T_world_tee: the attachment lying at rest in the console's world frame, which is anchored
    at it: {T} over the origin at its rest height, its Z axis along the world's -Y (the Y of a
    robot that faces +X to dock), turned RZ_T0 about it."""
    rz = attachment.rest_rz_rad
    T_world_tee = np.eye(4)
    T_world_tee[:3, :3] = [
        [math.cos(rz), -math.sin(rz), 0.0],
        [0.0, 0.0, -1.0],
        [math.sin(rz), math.cos(rz), 0.0],
    ]
    T_world_tee[:3, 3] = (0.0, 0.0, attachment.support_drop_m)
    return T_world_tee
