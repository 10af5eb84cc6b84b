"""What the operator must still do, in the words of the machine's controls: "drive forward 34 mm",
"boom up 4.1°", "fore arm out 12°" (issue 16; SPEC 3's quantities, signed).

Pure functions of a stage's measures. Each quantity still to go becomes a
:class:`Move`: the control (the name on the remote, from the robot config),
the way to move it (the config's word for the value growing or shrinking),
how far (SI, never negative), and how close that is to the stage's
tolerance: on target, near (within ``near_factor`` tolerances) or far. The
stage's main move (the goal's item furthest from its tolerance) comes first.

Signs (SPEC 2.1): the base offsets are the target pose {B*} seen from the
present base {B}: +X forward, +Y left, yaw counter-clockwise seen from
above; a joint's move is target minus present. Joint 4's turn in the
alignment stages is measured, not planned: in range alignment, the turn
about joint 4's axis that carries {W}'s origin round to {T}'s; in angle
alignment, the turn that makes {W}'s X axis parallel to {T}'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import JOINT_NAMES, ControlWords, RobotModel

if TYPE_CHECKING:  # stages builds on this module
    from console.core.stages import Measures, Stage, Tolerances

BASE_AXES = ("forward", "sideways", "yaw")
AXES = BASE_AXES + JOINT_NAMES  # every axis a control moves


class Closeness(StrEnum):
    """How far a move still is, against its stage's tolerance; the word says it without the
    colour."""

    ON_TARGET = "on target"
    NEAR = "near"
    FAR = "far"


class Unit(StrEnum):
    METRE = "m"
    RADIAN = "rad"


@dataclass(frozen=True)
class Move:
    axis: str  # "forward", "sideways", "yaw", "theta1".."theta5"
    control: str  # the control's name: "drive", "boom"
    direction: str  # the word for the way: "forward", "up"
    amount: float  # how far, >= 0, in ``unit``
    unit: Unit
    signed: float  # the same, signed: target - present (SI)
    ratio: float  # how many of the stage's tolerances still to go (<= 1: on target)
    closeness: Closeness

    def text(self) -> str:
        """As the panel says it: "boom up 4.1°", "drive back 34 mm"."""
        if self.unit is Unit.METRE:
            value = f"{self.amount * 1000:.0f} mm"
        else:
            value = f"{math.degrees(self.amount):.1f}°"
        return f"{self.control} {self.direction} {value}"


def closeness(amount: float, tolerance: float, near_factor: float) -> Closeness:
    if amount <= tolerance:
        return Closeness.ON_TARGET
    if amount <= tolerance * near_factor:
        return Closeness.NEAR
    return Closeness.FAR


def move(
    axis: str,
    signed: float,
    unit: Unit,
    tolerance: float,
    words: dict[str, ControlWords],
    near_factor: float,
) -> Move:
    """``signed`` to go on ``axis``, judged against ``tolerance`` (its unit)."""
    control = words[axis]
    ratio = abs(signed) / tolerance
    return Move(
        axis=axis,
        control=control.name,
        direction=control.increasing if signed >= 0 else control.decreasing,
        amount=abs(signed),
        unit=unit,
        signed=signed,
        ratio=ratio,
        closeness=closeness(ratio, 1.0, near_factor),
    )


def joint_tolerances_rad(
    robot: RobotModel, target_joints_rad: np.ndarray, sphere_m: float, hitch_angle_rad: float
) -> tuple[float, ...]:
    """Per joint, the turn that moves the point it places by the sphere tolerance at the target
    pose: theta1 the joint-4 sphere about the slew axis, theta2 joint 3 about joint 2 (its
    sphere: it is all that places it), theta3 joint 4 about joint 3 (what it adds to that
    sphere's error), theta4 {W} about joint 4; theta5's is the hitch angle's own."""
    frames = forward_kinematics(robot.arm, np.asarray(target_joints_rad, float))
    p = {name: frames[FRAME_NAMES.index(name), :3, 3] for name in ("2", "3", "4", "W")}
    reach = float(np.hypot(p["4"][0], p["4"][1]))
    levers = (
        reach,
        float(np.linalg.norm(p["3"] - p["2"])),
        float(np.linalg.norm(p["4"] - p["3"])),
        float(np.linalg.norm(p["W"] - p["4"])),
    )
    # a lever under a millimetre (a joint on its own axis): any turn keeps the point in place
    return tuple(sphere_m / max(lever, 1e-3) for lever in levers) + (hitch_angle_rad,)


def arm_turn_to_joint4_sphere_rad(
    robot: RobotModel, joints_rad: np.ndarray, joint4_target_m: np.ndarray
) -> float:
    """The turn of theta3 (the arm) that carries joint 4 round joint 3's axis onto its sphere's
    centre ``joint4_target_m`` (in {B}), from where joint 3 is now (preparation). With the boom
    on target but a little off the plan (within joint 3's sphere), the arm's planned angle
    leaves joint 4 off its sphere by the boom's error times the boom's reach to joint 4 (1.5
    deg: 36 mm); this turn is what closes it."""
    q = np.asarray(joints_rad, float)
    frames = forward_kinematics(robot.arm, q)
    three, four = FRAME_NAMES.index("3"), FRAME_NAMES.index("4")
    p3, p4 = frames[three, :3, 3], frames[four, :3, 3]
    axis = frames[three, :3, 2]  # the arm-plane normal: every arm joint turns about it
    now = p4 - p3
    to = np.asarray(joint4_target_m, float) - p3
    now, to = now - axis * (axis @ now), to - axis * (axis @ to)
    angle = math.atan2(float(axis @ np.cross(now, to)), float(now @ to))
    # which way theta3 turns joint 4 about that axis (a nudge, so no frame convention is assumed)
    nudged = q.copy()
    nudged[2] += 1e-6
    moved = forward_kinematics(robot.arm, nudged)[four, :3, 3] - p4
    return angle if float(axis @ np.cross(now, moved)) >= 0.0 else -angle


def joint4_turn_to_tee_rad(
    robot: RobotModel, joints_rad: np.ndarray, T_hitch_tee: np.ndarray
) -> float:
    """The turn of theta4 that carries {W}'s origin round joint 4's axis to {T}'s (range
    alignment): the angle from {W} to {T} about {4}'s Z, both seen from joint 4."""
    frames = forward_kinematics(robot.arm, np.asarray(joints_rad, float))
    T_4_hitch = np.linalg.inv(frames[FRAME_NAMES.index("4")]) @ frames[FRAME_NAMES.index("W")]
    p_4_tee = (T_4_hitch @ T_hitch_tee)[:3, 3]
    p_4_hitch = T_4_hitch[:3, 3]
    # theta4 turns {4} (and {W} with it) about {4}'s Z: {T}, fixed in the world, seen from {4}
    # turns back by the same angle, so the turn that brings {W} onto {T} is their angle apart
    angle = math.atan2(p_4_tee[1], p_4_tee[0]) - math.atan2(p_4_hitch[1], p_4_hitch[0])
    return math.remainder(angle, math.tau)


def joint4_path_miss_m(
    robot: RobotModel, joints_rad: np.ndarray, T_base_tee: np.ndarray
) -> np.ndarray:
    """How far {T}'s origin lies off the circle that {W}'s origin draws as theta4 turns: (radial,
    axial) in metres, seen from joint 4 ({T} farther from joint 4's axis than {W}, and along it).
    Range alignment turns joint 4 only: with this not zero, {W} passes {T} by its length."""
    frames = forward_kinematics(robot.arm, np.asarray(joints_rad, float))
    T_4_base = np.linalg.inv(frames[FRAME_NAMES.index("4")])
    p_4_tee = (T_4_base @ T_base_tee)[:3, 3]
    p_4_hitch = (T_4_base @ frames[FRAME_NAMES.index("W")])[:3, 3]
    return np.array(
        [
            math.hypot(p_4_tee[0], p_4_tee[1]) - math.hypot(p_4_hitch[0], p_4_hitch[1]),
            p_4_tee[2] - p_4_hitch[2],
        ]
    )


def joint4_path_fix_rad(
    robot: RobotModel, joints_rad: np.ndarray, T_hitch_tee: np.ndarray, step_rad: float = 1e-5
) -> tuple[np.ndarray, np.ndarray]:
    """The least turns of theta1..theta3 (radians) that put {T} on {W}'s circle about joint 4
    (:func:`joint4_path_miss_m` to zero, to first order: the Jacobian's pseudo-inverse), and per
    joint how far its turn moves the miss (metres per radian). The slew takes the miss along
    joint 4's axis (the arm plane off {T}), the boom and the arm the radial one."""
    joints = np.asarray(joints_rad, float)
    frames = forward_kinematics(robot.arm, joints)
    T_base_tee = frames[FRAME_NAMES.index("W")] @ T_hitch_tee  # {T} stays put as the arm moves
    miss = joint4_path_miss_m(robot, joints, T_base_tee)
    jacobian = np.empty((2, 3))
    for j in range(3):
        turned = joints.copy()
        turned[j] += step_rad
        jacobian[:, j] = (joint4_path_miss_m(robot, turned, T_base_tee) - miss) / step_rad
    return -np.linalg.pinv(jacobian) @ miss, np.linalg.norm(jacobian, axis=0)


def stage_moves(
    stage: Stage, m: Measures, words: dict[str, ControlWords], tolerances: Tolerances
) -> tuple[Move, ...]:
    """The moves still to go in ``stage``, the main one first, then the goal's others by how
    many tolerances they still are, then the rest (preparation: slew and fore arm, which the
    goal does not judge but the plan sets)."""
    near, tol = tolerances.near_factor, tolerances
    if stage == "initialization":
        forward, sideways, yaw = m.base_offsets
        goal = [
            move("forward", forward, Unit.METRE, tol.base_m, words, near),
            move("sideways", sideways, Unit.METRE, tol.base_m, words, near),
            move("yaw", yaw, Unit.RADIAN, tol.base_yaw_rad, words, near),
        ]
        rest: list[Move] = []
    elif stage == "preparation":
        joint = [
            move(name, delta, Unit.RADIAN, tolerance, words, near)
            for name, delta, tolerance in zip(
                JOINT_NAMES, m.joint_deltas_rad, m.joint_tolerances_rad
            )
        ]
        # Each of the slew, boom and arm within its own tolerance can still leave a sphere off
        # by their sum (the boom's 30 mm at joint 3 carried to joint 4, and the arm's own): the
        # page showed every move on target while the stage did not move on (seen for 14 s in
        # training). The one of them furthest into its tolerance is then not on target: it is
        # the move that closes the rest.
        placing = [joint[0], joint[1], joint[2]]
        culprit = None
        if max(m.sphere_errors_m) > tol.sphere_m and all(
            mv.closeness is Closeness.ON_TARGET for mv in placing
        ):
            worst = max(placing, key=lambda mv: mv.ratio)
            culprit = replace(worst, closeness=Closeness.NEAR)
            joint[JOINT_NAMES.index(worst.axis)] = culprit
        # The goal's joints in the order they place things: the boom places joint 3, the arm
        # then joint 4, the tool tilt the quick-hitch. The first not on target is the one to
        # move now (the arm's error waits for the boom's: joint 4 hangs on joint 3).
        chain = [joint[1], joint[2], joint[4]]
        pending = [mv for mv in chain if mv.closeness is not Closeness.ON_TARGET]
        done = [mv for mv in chain if mv.closeness is Closeness.ON_TARGET]
        slew = [joint[0]] if culprit is joint[0] else []  # the slew, when it is the one
        rest = sorted(
            ([] if slew else [joint[0]]) + [joint[3]], key=lambda mv: mv.ratio, reverse=True
        )
        return tuple(slew + pending + done + rest)
    elif stage == "range alignment":
        goal = [move("theta4", m.joint4_to_tee_rad, Unit.RADIAN, m.joint4_dock_rad, words, near)]
        # joint 4 alone cannot bring {W} onto {T} when its path misses {T} (preparation's
        # spheres, within their tolerance, can leave it several centimetres off): then the turns
        # of the slew, boom or arm that put {T} on the path, each judged by the half of the
        # docking tolerance its share of the miss may take
        if m.joint4_path_miss_m > 0.5 * tol.dock_m:
            for name, fix, per_rad in zip(JOINT_NAMES, m.path_fix_rad, m.path_fix_m_per_rad):
                fixing = move(
                    name, fix, Unit.RADIAN, 0.5 * tol.dock_m / max(per_rad, 1e-3), words, near
                )
                if fixing.closeness is not Closeness.ON_TARGET:
                    goal.append(fixing)
        rest = []
    elif stage == "angle alignment":
        goal = [move("theta4", m.angle_left_rad, Unit.RADIAN, tol.aligned_rad, words, near)]
        rest = []
    else:
        return ()
    goal.sort(key=lambda mv: mv.ratio, reverse=True)
    rest.sort(key=lambda mv: mv.ratio, reverse=True)
    return tuple(goal + rest)


@dataclass(frozen=True)
class StageError:
    """The one quantity whose going to zero is the stage's goal (issue 16 item 3), for the light
    bar and the convergence plot: the base's offset from {B*} in initialization, the sphere now
    being brought in (or the quick-hitch's angle) in preparation, the {W}-{T} distance in range
    alignment, the angle left in angle alignment.

    ``amount`` is how far (SI, >= 0); ``sign`` which way the operator moves to close it, +1 for
    ``axis``'s increasing word and -1 for its decreasing one (the words at the bar's ends);
    ``plane_m`` is the base's offset (forward, left) in initialization, where the way is two
    dimensional and a bullseye shows it."""

    name: str  # "base offset", "joint 3 sphere", "{W}-{T} distance", "angle left"
    amount: float
    unit: Unit
    tolerance: float  # the stage's, in ``unit``
    axis: str  # whose control closes it: its words name the bar's ends
    sign: float  # +1 or -1
    closeness: Closeness
    plane_m: tuple[float, float] | None = None  # initialization: {B*} from {B}, forward, left

    @property
    def ratio(self) -> float:
        """Tolerances still to go (<= 1: within the stage's tolerance)."""
        return self.amount / self.tolerance

    def text(self) -> str:
        """ "joint 3 sphere 36 mm", "angle left 1.4°"."""
        if self.unit is Unit.METRE:
            return f"{self.name} {self.amount * 1000:.0f} mm"
        return f"{self.name} {math.degrees(self.amount):.1f}°"


def _error(
    name: str, amount: float, unit: Unit, tolerance: float, axis: str, signed: float, near: float
) -> StageError:
    return StageError(
        name=name,
        amount=abs(amount),
        unit=unit,
        tolerance=tolerance,
        axis=axis,
        sign=1.0 if signed >= 0 else -1.0,
        closeness=closeness(abs(amount), tolerance, near),
    )


def stage_error(stage: Stage, m: Measures, tolerances: Tolerances) -> StageError | None:
    """The stage's main error (see :class:`StageError`); None once done.

    Preparation's is joint 3's sphere until it is within its tolerance, then joint 4's (joint 4
    hangs on joint 3: its sphere means nothing while joint 3 is off), then the quick-hitch's
    angle; the way is that of the joint that places it (the boom, the arm, the tool tilt).
    Range alignment's way is joint 4's turn that carries {W} round to {T}."""
    tol, near = tolerances, tolerances.near_factor
    if stage == "initialization":
        forward, sideways, _ = m.base_offsets
        # the way: the base axis with the most still to go, as the main move says it
        axis, signed = max((("forward", forward), ("sideways", sideways)), key=lambda a: abs(a[1]))
        error = _error(
            "base offset", math.hypot(forward, sideways), Unit.METRE, tol.base_m, axis, signed, near
        )
        return replace(error, plane_m=(forward, sideways))
    if stage == "preparation":
        sphere3, sphere4 = m.sphere_errors_m
        if sphere3 > tol.sphere_m:
            return _error(
                "joint 3 sphere", sphere3, Unit.METRE, tol.sphere_m, "theta2",
                m.joint_deltas_rad[1], near,
            )  # fmt: skip
        if sphere4 > tol.sphere_m or abs(m.hitch_angle_rad) <= tol.hitch_angle_rad:
            return _error(
                "joint 4 sphere", sphere4, Unit.METRE, tol.sphere_m, "theta3",
                m.joint_deltas_rad[2], near,
            )  # fmt: skip
        return _error(
            "quick-hitch angle", m.hitch_angle_rad, Unit.RADIAN, tol.hitch_angle_rad, "theta5",
            m.joint_deltas_rad[4], near,
        )  # fmt: skip
    if stage == "range alignment":
        return _error(
            "{W}-{T} distance", m.hitch_tee_distance_m, Unit.METRE, tol.dock_m, "theta4",
            m.joint4_to_tee_rad, near,
        )  # fmt: skip
    if stage == "angle alignment":
        return _error(
            "angle left", m.angle_left_rad, Unit.RADIAN, tol.aligned_rad, "theta4",
            m.angle_left_rad, near,
        )  # fmt: skip
    return None
