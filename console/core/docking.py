"""The optimal docking point of joint {4}: the paper's Algorithm 1 as corrected in SPEC 2.5.

Geometry of the arm plane (X forward, Z up, angles from X towards Z):

- candidates: joint {4} on the circle of radius r_W about {T}, at angle alpha
  in [pi/2, pi] (above and behind {T});
- {W} turns about joint {4} on that circle while joint {4} rotates;
- during angle alignment {T} is lifted: it turns clockwise about the support
  point S by dtheta_T from 0 towards -max_lift, until {W}'s X axis is parallel
  to {T}'s X axis;
- distance error d = max over that lift of |x_T - x_W| at equal height;
- the quick-hitch edge (radius r_b about joint {4}) sweeps a quarter turn
  clockwise from the direction of {T}; the sweep over alpha stops at the first
  candidate whose edge arc touches the coupling's collision ellipse;
- the optimum is the swept candidate with the smallest d.

Every extremum and crossing is refined to well below a micrometre; nothing is
limited by a sampling step. All work is done with {T} at the origin, so the
docking point relative to {T} depends only on RZ_T and the attachment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from console.core.model import Attachment, RobotModel, hitch_vector
from console.core.numerics import unit_vector, wrap_angle, zoom_extremum, zoom_first_crossing
from console.core.transforms import rotation_exp

# Points in the drawn paths; the drawing does not need more.
PATH_POINTS = 64
# First, shared sampling of the lift when searching the distance error's
# maximum. |x_T - x_W| can have two humps of nearly equal height (and a peak
# at the lift's end); at 0.12 deg steps the wrong hump can win by < 1e-6 m.
LIFT_GRID_POINTS = 257
_PATH_FRACTION = np.linspace(0.0, 1.0, PATH_POINTS)
_PATH_FRACTION.flags.writeable = False


@dataclass(frozen=True)
class ArmPlanePose:
    """A frame in the arm plane of {B}: position (x, z) in metres, turn about the plane normal."""

    x_m: float
    z_m: float
    rz_rad: float


@dataclass(frozen=True)
class DockingGeometry:
    """What Algorithm 1 needs for one attachment at one resting angle, with {T} at the origin."""

    hitch_radius_m: float  # r_W
    hitch_angle_rad: float  # beta
    hitch_axis_lead_rad: float  # theta5 - beta: {W}'s X axis ahead of its radius (~pi/2, SPEC 2.3)
    edge_radius_m: float  # r_b
    reserve_angle_rad: float
    max_lift_rad: float
    rz_t_rad: float
    support_m: np.ndarray  # S, shape (2,)
    support_radius_m: float  # A_R
    tee_about_support_rad: float  # angle of {T} seen from S before the lift
    ellipse_centre_m: np.ndarray  # shape (2,)
    ellipse_semi_axes_m: tuple[float, float]
    lift_grid_rad: np.ndarray  # dtheta_T from -max_lift to 0, LIFT_GRID_POINTS
    lift_grid_m: np.ndarray  # {T} at those lift angles, shape (LIFT_GRID_POINTS, 2)


def rotation_2d(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def support_point(attachment: Attachment, rz_t_rad: float) -> np.ndarray:
    """S relative to {T}: (A_X, -A_Z) at rest, turned with the attachment by RZ_T - RZ_T0."""
    at_rest = np.array([attachment.support_run_m, -attachment.support_drop_m])
    return rotation_2d(rz_t_rad - attachment.rest_rz_rad) @ at_rest


def support_in_tee(attachment: Attachment) -> np.ndarray:
    """S in {T}'s own frame (x, y, z = 0 in the arm plane): where the attachment rests on the
    floor, a point of its body (:func:`support_point` turns with RZ_T as the body does)."""
    c, s = math.cos(-attachment.rest_rz_rad), math.sin(-attachment.rest_rz_rad)
    x, z = attachment.support_run_m, -attachment.support_drop_m
    return np.array([c * x - s * z, s * x + c * z, 0.0])


def tee_carried_by_hitch(
    attachment: Attachment,
    T_base_tee_seen: np.ndarray,
    p_base_hitch: np.ndarray,
    height_above_hitch_m: float = 0.0,
) -> tuple[np.ndarray, float]:
    """{T} in {B} once the docked quick-hitch has lifted the attachment on from where it was
    last seen (``T_base_tee_seen``), its upper shaft held by {W} at ``p_base_hitch``: the
    attachment turned about its support point S, about {T}'s Z (the arm-plane normal), until
    {T} is at {W}'s height (plus ``height_above_hitch_m``: where the shaft sits in the hook, as
    last seen), on the branch nearest {W} (SPEC 2.5: the hook lifts the shaft; what the two
    then lie apart along the floor is the distance error d). Returns the pose and d (m), the
    distance from {T} to that point: beyond the hook's play the hitch has let go. {W} higher
    than {T} can be lifted: {T} at the top of its circle."""
    T = np.asarray(T_base_tee_seen, dtype=float)
    hitch = np.asarray(p_base_hitch, dtype=float) + [0.0, 0.0, height_above_hitch_m]
    axis = T[:3, 2]
    support = (T @ np.array([*support_in_tee(attachment), 1.0]))[:3]
    was = T[:3, 3] - support
    u = was - axis * (axis @ was)  # {T} about S in the lift's plane ...
    v = np.cross(axis, u)  # ... and a quarter turn on
    # the height of {T} turned by d: S_z + (axial part)_z + cos(d) u_z + sin(d) v_z = hitch z
    a, b = float(u[2]), float(v[2])
    c = float(hitch[2] - support[2] - (was - u)[2])
    amplitude, phase = math.hypot(a, b), math.atan2(b, a)
    spread = math.acos(max(-1.0, min(1.0, c / amplitude))) if amplitude > 1e-9 else 0.0

    def carried(turn_rad: float) -> np.ndarray:
        turn = rotation_exp(axis * turn_rad)
        pose = np.eye(4)
        pose[:3, :3] = turn @ T[:3, :3]
        pose[:3, 3] = support + turn @ was
        return pose

    poses = [carried(phase + spread), carried(phase - spread)]
    best = min(poses, key=lambda pose: float(np.linalg.norm(pose[:3, 3] - hitch)))
    return best, float(np.linalg.norm(best[:3, 3] - hitch))


def docking_geometry(robot: RobotModel, attachment: Attachment, rz_t_rad: float) -> DockingGeometry:
    if not math.isfinite(rz_t_rad):
        raise ValueError(f"RZ_T must be a finite angle, got {rz_t_rad}")
    rz_t_rad = float(wrap_angle(rz_t_rad))  # every comparison below is between wrapped angles
    hitch = hitch_vector(robot.arm, robot.hitch.docking_angle_rad)
    support = support_point(attachment, rz_t_rad)
    centre = rotation_2d(rz_t_rad) @ np.asarray(attachment.coupling_centre_m)
    tee_about_support = math.atan2(-support[1], -support[0])
    lift_grid = np.linspace(-robot.max_lift_rad, 0.0, LIFT_GRID_POINTS)
    return DockingGeometry(
        hitch_radius_m=hitch.radius_m,
        hitch_angle_rad=hitch.angle_rad,
        hitch_axis_lead_rad=robot.hitch.docking_angle_rad - hitch.angle_rad,
        edge_radius_m=robot.hitch.edge_radius_m,
        reserve_angle_rad=robot.hitch.reserve_angle_rad,
        max_lift_rad=robot.max_lift_rad,
        rz_t_rad=rz_t_rad,
        support_m=support,
        support_radius_m=attachment.support_radius_m,
        tee_about_support_rad=tee_about_support,
        ellipse_centre_m=centre,
        ellipse_semi_axes_m=attachment.coupling_semi_axes_m,
        lift_grid_rad=lift_grid,
        lift_grid_m=support
        + attachment.support_radius_m * unit_vector(tee_about_support + lift_grid),
    )


def lift_path(g: DockingGeometry, lift_rad: np.ndarray) -> np.ndarray:
    """{T} during the lift (eq. 9): S + A_R (cos, sin)(theta_T0 + dtheta_T); shape (..., 2)."""
    return g.support_m + g.support_radius_m * unit_vector(g.tee_about_support_rad + lift_rad)


def lifted_tee(T_world_tee: np.ndarray, geometry: DockingGeometry, lift_rad: float) -> np.ndarray:
    """{T} in the world after turning by lift_rad about the support point, in its arm plane."""
    if lift_rad == 0.0:
        return T_world_tee
    tee_xz = lift_path(geometry, np.array(lift_rad))
    c, s = math.cos(lift_rad), math.sin(lift_rad)
    turn = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # about -Y of the world = {T}'s Z
    lifted = T_world_tee.copy()
    lifted[:3, :3] = turn @ T_world_tee[:3, :3]
    lifted[0, 3], lifted[2, 3] = T_world_tee[0, 3] + tee_xz[0], T_world_tee[2, 3] + tee_xz[1]
    return lifted


def alignment_lift_angle(g: DockingGeometry, joint4: np.ndarray) -> np.ndarray:
    """dtheta_T at which angle alignment is complete, in [-max_lift, 0], per joint-{4} position.

    {W} at the height of {T} sits at angle phi on its circle, with
    sin(phi) = (z_T - Z4) / r_W, and its X axis points along phi + lead,
    lead = theta5 - beta (pi/2 to 3e-5 rad: the tangent of SPEC 2.3).
    Alignment means phi + lead = RZ_T + u, i.e. with mu = RZ_T - lead:
    A_R sin(theta_T0 + u) - r_W sin(mu + u) = Z4 - S_z and cos(mu + u) >= 0,
    a sinusoid a cos u + b sin u = C, solved in closed form. The first root
    reached from u = 0 downwards ends the lift; without one the lift runs to
    -max_lift.
    """
    a_r, r_w = g.support_radius_m, g.hitch_radius_m
    theta0, mu = g.tee_about_support_rad, g.rz_t_rad - g.hitch_axis_lead_rad
    a = a_r * math.sin(theta0) - r_w * math.sin(mu)
    b = a_r * math.cos(theta0) - r_w * math.cos(mu)
    amplitude, phase = math.hypot(a, b), math.atan2(b, a)
    ratio = (joint4[..., 1] - g.support_m[1]) / amplitude
    spread = np.arccos(np.minimum(np.maximum(ratio, -1.0), 1.0))
    roots = wrap_angle(phase + _BOTH_ROOTS.reshape((2,) + (1,) * spread.ndim) * spread)  # (2, ...)
    ok = (
        (np.abs(ratio) <= 1.0)
        & (roots <= 0.0)
        & (roots >= -g.max_lift_rad)
        & (np.cos(mu + roots) >= 0.0)
    )
    end = np.max(np.where(ok, roots, -g.max_lift_rad), axis=0)
    # Already aligned (or past it) before lifting: {W}'s axis leads {T}'s at u = 0.
    phi0 = np.arcsin(np.minimum(np.maximum(-joint4[..., 1] / r_w, -1.0), 1.0))
    return np.where(wrap_angle(phi0 - mu) >= 0.0, 0.0, end)


_BOTH_ROOTS = np.array([1.0, -1.0])


def distance_error_along_lift(
    g: DockingGeometry, joint4: np.ndarray, lift_rad: np.ndarray
) -> np.ndarray:
    """|x_T - x_W| at equal height for each lift angle; +inf where {W} cannot reach {T}'s height.

    ``joint4`` (..., 2) broadcasts against ``lift_rad`` with the lift on a
    last axis of its own. Written out rather than through :func:`lift_path`
    and :func:`hitch_x_at_height` because it is the innermost loop of the solve.
    """
    angle = g.tee_about_support_rad + lift_rad
    x_t = g.support_m[0] + g.support_radius_m * np.cos(angle)
    dz = g.support_m[1] + g.support_radius_m * np.sin(angle) - joint4[..., 1:2]
    radicand = g.hitch_radius_m**2 - dz * dz
    x_w = joint4[..., 0:1] + np.sqrt(np.maximum(radicand, 0.0))
    return np.where(radicand >= 0.0, np.abs(x_t - x_w), np.inf)


def max_distance_error(
    g: DockingGeometry, joint4: np.ndarray, *, refine: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(d, dtheta_T at the end of the lift) for joint-{4} positions of shape (..., 2).

    d is the maximum of the distance error over the lift, located precisely
    (it usually lies inside the lift, where coarse sampling lowers it, but
    may be at the end of the lift). {T}'s lift path is the same for every
    candidate, so the first look uses the lift grid of :class:`DockingGeometry`;
    two zoom rounds about its best sample leave the argument within ~3e-5 rad,
    and the lift's own end is a candidate of its own. Without ``refine`` the
    grid's best stands (low by at most ~1e-6 m: enough to rank candidates).
    d is +inf where {W}'s circle cannot reach {T}'s height.
    """
    end = alignment_lift_angle(g, joint4)
    dz = g.lift_grid_m[:, 1] - joint4[..., 1:2]
    radicand = g.hitch_radius_m**2 - dz * dz
    d = np.abs(g.lift_grid_m[:, 0] - joint4[..., 0:1] - np.sqrt(np.maximum(radicand, 0.0)))
    d = np.where(radicand >= 0.0, d, np.inf)
    d = np.where(g.lift_grid_rad >= end[..., None], d, -np.inf)
    d_end = distance_error_along_lift(g, joint4, end[..., None])[..., 0]
    unreachable = (np.max(d, axis=-1) == np.inf) | (d_end == np.inf)
    if not refine:
        return np.where(unreachable, np.inf, np.maximum(np.max(d, axis=-1), d_end)), end
    step = g.max_lift_rad / (LIFT_GRID_POINTS - 1)
    best = g.lift_grid_rad[np.argmax(d, axis=-1)]
    _, d_max = zoom_extremum(
        lambda u: distance_error_along_lift(g, joint4, u),
        np.maximum(end, best - step),
        np.minimum(0.0, best + step),
        maximise=True,
        rounds=2,
    )
    return np.where(unreachable, np.inf, np.maximum(d_max, d_end)), end


def joint4_candidate(g: DockingGeometry, alpha_rad: np.ndarray) -> np.ndarray:
    """Joint {4} on the circle of radius r_W about {T} (eq. 4), shape (..., 2)."""
    return g.hitch_radius_m * unit_vector(alpha_rad)


def _ellipse_xy(g: DockingGeometry, theta_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    (a, b), (cx, cy) = g.ellipse_semi_axes_m, g.ellipse_centre_m
    c, s = math.cos(g.rz_t_rad), math.sin(g.rz_t_rad)
    u, v = a * np.cos(theta_e), b * np.sin(theta_e)
    return cx + c * u - s * v, cy + s * u + c * v


def _ellipse_level_xy(g: DockingGeometry, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    (a, b), (cx, cy) = g.ellipse_semi_axes_m, g.ellipse_centre_m
    c, s = math.cos(g.rz_t_rad), math.sin(g.rz_t_rad)
    dx, dy = x - cx, y - cy
    u, v = (c * dx + s * dy) / a, (c * dy - s * dx) / b
    return u * u + v * v


def edge_arc(g: DockingGeometry, joint4: np.ndarray, turn_rad: np.ndarray) -> np.ndarray:
    """Quick-hitch edge at turn t in [-pi/2, 0] from the direction of {T} (eq. 8)."""
    towards_tee = np.arctan2(-joint4[..., 1], -joint4[..., 0])
    return joint4 + g.edge_radius_m * unit_vector(towards_tee[..., None] + turn_rad)


def ellipse_level(g: DockingGeometry, points: np.ndarray) -> np.ndarray:
    """(u/a)^2 + (v/b)^2 in the ellipse's own axes: <1 inside, 1 on the boundary."""
    return _ellipse_level_xy(g, points[..., 0], points[..., 1])


def contact_angle(g: DockingGeometry, theta_e: np.ndarray) -> np.ndarray:
    """The candidate angle alpha at which the edge arc passes through ellipse point theta_e.

    A point q = rho e(omega) lies on the edge circle of candidate alpha when
    |q - r_W e(alpha)| = r_b, i.e. rho cos(alpha - omega) = k with
    k = (rho^2 + r_W^2 - r_b^2) / (2 r_W). It lies on the swept quarter
    (turn t in [-pi/2, 0] from the direction of {T}) when, with d0 = -e(alpha)
    pointing at {T} and v = q - r_W e(alpha), d0 . v >= 0 (k <= r_W) and
    d0 x v <= 0 (sin(omega - alpha) >= 0). That leaves the one root
    alpha = omega - acos(k / rho), counted when it is in [pi/2, pi]; +inf
    where there is none.
    """
    qx, qy = _ellipse_xy(g, theta_e)
    rho_sq = qx * qx + qy * qy
    rho = np.sqrt(rho_sq)
    k = (rho_sq + g.hitch_radius_m**2 - g.edge_radius_m**2) / (2.0 * g.hitch_radius_m)
    ratio = k / rho
    alpha = (np.arctan2(qy, qx) - np.arccos(np.minimum(np.maximum(ratio, -1.0), 1.0))) % (
        2 * math.pi
    )
    ok = (
        (np.abs(ratio) <= 1.0)
        & (k <= g.hitch_radius_m)
        & (alpha >= math.pi / 2)
        & (alpha <= math.pi)
    )
    return np.where(ok, alpha, np.inf)


def arc_end_circle(g: DockingGeometry, turn_rad: float) -> tuple[float, float]:
    """(radius, angle lead) of the circle about {T} that one end of the edge arc follows as alpha
    sweeps.

    The end at turn t is r_W e(alpha) - r_b e(alpha + t) = rho e(alpha + lead).
    """
    x, y = (
        g.hitch_radius_m - g.edge_radius_m * math.cos(turn_rad),
        -g.edge_radius_m * math.sin(turn_rad),
    )
    return math.hypot(x, y), math.atan2(y, x)


def arc_depth(g: DockingGeometry, alpha_rad: float) -> float:
    """Smallest ellipse level along the whole edge arc of one candidate (< 1: the arc is inside)."""
    joint4 = joint4_candidate(g, np.array(alpha_rad))
    _, level = zoom_extremum(
        lambda t: ellipse_level(g, edge_arc(g, joint4, t)),
        np.array(-math.pi / 2),
        np.array(0.0),
        maximise=False,
        first_points=91,
        rounds=4,
    )
    return float(level)


@dataclass(frozen=True)
class Contact:
    """Where the sweep over alpha meets the collision ellipse."""

    alpha_rad: float | None  # first alpha in [pi/2, pi] where the edge arc touches; None: never
    # the arc already enters the ellipse at alpha = pi/2: no collision-free candidate
    at_start: bool


# First samples of alpha when following the arc's ends: the far end (1.63 m
# from {T}) moves 14 mm between them, so only a graze shallower than ~0.5 mm
# into a coupling ellipse could slip between two samples.
_ARC_END_FIRST_POINTS = 181


def first_contact(g: DockingGeometry) -> Contact:
    """The first alpha at which the edge arc touches the ellipse, exact to ~1e-8 rad.

    The arc first meets the ellipse either where the inside of the arc
    becomes tangent to it, found as the minimum of :func:`contact_angle` over
    the boundary (smooth there), or where one of the arc's two ends enters
    it, found as the first crossing of the ellipse level along that end's
    circle about {T} (the infinite slope of contact_angle at the arc's ends
    makes that case unfit for the minimum search).
    """
    # Three rounds leave theta_e within 8e-4 rad; alpha is stationary there, so within ~1e-7 rad.
    _, tangent = zoom_extremum(
        lambda t: contact_angle(g, t),
        np.array(0.0),
        np.array(2 * math.pi),
        maximise=False,
        first_points=121,
        rounds=3,
    )
    circles = np.array([arc_end_circle(g, 0.0), arc_end_circle(g, -math.pi / 2)])
    radius, lead = circles[:, :1], circles[:, 1:]

    def end_level(alpha: np.ndarray) -> np.ndarray:
        angle = alpha + lead
        return _ellipse_level_xy(g, radius * np.cos(angle), radius * np.sin(angle)) - 1.0

    ends = zoom_first_crossing(
        end_level,
        np.full(2, math.pi / 2),
        np.full(2, math.pi),
        points=33,
        first_points=_ARC_END_FIRST_POINTS,
        rounds=4,
    )
    candidates = [a for a in (float(tangent), *ends.tolist()) if math.isfinite(a)]
    if not candidates:
        return Contact(None, False)
    alpha = min(candidates)
    # Only a contact near the start can mean the arc is already inside there
    # (the minimum of contact_angle then sits just above pi/2, not on it).
    at_start = alpha < math.pi / 2 + 0.01 and arc_depth(g, math.pi / 2) < 1.0 - 1e-9
    return Contact(alpha, at_start)


@dataclass(frozen=True)
class DockingPlan:
    """The optimal docking point and what the console draws for it; arrays (N, 2) of (x, z) in
    {B}."""

    tee: ArmPlanePose
    joint4: ArmPlanePose  # x4, z4 and RZ4
    approach_angle_rad: float  # alpha: joint {4} seen from {T}
    distance_error_m: float
    lift_end_rad: float  # dtheta_T when angle alignment is complete
    collision_limited: bool  # the sweep stopped at the collision boundary
    collision_free: bool  # the edge arc does not enter the collision ellipse
    hitch_path_m: np.ndarray  # {W}: from the preparation pose through {T} to the lift end
    lift_path_m: np.ndarray  # {T} during the lift
    edge_arc_m: np.ndarray  # quick-hitch edge sweep at the docking point
    collision_ellipse_m: np.ndarray

    @property
    def dockable(self) -> bool:
        """The plan can be followed: no collision, and {W} can follow {T} over the whole lift."""
        return self.collision_free and math.isfinite(self.distance_error_m)


def solve_docking_point(
    robot: RobotModel, attachment: Attachment, tee: ArmPlanePose
) -> DockingPlan:
    """Algorithm 1 (SPEC 2.5) for {T} at ``tee`` in the arm plane of {B}."""
    if not all(math.isfinite(v) for v in (tee.x_m, tee.z_m, tee.rz_rad)):
        raise ValueError(f"{{T}} pose must be finite, got {tee}")
    g = docking_geometry(robot, attachment, tee.rz_rad)
    contact = first_contact(g)
    upper = math.pi if contact.alpha_rad is None else contact.alpha_rad
    # Candidates are ranked on the lift grid alone; the winner's d is then refined.
    alpha, _ = zoom_extremum(
        lambda a: max_distance_error(g, joint4_candidate(g, a), refine=False)[0],
        np.array(math.pi / 2),
        np.array(upper),
        maximise=False,
        points=9,
        rounds=8,
    )
    alpha = float(alpha)
    x4, z4 = g.hitch_radius_m * math.cos(alpha), g.hitch_radius_m * math.sin(alpha)
    d, lift_end = (float(v) for v in max_distance_error(g, np.array([x4, z4])))
    towards_tee = math.atan2(-z4, -x4)
    rz4 = wrap_angle(towards_tee - g.hitch_angle_rad - g.reserve_angle_rad)
    paths = _drawn_paths(g, x4, z4, towards_tee, lift_end)
    offset = np.array([tee.x_m, tee.z_m])
    for path in paths:
        path += offset
        path.flags.writeable = False
    lift, hitch_path, arc, ellipse = paths
    return DockingPlan(
        tee=tee,
        joint4=ArmPlanePose(x4 + tee.x_m, z4 + tee.z_m, float(rz4)),
        approach_angle_rad=alpha,
        distance_error_m=float(d),
        lift_end_rad=lift_end,
        collision_limited=contact.alpha_rad is not None,
        collision_free=not contact.at_start,
        hitch_path_m=hitch_path,
        lift_path_m=lift,
        edge_arc_m=arc,
        collision_ellipse_m=ellipse,
    )


def _drawn_paths(
    g: DockingGeometry, x4: float, z4: float, towards_tee: float, lift_end: float
) -> list[np.ndarray]:
    """{T}'s lift, {W}'s path, the edge arc and the ellipse, relative to {T}, (PATH_POINTS, 2) each.

    One cosine and one sine for all four: this runs on every solve.
    """
    lift = g.tee_about_support_rad + _PATH_FRACTION * lift_end
    z_end = g.support_m[1] + g.support_radius_m * math.sin(lift[-1])
    hitch_end = math.asin(max(-1.0, min(1.0, (z_end - z4) / g.hitch_radius_m)))
    hitch_start = towards_tee - g.reserve_angle_rad
    hitch = hitch_start + _PATH_FRACTION * (hitch_end - hitch_start)
    arc = towards_tee + (_PATH_FRACTION - 1.0) * (math.pi / 2)
    angles = np.concatenate([lift, hitch, arc, _PATH_FRACTION * (2 * math.pi)])
    cos, sin = np.cos(angles).reshape(4, -1), np.sin(angles).reshape(4, -1)
    (a, b), (cx, cy) = g.ellipse_semi_axes_m, g.ellipse_centre_m
    c, s = math.cos(g.rz_t_rad), math.sin(g.rz_t_rad)
    centres = ((g.support_m[0], g.support_m[1]), (x4, z4), (x4, z4))
    radii = (g.support_radius_m, g.hitch_radius_m, g.edge_radius_m)
    paths = [
        np.stack([x0 + r * cos[i], y0 + r * sin[i]], axis=-1)
        for i, ((x0, y0), r) in enumerate(zip(centres, radii))
    ]
    u, v = a * cos[3], b * sin[3]
    paths.append(np.stack([cx + c * u - s * v, cy + s * u + c * v], axis=-1))
    return paths


def distance_error(
    robot: RobotModel,
    attachment: Attachment,
    tee: ArmPlanePose,
    joint4_x_m: float,
    joint4_z_m: float,
) -> float:
    """d of SPEC 2.5 step 4 for joint {4} at any given position (e.g. a printed Table 2 point)."""
    g = docking_geometry(robot, attachment, tee.rz_rad)
    joint4 = np.array([joint4_x_m - tee.x_m, joint4_z_m - tee.z_m])
    d, _ = max_distance_error(g, joint4)
    return float(d)


# Boundary samples for the collision margin: 0.5 deg apart, so on a coupling
# ellipse of ~0.3 m the nearest sample is within ~1 mm of the true nearest point.
_MARGIN_POINTS = 720


def collision_margin(attachment: Attachment, edge_in_tee_m: np.ndarray) -> float:
    """Signed distance (m) from the quick-hitch edge to the collision ellipse, in {T}'s X-Y plane.

    Positive outside the ellipse (the clearance left), negative inside it (the
    edge is in the attachment's coupling). In {T}'s own axes the ellipse sits
    at the coupling centre with its semi-axes along X and Y.
    """
    (a, b), (cx, cy) = attachment.coupling_semi_axes_m, attachment.coupling_centre_m
    t = np.linspace(0.0, 2 * math.pi, _MARGIN_POINTS, endpoint=False)
    x, y = float(edge_in_tee_m[0]), float(edge_in_tee_m[1])
    distance = float(np.min(np.hypot(cx + a * np.cos(t) - x, cy + b * np.sin(t) - y)))
    inside = ((x - cx) / a) ** 2 + ((y - cy) / b) ** 2 < 1.0
    return -distance if inside else distance
