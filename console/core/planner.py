"""Planning (SPEC 4): the docking solve for a tracked {T}, and one planning tick.

sources -> estimator (joint angles; the attachment's {T} in {B}, tracked)
-> the docking solve (:func:`solve_for_tee`: where to park, the docking
point, its joint angles; it depends on {T} in {B} alone, so it runs once per
camera frame, off the sensor tick) -> the tick (:class:`Planner`: the stage
and the numbers still to go, one immutable :class:`ConsoleState`) -> the
view, which only draws what this returns.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from console.core.docking import (
    ArmPlanePose,
    DockingPlan,
    collision_margin,
    solve_docking_point,
    tee_carried_by_hitch,
)
from console.core.kinematics import FRAME_NAMES, IKSolution, forward_kinematics, inverse_kinematics
from console.core.model import Attachment, RobotModel
from console.core.placement import BaseTarget, base_target
from console.core.stages import (
    FROM_RANGE_ALIGNMENT,
    Guidance,
    Stage,
    StageInputs,
    StageMachine,
    Tolerances,
)
from console.core.transforms import inverse_transform

# what the panel says of preparation's numbers when the camera locates nothing
HELD = (
    "numbers from the joints, for the plan made when the attachment was last seen {age_s:.0f} s "
    "ago (the base must stay parked)"
)
# what the panel says of numbers worked out from the joints alone
CARRIED = (
    "numbers from the joints: the docked quick-hitch hides the attachment's tag (its upper "
    "shaft held in the hitch, the attachment turns about its support point as it is lifted)"
)


@dataclass(frozen=True)
class DockingSolution:
    """For one {T} in {B}: where to park, the docking plan from there, and its joint angles."""

    base_target: BaseTarget  # the assistance wireframe, or why no base position docks
    plan: DockingPlan | None  # for {T} as seen from the parked base; None without a base target
    ik: IKSolution | None  # joint angles for that plan

    @property
    def usable(self) -> bool:
        """A base position docks and its joint angles are inside their ranges."""
        return self.base_target.reachable and self.ik is not None and self.ik.reachable

    @property
    def why_not(self) -> str | None:
        """What fails, when the plan (not the data) is what fails."""
        if not self.base_target.reachable:
            return self.base_target.reason
        if self.ik is not None and not self.ik.reachable:
            return "; ".join(v.message for v in self.ik.violations)
        return None


def solve_for_tee(
    robot: RobotModel, attachment: Attachment, T_base_tee: np.ndarray
) -> DockingSolution:
    """The docking solve for {T} in {B}: the base target (where to park), the docking plan from
    there (Algorithm 1), and its joint angles."""
    plan = ik = None
    target = base_target(robot, attachment, T_base_tee)
    if target.reachable:
        goal = target.tee_target
        plan = solve_docking_point(robot, attachment, ArmPlanePose(goal.x_m, goal.z_m, goal.rz_rad))
        ik = inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    return DockingSolution(target, plan, ik)


@dataclass(frozen=True)
class SolvedAttachment:
    """The attachment as the tick takes it: tracked, with the docking solution for that pose."""

    name: str
    T_base_tee: np.ndarray
    solution: DockingSolution  # solve_for_tee of exactly this T_base_tee


@dataclass(frozen=True)
class ConsoleState:
    """Everything the view draws for one tick; None wherever the data for it is missing or
    stale."""

    time_s: float
    joints_rad: np.ndarray | None  # as measured (None: stale)
    attachment: str | None
    T_base_tee: np.ndarray | None  # None: the attachment is not tracked
    solution: DockingSolution | None  # the plan in force: this tick's, or the one frozen
    guidance: Guidance
    # edge to the collision ellipse (<0: inside); None: not live
    collision_margin_m: float | None = None


class Planner:
    """Keeps the stage machine and the plan frozen once the quick-hitch reaches the attachment."""

    def __init__(
        self, robot: RobotModel, attachments: dict[str, Attachment], tolerances: Tolerances
    ) -> None:
        self.robot, self.attachments = robot, attachments
        self.machine = StageMachine(robot, tolerances)
        # From range alignment on the attachment moves with the quick-hitch (it is lifted): the
        # wireframe, the plan and the joint targets are those it had at rest.
        self._frozen: DockingSolution | None = None
        # In angle alignment the docked quick-hitch, lifting the attachment, soon hides its tag:
        # the attachment as last seen there, carried on by the hitch (tee_carried_by_hitch)
        # (its name, T_base_tee, and {T}'s height above {W} then)
        self._docked_seen: tuple[str, np.ndarray, float] | None = None
        # In preparation the attachment lies still and the base is parked: the attachment as last
        # seen there, and when, holds its plan while the arm's moves turn the tags from the camera
        self._prepared_seen: tuple[SolvedAttachment, float] | None = None

    def tick(
        self,
        time_s: float,
        joints_rad: np.ndarray | None,
        joints_age_s: float | None,
        seen: SolvedAttachment | None,
        lock_engaged: bool | None,
        why_unseen: str | None = None,
        contact_closed: bool | None = None,
    ) -> ConsoleState:
        """One tick: the joints as measured (and how old they are), the attachment as tracked and
        solved, the lock switch, and what the camera's last image said when it located nothing
        (the operator is told that, not only that the attachment is not located)."""
        stale = (
            joints_rad is None
            or joints_age_s is None
            or joints_age_s > self.machine.tolerances.stale_after_s
        )
        if stale or not np.isfinite(np.asarray(joints_rad, dtype=float)).all():
            joints_rad = None
        if seen is not None and (joints_rad is None or seen.name not in self.attachments):
            seen = None
        # numbers go on without a sighting only while the camera streams and its images say why
        # they locate nothing (a tag turned away or covered): not while it is stalled or gone
        images_say = why_unseen is not None
        seen, held_s = self._held(time_s, joints_rad, seen, images_say)
        T_hitch_tee = T_base_hitch = None
        if joints_rad is not None:
            T_base_hitch = forward_kinematics(self.robot.arm, joints_rad)[FRAME_NAMES.index("W")]
        if seen is not None:
            T_hitch_tee = inverse_transform(T_base_hitch) @ seen.T_base_tee
        carried = self._carried(T_base_hitch, seen, images_say)
        if carried is not None:
            T_hitch_tee = carried
        solution = None
        if self.machine.stage in FROM_RANGE_ALIGNMENT and self._frozen is not None:
            solution = self._frozen
        elif seen is not None:
            solution = seen.solution
        usable = solution is not None and solution.usable
        guidance = self.machine.update(
            StageInputs(
                time_s,
                joints_rad,
                solution.base_target if usable else None,
                solution.plan if usable else None,
                np.array(solution.ik.joints_rad) if usable else None,
                T_hitch_tee if usable else None,
                lock_engaged,
                contact_closed,
                T_hitch_tee_estimated=carried is not None,
            )
        )
        if self.machine.stage in FROM_RANGE_ALIGNMENT:
            if self._frozen is None and usable:
                self._frozen = solution
        else:
            self._frozen = None
        if carried is not None and guidance.live:
            guidance = replace(guidance, estimated=CARRIED)
        elif held_s is not None and guidance.live:
            guidance = replace(guidance, estimated=HELD.format(age_s=held_s))
        if not guidance.live and solution is not None and solution.why_not is not None:
            guidance = replace(guidance, why_not_live=solution.why_not)
        elif not guidance.live and seen is None and joints_rad is not None and why_unseen:
            guidance = replace(
                guidance, why_not_live=f"the attachment is not located: {why_unseen}"
            )
        margin = None
        if guidance.live and T_hitch_tee is not None:
            # the quick-hitch edge (its lower seat), in {W}, then in {T}
            p_hitch_edge = np.array([*self.robot.hitch.lower_seat_m, 0.0, 1.0])
            p_tee_edge = inverse_transform(T_hitch_tee) @ p_hitch_edge
            name = seen.name if seen is not None else self._docked_seen[0]
            margin = collision_margin(self.attachments[name], p_tee_edge[:2])
        return ConsoleState(
            time_s,
            joints_rad,
            None if seen is None else seen.name,
            None if seen is None else seen.T_base_tee,
            solution,
            guidance,
            margin,
        )

    def _held(
        self,
        time_s: float,
        joints_rad: np.ndarray | None,
        seen: SolvedAttachment | None,
        images_say: bool,
    ) -> tuple[SolvedAttachment | None, float | None]:
        """The attachment the tick plans for, and how long it has been held (None: seen now).
        In preparation only, with live joints: the attachment as last seen (in any stage: the
        sighting that ended initialization may be the last), when
        the camera locates nothing now. The goal there is the joints' (the spheres, the tool
        tilt), which need only the sensors once the plan is made, as in the paper; the base
        offsets are those last seen (the base must stay parked)."""
        if seen is not None:
            # in any stage: the sighting that ends initialization is the one preparation holds
            self._prepared_seen = (seen, time_s)
            return seen, None
        if (
            self.machine.stage is not Stage.PREPARATION
            or joints_rad is None
            or self._prepared_seen is None
            or not images_say
        ):
            return None, None
        held, at_s = self._prepared_seen
        return held, time_s - at_s

    def _carried(
        self, T_base_hitch: np.ndarray | None, seen: SolvedAttachment | None, images_say: bool
    ):
        """T_hitch_tee worked out from the joints in angle alignment, when the camera locates
        nothing: the attachment as last seen in this stage, turned about its support point by
        the hitch that holds its upper shaft; None when it was not seen in this stage, when the
        joints are stale, or when {W} has left the circle {T} can reach (the hitch let go)."""
        if self.machine.stage is not Stage.ANGLE_ALIGNMENT or self._frozen is None:
            self._docked_seen = None
            return None
        if T_base_hitch is None:  # the joints are stale
            return None
        if seen is not None:
            # the first sighting of the stage only: the attachment still at rest (or nearly), so
            # its tracked pose is where it is now; once it is lifted, the track lags the lift by
            # the image's age and the filter's (0.2-0.3 s), and the shaft's height in the hook
            # worked out from a lagging pose and the present joints was off by 2 cm (2.5 deg)
            if self._docked_seen is None:
                above_m = float(seen.T_base_tee[2, 3] - T_base_hitch[2, 3])
                self._docked_seen = (seen.name, seen.T_base_tee, above_m)
            return None
        if self._docked_seen is None or not images_say:
            return None
        name, T_base_tee, above_m = self._docked_seen
        T_base_carried, off_m = tee_carried_by_hitch(
            self.attachments[name], T_base_tee, T_base_hitch[:3, 3], above_m
        )
        if off_m > self.machine.tolerances.hook_m:
            return None
        return inverse_transform(T_base_hitch) @ T_base_carried
