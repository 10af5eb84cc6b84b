"""The guidance in the operator's words (console.core.directions): every move's direction is the
way that shrinks it (the robot driven a step the shown way, and the error measured again), the
main move is the goal's furthest, the closeness bands follow the stage's tolerances, and the
words come from the robot config."""

import dataclasses
import math

import numpy as np
import pytest
from test_stages import STOWED, Scene, _tee

from console.core.directions import (
    AXES,
    Closeness,
    Unit,
    closeness,
    stage_error,
    stage_moves,
)
from console.core.stages import Stage, StageMachine, Tolerances, measure
from console.core.transforms import inverse_transform

STEP_M, STEP_RAD = 0.01, math.radians(0.5)


@pytest.fixture()
def scene(robot, hammer):
    return Scene(robot, hammer)


def _moves(robot, scene, stage, T_base_tee, joints):
    machine = StageMachine(robot, stage=stage)
    guidance = machine.update(scene.snapshot(0.0, T_base_tee, joints))
    assert guidance.live and guidance.stage is stage
    return guidance.moves


def _sign(robot, move) -> float:
    """+1 where the move's word is its control's word for the axis growing."""
    words = robot.controls[move.axis]
    assert move.direction in (words.increasing, words.decreasing)
    return 1.0 if move.direction == words.increasing else -1.0


def _base_step(axis: str, signed: float) -> np.ndarray:
    """The present base moved by ``signed`` along ``axis`` (forward, sideways: m; yaw: rad)."""
    step = np.eye(4)
    if axis == "forward":
        step[0, 3] = signed
    elif axis == "sideways":
        step[1, 3] = signed
    else:
        c, s = math.cos(signed), math.sin(signed)
        step[:2, :2] = [[c, -s], [s, c]]
    return step


def _amount(moves, axis: str) -> float:
    (move,) = [m for m in moves if m.axis == axis]
    return move.amount


def test_every_base_move_shrinks_when_driven_the_shown_way(robot, scene):
    far = _tee(scene.mid + 0.6, 0.4, math.radians(10))
    moves = _moves(robot, scene, Stage.INITIALIZATION, far, STOWED)
    assert [m.axis for m in moves][0] == "forward"  # 0.6 m is 12 tolerances, the most
    assert {m.axis for m in moves} == {"forward", "sideways", "yaw"}
    for move in moves:
        step = STEP_M if move.unit is Unit.METRE else STEP_RAD
        moved = inverse_transform(_base_step(move.axis, _sign(robot, move) * step)) @ far
        after = _moves(robot, scene, Stage.INITIALIZATION, moved, STOWED)
        assert _amount(after, move.axis) < move.amount - 0.5 * step, move
        # and the other way it grows: the sign is not a coincidence of the step's size
        moved = inverse_transform(_base_step(move.axis, -_sign(robot, move) * step)) @ far
        after = _moves(robot, scene, Stage.INITIALIZATION, moved, STOWED)
        assert _amount(after, move.axis) > move.amount, move
    texts = [m.text() for m in moves]
    assert texts[0].startswith("drive forward ") and texts[0].endswith(" mm")


def test_every_joint_move_shrinks_when_turned_the_shown_way(robot, scene):
    parked = _tee(scene.mid + 0.01, -0.01, math.radians(0.5))
    moves = _moves(robot, scene, Stage.PREPARATION, parked, STOWED)
    # the boom first: it places joint 3, on which joint 4 hangs
    assert moves[0].axis == "theta2"
    assert {m.axis for m in moves} == {"theta1", "theta2", "theta3", "theta4", "theta5"}
    for move in moves:
        if move.closeness is Closeness.ON_TARGET and move.amount < STEP_RAD:
            continue  # slew: on target already, a step would overshoot
        joints = STOWED.copy()
        joints[AXES.index(move.axis) - 3] += _sign(robot, move) * STEP_RAD
        after = _moves(robot, scene, Stage.PREPARATION, parked, joints)
        assert _amount(after, move.axis) == pytest.approx(move.amount - STEP_RAD, abs=1e-9)
    boom = next(m for m in moves if m.axis == "theta2")
    # stowed at 130 deg, the boom must come down to the plan's angle
    assert boom.direction == "down" and boom.text().startswith("boom down ")


def test_joint4_in_range_alignment_turns_hitch_onto_the_tee(robot, scene):
    parked = _tee(scene.mid, 0.0, 0.0)
    moves = _moves(robot, scene, Stage.RANGE_ALIGNMENT, parked, scene.target)
    (move,) = moves
    assert move.axis == "theta4" and move.unit is Unit.RADIAN
    # the plan keeps the reserve angle for this turn (Algorithm 1): that is what is left
    assert move.amount == pytest.approx(robot.hitch.reserve_angle_rad, abs=math.radians(0.5))
    joints = scene.target.copy()
    distances = []
    for _ in range(3):
        joints[3] += _sign(robot, move) * move.amount / 3
        g = StageMachine(robot, stage=Stage.RANGE_ALIGNMENT).update(
            scene.snapshot(0.0, parked, joints)
        )
        distances.append(g.measures.hitch_tee_distance_m)
    assert distances == sorted(distances, reverse=True) and distances[-1] < 0.005


def _turn_to_tee(robot, scene, parked, joints):
    """Joint 4 turned as range alignment shows it (three steps of the shown move): {W}-{T}."""
    joints = joints.copy()
    for _ in range(3):
        g = StageMachine(robot, stage=Stage.RANGE_ALIGNMENT).update(
            scene.snapshot(0.0, parked, joints)
        )
        turn = next(m for m in g.moves if m.axis == "theta4")
        joints[3] += turn.signed
    g = StageMachine(robot, stage=Stage.RANGE_ALIGNMENT).update(scene.snapshot(0.0, parked, joints))
    return g.measures.hitch_tee_distance_m


@pytest.mark.parametrize(
    "off_rad", [(0.0, math.radians(0.8), math.radians(0.3)), (math.radians(-1.0), 0.0, 0.0)]
)
def test_range_alignment_says_how_to_put_the_tee_back_on_joint_4s_path(robot, scene, off_rad):
    """Preparation ends with its spheres within tolerance, which may leave {W}'s path about joint
    4 passing {T} by centimetres (measured in training: the boom 0.8 deg and the arm 0.3 deg off
    the plan, {W} 44 mm from {T} with joint 4 on its turn): turning joint 4 alone cannot finish the
    stage, so the page says which slew, boom or arm turn closes it, and after it joint 4 docks."""
    parked = _tee(scene.mid, 0.0, 0.0)
    off = scene.target.copy()
    off[:3] += off_rad
    tolerances = Tolerances()
    missed = _turn_to_tee(robot, scene, parked, off)
    assert missed > tolerances.dock_m  # joint 4 alone leaves {W} off {T}
    moves = _moves(robot, scene, Stage.RANGE_ALIGNMENT, parked, off)
    assert moves[0].axis == "theta4" or moves[0].axis in ("theta1", "theta2", "theta3")
    fixes = [m for m in moves if m.axis != "theta4"]
    assert fixes, [m.text() for m in moves]
    # each is the way back toward the plan it came off
    for fix in fixes:
        j = AXES.index(fix.axis) - 3
        assert fix.signed * off_rad[j] <= 0.0 or abs(off_rad[j]) < 1e-9
    fixed = off.copy()
    for fix in fixes:
        fixed[AXES.index(fix.axis) - 3] += fix.signed
    assert _turn_to_tee(robot, scene, parked, fixed) < 0.25 * tolerances.dock_m
    after = _moves(robot, scene, Stage.RANGE_ALIGNMENT, parked, fixed)
    assert [m.axis for m in after] == ["theta4"]  # on the path again: joint 4 only


def test_joint4_in_angle_alignment_turns_the_axes_parallel(robot, scene):
    parked = _tee(scene.mid, 0.0, 0.0)
    docked = scene.target.copy()
    docked[3] += robot.hitch.reserve_angle_rad
    (move,) = _moves(robot, scene, Stage.ANGLE_ALIGNMENT, parked, docked)
    assert move.axis == "theta4" and math.degrees(move.amount) == pytest.approx(22.9, abs=0.2)
    turned = docked.copy()
    turned[3] += _sign(robot, move) * STEP_RAD
    after = _moves(robot, scene, Stage.ANGLE_ALIGNMENT, parked, turned)
    assert _amount(after, "theta4") == pytest.approx(move.amount - STEP_RAD, abs=1e-9)


def test_closeness_follows_the_tolerance_and_its_near_factor(robot, scene):
    assert closeness(0.02, 0.05, 3.0) is Closeness.ON_TARGET
    assert closeness(0.05, 0.05, 3.0) is Closeness.ON_TARGET
    assert closeness(0.10, 0.05, 3.0) is Closeness.NEAR
    assert closeness(0.16, 0.05, 3.0) is Closeness.FAR
    near = _tee(scene.mid + 0.1, 0.0, 0.0)  # 0.1 m forward: 2 tolerances
    for factor, expected in ((3.0, Closeness.NEAR), (1.5, Closeness.FAR)):
        machine = StageMachine(robot, dataclasses.replace(Tolerances(), near_factor=factor))
        moves = machine.update(scene.snapshot(0.0, near, STOWED)).moves
        forward = next(m for m in moves if m.axis == "forward")
        assert forward.closeness is expected and forward.ratio == pytest.approx(2.0, abs=0.05)


def test_no_moves_while_the_guidance_is_not_live(robot, scene):
    machine = StageMachine(robot)
    g = machine.update(scene.snapshot(0.0, _tee(3.0, 0.0, 0.0), STOWED, stale=True))
    assert not g.live and g.moves == ()


def test_the_words_are_the_robot_configs(robot, tmp_path):
    from console.config import ConfigError, assets_dir, load_robot

    assert robot.controls["theta2"].name == "boom"
    text = (assets_dir() / "robot.toml").read_text()
    renamed = text.replace('name = "boom"', 'name = "lift arm"')
    (tmp_path / "robot.toml").write_text(renamed)
    assert load_robot(tmp_path / "robot.toml").controls["theta2"].name == "lift arm"
    broken = text.replace(
        'increasing = "up"\ndecreasing = "down"', 'increasing = "up"\ndecreasing = "up"', 1
    )
    (tmp_path / "robot.toml").write_text(broken)
    with pytest.raises(ConfigError, match="decreasing"):
        load_robot(tmp_path / "robot.toml")
    missing = text.replace("[controls.theta5]", "[controls_unused]")
    (tmp_path / "robot.toml").write_text(missing)
    with pytest.raises(ConfigError):
        load_robot(tmp_path / "robot.toml")


def test_boom_and_arm_are_judged_by_the_spheres_they_place(robot, scene):
    """Preparation's goal is the spheres: a boom 1 deg off moves joint 3 by 14 mm, on target,
    though the same turn moves joint 4 by 35 mm; on the plan, every move is on target."""
    parked = _tee(scene.mid, 0.0, 0.0)

    def preparation_moves(joints):
        m = measure(robot, scene.snapshot(0.0, parked, joints))
        return m, stage_moves(Stage.PREPARATION, m, robot.controls, Tolerances())

    _, moves = preparation_moves(scene.target)
    assert all(m.closeness is Closeness.ON_TARGET for m in moves), moves
    off = scene.target.copy()
    off[1] += math.radians(1.0)
    m, moves = preparation_moves(off)
    boom = next(mv for mv in moves if mv.axis == "theta2")
    # the arc the boom turns joint 3 through, against the chord to its sphere: the same to 1e-4
    assert boom.ratio == pytest.approx(m.sphere_errors_m[0] / Tolerances().sphere_m, rel=1e-4)
    assert boom.closeness is Closeness.ON_TARGET and boom.ratio < 0.6


def test_a_boom_off_within_its_sphere_has_the_arm_close_joint_4s(robot, scene):
    """The boom 1.5 deg off the plan places joint 3 within its sphere (on target) but joint 4,
    hung on it, off its own: the arm's move is then not on target, and its turn puts joint 4
    back on its sphere. Not every move may read on target while the stage's goal is not met."""
    parked = _tee(scene.mid, 0.0, 0.0)
    off = scene.target.copy()
    off[1] += math.radians(1.5)
    m = measure(robot, scene.snapshot(0.0, parked, off))
    tolerance = Tolerances().sphere_m
    assert m.sphere_errors_m[0] < tolerance < m.sphere_errors_m[1]
    moves = {mv.axis: mv for mv in stage_moves(Stage.PREPARATION, m, robot.controls, Tolerances())}
    assert moves["theta2"].closeness is Closeness.ON_TARGET
    assert moves["theta3"].closeness is not Closeness.ON_TARGET
    turned = off.copy()
    turned[2] += m.joint_deltas_rad[2]
    after = measure(robot, scene.snapshot(0.0, parked, turned))
    assert max(after.sphere_errors_m) <= tolerance < m.sphere_errors_m[1]
    # the nearest joint 4 comes to its sphere's centre on its circle about the displaced joint 3
    for nudge in (-0.2, 0.2):
        other = turned.copy()
        other[2] += math.radians(nudge)
        nearby = measure(robot, scene.snapshot(0.0, parked, other)).sphere_errors_m[1]
        assert nearby > after.sphere_errors_m[1]
    # on the plan the arm's turn is the plan's delta
    m = measure(robot, scene.snapshot(0.0, parked, scene.target + np.radians([0, 0, 7.0, 0, 0])))
    assert m.joint_deltas_rad[2] == pytest.approx(math.radians(-7.0), abs=1e-9)


def test_every_move_on_target_means_the_spheres_are(robot, scene):
    """The boom and the arm each within their tolerance can still leave joint 4 off its sphere by
    their sum (seen in training: every move marked on target, the stage still in preparation,
    for 14 s). The one of the slew, boom and arm furthest into its tolerance then reads not on
    target, first; turning it as it says brings the spheres within theirs."""
    parked = _tee(scene.mid, 0.0, 0.0)
    tolerance = Tolerances().sphere_m

    def preparation(joints):
        m = measure(robot, scene.snapshot(0.0, parked, joints))
        return m, stage_moves(Stage.PREPARATION, m, robot.controls, Tolerances())

    off = scene.target.copy()
    off[1] += math.radians(1.9)  # joint 3 ~27 mm off: within its sphere
    m, _ = preparation(off)
    off[2] += m.joint_deltas_rad[2]  # the arm onto joint 4's sphere from there ...
    m, moves = preparation(off)
    arm_tolerance = m.joint_tolerances_rad[2]
    off[2] -= math.copysign(0.85 * arm_tolerance, m.joint_deltas_rad[2] or 1.0)  # ... then off
    m, moves = preparation(off)
    by_axis = {mv.axis: mv for mv in moves}
    assert all(by_axis[a].ratio <= 1.0 for a in ("theta1", "theta2", "theta3")), moves
    assert max(m.sphere_errors_m) > tolerance  # the goal not met ...
    assert any(mv.closeness is not Closeness.ON_TARGET for mv in moves)  # ... and it says so
    main = moves[0]
    assert main.axis == max(("theta1", "theta2", "theta3"), key=lambda a: by_axis[a].ratio)
    assert main.closeness is Closeness.NEAR
    turned = off.copy()
    turned[("theta1", "theta2", "theta3").index(main.axis)] += main.signed
    after, _ = preparation(turned)
    assert max(after.sphere_errors_m) < max(m.sphere_errors_m)


def _error(robot, scene, stage, T_base_tee, joints):
    g = StageMachine(robot, stage=stage).update(scene.snapshot(0.0, T_base_tee, joints))
    assert g.live and g.stage is stage
    return g.error, g.measures


def test_the_stage_error_is_the_named_quantity_and_closes_the_shown_way(robot, scene):
    """Issue 16 item 3: the light bar's quantity per stage (base offset, the sphere being brought
    in, {W}-{T}, the angle left) is the measure the stage's goal judges, judged by its tolerance,
    and moving its control the way it shows (its sign) makes it smaller, the other way larger."""
    tol = Tolerances()
    # initialization: 0.3 m forward and 0.1 m right of the parking place
    far = _tee(scene.mid + 0.3, -0.1, 0.0)
    error, m = _error(robot, scene, Stage.INITIALIZATION, far, STOWED)
    assert error.name == "base offset" and error.unit is Unit.METRE
    assert error.amount == pytest.approx(math.hypot(*m.base_offsets[:2]))
    assert error.plane_m == pytest.approx(m.base_offsets[:2])
    assert error.axis == "forward" and error.closeness is Closeness.FAR
    assert error.ratio == pytest.approx(error.amount / tol.base_m)
    for way, grows in ((error.sign, False), (-error.sign, True)):
        moved = inverse_transform(_base_step(error.axis, way * STEP_M)) @ far
        after, _ = _error(robot, scene, Stage.INITIALIZATION, moved, STOWED)
        assert (after.amount > error.amount) is grows

    parked = _tee(scene.mid, 0.0, 0.0)
    cases = [
        # preparation, stowed: joint 3's sphere first, the boom's way
        (Stage.PREPARATION, STOWED, "joint 3 sphere", "theta2"),
        # the boom on the plan, the arm 10 deg off: joint 4's sphere, the arm's way
        (Stage.PREPARATION, scene.target + np.radians([0, 0, 10.0, 0, 0]), "joint 4 sphere",
         "theta3"),
        # both spheres in, the tool tilted 8 deg: the quick-hitch angle, the tool tilt's way
        (Stage.PREPARATION, scene.target + np.radians([0, 0, 0, 0, 8.0]), "quick-hitch angle",
         "theta5"),
        (Stage.RANGE_ALIGNMENT, scene.target, "{W}-{T} distance", "theta4"),
        (Stage.ANGLE_ALIGNMENT, scene.target + np.radians([0, 0, 0, 15.0, 0]), "angle left",
         "theta4"),
    ]  # fmt: skip
    for stage, joints, name, axis in cases:
        error, m = _error(robot, scene, stage, parked, joints)
        assert (error.name, error.axis) == (name, axis), (stage, error)
        expected = {
            "joint 3 sphere": m.sphere_errors_m[0],
            "joint 4 sphere": m.sphere_errors_m[1],
            "quick-hitch angle": abs(m.hitch_angle_rad),
            "{W}-{T} distance": m.hitch_tee_distance_m,
            "angle left": abs(m.angle_left_rad),
        }[name]
        assert error.amount == pytest.approx(expected)
        assert error.closeness is closeness(error.amount, error.tolerance, tol.near_factor)
        assert error.closeness is not Closeness.ON_TARGET, (stage, error.text())
        for way, grows in ((error.sign, False), (-error.sign, True)):
            turned = np.array(joints, float)
            turned[AXES.index(axis) - 3] += way * STEP_RAD
            after, _ = _error(robot, scene, stage, parked, turned)
            assert after.name == name
            assert (after.amount > error.amount) is grows, (stage, way, error.text())
    # on the plan, preparation's error is on target (both spheres and the angle are)
    m = measure(robot, scene.snapshot(0.0, parked, scene.target))
    error = stage_error(Stage.PREPARATION, m, tol)
    assert error.closeness is Closeness.ON_TARGET and error.text().endswith(" mm")


def test_no_stage_error_while_the_guidance_is_not_live(robot, scene):
    g = StageMachine(robot).update(scene.snapshot(0.0, _tee(3.0, 0.0, 0.0), STOWED, stale=True))
    assert not g.live and g.error is None
