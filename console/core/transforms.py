"""Rigid transforms as 4x4 numpy arrays: the few operations the core needs, written out.

Transforms are named T_a_b everywhere: the pose of frame b in frame a, so
T_a_b @ p_b is the point in a, and T_a_b @ T_b_c = T_a_c. The core is numpy
only; at the edges (recordings, the view) scipy's and viser's rotations are
used, and a test holds these to scipy's.
"""

from __future__ import annotations

import math

import numpy as np


def rpy_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """URDF's rpy: R = Rz(yaw) Ry(pitch) Rx(roll), about fixed axes (scipy: "xyz" Euler)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """rpy_matrix's inverse: (roll, pitch, yaw) with pitch in [-pi/2, pi/2] (at +-pi/2, where
    roll and yaw turn about the same axis, all of it is yaw)."""
    pitch = math.asin(float(np.clip(-rotation[2, 0], -1.0, 1.0)))
    if abs(rotation[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(rotation[2, 1], rotation[2, 2])
        yaw = math.atan2(rotation[1, 0], rotation[0, 0])
    else:
        roll, yaw = 0.0, math.atan2(-rotation[0, 1], rotation[1, 1])
    return roll, pitch, yaw


def inverse_transform(T_a_b: np.ndarray) -> np.ndarray:
    """T_b_a: the inverse of a rigid 4x4 transform by its structure, (R, p) -> (R^T, -R^T p)."""
    T_b_a = np.eye(4)
    T_b_a[:3, :3] = T_a_b[:3, :3].T
    T_b_a[:3, 3] = -T_a_b[:3, :3].T @ T_a_b[:3, 3]
    return T_b_a


def skew(w: np.ndarray) -> np.ndarray:
    """[w]x: the matrix of the cross product with w."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_exp(w: np.ndarray) -> np.ndarray:
    """The rotation by |w| radians about w (Rodrigues' formula; Modern Robotics eq. 3.51)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3) + skew(w)
    k = skew(np.asarray(w, float) / angle)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def rotation_log(r: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix: axis times angle (Modern Robotics 3.2.3.3)."""
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0)))
    if angle < 1e-9:
        return np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    if math.pi - angle < 1e-6:  # half a turn: R + I is 2 axis axis^T, its largest column
        column = (r + np.eye(3))[:, int(np.argmax(np.diag(r)))]
        return angle * column / np.linalg.norm(column)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return angle * w / (2.0 * math.sin(angle))
