"""The stage machine (SPEC 3): forwards through the four stages, back when a goal is lost, no
flicker."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import RZ_T0

from console.core.docking import ArmPlanePose, solve_docking_point
from console.core.kinematics import forward_kinematics, inverse_kinematics
from console.core.placement import base_target
from console.core.stages import STAGES, Stage, StageInputs, StageMachine, Tolerances, measure
from console.core.transforms import inverse_transform


def _tee(x, y, yaw):
    """{T} in the present {B}: the hammer lying at (x, y) seen from a base turned by -yaw."""
    c, s = math.cos(RZ_T0), math.sin(RZ_T0)
    lying = np.array([[c, -s, 0, 0], [0, 0, -1, 0], [s, c, 0, 0.485], [0, 0, 0, 1]], dtype=float)
    turn = np.eye(4)
    turn[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    lying[:2, 3] = (x, y)
    return turn @ lying


class Scene:
    def __init__(self, robot, hammer):
        self.robot, self.hammer = robot, hammer
        self.parked = base_target(robot, hammer, _tee(3.0, 0.0, 0.0))
        self.mid = self.parked.tee_target.x_m
        plan = solve_docking_point(robot, hammer, ArmPlanePose(self.mid, 0.485, RZ_T0))
        self.plan = plan
        self.target = np.array(
            inverse_kinematics(
                robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad
            ).joints_rad
        )

    def snapshot(self, t, T_base_tee, joints, lock=False, stale=False, lost=False):
        hitch = forward_kinematics(self.robot.arm, joints)[5]
        return StageInputs(
            t,
            None if stale else joints,
            base_target(self.robot, self.hammer, T_base_tee),
            self.plan,
            self.target,
            None if lost else inverse_transform(hitch) @ T_base_tee,
            lock,
        )


@pytest.fixture()
def scene(robot, hammer):
    return Scene(robot, hammer)


STOWED = np.radians([0.0, 130.0, -105.0, -95.0, 50.0])
NO_TAG = "no attachment tag in view"  # what a streaming camera's image says when it locates none


def test_a_whole_change_goes_through_the_four_stages(robot, scene):
    machine = StageMachine(robot)
    far = _tee(scene.mid + 0.6, 0.4, math.radians(10))
    g = machine.update(scene.snapshot(0.0, far, STOWED))
    assert g.stage is Stage.INITIALIZATION and g.live and g.measures.base_offsets[0] > 0.3
    parked = _tee(scene.mid + 0.01, -0.01, math.radians(0.5))
    assert machine.update(scene.snapshot(60.0, parked, STOWED)).stage is Stage.PREPARATION
    g = machine.update(scene.snapshot(62.0, parked, STOWED))
    assert g.measures.joint_deltas_rad[1] == pytest.approx(scene.target[1] - STOWED[1], abs=1e-9)
    assert (
        machine.update(scene.snapshot(125.0, parked, scene.target)).stage is Stage.RANGE_ALIGNMENT
    )
    docked = scene.target.copy()
    docked[3] += robot.hitch.reserve_angle_rad  # joint 4 turned by the reserve: {W} on {T}
    g = machine.update(scene.snapshot(130.0, parked, docked))
    assert g.stage is Stage.ANGLE_ALIGNMENT and g.measures.hitch_tee_distance_m < 0.02
    # {T}'s X axis still 22.9 deg ahead of {W}'s (73.5 - 50.6): the lift and joint 4 close it
    # together
    assert math.degrees(g.measures.angle_left_rad) == pytest.approx(22.9, abs=0.2)
    g = machine.update(scene.snapshot(135.0, parked, docked, lock=True))
    assert g.stage is Stage.DONE
    # the paper's Table 3 with guidance
    assert g.stage_times_s == pytest.approx(
        {
            Stage.INITIALIZATION: 60.0,
            Stage.PREPARATION: 65.0,
            Stage.RANGE_ALIGNMENT: 5.0,
            Stage.ANGLE_ALIGNMENT: 5.0,
        }
    )


def test_the_lock_closing_ends_the_change_with_the_tag_hidden(robot, scene):
    """In angle alignment the docked quick-hitch may cover the attachment's tag: the lock switch,
    on a live link, still ends the change. Not on stale data, and not in an earlier stage."""
    parked = _tee(scene.mid, 0.0, 0.0)
    docked = scene.target.copy()
    docked[3] += robot.hitch.reserve_angle_rad

    def aligning():
        machine = StageMachine(robot)
        machine.update(scene.snapshot(0.0, parked, STOWED))
        machine.update(scene.snapshot(1.0, parked, scene.target))
        machine.update(scene.snapshot(2.0, parked, docked))
        assert machine.stage is Stage.ANGLE_ALIGNMENT
        return machine

    machine = aligning()
    hidden = machine.update(scene.snapshot(3.0, parked, docked, lost=True))
    assert hidden.stage is Stage.ANGLE_ALIGNMENT and not hidden.live
    assert hidden.lock_engaged is False  # the switch as the link says it, the tag hidden or not
    done = machine.update(scene.snapshot(4.0, parked, docked, lock=True, lost=True))
    assert done.stage is Stage.DONE and done.lock_engaged is True
    machine = aligning()
    stale = machine.update(scene.snapshot(4.0, parked, docked, lock=True, lost=True, stale=True))
    assert stale.stage is Stage.ANGLE_ALIGNMENT and stale.lock_engaged is None
    early = StageMachine(robot)
    early.update(scene.snapshot(0.0, parked, STOWED))
    assert early.stage is Stage.PREPARATION
    locked = early.update(scene.snapshot(1.0, parked, STOWED, lock=True, lost=True))
    assert locked.stage is Stage.PREPARATION


def test_hysteresis_and_going_back(robot, scene):
    tol = Tolerances()
    machine = StageMachine(robot, tol)
    machine.update(scene.snapshot(0.0, _tee(scene.mid, 0.0, 0.0), STOWED))
    assert machine.stage is Stage.PREPARATION
    # outside the tolerance, inside the hysteresis
    wobble = _tee(scene.mid + 1.2 * tol.base_m, 0.0, 0.0)
    assert machine.update(scene.snapshot(1.0, wobble, STOWED)).stage is Stage.PREPARATION
    away = _tee(scene.mid + 2.0 * tol.base_m, 0.0, 0.0)  # the operator drives away again
    assert machine.update(scene.snapshot(2.0, away, STOWED)).stage is Stage.INITIALIZATION


def test_no_going_back_while_the_attachment_sits_in_the_hitch(robot, scene):
    """In angle alignment the attachment is lifted with the quick-hitch: a base or a sphere worked
    out from it says nothing about the parking (seen in training: the stage fell back to
    initialization and the trainee drove off with the attachment hooked). While the contact
    switch says it sits in the hitch the stage holds; with the switch open it steps back."""
    tol = Tolerances()
    away = _tee(scene.mid + 2.0 * tol.base_m, 0.0, 0.0)
    docked = scene.target.copy()
    docked[3] += robot.hitch.reserve_angle_rad
    for contact, expected in ((True, Stage.ANGLE_ALIGNMENT), (False, Stage.INITIALIZATION)):
        machine = StageMachine(robot, tol, stage=Stage.ANGLE_ALIGNMENT)
        inputs = dataclasses.replace(scene.snapshot(0.0, away, docked), contact_closed=contact)
        assert machine.update(inputs).stage is expected, contact
    # the switch at fault (None) is not taken as closed
    machine = StageMachine(robot, tol, stage=Stage.ANGLE_ALIGNMENT)
    inputs = dataclasses.replace(scene.snapshot(0.0, away, docked), contact_closed=None)
    assert machine.update(inputs).stage is Stage.INITIALIZATION


def test_stale_or_lost_data_freezes_the_stage_and_shows_no_numbers(robot, scene):
    machine = StageMachine(robot)
    machine.update(scene.snapshot(0.0, _tee(scene.mid, 0.0, 0.0), STOWED))
    stale = machine.update(scene.snapshot(1.0, _tee(scene.mid + 1.0, 0.0, 0.0), STOWED, stale=True))
    assert (
        stale.stage is Stage.PREPARATION
        and not stale.live
        and stale.why_not_live == "sensor data is stale"
    )
    assert stale.measures is None
    lost = machine.update(scene.snapshot(2.0, _tee(scene.mid, 0.0, 0.0), STOWED, lost=True))
    assert not lost.live and lost.why_not_live == "the attachment is not in view"
    assert STAGES[0] is Stage.INITIALIZATION and len(STAGES) == 5


def test_tolerances_come_from_the_config(tmp_path):
    from console.config import ConfigError, assets_dir, load_tolerances

    tol = load_tolerances()
    assert tol == Tolerances()  # the file holds the defaults of SPEC 3
    path = tmp_path / "console.toml"
    path.write_text(
        (assets_dir() / "console.toml").read_text().replace("hysteresis = 1.5", "hysteresis = 0.5")
    )
    with pytest.raises(ConfigError, match="stages.hysteresis: must be at least 1"):
        load_tolerances(path)


def test_planner_ticks_from_measurements_to_guidance(robot, hammer):
    """Joints and the tracked attachment in {B} in, the wireframe, plan, joint targets and stage
    out."""
    from console.core.planner import Planner, SolvedAttachment, solve_for_tee

    def seen(T_base_tee):
        return SolvedAttachment(
            "breaker_hammer", T_base_tee, solve_for_tee(robot, hammer, T_base_tee)
        )

    scene = Scene(robot, hammer)
    planner = Planner(robot, {"breaker_hammer": hammer}, Tolerances())
    tee = _tee(scene.mid + 0.5, 0.3, math.radians(8))
    state = planner.tick(0.0, STOWED, 0.01, seen(tee), False)
    np.testing.assert_allclose(state.T_base_tee, tee, atol=1e-9)
    assert state.guidance.stage is Stage.INITIALIZATION and state.guidance.live
    solution = state.solution
    assert solution.base_target.reachable and solution.ik.reachable and solution.plan is not None
    assert state.guidance.measures.base_offsets[0] == pytest.approx(solution.base_target.forward_m)
    # stale joints: no numbers, the reason said, the stage kept
    stale = planner.tick(1.0, STOWED, 2.0, seen(tee), False)
    assert (
        stale.joints_rad is None
        and not stale.guidance.live
        and stale.guidance.why_not_live == "sensor data is stale"
    )
    # an attachment out of reach: the reason is the planner's
    high = _tee(3.0, 0.0, 0.0)
    high[2, 3] = 2.6
    out = planner.tick(2.0, STOWED, 0.01, seen(high), False)
    assert not out.guidance.live and "no base position can dock" in out.guidance.why_not_live
    # nothing located: what the camera's image said is what the operator reads
    why = "the reference tag on the quick-hitch is not in view"
    unseen = planner.tick(3.0, STOWED, 0.01, None, False, why)
    assert unseen.guidance.why_not_live == f"the attachment is not located: {why}"
    assert planner.tick(4.0, STOWED, 0.01, None, False).guidance.why_not_live == (
        "the attachment is not in view"  # no image to say more
    )
    # stale joints come first: without them nothing is placed, whatever the image says
    assert planner.tick(5.0, STOWED, 2.0, None, False, why).guidance.why_not_live == (
        "sensor data is stale"
    )


def test_the_path_fix_is_worked_out_in_range_alignment_only(robot, scene):
    """How {W}'s path about joint 4 misses {T} (and the turns that close it) is range
    alignment's number: worked out in that stage, left at its defaults in the others."""
    machine = StageMachine(robot)
    parked = _tee(scene.mid + 0.01, -0.01, math.radians(0.5))
    g = machine.update(scene.snapshot(0.0, parked, STOWED))
    assert g.stage is Stage.PREPARATION and g.measures.path_fix_m_per_rad == (math.inf,) * 3
    off = scene.target.copy()
    off[1] += math.radians(0.4)  # the boom 0.4 deg off the plan: within preparation's spheres
    g = machine.update(scene.snapshot(1.0, parked, off))
    assert g.stage is Stage.RANGE_ALIGNMENT  # entered on this tick: its numbers on this tick
    assert g.measures.joint4_path_miss_m > 0.005
    assert all(math.isfinite(v) for v in g.measures.path_fix_m_per_rad)
    assert g.measures == measure(robot, scene.snapshot(1.0, parked, off))


def test_angle_alignment_goes_on_from_the_joints_when_the_tag_is_hidden(robot, hammer):
    """The simulated change (console.recording.simulate's motion, the hammer lifted on SPEC
    2.5's path): the docked quick-hitch hides the hammer's tag two seconds into angle
    alignment. The numbers go on from the joints, said so on the panel, within a tenth of a
    degree of the angle truly left, until the axes are aligned; a hitch that let go of the
    shaft, or stale joints, give none."""
    from console.core.docking import docking_geometry, lifted_tee
    from console.core.planner import CARRIED, Planner, SolvedAttachment, solve_for_tee
    from console.recording.simulate import Timeline, base_pose, change_motion

    timeline = Timeline()
    motion = change_motion(robot, hammer, timeline, 100.0, np.random.default_rng(1))
    geometry = docking_geometry(robot, hammer, hammer.rest_rz_rad)
    T_base_world = inverse_transform(base_pose(*motion.base_xyyaw[-1]))
    rest = T_base_world @ motion.T_world_tee
    solution = solve_for_tee(robot, hammer, rest)
    planner = Planner(robot, {"breaker_hammer": hammer}, Tolerances())
    angle_starts_s = motion.stage_starts_s[3]
    hidden_from_s = angle_starts_s + 2.0
    estimated = []
    for i in range(int(timeline.drive_s * 100), motion.t.size, 10):
        t, joints = float(motion.t[i]), motion.joints_rad[i]
        T_base_tee = T_base_world @ lifted_tee(motion.T_world_tee, geometry, motion.lift_rad[i])
        hidden = t >= hidden_from_s
        seen = None if hidden else SolvedAttachment("breaker_hammer", T_base_tee, solution)
        state = planner.tick(t, joints, 0.01, seen, False, None if seen else NO_TAG)
        g = state.guidance
        assert g.stage is not Stage.DONE  # not on the numbers from the joints alone
        if not hidden:
            assert g.estimated is None
            continue
        assert g.stage is Stage.ANGLE_ALIGNMENT and g.live and g.estimated == CARRIED, (t, g)
        T_hitch_tee = inverse_transform(forward_kinematics(robot.arm, joints)[5]) @ T_base_tee
        truth_rad = math.atan2(T_hitch_tee[1, 0], T_hitch_tee[0, 0])
        # within 0.4 deg: this simulated motion eases the lift and the turn of joint 4 each on
        # its own curve, so {T}'s height above {W} drifts from the one seen as the stage began
        # (0.34 deg at most here; the lock takes 2.5); on SPEC 2.5's own path, which the
        # training machine follows, the model is exact
        # (test_docking.py::test_the_hitch_carries_the_attachment_on_its_lift_path)
        assert g.measures.angle_left_rad == pytest.approx(truth_rad, abs=math.radians(0.4))
        estimated.append(t)
    assert estimated and estimated[0] < angle_starts_s + 2.2 and len(estimated) > 20
    # aligned by those numbers, the change waits for the lock pin (a refused pin is aligned again
    # by them), and ends with the lock switch closing
    state = planner.tick(timeline.total_s, motion.joints_rad[-1], 0.01, None, False, NO_TAG)
    g = state.guidance
    assert g.stage is Stage.ANGLE_ALIGNMENT and g.live and g.estimated == CARRIED
    assert abs(g.measures.angle_left_rad) < Tolerances().aligned_rad
    state = planner.tick(timeline.total_s + 0.1, motion.joints_rad[-1], 0.01, None, True, NO_TAG)
    assert state.guidance.stage is Stage.DONE

    def fresh_in_angle_alignment() -> Planner:
        p = Planner(robot, {"breaker_hammer": hammer}, Tolerances())
        for i in range(int(timeline.drive_s * 100), int(hidden_from_s * 100), 10):
            T = T_base_world @ lifted_tee(motion.T_world_tee, geometry, motion.lift_rad[i])
            p.tick(
                float(motion.t[i]),
                motion.joints_rad[i],
                0.01,
                SolvedAttachment("breaker_hammer", T, solution),
                False,
            )
        assert p.machine.stage is Stage.ANGLE_ALIGNMENT
        return p

    k = int(hidden_from_s * 100)
    let_go = motion.joints_rad[k].copy()
    let_go[0] += math.radians(5.0)  # slewed off: {W} 0.2 m to the side of the shaft
    g = fresh_in_angle_alignment().tick(hidden_from_s, let_go, 0.01, None, False, NO_TAG).guidance
    assert not g.live and g.estimated is None
    # a camera that stalled says nothing of why: no numbers from the joints then
    g = fresh_in_angle_alignment().tick(hidden_from_s, motion.joints_rad[k], 0.01, None, False)
    assert not g.guidance.live
    g = fresh_in_angle_alignment().tick(
        hidden_from_s, motion.joints_rad[k], 2.0, None, False, NO_TAG
    )
    assert not g.guidance.live and g.guidance.why_not_live == "sensor data is stale"


def test_preparation_holds_its_plan_while_the_tags_are_turned_away(robot, hammer):
    """In preparation the attachment lies still and the base is parked: when the camera locates
    nothing (the tool tilt turns the quick-hitch's tags edge-on), the joints' numbers go on for
    the plan made when it was last seen, and the panel says how long ago. Not in
    initialization (the base is moving) nor in range alignment (the docking needs {T} seen)."""
    from console.core.planner import Planner, SolvedAttachment, solve_for_tee

    scene = Scene(robot, hammer)
    parked = _tee(scene.mid + 0.01, -0.01, math.radians(0.5))
    seen = SolvedAttachment("breaker_hammer", parked, solve_for_tee(robot, hammer, parked))
    planner = Planner(robot, {"breaker_hammer": hammer}, Tolerances())
    assert not planner.tick(0.0, STOWED, 0.01, None, False, NO_TAG).guidance.live  # none seen yet
    state = planner.tick(1.0, STOWED, 0.01, seen, False)
    assert state.guidance.stage is Stage.PREPARATION and state.guidance.estimated is None
    halfway = STOWED + 0.5 * (scene.target - STOWED)
    # a stalled camera says nothing of why it locates nothing: no hold
    assert not planner.tick(4.9, halfway, 0.01, None, False).guidance.live
    g = planner.tick(5.0, halfway, 0.01, None, False, NO_TAG).guidance
    assert g.stage is Stage.PREPARATION and g.live
    assert g.estimated == (
        "numbers from the joints, for the plan made when the attachment was last seen 4 s ago "
        "(the base must stay parked)"
    )
    np.testing.assert_allclose(
        g.measures.joint_deltas_rad[1], scene.target[1] - halfway[1], atol=1e-9
    )
    # stale joints: nothing
    assert not planner.tick(5.5, halfway, 2.0, None, False, NO_TAG).guidance.live
    # on target by the joints: range alignment, where {T} must be seen again
    g = planner.tick(6.0, scene.target, 0.01, None, False, NO_TAG).guidance
    assert g.stage is Stage.RANGE_ALIGNMENT
    assert not planner.tick(6.1, scene.target, 0.01, None, False, NO_TAG).guidance.live
    # in initialization nothing is held
    fresh = Planner(robot, {"breaker_hammer": hammer}, Tolerances())
    far = _tee(scene.mid + 0.6, 0.4, math.radians(10))
    far_seen = SolvedAttachment("breaker_hammer", far, solve_for_tee(robot, hammer, far))
    assert fresh.tick(0.0, STOWED, 0.01, far_seen, False).guidance.stage is Stage.INITIALIZATION
    assert not fresh.tick(0.5, STOWED, 0.01, None, False, NO_TAG).guidance.live


def test_range_alignments_path_correction_does_not_lead_back_to_preparation(robot, scene):
    """Range alignment's boom (or slew, arm) correction closes the miss of {W}'s path by moving
    joint 4 about as far, off preparation's sphere: the miss it began with is allowed the
    spheres on top of the hysteresis, and no more."""
    tol = Tolerances()
    parked = _tee(scene.mid + 0.01, -0.01, math.radians(0.5))
    off = scene.target.copy()
    off[1] += math.radians(0.4)  # the boom 0.4 deg off the plan: within preparation's spheres

    def in_range_alignment() -> tuple[StageMachine, float]:
        machine = StageMachine(robot, tol)
        machine.update(scene.snapshot(0.0, parked, STOWED))
        g = machine.update(scene.snapshot(1.0, parked, off))
        assert g.stage is Stage.RANGE_ALIGNMENT
        return machine, g.measures.joint4_path_miss_m

    def boom_turned(turn_rad: float) -> np.ndarray:
        joints = off.copy()
        joints[1] += turn_rad
        return joints

    def spheres_m(joints) -> float:
        return max(measure(robot, scene.snapshot(0.0, parked, joints)).sphere_errors_m)

    _, miss_m = in_range_alignment()
    assert miss_m > 0.005
    hold_m = tol.sphere_m * tol.hysteresis
    turns = np.radians(np.arange(0.0, 6.0, 0.01))
    # the first turn that takes the spheres past the hysteresis, and past it and the miss
    past_hold = next(t for t in turns if spheres_m(boom_turned(t)) > hold_m + 0.1 * miss_m)
    past_both = next(t for t in turns if spheres_m(boom_turned(t)) > hold_m + miss_m + 0.002)
    machine, _ = in_range_alignment()
    assert machine.update(scene.snapshot(2.0, parked, boom_turned(past_hold))).stage is (
        Stage.RANGE_ALIGNMENT
    )
    machine, _ = in_range_alignment()
    assert machine.update(scene.snapshot(2.0, parked, boom_turned(past_both))).stage is (
        Stage.PREPARATION
    )
    # until range alignment has measured the miss it begins with, nothing more is allowed
    machine = StageMachine(robot, tol, stage=Stage.RANGE_ALIGNMENT)
    assert machine.update(scene.snapshot(0.0, parked, boom_turned(past_hold))).stage is (
        Stage.PREPARATION
    )


def test_angle_alignment_keeps_range_alignments_allowance(robot, scene):
    """{W} reaching {T} with the spheres where range alignment's path correction put them
    (past the hysteresis, within it and the miss): angle alignment goes on, not back to
    preparation (seen in training: entered and left in the same tick)."""
    tol = Tolerances()
    parked = _tee(scene.mid + 0.01, -0.01, math.radians(0.5))
    off = scene.target.copy()
    off[1] += math.radians(0.4)
    machine = StageMachine(robot, tol)
    machine.update(scene.snapshot(0.0, parked, STOWED))
    g = machine.update(scene.snapshot(1.0, parked, off))
    assert g.stage is Stage.RANGE_ALIGNMENT
    miss_m = g.measures.joint4_path_miss_m
    hold_m = tol.sphere_m * tol.hysteresis

    def spheres_m(joints) -> float:
        return max(measure(robot, scene.snapshot(0.0, parked, joints)).sphere_errors_m)

    # the boom turned on until the spheres are past the hysteresis (not past it and the miss)
    corrected = off.copy()
    while spheres_m(corrected) <= hold_m + 0.3 * miss_m:
        corrected[1] += math.radians(0.01)
    assert spheres_m(corrected) < hold_m + miss_m
    assert machine.update(scene.snapshot(2.0, parked, corrected)).stage is Stage.RANGE_ALIGNMENT
    # joint 4 turned by the reserve, and {T} where {W} then is: range alignment's goal met
    docked = corrected.copy()
    docked[3] += robot.hitch.reserve_angle_rad
    at_hitch = parked.copy()
    at_hitch[:3, 3] = forward_kinematics(robot.arm, docked)[5][:3, 3]
    g = machine.update(scene.snapshot(3.0, at_hitch, docked))
    assert g.stage is Stage.ANGLE_ALIGNMENT, g
    assert machine.update(scene.snapshot(3.1, at_hitch, docked)).stage is Stage.ANGLE_ALIGNMENT
