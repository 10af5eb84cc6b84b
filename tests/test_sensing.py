"""Cylinder lengths to joint angles (SPEC 5): the triangle of the pivots, the calibration, the
problems."""

import dataclasses
import math
import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from console.config import ConfigError, assets_dir, load_calibration
from console.core.cylinders import (
    cylinder_length_m,
    cylinder_poses,
    cylinder_triangle,
    joint_angle_rad,
)
from console.core.model import JOINT_NAMES
from console.core.sensing import (
    CYLINDER_ORDER,
    STATUS_CYLINDER_FAULT,
    STATUS_INCLINOMETER_FAULT,
    STATUS_SLEW_FAULT,
    CylinderCalibration,
    JointEstimator,
    SensorFrame,
)


@pytest.fixture(scope="module")
def estimator(robot):
    return JointEstimator(robot, load_calibration(robot))


def _frame_for(estimator, joints_rad, status=0, pitch=0.01, roll=-0.02):
    displacement = tuple(
        estimator.displacement_for(name, joints_rad[estimator.triangles[name].joint_index])
        for name in CYLINDER_ORDER
    )
    return SensorFrame(7, 1.5, displacement, joints_rad[0], pitch, roll, True, False, status)


@pytest.mark.parametrize("name", CYLINDER_ORDER)
def test_length_and_angle_round_trip_over_the_whole_range(robot, name):
    triangle = cylinder_triangle(robot, robot.cylinder(name))
    joint = robot.joint_ranges[triangle.joint_index]
    for theta in np.linspace(joint.lower_rad, joint.upper_rad, 1001):
        length = cylinder_length_m(triangle, theta)
        assert joint_angle_rad(triangle, length) == pytest.approx(theta, abs=1e-12)


@pytest.mark.parametrize("name", CYLINDER_ORDER)
def test_triangle_length_is_the_distance_between_the_pins(robot, name):
    """The law of cosines agrees with the pins placed by forward kinematics."""
    triangle = cylinder_triangle(robot, robot.cylinder(name))
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = np.array([rng.uniform(j.lower_rad, j.upper_rad) for j in robot.joint_ranges])
        (pose,) = [p for p in cylinder_poses(robot, q) if p.cylinder.name == name]
        assert cylinder_length_m(triangle, q[triangle.joint_index]) == pytest.approx(
            float(pose.length_m), abs=1e-12
        )


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_frame_to_joint_angles_round_trip(estimator, data):
    robot = estimator.robot
    q = tuple(data.draw(st.floats(j.lower_rad, j.upper_rad)) for j in robot.joint_ranges)
    state = estimator.estimate(_frame_for(estimator, q))
    assert state.all_valid and state.problems == ()
    np.testing.assert_allclose(state.joints_rad, q, atol=1e-12)
    assert state.contact_closed is True and state.lock_engaged is False
    assert (state.pitch_rad, state.roll_rad) == (0.01, -0.02)


def test_length_outside_the_stroke_is_reported_not_clamped(estimator):
    robot = estimator.robot
    q = np.radians([0.0, 87.3, -99.6, -58.6, 103.5])
    frame = _frame_for(estimator, q)
    high = robot.cylinder("middle_arm").stroke_m[1]
    too_long = high + 0.012 - estimator.calibration.cylinders["middle_arm"].length_at_zero_m
    displaced = dataclasses.replace(
        frame,
        cylinder_displacement_m=(
            frame.cylinder_displacement_m[0],
            too_long,
            *frame.cylinder_displacement_m[2:],
        ),
    )
    state = estimator.estimate(displaced)
    index = JOINT_NAMES.index("theta3")
    assert not state.valid[index] and math.isnan(state.joints_rad[index])
    assert state.cylinder_length_m[1] == pytest.approx(high + 0.012)
    (problem,) = state.problems
    assert (
        "middle_arm cylinder at" in problem and "12.0 mm beyond its stroke (465-775 mm)" in problem
    )
    others = [i for i in range(5) if i != index]
    assert all(state.valid[i] for i in others)


def test_board_faults_make_their_readings_invalid(estimator):
    q = np.radians([10.0, 87.3, -99.6, -58.6, 103.5])
    status = STATUS_CYLINDER_FAULT[2] | STATUS_SLEW_FAULT | STATUS_INCLINOMETER_FAULT
    state = estimator.estimate(_frame_for(estimator, q, status=status))
    assert state.valid == (False, True, True, False, True)
    assert math.isnan(state.pitch_rad) and math.isnan(state.roll_rad)
    assert {
        "slew encoder reports a fault",
        "fore_arm cylinder sensor reports a fault",
        "inclinometer reports a fault",
    } == set(state.problems)


def test_calibration_is_applied_and_inverted(robot):
    calibration = load_calibration(robot)
    shifted = dataclasses.replace(
        calibration,
        cylinders={**calibration.cylinders, "upper_arm": CylinderCalibration(0.550, 1.02)},
        joint_offsets_rad=(0.01, 0.0, -0.02, 0.0, 0.0),
    )
    estimator = JointEstimator(robot, shifted)
    q = (0.3, 1.5, -1.7, -1.0, 1.8)
    state = estimator.estimate(_frame_for(estimator, [q[0] - 0.01, q[1], q[2] + 0.02, q[3], q[4]]))
    np.testing.assert_allclose(state.joints_rad, [0.3, 1.5, -1.7, -1.0, 1.8], atol=1e-12)


def test_calibration_file_errors_name_the_key(robot, tmp_path):
    path = tmp_path / "calibration.toml"
    text = (assets_dir() / "calibration.toml").read_text()
    path.write_text(text.replace("[cylinders.fore_arm]", "[cylinders.forearm]"))
    with pytest.raises(ConfigError, match="cylinders.fore_arm: missing"):
        load_calibration(robot, path)
    path.write_text(text.replace("scale = 1.0", "scale = 0", 1))
    with pytest.raises(ConfigError, match="cylinders.upper_arm.scale: must be > 0"):
        load_calibration(robot, path)
    shutil.copy(assets_dir() / "calibration.toml", path)
    assert load_calibration(robot, path) == load_calibration(robot)


def test_angle_inside_the_stroke_but_outside_the_range_is_said(estimator):
    """The stroke's ends reach a little past the joint's range: shown as measured, with a note."""
    robot = estimator.robot
    q = list(np.radians([0.0, 87.3, -99.6, -58.6, 103.5]))
    low = robot.cylinder("upper_arm").stroke_m[0]
    frame = _frame_for(estimator, q)
    frame = dataclasses.replace(
        frame,
        cylinder_displacement_m=(
            low - estimator.calibration.cylinders["upper_arm"].length_at_zero_m,
            *frame.cylinder_displacement_m[1:],
        ),
    )
    state = estimator.estimate(frame)
    assert state.valid[1] and math.degrees(state.joints_rad[1]) < 30.0
    assert any(
        p.startswith("theta2 = ") and "outside its range 30 to 140 deg" in p for p in state.problems
    )


def test_a_cylinder_whose_triangle_folds_inside_its_range_is_refused(robot):
    # a rod pin placed so that pins and joint line up at theta2 = 85 deg, mid-range
    cylinder = dataclasses.replace(robot.cylinder("upper_arm"), rod_pivot_m=(-0.041, -0.297, 0.0))
    with pytest.raises(ValueError, match="one length means two angles"):
        cylinder_triangle(robot, cylinder)
