"""From one sensor frame to the joint angles it says the robot has (SPEC 4, 5).

A frame holds what the Jetson's sensor module measured: the displacement of
each hydraulic cylinder, the slew angle, the chassis inclinometer and the
quick-hitch switches. Each displacement becomes a pin-to-pin length through
the calibration, and each length a joint angle through its cylinder's
triangle. Nothing is clamped: a length outside its stroke, or a sensor the
board says has failed, makes that joint invalid and says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from console.core.cylinders import (
    CylinderTriangle,
    cylinder_length_m,
    cylinder_triangle,
    joint_angle_rad,
)
from console.core.model import JOINT_NAMES, RobotModel

# The order of the cylinders on the wire and in a frame (docs/wire_format.md).
CYLINDER_ORDER: tuple[str, ...] = ("upper_arm", "middle_arm", "fore_arm", "quick_hitch")

# Board status bits (docs/wire_format.md): a set bit means that reading is not to be trusted.
STATUS_CYLINDER_FAULT = (0x0001, 0x0002, 0x0004, 0x0008)  # in CYLINDER_ORDER
STATUS_SLEW_FAULT = 0x0010
STATUS_INCLINOMETER_FAULT = 0x0020
STATUS_SWITCH_FAULT = 0x0040
STATUS_SUPPLY_LOW = 0x0080
STATUS_KNOWN = 0x00FF


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """One decoded sample of the sensor module, SI units."""

    sequence: int  # 16 bits, wraps
    board_time_s: float  # since the board started
    cylinder_displacement_m: tuple[
        float, float, float, float
    ]  # CYLINDER_ORDER, from each sensor's zero
    slew_rad: float
    pitch_rad: float  # chassis inclinometer
    roll_rad: float
    contact_closed: bool  # quick-hitch contact switch: the attachment sits in the hitch
    lock_engaged: bool  # the lock pin is out
    status: int  # board status bits


@dataclass(frozen=True)
class CylinderCalibration:
    """Pin-to-pin length = length_at_zero_m + scale * displacement."""

    length_at_zero_m: float
    scale: float = 1.0


@dataclass(frozen=True)
class Calibration:
    """Per-machine corrections: cylinder sensor zero and scale, and an angle offset per joint."""

    cylinders: dict[str, CylinderCalibration]
    joint_offsets_rad: tuple[float, float, float, float, float]  # added to theta1..theta5


def default_calibration(robot: RobotModel) -> Calibration:
    """Sensors that read zero fully retracted, and no angle offsets."""
    return Calibration(
        {c.name: CylinderCalibration(c.stroke_m[0]) for c in robot.cylinders}, (0.0,) * 5
    )


@dataclass(frozen=True)
class JointState:
    """The robot's joints as one frame shows them.

    ``joints_rad`` holds theta1..theta5; an entry is NaN where ``valid`` is
    False, and ``problems`` says why, one line per problem.
    """

    sequence: int
    board_time_s: float
    joints_rad: tuple[float, float, float, float, float]
    valid: tuple[bool, bool, bool, bool, bool]
    cylinder_length_m: tuple[float, float, float, float]  # CYLINDER_ORDER
    pitch_rad: float  # NaN when the inclinometer is at fault
    roll_rad: float
    contact_closed: bool | None  # None when the switch is at fault
    lock_engaged: bool | None
    problems: tuple[str, ...]

    @property
    def all_valid(self) -> bool:
        return all(self.valid)


class JointEstimator:
    """Turns frames into joint states for one robot and calibration (the triangles are worked out
    once)."""

    def __init__(self, robot: RobotModel, calibration: Calibration | None = None) -> None:
        self.robot = robot
        self.calibration = calibration or default_calibration(robot)
        self.triangles: dict[str, CylinderTriangle] = {
            c.name: cylinder_triangle(robot, c) for c in robot.cylinders
        }

    def displacement_for(self, name: str, theta_rad: float) -> float:
        """The inverse, for the simulator: what a sensor reads when its joint is at theta (before
        offsets)."""
        cal = self.calibration.cylinders[name]
        return (
            cylinder_length_m(self.triangles[name], theta_rad) - cal.length_at_zero_m
        ) / cal.scale

    def estimate(self, frame: SensorFrame) -> JointState:
        joints = [math.nan] * 5
        valid = [False] * 5
        problems: list[str] = []
        offsets = self.calibration.joint_offsets_rad
        if frame.status & STATUS_SLEW_FAULT:
            problems.append("slew encoder reports a fault")
        else:
            joints[0], valid[0] = frame.slew_rad + offsets[0], True
        lengths = []
        for name, displacement, fault in zip(
            CYLINDER_ORDER, frame.cylinder_displacement_m, STATUS_CYLINDER_FAULT
        ):
            cylinder = self.robot.cylinder(name)
            cal = self.calibration.cylinders[name]
            length = cal.length_at_zero_m + cal.scale * displacement
            lengths.append(length)
            index = JOINT_NAMES.index(cylinder.joint)
            if frame.status & fault:
                problems.append(f"{name} cylinder sensor reports a fault")
                continue
            low, high = cylinder.stroke_m
            if not low <= length <= high:
                side, limit = ("beyond", high) if length > high else ("short of", low)
                problems.append(
                    f"{name} cylinder at {length * 1000:.1f} mm is "
                    f"{abs(length - limit) * 1000:.1f} mm {side} its stroke "
                    f"({low * 1000:.0f}-{high * 1000:.0f} mm): "
                    "check the sensor or its calibration"
                )
                continue
            angle = joint_angle_rad(self.triangles[name], length)
            if angle is None:  # inside the stroke the triangle always closes; kept for a bad config
                problems.append(f"{name} cylinder at {length * 1000:.1f} mm closes no triangle")
                continue
            joints[index], valid[index] = angle + offsets[index], True
            joint = self.robot.joint_ranges[index]
            if joint.excess_rad(joints[index]) != 0.0:  # shown as measured, never clamped, but said
                problems.append(
                    f"{cylinder.joint} = {math.degrees(joints[index]):.1f} deg is outside its "
                    f"range {math.degrees(joint.lower_rad):.0f} to "
                    f"{math.degrees(joint.upper_rad):.0f} deg"
                )
        inclinometer_ok = not frame.status & STATUS_INCLINOMETER_FAULT
        if not inclinometer_ok:
            problems.append("inclinometer reports a fault")
        switches_ok = not frame.status & STATUS_SWITCH_FAULT
        if not switches_ok:
            problems.append("quick-hitch switches report a fault")
        if frame.status & STATUS_SUPPLY_LOW:
            problems.append("sensor module supply voltage is low")
        return JointState(
            sequence=frame.sequence,
            board_time_s=frame.board_time_s,
            joints_rad=tuple(joints),
            valid=tuple(valid),
            cylinder_length_m=tuple(lengths),
            pitch_rad=frame.pitch_rad if inclinometer_ok else math.nan,
            roll_rad=frame.roll_rad if inclinometer_ok else math.nan,
            contact_closed=frame.contact_closed if switches_ok else None,
            lock_engaged=frame.lock_engaged if switches_ok else None,
            problems=tuple(problems),
        )
