"""Where the stage's guidance is, in the world, for one tick: the shapes and their colours, with
no drawing library (numpy only).

The console's view draws them with viser (console/view/console_view.py), the export as
Foxglove's scene entities (console/recording/foxglove_view.py): one computation, so a recording
opened in Foxglove shows what the console showed. The world is the view's: the floor under the
attachment at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from console.core.directions import Closeness, closeness
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import RobotModel
from console.core.planner import DockingSolution
from console.core.stages import ALIGNING, Measures, Stage, Tolerances

WIREFRAME_RGB = (255, 255, 255)  # the paper's white assistance wireframe
SPHERE_RGB = (160, 60, 220)  # the paper's purple spheres
# wider than the arm at joints 3 and 4, so a sphere shows around the joint it waits for
SPHERE_RADIUS_M = 0.09
PATH_RGB = {
    "hitch": (60, 200, 255),
    "lift": (255, 220, 60),
    "edge": (255, 120, 230),  # magenta: apart from the orange quick-hitch
    "ellipse": (255, 60, 60),
}
TURN_RGB = (190, 255, 110)  # lime: apart from the yellow lift path beside it
# A ring round each joint target, in the arm plane, wider than the arm: it shows when the joint
# sits on the target (the sphere is then inside the arm), green on target, amber near.
RING_RADIUS_M = 0.17
TARGET_RGB = {
    Closeness.ON_TARGET: (40, 200, 90),
    Closeness.NEAR: (240, 170, 20),
    Closeness.FAR: SPHERE_RGB,
}
# guidance drawn greyed out when the data is not live: a slate, apart from the floor grid's greys
GREY_RGB = (150, 140, 185)
TURN_RADIUS_M = 0.35
TEE_MARKER_RGB = (255, 90, 170)
TEE_MARKER_RADIUS_M = 0.3  # larger than the attachment's width, so the ring shows around it
TEE_POST_ABOVE_M = 0.6  # the post rises this far above {T}, over the attachment
# The alignment paths lie in the arm plane, inside the quick-hitch and the attachment (whose side
# faces are within 0.2 m of it, assets/shapes), which would hide them. They are drawn on a plane
# this far to the robot's right instead, the side the alignment view looks from: seen from there,
# square to the arm plane, each line falls where it is in the plane, and nothing is in front of it.
PATH_SIDE_OFFSET_M = 0.3


def segments(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """A polyline (N, 3) as line segments (N - 1 or N, 2, 3)."""
    ends = np.roll(points, -1, axis=0) if closed else points[1:]
    starts = points if closed else points[:-1]
    return np.stack([starts, ends], axis=1).astype(np.float32)


def circle(
    centre: np.ndarray,
    radius_m: float,
    normal: np.ndarray,
    start: np.ndarray | None = None,
    sweep_rad: float = 2 * math.pi,
    points: int = 48,
) -> np.ndarray:
    """Points (points, 3) on a circle (or an arc of ``sweep_rad`` from direction ``start``) about
    ``normal``."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    u = (
        np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        if start is None
        else np.asarray(start, float)
    )
    u = u - (u @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    t = np.linspace(0.0, sweep_rad, points)
    return np.asarray(centre) + radius_m * (np.outer(np.cos(t), u) + np.outer(np.sin(t), v))


def arm_plane(points_xz: np.ndarray) -> np.ndarray:
    """(x, z) of an arm plane as 3D points of its base frame."""
    return np.c_[points_xz[:, 0], np.zeros(len(points_xz)), points_xz[:, 1]]


def transform(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Points (N, 3) of frame b in frame a."""
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def yaw(angle_rad: float) -> np.ndarray:
    """A turn about Z, 4x4."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    return T


def tee_marker(tee_world_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """{T} dropped onto the floor, to read against the band: (the ring's segments on the floor
    under it, the post's from the floor to above {T})."""
    floor = np.array([tee_world_m[0], tee_world_m[1], 0.008])
    ring = circle(floor, TEE_MARKER_RADIUS_M, np.array([0.0, 0.0, 1.0]))
    post = np.array([floor, tee_world_m + (0.0, 0.0, TEE_POST_ABOVE_M)])
    return segments(ring, closed=True), segments(post)


@dataclass(frozen=True)
class HeldGuidance:
    """The guidance of the last live tick: drawn greyed where it was while the data is lost."""

    stage: Stage
    solution: DockingSolution
    T_base_tee: np.ndarray | None


def in_force(
    held: HeldGuidance | None,
    stage: Stage,
    live: bool,
    solution: DockingSolution | None,
    T_base_tee: np.ndarray | None,
) -> tuple[HeldGuidance | None, DockingSolution | None, np.ndarray | None]:
    """(what to hold from now, the plan to draw, {T} in {B} to draw it for). The tag lost or the
    link stale: the last live guidance stays where it was, greyed (the world is anchored at the
    attachment, which has not moved), until the stage changes or the data returns."""
    if live:  # live guidance rests on a usable solution
        return HeldGuidance(stage, solution, T_base_tee), solution, T_base_tee
    if solution is None and held is not None and held.stage is stage:
        return held, held.solution, held.T_base_tee
    return held, solution, T_base_tee


@dataclass(frozen=True)
class GuidanceGeometry:
    """The guidance of one tick in the world (None: not drawn). ``live`` False: the last live
    guidance, held where it was, to be drawn greyed."""

    live: bool
    T_world_target: np.ndarray | None = None  # {B*}, where the base is to stand
    wireframe: np.ndarray | None = None  # segments (n, 2, 3): the footprint at {B*}
    parked: bool = False  # the base in the wireframe within tolerance: drawn green
    T_world_band: np.ndarray | None = None  # initialization: Figure 7's band, along its X ...
    band_x_m: tuple[float, float] | None = None  # ... between these
    tee_m: np.ndarray | None = None  # initialization: {T}'s origin
    spheres_m: np.ndarray | None = None  # preparation: (2, 3) joint 3 and 4 targets
    sphere_closeness: tuple[Closeness, Closeness] = (Closeness.FAR, Closeness.FAR)
    rings: tuple[np.ndarray | None, np.ndarray | None] = (None, None)  # segments round each
    goal_joints_rad: np.ndarray | None = None  # preparation: the arm's target, at {B*}
    paths: dict[str, np.ndarray | None] = field(
        default_factory=lambda: dict.fromkeys(PATH_RGB)
    )  # alignment: segments of each path, beside the arm plane
    turn: np.ndarray | None = None  # alignment: segments of the joint-4 turn still to go
    angle_left_rad: float | None = None

    def sphere_rgb(self, k: int) -> tuple[int, int, int]:
        return TARGET_RGB[self.sphere_closeness[k]] if self.live else GREY_RGB


def guidance_geometry(
    robot: RobotModel,
    tolerances: Tolerances,
    stage: Stage,
    live: bool,
    measures: Measures | None,
    solution: DockingSolution | None,
    T_world_base: np.ndarray,
    T_world_hitch: np.ndarray,
    p_world_tee: np.ndarray | None,
) -> GuidanceGeometry:
    """The shapes for ``stage`` from the plan in force (``solution``: the live one, or the one
    held while the data is lost) and the stage's measures."""
    target = None
    if solution is not None and solution.base_target.reachable:
        target = solution.base_target
    initializing = stage is Stage.INITIALIZATION
    if target is None:  # no base position to show: {T} alone, where the camera sees it
        return GuidanceGeometry(live, tee_m=p_world_tee if initializing else None)
    plan, goal_ik = solution.plan, solution.ik
    T_world_target = T_world_base @ target.T_base_target
    outline = segments(transform(T_world_base, target.footprint_m), closed=True)
    m = measures
    parked = (
        m is not None
        and math.hypot(*m.base_offsets[:2]) <= tolerances.base_m
        and abs(m.base_offsets[2]) <= tolerances.base_yaw_rad
    )
    preparing = stage is Stage.PREPARATION and goal_ik is not None and goal_ik.reachable
    spheres = rings = goal_joints = None
    near = (Closeness.FAR, Closeness.FAR)
    if preparing:
        goal_joints = np.array(goal_ik.joints_rad)
        goal = forward_kinematics(robot.arm, goal_joints)
        spheres = np.array(
            [
                transform(T_world_target, goal[FRAME_NAMES.index(name), :3, 3][None, :])[0]
                for name in ("3", "4")
            ]
        )
        if m is not None:
            near = tuple(
                closeness(error, tolerances.sphere_m, tolerances.near_factor)
                for error in m.sphere_errors_m
            )
        rings = tuple(
            segments(circle(centre, RING_RADIUS_M, T_world_target[:3, 1]), closed=True)
            for centre in spheres
        )
    paths = dict.fromkeys(PATH_RGB)
    turn = angle_left = None
    if stage in ALIGNING and plan is not None:
        aside = -PATH_SIDE_OFFSET_M * T_world_target[:3, 1]  # to {B*}'s right
        for name, xz in (
            ("hitch", plan.hitch_path_m),
            ("lift", plan.lift_path_m),
            ("edge", plan.edge_arc_m),
            ("ellipse", plan.collision_ellipse_m),
        ):
            points = transform(T_world_target, arm_plane(xz)) + aside
            paths[name] = segments(points, closed=name == "ellipse")
        if m is not None:  # the joint-4 turn still to go: {W}'s X axis round to {T}'s
            angle_left = m.angle_left_rad
            arc = circle(
                T_world_hitch[:3, 3] + aside,
                TURN_RADIUS_M,
                T_world_hitch[:3, 2],
                T_world_hitch[:3, 0],
                angle_left,
                32,
            )
            turn = segments(arc)
    return GuidanceGeometry(
        live,
        T_world_target,
        outline,
        parked,
        T_world_base @ yaw(target.yaw_rad) if initializing else None,
        target.band_x_m if initializing else None,
        p_world_tee if initializing else None,
        spheres,
        near if live else (Closeness.FAR, Closeness.FAR),
        rings if rings is not None else (None, None),
        goal_joints,
        paths,
        turn,
        angle_left,
    )
