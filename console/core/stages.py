"""The four stages of the change (SPEC 3): what the console knows in, stage and guidance out.

initialization (drive the base into the assistance wireframe), preparation
(joints 3 and 4 onto their purple spheres, theta5 at the docking angle),
range alignment (turn joint 4 until {W} is on {T}), angle alignment (keep
turning until the axes are parallel or the lock closes), then done. A stage
is left forwards when its goal is met within tolerance, and backwards when
an earlier goal is lost by more than the tolerance times the hysteresis, so
the stage does not flicker at a boundary. Stale or missing data freezes the
stage and says so; no number is then shown as live. Time is passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from console.core.directions import (
    Move,
    StageError,
    arm_turn_to_joint4_sphere_rad,
    joint4_path_fix_rad,
    joint4_path_miss_m,
    joint4_turn_to_tee_rad,
    joint_tolerances_rad,
    stage_error,
    stage_moves,
)
from console.core.docking import DockingPlan
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import RobotModel
from console.core.numerics import wrap_angle
from console.core.placement import BaseTarget


class Stage(StrEnum):
    """A stage of the change, in the order they come; its value is its name on the page and in
    config and report files."""

    INITIALIZATION = "initialization"
    PREPARATION = "preparation"
    RANGE_ALIGNMENT = "range alignment"
    ANGLE_ALIGNMENT = "angle alignment"
    DONE = "done"


STAGES: tuple[Stage, ...] = tuple(Stage)
TIMED_STAGES: tuple[Stage, ...] = STAGES[:-1]  # every stage but done: each one's time is kept
# Joint 4 turns alone: the docking paths are what the operator follows.
ALIGNING = frozenset({Stage.RANGE_ALIGNMENT, Stage.ANGLE_ALIGNMENT})
# The quick-hitch has reached the attachment, which from now on moves with it (it is lifted): the
# plan made for the attachment at rest holds, and joint 4 turns away from its preparation target.
FROM_RANGE_ALIGNMENT = ALIGNING | {Stage.DONE}

INSTRUCTIONS: dict[Stage, str] = {
    Stage.INITIALIZATION: "Drive the robot into the white wireframe",
    Stage.PREPARATION: (
        "Move joints 2-4 until joints 3 and 4 sit on the purple spheres; "
        "quick-hitch at the docking angle"
    ),
    Stage.RANGE_ALIGNMENT: "Turn joint 4 only, counter-clockwise, until {W} reaches {T}",
    Stage.ANGLE_ALIGNMENT: "Keep turning joint 4 until the quick-hitch closes",
    Stage.DONE: "Attachment change complete",
}


@dataclass(frozen=True)
class Tolerances:
    """When a goal counts as met (SPEC 3: a few cm, a few degrees), and the hysteresis to leave
    it again."""

    base_m: float = 0.05
    base_yaw_rad: float = math.radians(3.0)
    sphere_m: float = 0.03
    hitch_angle_rad: float = math.radians(3.0)
    dock_m: float = 0.02
    aligned_rad: float = math.radians(2.0)
    hysteresis: float = 1.5
    stale_after_s: float = 0.5
    # a move within this many tolerances is near (amber on the page), beyond it far
    near_factor: float = 3.0
    # in angle alignment, {W} this far from where the attachment it lifts puts {T} still holds
    # its upper shaft (the hook's play): the numbers go on from the joints when the tag is hidden
    hook_m: float = 0.05


@dataclass(frozen=True)
class StageInputs:
    """What the console knows at one tick."""

    time_s: float
    joints_rad: np.ndarray | None  # theta1..theta5; None when the sensor link is stale or down
    base_target: BaseTarget | None  # where to park, for {T} as now measured; None when lost
    plan: DockingPlan | None  # the docking plan for {T} in the target base pose
    target_joints_rad: np.ndarray | None  # IK of the plan
    T_hitch_tee: np.ndarray | None  # {T} in {W}; None when the attachment is lost
    lock_engaged: bool | None
    # the quick-hitch's contact switch: the attachment sits in the hitch (None: not known)
    contact_closed: bool | None = None
    # T_hitch_tee worked out from the joints, not seen (angle alignment, the tag hidden): it
    # guides, but only the lock switch ends the change on it
    T_hitch_tee_estimated: bool = False


@dataclass(frozen=True)
class Measures:
    """How far the robot still is from each stage's goal, in SI units: the panel's numbers."""

    base_offsets: tuple[float, float, float]  # {B*} from {B}: forward m, sideways m, yaw rad
    joint_deltas_rad: tuple[float, ...]  # target - current, theta1..theta5
    sphere_errors_m: tuple[float, float]  # joint 3, joint 4 from their spheres
    hitch_angle_rad: float  # theta5 from the docking angle
    hitch_tee_distance_m: float  # |{W} - {T}|
    angle_left_rad: float  # {T}'s X axis ahead of {W}'s (SPEC 3: the relative angle {W}/{T})
    lock_engaged: bool | None
    # per joint, the turn that moves what it places by the sphere tolerance (directions.py)
    joint_tolerances_rad: tuple[float, ...] = (math.inf,) * 5
    # theta4's turn carrying {W} round to {T} (range alignment), and the turn that moves {W} by
    # the docking tolerance
    joint4_to_tee_rad: float = 0.0
    joint4_dock_rad: float = math.inf
    # how far {W}'s path about joint 4 passes {T} (directions.joint4_path_miss_m), and the turns
    # of theta1..theta3 that close it with how far each moves it (m/rad)
    joint4_path_miss_m: float = 0.0
    path_fix_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path_fix_m_per_rad: tuple[float, float, float] = (math.inf,) * 3


@dataclass(frozen=True)
class Guidance:
    stage: Stage
    instruction: str
    measures: Measures | None  # None: data stale or lost; the guidance is greyed out
    why_not_live: str | None
    stage_times_s: dict[Stage, float]  # time spent in each stage so far
    # what is still to go in the operator's words, the main move first (directions.py); () when
    # not live
    moves: tuple[Move, ...] = ()
    # the lock switch as the sensor link says it now, live or not (None: stale or at fault)
    lock_engaged: bool | None = None
    # the numbers are worked out from the joints, not from a camera image: why (None: seen)
    estimated: str | None = None
    # the stage's main error, for the light bar and the convergence plot (directions.py); None
    # when not live
    error: StageError | None = None

    @property
    def live(self) -> bool:
        return self.measures is not None


def measure(
    robot: RobotModel,
    s: StageInputs,
    tolerances: Tolerances = Tolerances(),
    path_fix: bool = True,
) -> Measures | None:
    """The numbers still to go, or None when any input they need is missing. ``path_fix``:
    with how {W}'s path about joint 4 misses {T} and the turns that fix it (range alignment's
    only; :func:`with_path_fix`), else those fields at their defaults."""
    if (
        s.joints_rad is None
        or s.base_target is None
        or not s.base_target.reachable
        or s.T_hitch_tee is None
    ):
        return None
    frames = forward_kinematics(robot.arm, s.joints_rad)
    target = forward_kinematics(robot.arm, s.target_joints_rad)
    three, four = FRAME_NAMES.index("3"), FRAME_NAMES.index("4")
    spheres = (
        float(np.linalg.norm(frames[three, :3, 3] - target[three, :3, 3])),
        float(np.linalg.norm(frames[four, :3, 3] - target[four, :3, 3])),
    )
    T_hitch_tee = s.T_hitch_tee
    base = s.base_target
    hitch_radius_m = float(
        np.linalg.norm(frames[FRAME_NAMES.index("W"), :3, 3] - frames[four, :3, 3])
    )
    m = Measures(
        base_offsets=(base.forward_m, base.sideways_m, base.yaw_rad),
        # the arm's delta is the turn that puts joint 4 on its sphere from where joint 3 is
        # now: the plan's angle alone leaves joint 4 off by the boom's error within its own
        # tolerance, and every move would read on target while the spheres are not
        joint_deltas_rad=tuple(
            arm_turn_to_joint4_sphere_rad(robot, s.joints_rad, target[four, :3, 3])
            if i == 2
            else float(wrap_angle(a - b))
            for i, (a, b) in enumerate(zip(s.target_joints_rad, s.joints_rad))
        ),
        sphere_errors_m=spheres,
        hitch_angle_rad=float(wrap_angle(s.joints_rad[4] - robot.hitch.docking_angle_rad)),
        hitch_tee_distance_m=float(np.linalg.norm(T_hitch_tee[:3, 3])),
        # the relative angle of {W}'s and {T}'s X axes about their common Z (the arm-plane normal)
        angle_left_rad=math.atan2(float(T_hitch_tee[1, 0]), float(T_hitch_tee[0, 0])),
        lock_engaged=s.lock_engaged,
        joint_tolerances_rad=joint_tolerances_rad(
            robot, s.target_joints_rad, tolerances.sphere_m, tolerances.hitch_angle_rad
        ),
        joint4_to_tee_rad=joint4_turn_to_tee_rad(robot, s.joints_rad, T_hitch_tee),
        joint4_dock_rad=tolerances.dock_m / max(hitch_radius_m, 1e-3),
    )
    return with_path_fix(robot, s, m) if path_fix else m


def with_path_fix(robot: RobotModel, s: StageInputs, m: Measures) -> Measures:
    """``m`` with how far {W}'s path about joint 4 passes {T} and the turns of the other joints
    that close it (core.directions): range alignment's numbers, which take a Jacobian of
    forward kinematics (half the tick's planning time), so worked out in that stage only."""
    frames = forward_kinematics(robot.arm, s.joints_rad)
    fix_rad, fix_m_per_rad = joint4_path_fix_rad(robot, s.joints_rad, s.T_hitch_tee)
    miss = joint4_path_miss_m(robot, s.joints_rad, frames[FRAME_NAMES.index("W")] @ s.T_hitch_tee)
    return replace(
        m,
        joint4_path_miss_m=float(np.linalg.norm(miss)),
        path_fix_rad=tuple(float(v) for v in fix_rad),
        path_fix_m_per_rad=tuple(float(v) for v in fix_m_per_rad),
    )


def goal_met(
    stage: Stage, m: Measures, tolerances: Tolerances, slack: float, sphere_allowance_m: float = 0.0
) -> bool:
    """Is the goal of ``stage`` met, with tolerances scaled by ``slack`` (1 to enter, the
    hysteresis to keep)? ``sphere_allowance_m``: how much further the spheres may be while range
    alignment's path correction moves them (see StageMachine)."""
    tol = tolerances
    if stage is Stage.INITIALIZATION:
        forward, sideways, yaw = m.base_offsets
        return (
            math.hypot(forward, sideways) <= tol.base_m * slack
            and abs(yaw) <= tol.base_yaw_rad * slack
        )
    if stage is Stage.PREPARATION:
        return (
            max(m.sphere_errors_m) <= tol.sphere_m * slack + sphere_allowance_m
            and abs(m.hitch_angle_rad) <= tol.hitch_angle_rad * slack
        )
    if stage is Stage.RANGE_ALIGNMENT:
        return m.hitch_tee_distance_m <= tol.dock_m * slack
    if stage is Stage.ANGLE_ALIGNMENT:
        return m.lock_engaged is True or abs(m.angle_left_rad) <= tol.aligned_rad * slack
    return True


# the stages in which the spheres are allowed range alignment's path correction (StageMachine)
PATH_FIXED = (Stage.RANGE_ALIGNMENT, Stage.ANGLE_ALIGNMENT)


@dataclass
class StageMachine:
    robot: RobotModel
    tolerances: Tolerances = field(default_factory=Tolerances)
    stage: Stage = Stage.INITIALIZATION
    _entered_s: float | None = None
    _spent: dict[Stage, float] = field(default_factory=lambda: dict.fromkeys(TIMED_STAGES, 0.0))
    # Range alignment's slew, boom or arm correction closes the miss of {W}'s path by moving
    # joint 4 by about that miss, away from preparation's sphere: the miss it began with is
    # allowed the spheres on top of the hysteresis (else the correction it asks for leads back
    # to preparation, which asks for it to be undone: seen, a 74 mm miss, 2 degrees of boom,
    # and the stages went back and forth for the rest of the attempt). The miss at the start,
    # not the largest since: a turn the wrong way grows the miss and must not widen the rule.
    # Angle alignment keeps it (else, seen in training: angle alignment entered and left for
    # preparation in the same tick, the spheres where range alignment's correction put them).
    _path_fix_m: float | None = None

    def update(self, s: StageInputs) -> Guidance:
        if self._entered_s is None:
            self._entered_s = s.time_s
        m = measure(self.robot, s, self.tolerances, path_fix=False)
        if m is not None:
            index = STAGES.index(self.stage)
            # backwards: the first earlier goal lost by more than the hysteresis; done stays done
            for earlier in STAGES[:index] if self.stage is not Stage.DONE else ():
                if earlier is Stage.RANGE_ALIGNMENT:
                    # lifting parts {W} and {T} by the distance error (SPEC 2.5): no step back
                    continue
                if s.contact_closed is True:
                    # the attachment sits in the hitch: the operator is docking, and a base or
                    # a sphere worked out from the lifted attachment says nothing about the
                    # parking or the preparation (the plan is the one made for it at rest)
                    continue
                allowance = (self._path_fix_m or 0.0) if self.stage in PATH_FIXED else 0.0
                if not goal_met(earlier, m, self.tolerances, self.tolerances.hysteresis, allowance):
                    self._enter(earlier, s.time_s)
                    break
            else:
                while self.stage is not Stage.DONE and goal_met(
                    self.stage, m, self.tolerances, 1.0
                ):
                    if (
                        self.stage is Stage.ANGLE_ALIGNMENT
                        and s.T_hitch_tee_estimated
                        and m.lock_engaged is not True
                    ):
                        # aligned by the numbers from the joints: they stay on the page until
                        # the lock pin goes in (a refused pin is aligned again by them)
                        break
                    self._enter(STAGES[STAGES.index(self.stage) + 1], s.time_s)
        elif self.stage is Stage.ANGLE_ALIGNMENT and s.joints_rad is not None and s.lock_engaged:
            # The lock switch closing is the machine's own word that the change is made: at the
            # very end the docked quick-hitch often covers the attachment's tag, and the sensor
            # link, live, still says it.
            self._enter(Stage.DONE, s.time_s)
        times = dict(self._spent)
        if self.stage is not Stage.DONE:
            times[self.stage] += s.time_s - self._entered_s
        why = None
        if m is None:
            if s.joints_rad is None:
                why = "sensor data is stale"
            elif s.T_hitch_tee is None or s.base_target is None:
                why = "the attachment is not in view"
            else:
                why = "no base position reaches the attachment"
        if m is not None and self.stage is Stage.RANGE_ALIGNMENT:
            m = with_path_fix(self.robot, s, m)
            if self._path_fix_m is None:
                self._path_fix_m = m.joint4_path_miss_m
        moves = (
            () if m is None else stage_moves(self.stage, m, self.robot.controls, self.tolerances)
        )
        lock = s.lock_engaged if s.joints_rad is not None else None
        error = None if m is None else stage_error(self.stage, m, self.tolerances)
        return Guidance(
            self.stage, INSTRUCTIONS[self.stage], m, why, times, moves, lock, error=error
        )

    def _enter(self, stage: Stage, now_s: float) -> None:
        if self.stage is not Stage.DONE:
            self._spent[self.stage] += now_s - self._entered_s
        self.stage, self._entered_s = stage, now_s
        if stage is not Stage.ANGLE_ALIGNMENT:
            # angle alignment goes on from where range alignment's path correction left the
            # spheres (a fresh miss there is {W} on {T}: none)
            self._path_fix_m = None
