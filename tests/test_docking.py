"""The docking point of joint {4} (SPEC 2.5): the paper's Table 2, exact at the collision
boundary."""

import math

import numpy as np
import pytest
from conftest import RZ_T0
from hypothesis import given, settings
from hypothesis import strategies as st

from console.core.docking import (
    ArmPlanePose,
    alignment_lift_angle,
    distance_error,
    distance_error_along_lift,
    docking_geometry,
    edge_arc,
    ellipse_level,
    joint4_candidate,
    lifted_tee,
    solve_docking_point,
)
from console.core.kinematics import forward_kinematics, inverse_kinematics
from console.core.transforms import rpy_matrix

ORIGIN = ArmPlanePose(0.0, 0.0, RZ_T0)
# Table 2 as printed: joint-4 position (m) and distance error (m).
TABLE_2 = [
    ((-0.864, 0.709), 0.019),  # row 1; the paper prints 0.017 from coarse lift sampling (SPEC 2.5)
    ((-0.717, 0.857), 0.064),
    ((-0.557, 0.969), 0.134),
    ((-0.380, 1.051), 0.237),
    ((-0.192, 1.101), 0.377),
]


@pytest.fixture(scope="module")
def plan(robot, hammer):
    return solve_docking_point(robot, hammer, ORIGIN)


def test_optimal_docking_point_is_table_2_row_1(plan):
    (x, z), d = TABLE_2[0]
    assert math.hypot(plan.joint4.x_m - x, plan.joint4.z_m - z) < 1.5e-3
    assert math.degrees(plan.approach_angle_rad) == pytest.approx(140.6, abs=0.05)
    assert math.degrees(plan.joint4.rz_rad) == pytest.approx(-70.9, abs=0.05)
    assert plan.distance_error_m == pytest.approx(d, abs=5e-4)
    assert plan.collision_limited and plan.collision_free


@pytest.mark.parametrize(("point", "expected"), TABLE_2)
def test_table_2_distance_errors_at_the_printed_points(robot, hammer, point, expected):
    assert distance_error(robot, hammer, ORIGIN, *point) == pytest.approx(expected, abs=1.5e-3)


def test_table_2_rows_sweep_towards_the_optimum(robot, hammer, plan):
    """Rows 2-5 lie before the collision boundary, each with a larger error: row 1 is optimal."""
    errors = [distance_error(robot, hammer, ORIGIN, *p) for p, _ in TABLE_2]
    assert errors == sorted(errors)
    angles = [math.atan2(z, x) for (x, z), _ in TABLE_2[1:]]
    assert all(a < plan.approach_angle_rad for a in angles)


def test_lift_stops_at_alignment_not_at_30_degrees(robot, hammer):
    """SPEC 2.5 step 4: at the end of the lift {W}'s X axis is parallel to {T}'s."""
    plan = solve_docking_point(robot, hammer, ArmPlanePose(2.8, 0.485, RZ_T0))
    assert -math.pi / 6 < plan.lift_end_rad < 0
    assert math.degrees(plan.lift_end_rad) == pytest.approx(-11.3, abs=0.1)
    ik = inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    tee_end = plan.lift_path_m[-1]
    # turn joint 4 until {W} is at the height of the lifted {T}; compare the X axes there
    hitch = forward_kinematics(robot.arm, np.array(ik.joints_rad))[5]
    radius = np.array([hitch[0, 3] - plan.joint4.x_m, hitch[2, 3] - plan.joint4.z_m])
    phi_now = math.atan2(radius[1], radius[0])
    phi_end = math.asin((tee_end[1] - plan.joint4.z_m) / np.linalg.norm(radius))
    turned = np.array(ik.joints_rad)
    turned[3] += phi_end - phi_now
    hitch_end = forward_kinematics(robot.arm, turned)[5]
    hitch_x_angle = math.atan2(hitch_end[2, 0], hitch_end[0, 0])
    assert hitch_end[2, 3] == pytest.approx(tee_end[1], abs=1e-9)
    assert hitch_x_angle == pytest.approx(RZ_T0 + plan.lift_end_rad, abs=1e-9)


def test_stopping_at_alignment_is_what_reproduces_row_1(robot, hammer):
    """SPEC 2.5 step 4: lifting the full 30 deg at row 1 would give 0.157 m, row 2 optimal."""
    g = docking_geometry(robot, hammer, RZ_T0)
    (row1, _), (row2, d2) = TABLE_2[0], TABLE_2[1]
    full_lift = np.linspace(-math.pi / 6, 0, 100_001)[None, :]
    d1_full = float(distance_error_along_lift(g, np.array(row1)[None, :], full_lift).max())
    assert d1_full == pytest.approx(0.157, abs=1e-3) and d1_full > d2
    d2_full = float(distance_error_along_lift(g, np.array(row2)[None, :], full_lift).max())
    assert d2_full == pytest.approx(d2, abs=1.5e-3)


def test_docking_point_is_exact_at_the_collision_boundary(robot, hammer, plan):
    """The edge arc just touches the ellipse at the optimum: 1e-6 rad later it enters it."""
    g = docking_geometry(robot, hammer, RZ_T0)
    turn = np.linspace(-math.pi / 2, 0, 200_001)

    def deepest(alpha):
        return np.min(ellipse_level(g, edge_arc(g, joint4_candidate(g, np.array(alpha)), turn)))

    alpha = plan.approach_angle_rad
    assert deepest(alpha) == pytest.approx(1.0, abs=1e-6)
    assert deepest(alpha - 1e-6) > 1.0
    assert deepest(alpha + 1e-6) < 1.0


def test_maximum_over_the_lift_is_found_precisely(robot, hammer, plan):
    g = docking_geometry(robot, hammer, RZ_T0)
    joint4 = np.array([plan.joint4.x_m, plan.joint4.z_m])
    end = float(alignment_lift_angle(g, joint4))
    dense = distance_error_along_lift(g, joint4[None, :], np.linspace(end, 0, 500_001)[None, :])
    assert plan.distance_error_m == pytest.approx(float(dense.max()), abs=1e-8)
    assert np.argmax(dense) not in (0, dense.size - 1)  # the maximum is inside the lift


def test_agrees_with_a_fine_plain_sweep(robot, hammer, plan):
    """Algorithm 1 as a plain loop at 0.001 deg lands within its own step of the exact answer."""
    g = docking_geometry(robot, hammer, RZ_T0)
    turn = np.linspace(-math.pi / 2, 0, 4001)
    alphas = np.radians(np.arange(140.0, 141.0, 0.001))
    levels = np.array(
        [np.min(ellipse_level(g, edge_arc(g, joint4_candidate(g, a), turn))) for a in alphas]
    )
    first_touch = alphas[np.argmax(levels <= 1.0)]
    assert abs(first_touch - plan.approach_angle_rad) < math.radians(0.0011)


def test_paper_preparation_pose(robot, hammer):
    """SPEC 2.2 / paper 3.2: {T} at (2.8, 0.485) m gives joint 4 at (1.936, 1.195) m."""
    plan = solve_docking_point(robot, hammer, ArmPlanePose(2.8, 0.485, RZ_T0))
    assert math.hypot(plan.joint4.x_m - 1.936, plan.joint4.z_m - 1.195) < 1.5e-3
    ik = inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    np.testing.assert_allclose(np.degrees(ik.joints_rad), [0, 87.3, -99.6, -58.6, 103.5], atol=0.2)


def test_drawn_paths_follow_the_robot(robot, hammer):
    """The {W} path starts where FK puts {W} in the preparation pose and reaches {T} after the
    reserve turn."""
    tee = ArmPlanePose(2.8, 0.485, RZ_T0)
    plan = solve_docking_point(robot, hammer, tee)
    ik = inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    q = np.array(ik.joints_rad)
    w_start = forward_kinematics(robot.arm, q)[5, [0, 2], 3]
    np.testing.assert_allclose(plan.hitch_path_m[0], w_start, atol=1e-9)
    q[3] += robot.hitch.reserve_angle_rad  # range alignment: joint 4 turns by the reserve
    w_docked = forward_kinematics(robot.arm, q)[5, [0, 2], 3]
    np.testing.assert_allclose(w_docked, [tee.x_m, tee.z_m], atol=1e-9)
    np.testing.assert_allclose(plan.lift_path_m[0], [tee.x_m, tee.z_m], atol=1e-12)
    assert (
        np.linalg.norm(plan.hitch_path_m[-1] - plan.lift_path_m[-1]) < 1e-3 + plan.distance_error_m
    )
    g = docking_geometry(robot, hammer, tee.rz_rad)
    np.testing.assert_allclose(
        ellipse_level(g, plan.collision_ellipse_m - [tee.x_m, tee.z_m]), 1.0, atol=1e-12
    )
    arc_radius = np.linalg.norm(plan.edge_arc_m - [plan.joint4.x_m, plan.joint4.z_m], axis=1)
    np.testing.assert_allclose(arc_radius, robot.hitch.edge_radius_m)
    for array in (plan.hitch_path_m, plan.lift_path_m, plan.edge_arc_m, plan.collision_ellipse_m):
        assert array.shape[1] == 2 and not array.flags.writeable


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-5, 5), z=st.floats(-2, 3), rz_deg=st.floats(50, 110))
def test_docking_point_relative_to_tee_does_not_depend_on_where_tee_is(robot, hammer, x, z, rz_deg):
    rz = math.radians(rz_deg)
    here = solve_docking_point(robot, hammer, ArmPlanePose(x, z, rz))
    there = solve_docking_point(robot, hammer, ArmPlanePose(0.0, 0.0, rz))
    assert here.joint4.x_m - x == pytest.approx(there.joint4.x_m, abs=1e-9)
    assert here.joint4.z_m - z == pytest.approx(there.joint4.z_m, abs=1e-9)
    assert here.joint4.rz_rad == pytest.approx(there.joint4.rz_rad, abs=1e-12)
    assert here.distance_error_m == pytest.approx(there.distance_error_m, abs=1e-9)


def test_without_a_collision_the_whole_quarter_is_swept(robot, hammer):
    """Tilted far back, the coupling is never touched: the sweep runs to alpha = pi."""
    plan = solve_docking_point(robot, hammer, ArmPlanePose(0, 0, math.radians(130)))
    assert not plan.collision_limited and plan.collision_free
    # d only falls towards the end of the sweep
    assert plan.approach_angle_rad == pytest.approx(math.pi)


def test_pose_that_is_not_finite_is_refused(robot, hammer):
    with pytest.raises(ValueError, match="finite"):
        solve_docking_point(robot, hammer, ArmPlanePose(math.nan, 0.0, RZ_T0))
    with pytest.raises(ValueError, match="finite"):
        solve_docking_point(robot, hammer, ArmPlanePose(0.0, 0.0, math.inf))


@pytest.mark.parametrize("seen_lift_deg, lift_deg", [(0.0, -6.0), (-4.0, -17.0), (-15.0, -3.0)])
@pytest.mark.parametrize("apart_m, above_m", [(0.0, 0.0), (0.019, 0.0), (-0.012, 0.015)])
def test_the_hitch_carries_the_attachment_on_its_lift_path(
    robot, hammer, seen_lift_deg, lift_deg, apart_m, above_m
):
    """From the attachment as last seen lifted by one angle and {W} where the hook now holds
    its upper shaft (``apart_m`` along the floor, the distance error; ``above_m``, where the shaft
    sits in the hook), the attachment lifted by another angle is found as SPEC 2.5's lift path
    (lifted_tee) puts it: turned about its support point, {T} at {W}'s height."""
    from console.core.docking import tee_carried_by_hitch
    from console.core.placement import tee_at_rest_in_world

    geometry = docking_geometry(robot, hammer, hammer.rest_rz_rad)
    rest = tee_at_rest_in_world(hammer)
    seen = lifted_tee(rest, geometry, math.radians(seen_lift_deg))
    truth = lifted_tee(rest, geometry, math.radians(lift_deg))
    hitch = truth[:3, 3] + [apart_m, 0.0, -above_m]
    carried, apart = tee_carried_by_hitch(hammer, seen, hitch, above_m)
    np.testing.assert_allclose(carried, truth, atol=1e-9)
    assert apart == pytest.approx(abs(apart_m), abs=1e-9)
    # the same seen from a base that is turned and offset: the model is the frame's own
    T_base_world = np.eye(4)
    T_base_world[:3, :3] = rpy_matrix(0.0, 0.0, 0.7)
    T_base_world[:3, 3] = (-3.1, 0.4, 0.0)
    in_base, _ = tee_carried_by_hitch(
        hammer, T_base_world @ seen, (T_base_world @ [*hitch, 1.0])[:3], above_m
    )
    np.testing.assert_allclose(in_base, T_base_world @ truth, atol=1e-9)
