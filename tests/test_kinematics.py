"""Forward and inverse kinematics against the paper's equations (SPEC 2.1-2.3)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from console.core.kinematics import (
    FRAME_NAMES,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_batch,
    joint4_in_arm_plane,
)
from console.core.model import hitch_vector

DEG = math.pi / 180


def _paper_eq1_eq2(arm, q):
    """B_4T and B_WT written out as in the paper's eq. (1) and (2)."""
    t1, t2, t3, t4, t5 = q
    c1, s1 = math.cos(t1), math.sin(t1)
    c2, c23 = math.cos(t2), math.cos(t2 + t3)
    s2, s23 = math.sin(t2), math.sin(t2 + t3)
    c234, s234 = math.cos(t2 + t3 + t4), math.sin(t2 + t3 + t4)
    c2345, s2345 = math.cos(t2 + t3 + t4 + t5), math.sin(t2 + t3 + t4 + t5)
    reach4 = arm.l2_m + arm.l3_m * c2 + arm.l4_m * c23
    b4 = np.array(
        [
            [c234 * c1, -s234 * c1, s1, reach4 * c1],
            [c234 * s1, -s234 * s1, -c1, reach4 * s1],
            [s234, c234, 0, arm.l1_m + arm.l3_m * s2 + arm.l4_m * s23],
            [0, 0, 0, 1],
        ]
    )
    reach_w = reach4 + arm.l5_m * c234 + arm.wx_m * c2345 + arm.wy_m * s2345
    bw = np.array(
        [
            [c2345 * c1, -s2345 * c1, s1, reach_w * c1],
            [c2345 * s1, -s2345 * s1, -c1, reach_w * s1],
            [
                s2345,
                c2345,
                0,
                arm.l1_m
                + arm.l3_m * s2
                + arm.l4_m * s23
                + arm.l5_m * s234
                + arm.wx_m * s2345
                - arm.wy_m * c2345,
            ],
            [0, 0, 0, 1],
        ]
    )
    return b4, bw


def test_forward_kinematics_equals_the_papers_matrices(robot):
    rng = np.random.default_rng(7)
    q = rng.uniform(-math.pi, math.pi, size=(200, 5))
    frames = forward_kinematics(robot.arm, q)
    assert frames.shape == (200, len(FRAME_NAMES), 4, 4)
    for qi, fi in zip(q, frames):
        b4, bw = _paper_eq1_eq2(robot.arm, qi)
        np.testing.assert_allclose(fi[FRAME_NAMES.index("4")], b4, atol=1e-12)
        np.testing.assert_allclose(fi[FRAME_NAMES.index("W")], bw, atol=1e-12)


def test_one_configuration_is_the_batched_forms_own(robot):
    """forward_kinematics of one configuration (written out from floats) equals the batched
    form's for the same angles, everywhere in the joints' reach and beyond."""
    rng = np.random.default_rng(19)
    q = rng.uniform(-math.pi, math.pi, (500, 5))
    batched = forward_kinematics(robot.arm, q)
    for i in range(len(q)):
        np.testing.assert_allclose(forward_kinematics(robot.arm, q[i]), batched[i], atol=1e-12)


def test_forward_kinematics_keeps_any_batch_shape(robot):
    q = np.zeros((3, 4, 5))
    assert forward_kinematics(robot.arm, q).shape == (3, 4, 6, 4, 4)
    with pytest.raises(ValueError, match="5 angles"):
        forward_kinematics(robot.arm, np.zeros(4))


def test_joint_frames_sit_where_the_links_say(robot):
    """Frame {1} at height l1; {2} at l2 ahead; {3} l3 from {2} along {2}'s X; and so on."""
    q = np.array([0.3, 1.1, -1.2, -0.4, 1.8])
    f = forward_kinematics(robot.arm, q)
    p = f[:, :3, 3]
    np.testing.assert_allclose(p[0], [0, 0, robot.arm.l1_m], atol=1e-12)
    assert np.linalg.norm(p[1] - p[0]) == pytest.approx(robot.arm.l2_m)
    for i, length in ((2, robot.arm.l3_m), (3, robot.arm.l4_m), (4, robot.arm.l5_m)):
        np.testing.assert_allclose(p[i] - p[i - 1], length * f[i - 1, :3, 0], atol=1e-12)


def test_hitch_constants_are_derived_from_the_model(robot):
    """SPEC 2.3: r_W = 1.1181 m at beta = 0.2356 rad, and {W}'s X axis tangent to its circle."""
    hv = hitch_vector(robot.arm, robot.hitch.docking_angle_rad)
    assert hv.radius_m == pytest.approx(1.1181, abs=5e-5)
    assert hv.angle_rad == pytest.approx(0.2356, abs=5e-5)
    q = np.array([0.0, 80 * DEG, -90 * DEG, -40 * DEG, robot.hitch.docking_angle_rad])
    f = forward_kinematics(robot.arm, q)
    j4_to_w = f[5, :3, 3] - f[3, :3, 3]
    assert np.linalg.norm(j4_to_w) == pytest.approx(hv.radius_m, abs=1e-12)
    # Tangent: X of {W} is normal to the radius, to the 0.05 deg that 103.5 deg is rounded to.
    cos_angle = j4_to_w @ f[5, :3, 0] / np.linalg.norm(j4_to_w)
    assert abs(cos_angle) < 1e-4
    rz4 = q[1] + q[2] + q[3]
    assert math.atan2(j4_to_w[2], j4_to_w[0]) == pytest.approx(rz4 + hv.angle_rad)


def test_spec_2_2_check_value(robot):
    """Joint 4 at (1.936, 1.195) m with RZ4 = -70.9 deg gives (0, 87.3, -99.6, -58.6, 103.5) deg."""
    sol = inverse_kinematics(robot, 1.936, 1.195, -70.9 * DEG)
    assert sol.reachable and sol.violations == ()
    np.testing.assert_allclose(np.degrees(sol.joints_rad), [0, 87.3, -99.6, -58.6, 103.5], atol=0.2)


joint_in_range = {
    "theta2": st.floats(30 * DEG, 140 * DEG),
    "theta3": st.floats(-108 * DEG, -18 * DEG),
    "theta4": st.floats(-100 * DEG, 23 * DEG),
}


@settings(max_examples=300, deadline=None)
@given(**joint_in_range)
def test_ik_inverts_fk_over_the_joint_ranges(robot, theta2, theta3, theta4):
    q = np.array([0.0, theta2, theta3, theta4, robot.hitch.docking_angle_rad])
    x4, z4, rz4 = joint4_in_arm_plane(robot.arm, q)
    sol = inverse_kinematics(robot, x4, z4, rz4)
    assert sol.reachable, [v.message for v in sol.violations]
    np.testing.assert_allclose(sol.joints_rad, q, atol=1e-9)
    # and back through the full 4x4 chain
    f = forward_kinematics(robot.arm, np.array(sol.joints_rad))
    np.testing.assert_allclose(f[3, [0, 2], 3], [x4, z4], atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(
    theta2=st.floats(-math.pi, math.pi),
    theta3=st.floats(-math.pi + 1e-6, -1e-6),
    theta4=st.floats(-math.pi, math.pi),
)
def test_unreachable_target_is_always_reported(robot, theta2, theta3, theta4):
    """Any elbow-down configuration: reachable exactly when its angles are in range, never wrong
    angles."""
    q = np.array([0.0, theta2, theta3, theta4, robot.hitch.docking_angle_rad])
    x4, z4, rz4 = joint4_in_arm_plane(robot.arm, q)
    sol = inverse_kinematics(robot, x4, z4, rz4)
    in_range = all(r.excess_rad(a) == 0.0 for r, a in zip(robot.joint_ranges[1:4], q[1:4]))
    margin = min(
        min(a - r.lower_rad, r.upper_rad - a) for r, a in zip(robot.joint_ranges[1:4], q[1:4])
    )
    if abs(margin) < 1e-9:
        return  # on a limit to rounding: either answer is right
    assert sol.reachable == in_range
    if sol.reachable:
        np.testing.assert_allclose(sol.joints_rad, q, atol=1e-9)
    else:
        assert sol.joints_rad is None
        named = {v.joint for v in sol.violations}
        wrong = {r.name for r, a in zip(robot.joint_ranges[1:4], q[1:4]) if r.excess_rad(a) != 0.0}
        assert named == wrong


@settings(max_examples=300, deadline=None)
@given(x4=st.floats(-4, 5), z4=st.floats(-3, 4), rz4=st.floats(-math.pi, math.pi))
def test_any_target_gets_true_angles_or_a_reason(robot, x4, z4, rz4):
    sol = inverse_kinematics(robot, x4, z4, rz4)
    if sol.reachable:
        got = joint4_in_arm_plane(robot.arm, np.array(sol.joints_rad))
        np.testing.assert_allclose(got[:2], [x4, z4], atol=1e-9)
        assert math.remainder(got[2] - rz4, 2 * math.pi) == pytest.approx(0, abs=1e-9)
        assert all(r.excess_rad(a) == 0.0 for r, a in zip(robot.joint_ranges, sol.joints_rad))
    else:
        assert sol.joints_rad is None and sol.violations


def test_violation_names_the_joint_and_the_amount(robot):
    q = np.array([0.0, 150 * DEG, -60 * DEG, -10 * DEG, robot.hitch.docking_angle_rad])
    sol = inverse_kinematics(robot, *joint4_in_arm_plane(robot.arm, q))
    assert not sol.reachable
    (v,) = sol.violations
    assert v.joint == "theta2" and v.excess == pytest.approx(10 * DEG)
    assert v.message == "theta2 = 150.0 deg is above its maximum 140.0 deg by 10.0 deg"


def test_target_beyond_the_arm_is_out_of_reach(robot):
    # 3.485 m from joint 2; the arm stretches 2.235 m
    sol = inverse_kinematics(robot, 4.0, 0.68, 0.0)
    (v,) = sol.violations
    assert v.joint is None and v.excess == pytest.approx(3.485 - 2.235)
    assert "out of the arm's reach: 1250 mm beyond" in v.message
    close = inverse_kinematics(robot, 0.6, 0.7, 0.0)
    assert "too close to joint 2" in close.violations[0].message


def test_batch_agrees_with_single(robot):
    rng = np.random.default_rng(3)
    x, z, rz = rng.uniform(-1, 4, 2000), rng.uniform(-1, 3, 2000), rng.uniform(-3, 3, 2000)
    batch = inverse_kinematics_batch(robot, x, z, rz)
    assert batch.reachable.any() and (~batch.reachable).any()
    for i in range(0, 2000, 7):
        one = inverse_kinematics(robot, x[i], z[i], rz[i])
        assert one.reachable == batch.reachable[i]
        if one.reachable:
            np.testing.assert_allclose(batch.joints_rad[i], one.joints_rad, atol=1e-12)
        else:
            joints = {v.joint for v in one.violations}
            if None in joints:
                assert batch.reach_excess_m[i] == pytest.approx(one.violations[0].excess)
            else:
                flagged = {
                    n
                    for n, e in zip(
                        ("theta1", "theta2", "theta3", "theta4", "theta5"),
                        batch.range_excess_rad[i],
                    )
                    if e != 0
                }
                assert flagged == joints


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_target_that_is_not_finite_is_unreachable(robot, bad):
    for target in ((bad, 1.2, -1.2), (1.9, bad, -1.2), (1.9, 1.2, bad)):
        sol = inverse_kinematics(robot, *target)
        assert not sol.reachable and "not a finite pose" in sol.violations[0].message
    batch = inverse_kinematics_batch(
        robot, np.array([bad, 1.936]), np.array([1.2, 1.195]), np.array([-1.2, -1.2375])
    )
    assert batch.reachable.tolist() == [False, True]
    assert batch.reach_excess_m[0] == math.inf


def test_nan_angle_is_outside_every_range(robot):
    assert math.isnan(robot.joint_range("theta2").excess_rad(math.nan))
