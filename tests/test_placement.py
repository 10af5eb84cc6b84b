"""Where to park the base (SPEC 2.6): the Figure 7 map, the X_T bands and the assistance
wireframe."""

import math

import numpy as np
import pytest
from conftest import RZ_T0
from hypothesis import given, settings
from hypothesis import strategies as st

from console.core.kinematics import forward_kinematics, inverse_kinematics
from console.core.placement import (
    Band,
    base_target,
    docking_offset,
    placement_map,
    tee_x_intervals,
    widest,
)
from console.core.transforms import inverse_transform

DEG = math.pi / 180


def _recommended(robot, hammer, z_t):
    return widest(tee_x_intervals(robot, hammer, RZ_T0, z_t, recommended=True))


@pytest.mark.parametrize(
    ("z_t", "ours", "paper"),
    [(0.485, (2.68, 2.91), (2.66, 2.91)), (1.0, (2.33, 2.92), (2.30, 2.93))],
)
def test_recommended_band_matches_spec_and_paper(robot, hammer, z_t, ours, paper):
    lo, hi = _recommended(robot, hammer, z_t)
    assert (lo, hi) == pytest.approx(ours, abs=5e-3)
    assert (lo, hi) == pytest.approx(paper, abs=3.5e-2)


def test_band_ends_are_the_joint_limits(robot, hammer):
    """The lower end comes from theta3 >= -108 deg, the upper from theta2 >= 80 deg, both exact."""
    offset = docking_offset(robot, hammer, RZ_T0)
    for z_t in (0.485, 1.0):
        lo, hi = _recommended(robot, hammer, z_t)
        at_lo = inverse_kinematics(
            robot, lo + offset.joint4.x_m + 1e-7, z_t + offset.joint4.z_m, offset.joint4.rz_rad
        )
        at_hi = inverse_kinematics(
            robot, hi + offset.joint4.x_m - 1e-7, z_t + offset.joint4.z_m, offset.joint4.rz_rad
        )
        assert math.degrees(at_lo.joints_rad[2]) == pytest.approx(-108.0, abs=1e-4)
        assert math.degrees(at_hi.joints_rad[1]) == pytest.approx(80.0, abs=1e-4)


def test_map_is_the_batched_ik_of_every_cell(robot, hammer):
    region = placement_map(robot, hammer, RZ_T0)
    assert region.theta2_rad.shape == region.feasible.shape == (201, 201)
    assert region.x_t_m[[0, -1]].tolist() == [2.0, 4.0] and region.z_t_m[[0, -1]].tolist() == [
        0.0,
        2.0,
    ]
    assert region.feasible.any() and (~region.feasible).any()
    assert not (region.recommended & ~region.feasible).any()
    offset = region.docking.joint4
    rng = np.random.default_rng(11)
    for iz, ix in zip(rng.integers(0, 201, 300), rng.integers(0, 201, 300)):
        sol = inverse_kinematics(
            robot, region.x_t_m[ix] + offset.x_m, region.z_t_m[iz] + offset.z_m, offset.rz_rad
        )
        assert sol.reachable == region.feasible[iz, ix]
        if sol.reachable:
            assert region.theta2_rad[iz, ix] == pytest.approx(sol.joints_rad[1], abs=1e-12)
            assert region.recommended[iz, ix] == (sol.joints_rad[1] >= 80 * DEG)


def test_map_row_agrees_with_the_exact_band(robot, hammer):
    region = placement_map(robot, hammer, RZ_T0)
    iz = 50  # Z_T = 0.5 m
    lo, hi = _recommended(robot, hammer, float(region.z_t_m[iz]))
    cells = region.x_t_m[region.recommended[iz]]
    assert cells.min() >= lo and cells.max() <= hi
    assert cells.min() - lo < 0.01 and hi - cells.max() < 0.01


def test_no_band_where_the_arm_cannot_reach(robot, hammer):
    assert tee_x_intervals(robot, hammer, RZ_T0, 3.0, recommended=False) == []
    assert tee_x_intervals(robot, hammer, RZ_T0, 0.0, recommended=True) == []
    assert tee_x_intervals(robot, hammer, RZ_T0, 0.0, recommended=False) != []


def _pose(yaw, position):
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = position
    return t


def _tee_lying(rz_t, yaw, position):
    """{T} in the world: the hammer lying flat, seen from a base that faces `yaw`; Z of {T} along
    -Y."""
    arm_plane = np.array(
        [[math.cos(rz_t), -math.sin(rz_t), 0], [0, 0, -1], [math.sin(rz_t), math.cos(rz_t), 0]]
    )
    t = _pose(yaw, position)
    t[:3, :3] = t[:3, :3] @ arm_plane
    return t


@settings(max_examples=60, deadline=None)
@given(
    base_x=st.floats(-3, 3),
    base_y=st.floats(-3, 3),
    base_yaw=st.floats(-math.pi, math.pi),
    tee_yaw=st.floats(-math.pi, math.pi),
    slew=st.floats(-math.pi, math.pi),
    tee_x=st.floats(-2, 2),
    tee_y=st.floats(-2, 2),
)
def test_base_target_puts_tee_in_the_middle_of_the_band(
    robot, hammer, base_x, base_y, base_yaw, tee_yaw, slew, tee_x, tee_y
):
    """{T} measured in {B} through the arm at any slew angle; the target {B*} docks it."""
    T_world_tee = _tee_lying(RZ_T0, tee_yaw, (tee_x, tee_y, 0.485))
    T_world_base = _pose(base_yaw, (base_x, base_y, 0.0))
    T_base_tee = inverse_transform(T_world_base) @ T_world_tee
    # As the console measures it: B_T_W(theta) . W_T_T, whatever the slew.
    q = np.array([slew, 1.2, -1.4, -0.5, robot.hitch.docking_angle_rad])
    T_base_hitch = forward_kinematics(robot.arm, q)[5]
    measured = T_base_hitch @ (inverse_transform(T_base_hitch) @ T_base_tee)

    target = base_target(robot, hammer, measured)
    assert target.reachable and target.band is Band.RECOMMENDED
    lo, hi = target.band_x_m
    assert (lo + hi) / 2 == pytest.approx(target.tee_target.x_m)
    T_target_tee = inverse_transform(target.T_base_target) @ T_base_tee
    np.testing.assert_allclose(T_target_tee[:3, 3], [(lo + hi) / 2, 0.0, 0.485], atol=1e-9)
    # Z of {T} along -Y of {B*}
    np.testing.assert_allclose(T_target_tee[:3, 2], [0, -1, 0], atol=1e-9)
    assert math.atan2(T_target_tee[2, 0], T_target_tee[0, 0]) == pytest.approx(RZ_T0, abs=1e-9)
    assert target.rz_t_rad == pytest.approx(RZ_T0, abs=1e-9)
    assert target.tilt_rad == pytest.approx(0.0, abs=1e-9)
    # the offsets are that pose, read as forward, sideways and yaw from the present base
    assert (target.forward_m, target.sideways_m) == pytest.approx(
        tuple(target.T_base_target[:2, 3])
    )
    assert target.yaw_rad == pytest.approx(
        math.atan2(target.T_base_target[1, 0], target.T_base_target[0, 0])
    )
    # the footprint is the base rectangle around {B*}
    corners_in_target = (
        inverse_transform(target.T_base_target) @ np.c_[target.footprint_m, np.ones(4)].T
    ).T
    np.testing.assert_allclose(np.abs(corners_in_target[:, :2]), [[1.1, 0.6]] * 4, atol=1e-12)


def test_parked_base_has_zero_offsets(robot, hammer):
    lo, hi = _recommended(robot, hammer, 0.485)
    target = base_target(robot, hammer, _tee_lying(RZ_T0, 0.0, ((lo + hi) / 2, 0.0, 0.485)))
    assert (target.forward_m, target.sideways_m, target.yaw_rad) == pytest.approx(
        (0, 0, 0), abs=1e-9
    )


def test_offsets_read_as_a_driver_would(robot, hammer):
    """Attachment 0.4 m further ahead and 0.3 m to the left, turned 10 deg: drive 0.4, 0.3, turn 10
    deg."""
    lo, hi = _recommended(robot, hammer, 0.485)
    mid = (lo + hi) / 2
    target = base_target(robot, hammer, _tee_lying(RZ_T0, 10 * DEG, (mid + 0.4, 0.3, 0.485)))
    assert math.degrees(target.yaw_rad) == pytest.approx(10.0)
    assert target.forward_m == pytest.approx(mid + 0.4 - mid * math.cos(10 * DEG))
    assert target.sideways_m == pytest.approx(0.3 - mid * math.sin(10 * DEG))


def test_attachment_out_of_reach_says_why(robot, hammer):
    target = base_target(robot, hammer, _tee_lying(RZ_T0, 0.0, (3.0, 0.0, 2.5)))
    assert not target.reachable and target.T_base_target is None and target.forward_m is None
    assert "no base position can dock" in target.reason and "2.500 m" in target.reason


def test_standing_attachment_says_why(robot, hammer):
    standing = np.eye(4)
    standing[:3, 3] = (3.0, 0.0, 0.5)
    target = base_target(robot, hammer, standing)
    assert not target.reachable and "vertical" in target.reason
    assert target.tilt_rad == pytest.approx(math.pi / 2)


def test_tilted_attachment_reports_the_tilt(robot, hammer):
    tee = _tee_lying(RZ_T0, 0.0, (3.0, 0.0, 0.485))
    c, s = math.cos(5 * DEG), math.sin(5 * DEG)
    # rolled 5 deg about X of {B}
    tee[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ tee[:3, :3]
    target = base_target(robot, hammer, tee)
    assert target.reachable
    assert math.degrees(target.tilt_rad) == pytest.approx(5.0, abs=1e-9)


def test_measured_pose_that_is_not_finite_is_refused(robot, hammer):
    tee = _tee_lying(RZ_T0, 0.0, (3.0, 0.0, 0.485))
    tee[0, 3] = math.nan
    with pytest.raises(ValueError, match="finite 4x4"):
        base_target(robot, hammer, tee)
