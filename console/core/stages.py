"""The four stages of the change (SPEC 3): snapshot in, stage and guidance out.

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
from dataclasses import dataclass, field

import numpy as np

from console.core.docking import DockingPlan
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import RobotModel
from console.core.numerics import wrap_angle
from console.core.placement import BaseTarget

STAGES: tuple[str, ...] = (
    "initialization",
    "preparation",
    "range alignment",
    "angle alignment",
    "done",
)
INSTRUCTIONS = {
    "initialization": "Drive the robot into the white wireframe",
    "preparation": "Move joints 2-4 until joints 3 and 4 sit on the purple spheres; quick-hitch at the docking angle",
    "range alignment": "Turn joint 4 only, counter-clockwise, until {W} reaches {T}",
    "angle alignment": "Keep turning joint 4 until the quick-hitch closes",
    "done": "Attachment change complete",
}


@dataclass(frozen=True)
class Tolerances:
    """When a goal counts as met (SPEC 3: a few cm, a few degrees), and the hysteresis to leave it
    again."""

    base_m: float = 0.05
    base_yaw_rad: float = math.radians(3.0)
    sphere_m: float = 0.03
    hitch_angle_rad: float = math.radians(3.0)
    dock_m: float = 0.02
    aligned_rad: float = math.radians(2.0)
    hysteresis: float = 1.5
    stale_after_s: float = 0.5


@dataclass(frozen=True)
class Snapshot:
    """What the console knows at one tick."""

    time_s: float
    joints_rad: np.ndarray | None  # theta1..theta5; None when the sensor link is stale or down
    base_target: (
        BaseTarget | None
    )  # where to park, for the attachment as now measured; None when lost
    plan: DockingPlan | None  # the docking plan for {T} in the target base pose
    target_joints_rad: np.ndarray | None  # IK of the plan
    hitch_to_tee: np.ndarray | None  # W_T_T; None when the attachment is lost
    lock_engaged: bool | None


@dataclass(frozen=True)
class Guidance:
    stage: str
    instruction: str
    live: bool  # False: data stale or lost; the numbers below are None and the guidance greyed out
    why_not_live: str | None
    base_offsets: tuple[float, float, float] | None  # forward m, sideways m, yaw rad still to go
    joint_deltas_rad: tuple[float, ...] | None  # target - current, theta1..theta5
    sphere_errors_m: tuple[float, float] | None  # joint 3, joint 4 from their spheres
    hitch_to_tee_m: float | None  # |{W} - {T}|
    angle_left_rad: float | None  # {T}'s X axis ahead of {W}'s (SPEC 3: the relative angle {W}/{T})
    stage_times_s: dict[str, float]  # time spent in each stage so far


@dataclass
class StageMachine:
    robot: RobotModel
    tolerances: Tolerances = field(default_factory=Tolerances)
    stage: str = "initialization"
    _entered_s: float | None = None
    _spent: dict[str, float] = field(default_factory=lambda: {s: 0.0 for s in STAGES[:-1]})

    def _met(self, stage: str, m: dict, slack: float) -> bool:
        """Is the goal of ``stage`` met, with tolerances scaled by ``slack`` (1 to enter, hysteresis
        to keep)?"""
        tol = self.tolerances
        if stage == "initialization":
            forward, sideways, yaw = m["base"]
            return (
                math.hypot(forward, sideways) <= tol.base_m * slack
                and abs(yaw) <= tol.base_yaw_rad * slack
            )
        if stage == "preparation":
            return (
                max(m["spheres"]) <= tol.sphere_m * slack
                and abs(m["hitch_angle"]) <= tol.hitch_angle_rad * slack
            )
        if stage == "range alignment":
            return m["dock"] <= tol.dock_m * slack
        if stage == "angle alignment":
            return m["lock"] is True or abs(m["angle_left"]) <= tol.aligned_rad * slack
        return True

    def _measure(self, s: Snapshot) -> dict | None:
        if (
            s.joints_rad is None
            or s.base_target is None
            or not s.base_target.reachable
            or s.hitch_to_tee is None
        ):
            return None
        frames = forward_kinematics(self.robot.arm, s.joints_rad)
        target = forward_kinematics(self.robot.arm, s.target_joints_rad)
        spheres = (
            float(
                np.linalg.norm(
                    frames[FRAME_NAMES.index("3"), :3, 3] - target[FRAME_NAMES.index("3"), :3, 3]
                )
            ),
            float(
                np.linalg.norm(
                    frames[FRAME_NAMES.index("4"), :3, 3] - target[FRAME_NAMES.index("4"), :3, 3]
                )
            ),
        )
        w_t = s.hitch_to_tee
        # the relative angle of {W}'s and {T}'s X axes about their common Z (the arm-plane normal)
        angle_left = math.atan2(float(w_t[1, 0]), float(w_t[0, 0]))
        return {
            "base": (s.base_target.forward_m, s.base_target.sideways_m, s.base_target.yaw_rad),
            "spheres": spheres,
            "hitch_angle": float(wrap_angle(s.joints_rad[4] - self.robot.hitch.docking_angle_rad)),
            "dock": float(np.linalg.norm(w_t[:3, 3])),
            "angle_left": angle_left,
            "lock": s.lock_engaged,
            "deltas": tuple(
                float(wrap_angle(a - b)) for a, b in zip(s.target_joints_rad, s.joints_rad)
            ),
        }

    def update(self, s: Snapshot) -> Guidance:
        if self._entered_s is None:
            self._entered_s = s.time_s
        m = self._measure(s)
        if m is not None:
            index = STAGES.index(self.stage)
            # backwards: the first earlier goal lost by more than the hysteresis
            for earlier in STAGES[:index] if self.stage != "done" else ():  # done stays done
                if earlier == "range alignment":
                    # lifting parts {W} and {T} by the distance error (SPEC 2.5): that is no step
                    # back
                    continue
                if not self._met(earlier, m, self.tolerances.hysteresis):
                    self._enter(earlier, s.time_s)
                    break
            else:
                while self.stage != "done" and self._met(self.stage, m, 1.0):
                    self._enter(STAGES[STAGES.index(self.stage) + 1], s.time_s)
        times = dict(self._spent)
        if self.stage != "done":
            times[self.stage] += s.time_s - self._entered_s
        if m is None:
            why = (
                "sensor data is stale"
                if s.joints_rad is None
                else "the attachment is not in view"
                if s.hitch_to_tee is None or s.base_target is None
                else "no base position reaches the attachment"
            )
            return Guidance(
                self.stage,
                INSTRUCTIONS[self.stage],
                False,
                why,
                None,
                None,
                None,
                None,
                None,
                times,
            )
        return Guidance(
            self.stage,
            INSTRUCTIONS[self.stage],
            True,
            None,
            m["base"],
            m["deltas"],
            m["spheres"],
            m["dock"],
            m["angle_left"],
            times,
        )

    def _enter(self, stage: str, now_s: float) -> None:
        if self.stage != "done":
            self._spent[self.stage] += now_s - self._entered_s
        self.stage, self._entered_s = stage, now_s
