"""The core's own rotation and rigid-transform helpers against scipy's (the core is numpy only)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from console.core.transforms import (
    inverse_transform,
    matrix_rpy,
    rotation_exp,
    rotation_log,
    rpy_matrix,
)

ANGLE = st.floats(-math.pi, math.pi)


@settings(max_examples=300, deadline=None)
@given(roll=ANGLE, pitch=ANGLE, yaw=ANGLE)
def test_rpy_is_scipys_fixed_axis_euler(roll, pitch, yaw):
    """URDF's rpy: about fixed X, then Y, then Z, which scipy calls extrinsic "xyz"."""
    expected = Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()
    np.testing.assert_allclose(rpy_matrix(roll, pitch, yaw), expected, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(
    rotation=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 1e-3
    ),
    translation=st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3),
)
def test_the_rigid_inverse_is_the_inverse(rotation, translation):
    T_a_b = np.eye(4)
    T_a_b[:3, :3] = Rotation.from_quat(rotation).as_matrix()
    T_a_b[:3, 3] = translation
    T_b_a = inverse_transform(T_a_b)
    np.testing.assert_allclose(T_b_a, np.linalg.inv(T_a_b), atol=1e-9)
    np.testing.assert_allclose(T_a_b @ T_b_a, np.eye(4), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(angle=st.floats(-10.0, 10.0))
def test_the_arm_planes_rotation_is_scipys_turn_about_z(angle):
    from console.core.docking import rotation_2d

    expected = Rotation.from_euler("z", angle).as_matrix()[:2, :2]
    np.testing.assert_allclose(rotation_2d(angle), expected, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(roll=ANGLE, pitch=ANGLE, yaw=ANGLE)
def test_matrix_rpy_gives_back_the_rotation(roll, pitch, yaw):
    """The angles differ where rpy is not unique (pitch beyond +-pi/2, the gimbal lock); the
    rotation they make is the same."""
    rotation = rpy_matrix(roll, pitch, yaw)
    r, p, y = matrix_rpy(rotation)
    assert -math.pi / 2 <= p <= math.pi / 2
    np.testing.assert_allclose(rpy_matrix(r, p, y), rotation, atol=1e-9)


def test_matrix_rpy_at_the_gimbal_lock():
    for pitch in (math.pi / 2, -math.pi / 2):
        rotation = rpy_matrix(0.3, pitch, -0.7)
        np.testing.assert_allclose(rpy_matrix(*matrix_rpy(rotation)), rotation, atol=1e-9)


def test_rotation_log_undoes_rotation_exp_from_no_turn_to_half_a_turn():
    """The tracker's velocity (console.core.tracking) lives in rotation vectors: exp(log R) = R for
    turns from a hair's breadth to half a turn, and log gives the turn's axis times its angle."""
    rng = np.random.default_rng(0)
    for angle in [0.0, 1e-10, 1e-5, 0.3, 1.0, 2.0, 3.0, math.pi - 1e-7, math.pi]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        r = rotation_exp(axis * angle)
        np.testing.assert_allclose(r, Rotation.from_rotvec(axis * angle).as_matrix(), atol=1e-12)
        assert np.allclose(rotation_exp(rotation_log(r)), r, atol=1e-6), angle
        if 1e-5 <= angle < 3.1:
            assert np.allclose(rotation_log(r), axis * angle, atol=1e-9)
