"""The exact docking solve against an independent brute force of Algorithm 1 (SPEC 2.5).

The brute force shares no code with console.core.docking: its own support
point, lift, {W} path, edge arc and ellipse, sampled densely, with only the
first collision bisected. It covers other RZ_T values, the second attachment
and random coupling ellipses, where the first contact may be a tangency or
an end of the edge arc.
"""

import dataclasses
import math

import numpy as np
import pytest

from console.core.docking import ArmPlanePose, solve_docking_point
from console.core.model import hitch_vector

STEP_RAD = math.radians(0.05)  # the brute force's sampling of alpha


def _rot(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


class BruteForce:
    def __init__(self, robot, attachment, rz_t):
        hv = hitch_vector(robot.arm, robot.hitch.docking_angle_rad)
        self.r_w, self.lead, self.r_b = (
            hv.radius_m,
            robot.hitch.docking_angle_rad - hv.angle_rad,
            robot.hitch.edge_radius_m,
        )
        self.max_lift, self.rz = robot.max_lift_rad, rz_t
        a_r, a_z = attachment.support_radius_m, attachment.support_drop_m
        self.support = _rot(rz_t - attachment.rest_rz_rad) @ np.array(
            [math.sqrt(a_r**2 - a_z**2), -a_z]
        )
        self.a_r = a_r
        self.centre = _rot(rz_t) @ np.array(attachment.coupling_centre_m)
        self.axes = attachment.coupling_semi_axes_m

    def _joint4(self, alpha):
        alpha = np.atleast_1d(alpha)[:, None]
        return self.r_w * np.cos(alpha), self.r_w * np.sin(alpha), alpha

    def collides(self, alpha, samples=2001):
        """Per candidate: does the sampled edge arc enter the ellipse?"""
        x4, z4, _ = self._joint4(alpha)
        t = np.arctan2(-z4, -x4) + np.linspace(-math.pi / 2, 0.0, samples)
        dx, dz = (
            x4 + self.r_b * np.cos(t) - self.centre[0],
            z4 + self.r_b * np.sin(t) - self.centre[1],
        )
        c, s = math.cos(self.rz), math.sin(self.rz)
        u, v = (c * dx + s * dz) / self.axes[0], (c * dz - s * dx) / self.axes[1]
        return np.min(u * u + v * v, axis=1) <= 1.0

    def first_collision(self, step=STEP_RAD):
        alphas = np.arange(math.pi / 2, math.pi + 1e-12, step)
        hits = np.flatnonzero(self.collides(alphas))
        if hits.size == 0:
            return None
        if hits[0] == 0:
            return float(alphas[0])
        lo, hi = alphas[hits[0] - 1], alphas[hits[0]]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if self.collides(mid)[0] else (mid, hi)
        return float(hi)

    def distance_error(self, alpha, samples=4001):
        """Per candidate: the largest |x_T - x_W| over the sampled lift, up to alignment."""
        x4, z4, _ = self._joint4(alpha)
        theta0 = math.atan2(-self.support[1], -self.support[0])
        lift = np.linspace(0.0, -self.max_lift, samples)
        x_t = self.support[0] + self.a_r * np.cos(theta0 + lift)
        height = self.support[1] + self.a_r * np.sin(theta0 + lift) - z4
        phi = np.arcsin(np.clip(height / self.r_w, -1, 1))
        gap = (phi + self.lead - (self.rz + lift) + math.pi) % (2 * math.pi) - math.pi
        aligned = gap >= 0.0
        stop = np.where(aligned.any(axis=1), np.argmax(aligned, axis=1), samples - 1)
        within = np.arange(samples) <= stop[:, None]
        gaps = np.abs(x_t - x4 - np.sqrt(np.maximum(self.r_w**2 - height**2, 0.0)))
        gaps = np.where(np.abs(height) > self.r_w, np.inf, gaps)
        return np.max(np.where(within, gaps, -np.inf), axis=1)

    def solve(self):
        contact = self.first_collision()
        upper = math.pi if contact is None else contact
        alphas = np.append(np.arange(math.pi / 2, upper, math.radians(0.05)), upper)
        errors = np.concatenate(
            [self.distance_error(chunk) for chunk in np.array_split(alphas, 1 + alphas.size // 100)]
        )
        best = int(np.argmin(errors))
        if (
            0 < best < alphas.size - 1
        ):  # an inside minimum, often a kink: narrow it down by ternary search
            lo, hi = alphas[best - 1], alphas[best + 1]
            for _ in range(60):
                m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
                e1, e2 = self.distance_error(np.array([m1, m2]))
                lo, hi = (lo, m2) if e1 <= e2 else (m1, hi)
            return contact, 0.5 * (lo + hi), float(self.distance_error(0.5 * (lo + hi))[0])
        return contact, float(alphas[best]), float(errors[best])


def _check(robot, attachment, rz_t):
    brute = BruteForce(robot, attachment, rz_t)
    contact, alpha, d = brute.solve()
    plan = solve_docking_point(robot, attachment, ArmPlanePose(0.0, 0.0, rz_t))
    assert plan.collision_limited == (contact is not None)
    assert plan.collision_free == (contact is None or contact > math.pi / 2)
    if contact is not None and alpha == contact:
        # optimum on the collision boundary: the same contact, to the brute force's sampling of the
        # arc
        assert plan.approach_angle_rad == pytest.approx(contact, abs=2e-5)
    # brute force samples alpha at 0.05 deg
    assert plan.distance_error_m == pytest.approx(d, abs=2e-5)


@pytest.mark.parametrize("rz_deg", [30, 50, 60, 73.5, 90, 110, 130, 160])
def test_hammer_matches_brute_force(robot, hammer, rz_deg):
    _check(robot, hammer, math.radians(rz_deg))


@pytest.mark.parametrize("rz_deg", [60, 80, 100])
def test_grabber_matches_brute_force(robot, rz_deg):
    from console.config import load_attachment

    _check(robot, load_attachment("grabber"), math.radians(rz_deg))


def test_random_couplings_match_brute_force(robot, hammer):
    """Couplings of other sizes and places: contacts by tangency and by either end of the arc."""
    rng = np.random.default_rng(2026)
    for _ in range(12):
        attachment = dataclasses.replace(
            hammer,
            coupling_centre_m=(float(rng.uniform(-0.30, 0.10)), float(rng.uniform(-0.12, 0.08))),
            coupling_semi_axes_m=(float(rng.uniform(0.02, 0.12)), float(rng.uniform(0.02, 0.08))),
        )
        _check(robot, attachment, math.radians(float(rng.uniform(55, 95))))


def test_rz_t_is_an_angle(robot, hammer):
    """RZ_T and RZ_T - 360 deg are the same attachment pose: the same plan."""
    one = solve_docking_point(robot, hammer, ArmPlanePose(2.8, 0.485, math.radians(73.5)))
    same = solve_docking_point(robot, hammer, ArmPlanePose(2.8, 0.485, math.radians(73.5 - 360)))
    assert (same.joint4.x_m, same.joint4.z_m) == pytest.approx(
        (one.joint4.x_m, one.joint4.z_m), abs=1e-9
    )
    assert same.distance_error_m == pytest.approx(one.distance_error_m, abs=1e-9)
