"""The training mode's simulated machine (issue 19): hydraulic speeds and ramps, hard stops at the
joint ranges and the cylinders' strokes, skid-steer tracks, the lock pin, determinism, config."""

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from console.config import ConfigError, assets_dir
from console.core.cylinders import cylinder_length_m, cylinder_triangle
from console.recording.simulate import STOWED, base_pose
from console.training.machine import (
    JOINT_FUNCTIONS,
    Function,
    MachineConfig,
    initial_state,
    lever_words,
    load_machine_config,
    step,
)

DT = 0.01  # the console's 100 Hz


@pytest.fixture(scope="module")
def config(robot) -> MachineConfig:
    return load_machine_config(robot)


def run(state, levers, seconds, config, until=None):
    """Hold the levers for ``seconds`` (or until ``until(state)``); the states along the way."""
    states = [state]
    for _ in range(int(round(seconds / DT))):
        state = step(state, levers, DT, config)
        states.append(state)
        if until is not None and until(state):
            break
    return states


def test_config_of_record(config, robot):
    boom = config.drive(Function.BOOM)
    assert boom.joint == "theta2"
    assert math.degrees(boom.max_speed_rad_s) == pytest.approx(20.0)
    assert math.degrees(boom.accel_rad_s2) == pytest.approx(67.0)
    # the robot's ranges are the hard stops: its strokes cover them (robot.toml [cylinders])
    for drive, joint in zip(config.joints, robot.joint_ranges):
        assert (drive.lower_rad, drive.upper_rad) == (joint.lower_rad, joint.upper_rad)
    assert config.drive(Function.SLEW).stroke_rad is None
    assert config.track_max_speed_m_s == 0.70 and config.track_gauge_m == 0.95
    assert config.lock_travel_s == 1.0


def test_lever_signs_follow_the_operator_words(config, robot):
    """+1 grows the joint's angle: the control's 'increasing' word (boom up, arm out, ...)."""
    words = lever_words(robot)
    assert words[Function.BOOM] == ("boom", "up", "down")
    assert words[Function.ARM] == ("arm", "out", "in")
    assert words[Function.FORE_ARM] == ("fore arm", "out", "in")
    assert words[Function.TOOL] == ("tool tilt", "up", "down")
    assert words[Function.SLEW] == ("slew", "left", "right")
    start = initial_state(config, (0.0, 0.0, 0.0), np.radians([0.0, 80.0, -60.0, -40.0, 100.0]))
    for i, function in enumerate(JOINT_FUNCTIONS):
        up = run(start, {function: 1.0}, 0.2, config)[-1]
        down = run(start, {function: -1.0}, 0.2, config)[-1]
        assert up.joints_rad[i] > start.joints_rad[i] > down.joints_rad[i]
        others = [j for j in range(5) if j != i]
        assert np.array_equal(up.joints_rad[others], start.joints_rad[others])


def test_a_joint_driven_into_its_range_end_stops_there(config):
    start = initial_state(config, (0.0, 0.0, 0.0), STOWED)
    boom = config.drive(Function.BOOM)
    states = run(start, {Function.BOOM: 1.0}, 3.0, config)
    assert states[-1].joints_rad[1] == boom.upper_rad
    assert states[-1].joint_rates_rad_s[1] == 0.0
    assert max(s.joints_rad[1] for s in states) == boom.upper_rad
    # held against the stop it stays there, rate 0, on every tick
    held = run(states[-1], {Function.BOOM: 1.0}, 0.5, config)
    assert all(s.joints_rad[1] == boom.upper_rad and s.joint_rates_rad_s[1] == 0.0 for s in held)
    fore = config.drive(Function.FORE_ARM)
    low = run(start, {Function.FORE_ARM: -1.0}, 3.0, config)[-1]
    assert low.joints_rad[3] == fore.lower_rad and low.joint_rates_rad_s[3] == 0.0
    # and it leaves the stop at once the other way
    back = step(states[-1], {Function.BOOM: -1.0}, DT, config)
    assert back.joints_rad[1] < boom.upper_rad and back.joint_rates_rad_s[1] < 0.0


def test_a_cylinder_stroke_end_that_is_tighter_than_the_range_stops_the_joint(robot):
    """A boom cylinder 10 cm short: its stroke, not theta2's range, ends the boom's travel."""
    cylinder = robot.cylinder("upper_arm")
    short = dataclasses.replace(cylinder, stroke_m=(cylinder.stroke_m[0], 0.87))
    cut = dataclasses.replace(
        robot, cylinders=tuple(short if c is cylinder else c for c in robot.cylinders)
    )
    config = load_machine_config(cut)
    boom = config.drive(Function.BOOM)
    assert boom.upper_rad == boom.stroke_rad[1] < boom.range_rad[1]
    triangle = cylinder_triangle(cut, short)
    assert cylinder_length_m(triangle, boom.upper_rad) == pytest.approx(0.87, abs=1e-12)
    start = initial_state(config, (0, 0, 0), np.radians([0.0, 60.0, -105.0, -95.0, 50.0]))
    end = run(start, {Function.BOOM: 1.0}, 4.0, config)[-1]
    assert end.joints_rad[1] == boom.upper_rad and end.joint_rates_rad_s[1] == 0.0
    assert math.degrees(end.joints_rad[1]) == pytest.approx(105.5, abs=0.1)  # not 140
    # a state outside the machine's stops is refused
    with pytest.raises(ValueError, match="theta2 = 130.00 deg is outside its hard stops"):
        initial_state(config, (0, 0, 0), STOWED)


def test_no_jump_then_full_speed_then_the_configured_swing_time(config):
    start = initial_state(config, (0.0, 0.0, 0.0), np.radians([0.0, 40.0, -60.0, -40.0, 100.0]))
    boom = config.drive(Function.BOOM)
    first = step(start, {Function.BOOM: 1.0}, DT, config)
    assert 0.0 < first.joint_rates_rad_s[1] <= boom.accel_rad_s2 * DT + 1e-15
    assert first.joints_rad[1] - start.joints_rad[1] <= 0.5 * boom.accel_rad_s2 * DT**2 + 1e-15
    # every tick: the rate changes by at most accel x dt, never beyond max speed
    states = run(start, {Function.BOOM: 1.0}, 1.0, config)
    rates = np.array([s.joint_rates_rad_s[1] for s in states])
    assert np.max(np.diff(rates)) <= boom.accel_rad_s2 * DT + 1e-12
    assert rates[-1] == boom.max_speed_rad_s and rates.max() == boom.max_speed_rad_s
    # a 60-degree swing from rest at full lever: the ramp costs v / (2 a) over swing / v
    swing = math.radians(60.0)
    target = start.joints_rad[1] + swing
    states = run(
        start, {Function.BOOM: 1.0}, 10.0, config, until=lambda s: s.joints_rad[1] >= target
    )
    expected_s = swing / boom.max_speed_rad_s + boom.max_speed_rad_s / (2 * boom.accel_rad_s2)
    assert states[-1].time_s == pytest.approx(expected_s, abs=DT)
    assert expected_s == pytest.approx(60 / 20 + 20 / (2 * 67), abs=1e-9)  # 3.15 s
    # released, it stops within its ramp again (no jump to rest either)
    stopping = run(states[-1], {}, 1.0, config)
    assert np.max(np.abs(np.diff([s.joint_rates_rad_s[1] for s in stopping]))) <= (
        boom.accel_rad_s2 * DT + 1e-12
    )
    assert stopping[-1].joint_rates_rad_s[1] == 0.0


def test_tracks_drive_straight_and_turn_in_place(config):
    start = initial_state(config, (1.0, 2.0, math.radians(30.0)), STOWED)
    v, a = config.track_max_speed_m_s, config.track_accel_m_s2
    straight = run(start, {Function.TRACK_LEFT: 1.0, Function.TRACK_RIGHT: 1.0}, 5.0, config)
    end = straight[-1]
    assert np.array_equal(end.track_speeds_m_s, [v, v])
    travelled = v * 5.0 - v * v / (2 * a)  # the ramp to speed costs v^2 / 2a
    heading = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    assert end.base_xy_yaw[:2] == pytest.approx(
        np.array([1.0, 2.0]) + travelled * heading, abs=1e-9
    )
    assert end.base_xy_yaw[2] == pytest.approx(math.radians(30.0), abs=1e-12)
    # the full speed is the configured 2.5 km/h
    speed = np.linalg.norm(np.diff([s.base_xy_yaw[:2] for s in straight[-3:]], axis=0), axis=1) / DT
    assert speed == pytest.approx([v, v], rel=1e-9)
    # left back, right forward: turns left (counter-clockwise) on the spot
    turning = run(start, {Function.TRACK_LEFT: -1.0, Function.TRACK_RIGHT: 1.0}, 2.0, config)
    spot = turning[-1]
    assert spot.base_xy_yaw[:2] == pytest.approx([1.0, 2.0], abs=1e-12)
    # each track's speed ramps up as in the straight drive; they differ by twice that
    turned = 2.0 / config.track_gauge_m * (v * 2.0 - v * v / (2 * a))
    assert math.remainder(spot.base_xy_yaw[2] - math.radians(30.0) - turned, 2 * math.pi) == (
        pytest.approx(0.0, abs=1e-9)
    )
    # yaw stays wrapped to [-pi, pi)
    long_turn = run(start, {Function.TRACK_LEFT: -1.0, Function.TRACK_RIGHT: 1.0}, 6.0, config)
    assert all(-math.pi <= s.base_xy_yaw[2] < math.pi for s in long_turn)
    # T_world_base is the recordings' base pose
    assert np.allclose(spot.T_world_base, base_pose(*spot.base_xy_yaw), atol=1e-15)
    assert spot.pitch_rad == 0.0 and spot.roll_rad == 0.0  # a flat floor


def test_lock_travel_time(config):
    start = initial_state(config, (0.0, 0.0, 0.0), STOWED)
    closing = run(start, {Function.LOCK: 1.0}, 1.5, config)
    steps = int(round(config.lock_travel_s / DT))
    assert closing[steps - 1].lock_travel < 1.0 and not closing[steps - 1].lock_closed
    assert closing[steps].lock_travel == 1.0 and closing[steps].lock_closed
    assert closing[steps - 1].lock_travel == pytest.approx(1.0 - DT / config.lock_travel_s)
    # an on/off valve: a lever short of half way does nothing, past it runs at full speed
    assert run(start, {Function.LOCK: 0.4}, 0.5, config)[-1].lock_travel == 0.0
    assert run(start, {Function.LOCK: 0.7}, 0.5, config)[-1].lock_travel == pytest.approx(0.5)
    opening = run(closing[-1], {Function.LOCK: -1.0}, 1.5, config)
    assert opening[steps].lock_travel == 0.0


def test_same_levers_same_states(config):
    def drive(seed):
        rng = np.random.default_rng(seed)
        state = initial_state(config, (0.0, 0.0, 0.0), np.radians([0, 80, -60, -40, 100]))
        states = []
        for _ in range(300):
            levers = {f: float(v) for f, v in zip(Function, rng.uniform(-1.2, 1.2, len(Function)))}
            state = step(state, levers, DT, config)
            states.append(state)
        return states

    a, b, c = drive(7), drive(7), drive(8)
    for x, y in zip(a, b):
        assert x.time_s == y.time_s and x.lock_travel == y.lock_travel
        for field in ("base_xy_yaw", "joints_rad", "joint_rates_rad_s", "track_speeds_m_s"):
            assert np.array_equal(getattr(x, field), getattr(y, field))
    assert not np.array_equal(a[-1].joints_rad, c[-1].joints_rad)
    # states are frozen, their arrays too
    with pytest.raises(ValueError):
        a[-1].joints_rad[0] = 1.0


def test_bad_levers_and_steps_are_refused(config):
    state = initial_state(config, (0.0, 0.0, 0.0), STOWED)
    with pytest.raises(ValueError, match="unknown lever 'bucket'"):
        step(state, {"bucket": 1.0}, DT, config)
    with pytest.raises(ValueError, match="lever boom must be finite"):
        step(state, {Function.BOOM: math.nan}, DT, config)
    with pytest.raises(ValueError, match="dt_s must be a positive"):
        step(state, {}, 0.0, config)
    # a lever beyond full is full; plain strings name the functions too
    assert np.array_equal(
        step(state, {Function.BOOM: 5.0}, DT, config).joints_rad,
        step(state, {"boom": 1.0}, DT, config).joints_rad,
    )


@pytest.fixture()
def training_copy(tmp_path: Path) -> Path:
    copy = tmp_path / "training.toml"
    shutil.copy(assets_dir() / "training.toml", copy)
    return copy


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        ("track_gauge_m = 0.95", "track_gauge_m = -0.95", "machine.track_gauge_m: must be > 0"),
        ("lock_travel_s = 1.0", "lock_travel = 1.0", "machine.lock_travel_s: missing"),
        ("[machine.arm]", "[machine.stick]", "machine.arm: missing"),
        (
            "max_speed_deg_s = 22.0",
            'max_speed_deg_s = "fast"',
            "machine.arm.max_speed_deg_s: must be a number",
        ),
        ("accel_deg_s2 = 83.0", "accel_deg_s2 = 0", "machine.fore_arm.accel_deg_s2: must be > 0"),
        ("lock_travel_s = 1.0", "lock_travel_s = 1.0\nlock_s = 2", "machine.lock_s: unknown key"),
        ("[machine]", "[machines]\nx = 1\n[machine]", "machines: unknown table"),
    ],
)
def test_bad_machine_config_is_named(robot, training_copy, old, new, named):
    text = training_copy.read_text()
    assert old in text
    training_copy.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match="training.toml") as err:
        load_machine_config(robot, training_copy)
    assert named in str(err.value)


def test_a_missing_training_file_is_named(robot, tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_machine_config(robot, tmp_path / "training.toml")
