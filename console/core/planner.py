"""One planning tick (SPEC 4): the latest joints and attachment pose in, one immutable console state
out.

sources -> estimator (joint angles, the attachment in {W}) -> this planner
(the attachment in {B}, where to park, the docking plan and its joint
angles, the stage) -> the view, which only draws what this returns.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from console.core.compensation import inverse_transform
from console.core.docking import ArmPlanePose, DockingPlan, collision_margin, solve_docking_point
from console.core.kinematics import IKSolution, forward_kinematics, inverse_kinematics
from console.core.model import Attachment, RobotModel
from console.core.placement import BaseTarget, base_target
from console.core.stages import Guidance, Snapshot, StageMachine


@dataclass(frozen=True)
class ConsoleState:
    """Everything the view draws for one tick; None wherever the data for it is missing or stale."""

    time_s: float
    joints_rad: np.ndarray | None  # as measured (None: stale)
    attachment: str | None
    tee_in_base: np.ndarray | None  # B_T_T (None: the attachment is not tracked)
    base_target: BaseTarget | None  # the assistance wireframe
    plan: DockingPlan | None  # for {T} as seen from the parked base
    target: IKSolution | None  # joint angles for that plan
    guidance: Guidance
    collision_margin_m: float | None = (
        None  # quick-hitch edge to the collision ellipse (<0: inside); None: not live
    )


# Once the quick-hitch meets the attachment, the attachment moves with it (it is lifted): from then
# on the wireframe, the plan and the joint targets are those it had at rest.
_ALIGNING = ("range alignment", "angle alignment", "done")


class Planner:
    """Keeps the stage machine; the rest is worked out afresh each tick, frozen once alignment
    starts."""

    def __init__(
        self, robot: RobotModel, attachments: dict[str, Attachment], machine: StageMachine
    ) -> None:
        self.robot, self.attachments, self.machine = robot, attachments, machine
        self._frozen: tuple[BaseTarget, DockingPlan, IKSolution] | None = None
        # The plan depends on {T} in {B} alone, which stands still between camera frames while the
        # sensor ticks at 100 Hz: solved once per new {T}.
        self._solved: tuple[str, bytes, tuple] | None = None

    def tick(
        self,
        time_s: float,
        joints_rad: np.ndarray | None,
        joints_age_s: float | None,
        attachment: str | None,
        tee_in_base_now: np.ndarray | None,
        lock_engaged: bool | None,
    ) -> ConsoleState:
        """``tee_in_base_now`` is B_T_T as tracked (the camera's W_T_T through the joints, eq. 3)."""
        stale = (
            joints_rad is None
            or joints_age_s is None
            or joints_age_s > self.machine.tolerances.stale_after_s
        )
        if stale or not np.isfinite(np.asarray(joints_rad, dtype=float)).all():
            joints_rad = None
        tee = target = plan = ik = hitch_to_tee = None
        if (
            joints_rad is not None
            and tee_in_base_now is not None
            and attachment in self.attachments
        ):
            tee = tee_in_base_now
            hitch_to_tee = (
                inverse_transform(forward_kinematics(self.robot.arm, joints_rad)[5]) @ tee
            )
        if self.machine.stage in _ALIGNING and self._frozen is not None:
            target, plan, ik = self._frozen
        elif tee is not None:
            target, plan, ik = self.solve(attachment, tee)
        usable = (
            target
            if target is not None and target.reachable and ik is not None and ik.reachable
            else None
        )
        guidance = self.machine.update(
            Snapshot(
                time_s,
                joints_rad,
                usable,
                plan if usable else None,
                np.array(ik.joints_rad) if usable else None,
                hitch_to_tee if usable else None,
                lock_engaged,
            )
        )
        if self.machine.stage in _ALIGNING:
            if self._frozen is None and usable is not None:
                self._frozen = (target, plan, ik)
        else:
            self._frozen = None
        # when the plan, not the data, is what fails, say what fails
        if not guidance.live and target is not None and not target.reachable:
            guidance = replace(guidance, why_not_live=target.reason)
        elif not guidance.live and ik is not None and not ik.reachable:
            guidance = replace(guidance, why_not_live="; ".join(v.message for v in ik.violations))
        margin = None
        if guidance.live and hitch_to_tee is not None:
            seat = np.array(
                [*self.robot.hitch.lower_seat_m, 0.0, 1.0]
            )  # the quick-hitch edge, in {W}
            margin = collision_margin(
                self.attachments[attachment], (inverse_transform(hitch_to_tee) @ seat)[:2]
            )
        return ConsoleState(time_s, joints_rad, attachment, tee, target, plan, ik, guidance, margin)

    def solve(self, attachment: str, tee: np.ndarray) -> Solution:
        """Where to park, the docking plan and its joint angles for {T} in {B}; kept for the next
        tick."""
        key = (attachment, np.ascontiguousarray(tee).tobytes())
        solved = self._solved  # once: the camera side may replace it meanwhile
        if solved is not None and solved[:2] == key:
            return solved[2]
        solution = solve_for_tee(self.robot, self.attachments[attachment], tee)
        self._solved = (*key, solution)
        return solution

    def accept(self, attachment: str, tee: np.ndarray, solution: Solution) -> None:
        """A solution worked out elsewhere (the camera side solves each new {T} so that the tick
        finds it done).

        Safe from another thread than ``tick``: the kept result is replaced in one assignment.
        """
        self._solved = (attachment, np.ascontiguousarray(tee).tobytes(), solution)


Solution = tuple[BaseTarget, DockingPlan | None, IKSolution | None]


def solve_for_tee(robot: RobotModel, attachment: Attachment, tee: np.ndarray) -> Solution:
    """For {T} in {B}: the base target (where to park), the docking plan from there, and its joint
    angles."""
    plan = ik = None
    target = base_target(robot, attachment, tee)
    if target.reachable:
        goal = target.tee_target
        plan = solve_docking_point(robot, attachment, ArmPlanePose(goal.x_m, goal.z_m, goal.rz_rad))
        ik = inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    return target, plan, ik
