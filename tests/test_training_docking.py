"""The training mode's simulated docking (issue 19): the hook takes the shaft at {T}, the lift about
the support point (SPEC 2.5), the lock only when aligned, the drop when pulled away, collisions."""

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from console.config import ConfigError, assets_dir, load_attachment, load_tolerances
from console.core.docking import docking_geometry, rotation_2d
from console.core.kinematics import FRAME_NAMES, forward_kinematics, inverse_kinematics
from console.core.placement import base_target, tee_at_rest_in_world
from console.core.planner import solve_for_tee
from console.core.transforms import inverse_transform, rpy_matrix
from console.recording.simulate import Timeline, base_pose, change_motion, lifted_tee
from console.training.docking import (
    BODY,
    COUPLING,
    DockingSim,
    box_gap_m,
    load_docking_tolerances,
)
from console.training.machine import (
    Function,
    MachineState,
    initial_state,
    load_machine_config,
    step,
)

DT = 0.01


@pytest.fixture(scope="module")
def tolerances():
    return load_docking_tolerances()


@pytest.fixture(scope="module")
def config(robot):
    return load_machine_config(robot)


@pytest.fixture(scope="module")
def motion(robot, hammer):
    """The recordings' scripted change: drive, prepare, turn joint 4 alone, lock."""
    return change_motion(robot, hammer, Timeline(), 100.0, np.random.default_rng(1))


def held(time_s, base_xy_yaw, joints_rad, lock_travel=0.0) -> MachineState:
    """A machine state standing at these joints (the docking reads poses and the lock only)."""
    return MachineState(
        float(time_s),
        np.asarray(base_xy_yaw, float),
        np.asarray(joints_rad, float),
        np.zeros(5),
        np.zeros(2),
        lock_travel,
    )


def hitch_in_world(robot, machine: MachineState) -> np.ndarray:
    return (
        machine.T_world_base
        @ forward_kinematics(robot.arm, machine.joints_rad)[FRAME_NAMES.index("W")]
    )


def test_scripted_change_engages_at_tee_lifts_along_the_lift_path_and_locks(
    robot, hammer, tolerances, motion
):
    sim = DockingSim(robot, hammer, motion.T_world_tee, tolerances)
    geometry = docking_geometry(robot, hammer, hammer.rest_rz_rad)
    states, hitches = [], []
    for i in range(len(motion.t)):
        machine = held(
            motion.t[i], motion.base_xyyaw[i], motion.joints_rad[i], float(motion.lock[i])
        )
        states.append(sim.step(machine))
        hitches.append(hitch_in_world(robot, machine))
    engaged = np.array([s.engaged for s in states])
    locked = np.array([s.locked for s in states])
    lift = np.array([s.lift_rad for s in states])
    apart = np.array([np.linalg.norm(W[:3, 3] - motion.T_world_tee[:3, 3]) for W in hitches])

    # no collision anywhere on the planned approach (SPEC 2.5 keeps the edge out of the coupling)
    assert all(s.collision is None for s in states) and states[-1].collisions == 0
    # the hook takes the shaft the first time {W} is within the mechanical tolerance of {T}
    first = int(np.argmax(engaged))
    assert apart[first] <= tolerances.engage_m < apart[first - 1]
    assert not engaged[:first].any() and engaged[first:].all()
    range_start_s, angle_start_s = motion.stage_starts_s[2], motion.stage_starts_s[3]
    assert range_start_s < motion.t[first] < angle_start_s  # during range alignment
    assert lift[first] == 0.0
    # hooked, the attachment is where lifted_tee puts it for its lift, at {W}'s height, and its
    # lift follows the script's (which turns joint 4 by the plan's lift) to a degree
    for i in np.flatnonzero(engaged & ~locked):
        assert np.allclose(
            states[i].T_world_tee, lifted_tee(motion.T_world_tee, geometry, lift[i]), atol=1e-12
        )
        if lift[i] < 0.0:
            assert states[i].T_world_tee[2, 3] == pytest.approx(hitches[i][2, 3], abs=1e-9)
            # {W} and {T} part by the distance error of SPEC 2.5 only (19 mm at the plan)
            assert np.linalg.norm(hitches[i][:3, 3] - states[i].T_world_tee[:3, 3]) <= 0.02
        else:
            assert np.linalg.norm(hitches[i][:3, 3] - states[i].T_world_tee[:3, 3]) <= (
                tolerances.engage_m
            )
    assert np.max(np.abs(lift - motion.lift_rad)[~locked]) < math.radians(1.0)
    turning = (motion.t >= angle_start_s) & ~locked
    assert np.all(np.diff(lift[turning]) <= 1e-12)  # joint 4 turns on: the attachment lifts on
    assert lift[~locked].min() < math.radians(-10.0)
    # the script closes the lock 0.5 s after angle alignment: aligned by then, so it locks there
    lock_on = int(np.argmax(motion.lock))
    assert not locked[:lock_on].any() and locked[lock_on:].all()
    assert states[lock_on - 1].aligned
    assert abs(states[lock_on - 1].angle_left_rad) <= tolerances.lock_aligned_rad
    assert np.allclose(states[-1].T_world_tee, hitches[-1], atol=1e-12)  # docked: {T} = {W}


def test_the_same_change_anywhere_on_the_floor(robot, hammer, tolerances, motion):
    """The attachment's arm plane need not be the world's X-Z plane: move the whole scene."""
    turn, shift = math.radians(123.0), np.array([4.0, -7.0])
    move = np.eye(4)
    move[:3, :3] = rpy_matrix(0.0, 0.0, turn)
    move[:2, 3] = shift
    plain = DockingSim(robot, hammer, motion.T_world_tee, tolerances)
    moved = DockingSim(robot, hammer, move @ motion.T_world_tee, tolerances)
    for i in range(int(77.0 * 100), len(motion.t), 2):
        x, y, yaw = motion.base_xyyaw[i]
        base = (*(rotation_2d(turn) @ (x, y) + shift), yaw + turn)
        lock = float(motion.lock[i])
        a = plain.step(held(motion.t[i], motion.base_xyyaw[i], motion.joints_rad[i], lock))
        b = moved.step(held(motion.t[i], base, motion.joints_rad[i], lock))
        assert (a.engaged, a.locked, a.collision) == (b.engaged, b.locked, b.collision)
        assert b.lift_rad == pytest.approx(a.lift_rad, abs=1e-9)
        assert np.allclose(b.T_world_tee, move @ a.T_world_tee, atol=1e-9)
    assert b.locked


def parked(robot, attachment, config, T_world_tee=None):
    """The machine parked in the assistance wireframe (seen from the world's origin) with the arm
    on the planned docking point."""
    if T_world_tee is None:
        T_world_tee = tee_at_rest_in_world(attachment)
    T_world_target = base_target(robot, attachment, T_world_tee).T_base_target
    yaw = math.atan2(T_world_target[1, 0], T_world_target[0, 0])
    base = (T_world_target[0, 3], T_world_target[1, 3], yaw)
    T_base_tee = inverse_transform(base_pose(*base)) @ T_world_tee
    solution = solve_for_tee(robot, attachment, T_base_tee)
    assert solution.usable
    return T_world_tee, initial_state(config, base, solution.ik.joints_rad)


def drive(machine, sim, levers, config, seconds, until=None):
    """Hold the levers; the (machine, docking) states until ``until(machine, docking)``."""
    out = []
    for _ in range(int(round(seconds / DT))):
        machine = step(machine, levers, DT, config)
        docking = sim.step(machine)
        out.append((machine, docking))
        if until is not None and until(machine, docking):
            break
    return out


FORE_ARM_SLOW = {Function.FORE_ARM: 0.2}  # 5 deg/s: an operator feathering the lever


def test_driven_with_the_levers_it_locks_only_when_aligned(robot, hammer, tolerances, config):
    T_world_tee, machine = parked(robot, hammer, config)
    sim = DockingSim(robot, hammer, T_world_tee, tolerances)
    assert sim.step(machine).engaged is False
    # range alignment: fore arm out (counter-clockwise) until the hook has the shaft
    run = drive(machine, sim, FORE_ARM_SLOW, config, 10.0, lambda m, d: d.engaged)
    machine, docking = run[-1]
    assert docking.engaged and docking.lift_rad == 0.0 and not docking.locked
    # angle alignment, not yet aligned: closing the lock now is refused (the pin misses the shaft)
    run = drive(machine, sim, FORE_ARM_SLOW, config, 10.0, lambda m, d: d.lift_rad < -0.05)
    machine, docking = run[-1]
    assert abs(docking.angle_left_rad) > tolerances.lock_aligned_rad and not docking.aligned
    run = drive(machine, sim, {Function.LOCK: 1.0}, config, 1.2)
    machine, docking = run[-1]
    assert machine.lock_travel == 1.0
    assert docking.engaged and not docking.locked and docking.lock_refused
    assert not any(d.locked for _, d in run)
    # aligning with the pin out does not lock it: it stands in front of the seat
    run = drive(machine, sim, FORE_ARM_SLOW, config, 10.0, lambda m, d: d.aligned)
    machine, docking = run[-1]
    assert docking.aligned and not docking.locked and docking.lock_refused
    # fore arm released (it slows within its ramp): still aligned; open, close: locked
    run = drive(machine, sim, {}, config, 0.3)
    machine, docking = run[-1]
    assert docking.aligned and machine.joint_rates_rad_s[3] == 0.0
    run = drive(machine, sim, {Function.LOCK: -1.0}, config, 1.2)
    run += drive(run[-1][0], sim, {Function.LOCK: 1.0}, config, 1.2)
    locks = [d.locked for _, d in run]
    first = locks.index(True)
    assert run[first][0].lock_travel == 1.0 and run[first - 1][0].lock_travel < 1.0
    machine, docking = run[-1]
    assert docking.locked and docking.engaged and not docking.lock_refused
    assert np.allclose(docking.T_world_tee, hitch_in_world(robot, machine), atol=1e-12)
    assert docking.lift_rad == pytest.approx(
        -math.radians(11.3), abs=math.radians(1.5)
    )  # the plan's lift at alignment (SPEC 2.5: -11.3 deg for the hammer lying flat)
    assert docking.collisions == 0
    # locked, the attachment goes with the quick-hitch: boom up lifts it off the floor
    run = drive(machine, sim, {Function.BOOM: 0.5}, config, 1.0)
    machine, docking = run[-1]
    assert docking.locked and docking.T_world_tee[2, 3] > T_world_tee[2, 3] + 0.1
    assert np.allclose(docking.T_world_tee, hitch_in_world(robot, machine), atol=1e-12)


@pytest.mark.parametrize(
    ("name", "rz_deg", "heading_deg", "where"),
    [("breaker_hammer", 68.0, 10.0, (0.0, 0.8)), ("grabber", 82.0, -5.0, (0.0, -0.5))],
)
def test_other_lying_angles_headings_and_attachments_dock(
    robot, config, name, rz_deg, heading_deg, where
):
    """As the training scenarios lay them out: {T} turned on the floor, another RZ_T, another
    attachment. The console's stage tolerances may stand for the mechanism's (training.toml's are
    then read)."""
    attachment = load_attachment(name)
    rz = math.radians(rz_deg)
    T_world_tee = np.eye(4)
    T_world_tee[:3, :3] = rpy_matrix(0.0, 0.0, math.radians(heading_deg)) @ np.array(
        [[math.cos(rz), -math.sin(rz), 0.0], [0.0, 0.0, -1.0], [math.sin(rz), math.cos(rz), 0.0]]
    )
    T_world_tee[:3, 3] = (*where, attachment.support_drop_m)
    T_world_tee, machine = parked(robot, attachment, config, T_world_tee)
    sim = DockingSim(robot, attachment, T_world_tee, load_tolerances())
    run = drive(machine, sim, FORE_ARM_SLOW, config, 20.0, lambda m, d: d.aligned)
    machine, docking = run[-1]
    assert docking.engaged and docking.aligned and docking.lift_rad < 0.0
    run = drive(machine, sim, {Function.LOCK: 1.0}, config, 1.2)
    assert run[-1][1].locked and run[-1][1].collisions == 0
    engaged = [d for _, d in run if d.engaged]
    assert all(d.collision is None for _, d in run) and engaged


def test_unlocking_on_the_floor_leaves_it_hooked_on_its_lift_path(
    robot, hammer, tolerances, config
):
    T_world_tee, machine = parked(robot, hammer, config)
    sim = DockingSim(robot, hammer, T_world_tee, tolerances)
    run = drive(machine, sim, FORE_ARM_SLOW, config, 20.0, lambda m, d: d.aligned)
    run = drive(run[-1][0], sim, {Function.LOCK: 1.0}, config, 1.2)
    assert run[-1][1].locked
    run = drive(run[-1][0], sim, {Function.LOCK: -1.0}, config, 0.05)
    machine, docking = run[-1]
    assert not docking.locked and docking.engaged
    # put down where it was: the support point stays (it only slid by the seating's few mm)
    rest = sim.T_world_tee_rest
    assert np.linalg.norm(rest[:3, 3] - T_world_tee[:3, 3]) < 0.02
    assert rest[2, 3] == pytest.approx(T_world_tee[2, 3]) and abs(rest[2, 2]) < 1e-9
    geometry = docking_geometry(robot, hammer, hammer.rest_rz_rad)
    assert np.allclose(docking.T_world_tee, lifted_tee(rest, geometry, docking.lift_rad), atol=1e-9)


def test_pulled_away_before_locking_it_drops_back(robot, hammer, tolerances, config):
    T_world_tee, machine = parked(robot, hammer, config)
    sim = DockingSim(robot, hammer, T_world_tee, tolerances)
    run = drive(machine, sim, FORE_ARM_SLOW, config, 20.0, lambda m, d: d.lift_rad < -0.08)
    machine, docking = run[-1]
    assert docking.engaged and docking.T_world_tee[2, 3] > T_world_tee[2, 3] + 0.05
    # arm in: {W} is pulled back toward the robot, out of the hook's play
    run = drive(machine, sim, {Function.ARM: -0.5}, config, 3.0, lambda m, d: not d.engaged)
    machine, docking = run[-1]
    assert not docking.engaged and docking.lift_rad == 0.0
    assert np.array_equal(docking.T_world_tee, T_world_tee)  # back on the floor where it lay
    last_hooked = run[-2][1]
    held_apart = np.linalg.norm(
        hitch_in_world(robot, run[-2][0])[:3, 3] - last_hooked.T_world_tee[:3, 3]
    )
    apart = np.linalg.norm(hitch_in_world(robot, machine)[:3, 3] - last_hooked.T_world_tee[:3, 3])
    assert held_apart <= tolerances.release_m < apart + 1e-3
    assert docking.collisions == 0
    assert docking.drops == 1 and last_hooked.drops == 0  # counted once, when it fell


def seat_path(robot, hammer, points_in_tee, rz4_rad, back_m=0.3):
    """Joint angles that put the quick-hitch's edge (its lower seat) on these points of {T}'s X-Y
    plane, link 4 at pitch rz4, with the base facing the attachment ``back_m`` behind where it
    parks to dock (the arm stretched further: these poses fold it less)."""
    T_world_tee = tee_at_rest_in_world(hammer)
    x_park = base_target(robot, hammer, T_world_tee).tee_target.x_m + back_m
    # the IK's theta5 is the docking angle: joint 4 -> edge is then fixed in {4}
    frames = forward_kinematics(
        robot.arm, np.array([0.0, 1.5, -1.7, -1.0, robot.hitch.docking_angle_rad])
    )
    seat_in_4 = (
        inverse_transform(frames[FRAME_NAMES.index("4")])
        @ frames[FRAME_NAMES.index("W")]
        @ np.array([*robot.hitch.lower_seat_m, 0.0, 1.0])
    )[:2]
    tee = np.array([x_park, T_world_tee[2, 3]])
    joints = []
    for point in points_in_tee:
        seat = tee + rotation_2d(hammer.rest_rz_rad) @ point
        joint4 = seat - rotation_2d(rz4_rad) @ seat_in_4
        ik = inverse_kinematics(robot, joint4[0], joint4[1], rz4_rad)
        assert ik.reachable
        joints.append(np.array(ik.joints_rad))
    return (-x_park, 0.0, 0.0), joints


def test_the_hitch_edge_in_the_coupling_is_one_collision(robot, hammer, tolerances):
    """The edge lowered into the coupling's ellipse from above and lifted out again: detected,
    named, counted once; a second time counts again; wobbling at its boundary does not."""
    (cx, cy), (_, b) = hammer.coupling_centre_m, hammer.coupling_semi_axes_m
    depth = np.concatenate([np.linspace(0.06, -0.025, 18), np.linspace(-0.025, 0.06, 18)])
    points = [np.array([cx, cy + b + d]) for d in depth]  # from 6 cm above to 2.5 cm inside
    # link 4 pitched so that the quick-hitch is 10 degrees off {T}'s axes: deeper in, or pitched
    # further, its frame plate also meets the carriage, on which the coupling stands
    base, joints = seat_path(robot, hammer, points, math.radians(-40.0))
    sim = DockingSim(robot, hammer, tee_at_rest_in_world(hammer), tolerances)
    seen = [sim.step(held(0.0, base, q)) for q in joints]
    inside = depth < 0.0
    assert all(s.collision == COUPLING for s, i in zip(seen, inside) if i)
    assert all(s.collision is None for s in seen[:3] + seen[-3:])
    assert seen[-1].collisions == 1 and not any(s.engaged for s in seen)
    again = [sim.step(held(0.0, base, q)) for q in joints]
    assert again[-1].collisions == 2
    # the edge 1 mm in, 2 mm out, 1 mm in ...: one contact (it ends 5 mm clear)
    wobble = [np.array([cx, cy + b + d]) for d in [-0.001, 0.002] * 10]
    base, joints = seat_path(robot, hammer, wobble, math.radians(-40.0))
    states = [sim.step(held(0.0, base, q)) for q in joints]
    assert states[-1].collisions == 3 and all(s.collision == COUPLING for s in states)


def test_the_hitch_pushed_into_the_attachment_body_is_a_collision(robot, hammer, tolerances):
    """The edge lowered past the coupling into the hammer's housing: the hitch plate hits the
    attachment's body."""
    depth = np.concatenate([np.linspace(0.15, -0.30, 46), np.linspace(-0.30, 0.15, 46)])
    points = [np.array([-0.40, d]) for d in depth]  # beside the coupling (x < -0.319)
    base, joints = seat_path(robot, hammer, points, math.radians(-50.0))
    sim = DockingSim(robot, hammer, tee_at_rest_in_world(hammer), tolerances)
    seen = [sim.step(held(0.0, base, q)) for q in joints]
    names = {s.collision for s in seen}
    assert BODY in names and COUPLING not in names
    assert seen[0].collision is None and seen[-1].collision is None
    assert seen[-1].collisions == 1


def test_bodies_of_record(tolerances, hammer):
    # the carriage plates that hold the shafts are not part of the body the hitch can hit
    assert len(tolerances.attachment_bodies["breaker_hammer"]) == 4  # block, housing, head, chisel
    assert len(tolerances.attachment_bodies["grabber"]) == 5
    for boxes in tolerances.attachment_bodies.values():
        for box in boxes:
            assert not box.contains(np.zeros(3))  # {T}: the upper shaft
    # docked ({W} = {T}, aligned), the frame plate clears the hammer's body
    gaps = [
        box_gap_m(tolerances.hitch_body, box) for box in tolerances.attachment_bodies[hammer.name]
    ]
    assert 0.02 < min(gaps) < 0.05


def test_tolerances_agree_with_the_console_stages(tolerances):
    """When the console (from the camera) says a stage's goal is met, the simulated mechanism has
    it too (SPEC 3 tolerances, assets/console.toml)."""
    stages = load_tolerances()
    assert tolerances.engage_m >= stages.dock_m
    assert tolerances.lock_aligned_rad >= stages.aligned_rad
    assert tolerances.engage_axis_rad >= stages.base_yaw_rad
    assert tolerances.release_m > tolerances.engage_m


def test_a_tilted_attachment_and_an_unknown_one_are_refused(robot, hammer, tolerances):
    tilted = tee_at_rest_in_world(hammer)
    tilted[:3, :3] = rpy_matrix(0.1, 0.0, 0.0) @ tilted[:3, :3]
    with pytest.raises(ValueError, match="training floor is flat"):
        DockingSim(robot, hammer, tilted, tolerances)
    anvil = type(hammer)(**{**hammer.__dict__, "name": "anvil"})
    with pytest.raises(ValueError, match="no body for attachment 'anvil'"):
        DockingSim(robot, anvil, tee_at_rest_in_world(hammer), tolerances)


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        ("release_m = 0.05", "release_m = 0.02", "docking.release_m: must be more than engage_m"),
        ("engage_m = 0.025", "engage_m = -0.025", "docking.engage_m: must be > 0"),
        (
            "lock_aligned_deg = 2.5",
            "lock_aligned_deg = 95",
            "docking.lock_aligned_deg: must be < 90",
        ),
        ("size_m = [0.50, 0.10, 0.30]", "size_m = [0.50, 0.0, 0.30]", "hitch_body.size_m"),
        ("collision_clear_m = 0.005", "collision_clear = 0.005", "docking.collision_clear_m"),
    ],
)
def test_bad_docking_config_is_named(tmp_path: Path, old, new, named):
    path = tmp_path / "training.toml"
    shutil.copy(assets_dir() / "training.toml", path)
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match="training.toml") as err:
        load_docking_tolerances(path)
    assert named in str(err.value)
