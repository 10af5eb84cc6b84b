"""The simulated machine of the training mode (issue 19): levers in, joint angles and base pose out.

A trainee drives this model from the console's page as the operator drives the real robot from
its remote: one lever per function, each from -1 (full one way) to +1 (full the other). The model
is what a hydraulic machine does with them, honestly:

- each joint's rate moves toward ``lever x max speed`` by at most ``accel x dt`` per step (the
  flow through a proportional valve ramps: no joint jumps to speed, nothing teleports);
- each joint stops hard at its limit, the tighter of its range (robot.toml [joints]) and its
  cylinder's stroke ends (robot.toml [cylinders.*] stroke_m, through the same pin triangle the
  sensor adapter reads the cylinder's length with): there its rate is set to 0;
- the tracks skid-steer the base on a flat floor: each track's speed ramps the same way, the base
  moves forward at their mean and turns at their difference over the track gauge;
- the LOCK lever runs the quick-hitch's lock pin (an on/off valve): travel 0 open .. 1 closed in
  the configured time;
- the inclinometer reads the floor's tilt: the training floor is flat, so pitch = roll = 0.

Pure functions of frozen data: the same levers from the same state give the same state, bit for
bit (no clock, no randomness; the sensor noise and the link's rate are applied by the encoder
that turns states into the wire stream).

Sign convention (SPEC 2.1; the words are assets/robot.toml [controls], see
console/core/directions.py): a lever at +1 moves its joint so that the joint's angle grows, which
is the control's ``increasing`` word; -1 is the ``decreasing`` word. With the config of record:
SLEW +1 = slew left (theta1 counter-clockwise seen from above), BOOM +1 = boom up (theta2),
ARM +1 = arm out (theta3), FORE_ARM +1 = fore arm out (theta4: counter-clockwise, the way range
and angle alignment turn it), TOOL +1 = tool tilt up (theta5). TRACK_LEFT/TRACK_RIGHT +1 = that
track forward; both +1 drive forward, left -1 and right +1 turn left in place. LOCK +1 closes
the lock, -1 opens it. :func:`lever_words` gives these words for the page.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from console.config import TomlTable, assets_dir, read_config_file
from console.core.cylinders import cylinder_length_m, cylinder_triangle, joint_angle_rad
from console.core.model import JOINT_NAMES, RANGE_TOLERANCE_RAD, RobotModel
from console.core.numerics import wrap_angle
from console.core.transforms import rpy_matrix

TRAINING_FILE = "training.toml"


class Function(StrEnum):
    """The remote's levers."""

    TRACK_LEFT = "track_left"
    TRACK_RIGHT = "track_right"
    SLEW = "slew"
    BOOM = "boom"
    ARM = "arm"
    FORE_ARM = "fore_arm"
    TOOL = "tool"
    LOCK = "lock"


Levers = Mapping[Function, float]  # each from -1 to 1; a function absent is at 0

# The lever of each joint, theta1..theta5.
JOINT_FUNCTIONS: tuple[Function, ...] = (
    Function.SLEW,
    Function.BOOM,
    Function.ARM,
    Function.FORE_ARM,
    Function.TOOL,
)
# The lock pin's valve is on/off: the LOCK lever past this runs the pin at full speed.
LOCK_DEADBAND = 0.5


@dataclass(frozen=True)
class JointDrive:
    """One joint's hydraulics and hard stops (radians)."""

    function: Function
    joint: str  # a JOINT_NAMES entry
    max_speed_rad_s: float  # at full lever
    accel_rad_s2: float  # the most the rate changes per second
    range_rad: tuple[float, float]  # the joint's range (robot.toml [joints])
    # the angles at the cylinder's stroke ends, (lower, upper); -inf/inf where the stroke does not
    # end inside a closed pin triangle; None for the slew, which no cylinder drives
    stroke_rad: tuple[float, float] | None

    @property
    def lower_rad(self) -> float:
        """The hard stop below: the tighter of the range and the stroke."""
        return max(self.range_rad[0], self.stroke_rad[0] if self.stroke_rad else -math.inf)

    @property
    def upper_rad(self) -> float:
        return min(self.range_rad[1], self.stroke_rad[1] if self.stroke_rad else math.inf)


@dataclass(frozen=True)
class MachineConfig:
    """assets/training.toml [machine] with the robot's joint ranges and cylinder strokes."""

    joints: tuple[JointDrive, ...]  # theta1..theta5, in JOINT_NAMES order
    track_max_speed_m_s: float
    track_accel_m_s2: float
    track_gauge_m: float  # centre to centre of the tracks
    lock_travel_s: float  # open to closed at full lever

    def drive(self, function: Function) -> JointDrive:
        return self.joints[JOINT_FUNCTIONS.index(function)]

    @property
    def lower_rad(self) -> np.ndarray:
        return np.array([j.lower_rad for j in self.joints])

    @property
    def upper_rad(self) -> np.ndarray:
        return np.array([j.upper_rad for j in self.joints])


def stroke_limits_rad(robot: RobotModel, joint: str) -> tuple[float, float] | None:
    """The angles of ``joint`` at its cylinder's two stroke ends, (lower, upper); None for a
    joint no cylinder drives.

    The pin-to-pin length is monotonic over the joint's range (console.core.cylinders checks the
    triangle does not fold there), so each stroke end is one angle; a stroke end that no closed
    triangle reaches does not limit the joint (+-inf on its side).
    """
    cylinders = [c for c in robot.cylinders if c.joint == joint]
    if not cylinders:
        return None
    triangle = cylinder_triangle(robot, cylinders[0])
    lo, hi = robot.joint_range(joint).lower_rad, robot.joint_range(joint).upper_rad
    growing = cylinder_length_m(triangle, hi) > cylinder_length_m(triangle, lo)
    short, long = (joint_angle_rad(triangle, length) for length in cylinders[0].stroke_m)
    # the retracted end limits the side where the cylinder is short
    if growing:
        return (-math.inf if short is None else short, math.inf if long is None else long)
    return (-math.inf if long is None else long, math.inf if short is None else short)


def load_machine_config(robot: RobotModel, path: Path | None = None) -> MachineConfig:
    """Read assets/training.toml [machine] (or ``path``'s); ConfigError names the file and key."""
    root = training_root(path)
    table = root.table("machine")
    track_speed = table.number("track_max_speed_m_s", positive=True)
    track_accel = table.number("track_accel_m_s2", positive=True)
    gauge = table.number("track_gauge_m", positive=True)
    lock_s = table.number("lock_travel_s", positive=True)
    drives = []
    for function, joint in zip(JOINT_FUNCTIONS, JOINT_NAMES):
        entry = table.table(function.value)
        speed = math.radians(entry.number("max_speed_deg_s", positive=True))
        accel = math.radians(entry.number("accel_deg_s2", positive=True))
        entry.done()
        joint_range = robot.joint_range(joint)
        drive = JointDrive(
            function,
            joint,
            speed,
            accel,
            (joint_range.lower_rad, joint_range.upper_rad),
            stroke_limits_rad(robot, joint),
        )
        if not drive.lower_rad < drive.upper_rad:
            raise table.fail(
                function.value,
                f"{joint}'s range and its cylinder's stroke leave no travel "
                f"([{math.degrees(drive.lower_rad):.1f}, {math.degrees(drive.upper_rad):.1f}] deg)",
            )
        drives.append(drive)
    table.done()
    return MachineConfig(tuple(drives), track_speed, track_accel, gauge, lock_s)


def load_camera_scale(path: Path | None = None) -> float:
    """assets/training.toml [camera] scale: the rendered camera's resolution as a share of
    assets/camera.toml's, each way."""
    table = training_root(path).table("camera")
    scale = table.number("scale", positive=True)
    if scale > 1.0:
        raise table.fail("scale", f"must be at most 1 (of camera.toml's resolution), got {scale}")
    table.done()
    return scale


def training_root(path: Path | None) -> TomlTable:
    """assets/training.toml (or ``path``), with no table but [machine], [docking], [gamepad]."""
    root = read_config_file(path or assets_dir() / TRAINING_FILE)
    for key in root.keys():
        if key not in ("machine", "docking", "gamepad", "camera"):
            raise root.fail(
                key,
                "unknown table (misspelt?): training.toml has [machine], [docking], [gamepad], "
                "[camera]",
            )
    return root


def _readonly(values) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class MachineState:
    """The simulated machine at one instant (SI units, radians)."""

    time_s: float
    base_xy_yaw: np.ndarray  # (3,) base_link {B} on the floor: x, y (m), yaw (rad) in the world
    joints_rad: np.ndarray  # (5,) theta1..theta5
    joint_rates_rad_s: np.ndarray  # (5,)
    track_speeds_m_s: np.ndarray  # (2,) left, right
    lock_travel: float  # 0 open .. 1 closed (the lock pin's cylinder)

    @property
    def T_world_base(self) -> np.ndarray:
        """{B} in the world: at (x, y) on the floor, turned yaw about Z (simulate.base_pose)."""
        x, y, yaw = (float(v) for v in self.base_xy_yaw)
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(0.0, 0.0, yaw)
        T[:2, 3] = (x, y)
        return T

    @property
    def pitch_rad(self) -> float:
        """The inclinometer's pitch: the training floor is flat."""
        return 0.0

    @property
    def roll_rad(self) -> float:
        return 0.0

    @property
    def lock_closed(self) -> bool:
        """The lock pin is fully out (whether it went through the shaft is the docking's say)."""
        return self.lock_travel >= 1.0


def initial_state(
    config: MachineConfig,
    base_xy_yaw,
    joints_rad,
    *,
    lock_travel: float = 0.0,
    time_s: float = 0.0,
) -> MachineState:
    """The machine standing still: base on the floor at (x, y, yaw), joints at rest, tracks
    stopped, the lock open (or at ``lock_travel``). Joints outside their hard stops are an error
    (the machine cannot be there)."""
    base = np.asarray(base_xy_yaw, dtype=float)
    joints = np.asarray(joints_rad, dtype=float)
    if base.shape != (3,) or not np.isfinite(base).all():
        raise ValueError(f"base_xy_yaw must be 3 finite numbers (x, y, yaw), got {base_xy_yaw!r}")
    if joints.shape != (5,) or not np.isfinite(joints).all():
        raise ValueError(f"joints_rad must be 5 finite angles, got {joints_rad!r}")
    for drive, angle in zip(config.joints, joints):
        if not (
            drive.lower_rad - RANGE_TOLERANCE_RAD <= angle <= drive.upper_rad + RANGE_TOLERANCE_RAD
        ):
            raise ValueError(
                f"{drive.joint} = {math.degrees(angle):.2f} deg is outside its hard stops "
                f"[{math.degrees(drive.lower_rad):.2f}, {math.degrees(drive.upper_rad):.2f}] deg"
            )
    if not 0.0 <= lock_travel <= 1.0:
        raise ValueError(f"lock_travel must be in [0, 1], got {lock_travel!r}")
    joints = np.clip(joints, config.lower_rad, config.upper_rad)
    base = np.array([base[0], base[1], wrap_angle(base[2])])
    return MachineState(
        float(time_s),
        _readonly(base),
        _readonly(joints),
        _readonly(np.zeros(5)),
        _readonly(np.zeros(2)),
        float(lock_travel),
    )


def _lever_values(levers: Levers) -> dict[Function, float]:
    values = dict.fromkeys(Function, 0.0)
    for key, value in levers.items():
        try:
            function = Function(key)
        except ValueError:
            raise ValueError(
                f"unknown lever {key!r}: one of {', '.join(f.value for f in Function)}"
            ) from None
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"lever {function.value} must be finite, got {value!r}")
        values[function] = min(1.0, max(-1.0, value))
    return values


def _ramp(rate: float, target: float, change: float) -> float:
    """``rate`` moved toward ``target`` by at most ``change``."""
    return rate + min(change, max(-change, target - rate))


def step(state: MachineState, levers: Levers, dt_s: float, config: MachineConfig) -> MachineState:
    """The machine ``dt_s`` later with the levers held as given (at the console's 100 Hz, 0.01 s).

    Rates ramp toward their lever's target (at most accel x dt per step) and the angle advances by
    the mean of the old and new rate (exact for a constant acceleration). A joint that would pass
    a hard stop is put on it, and its rate toward it set to 0.
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    lever = _lever_values(levers)

    joints = np.empty(5)
    rates = np.empty(5)
    for i, drive in enumerate(config.joints):
        rate0 = float(state.joint_rates_rad_s[i])
        rate1 = _ramp(
            rate0, lever[drive.function] * drive.max_speed_rad_s, drive.accel_rad_s2 * dt_s
        )
        angle = float(state.joints_rad[i]) + 0.5 * (rate0 + rate1) * dt_s
        if angle >= drive.upper_rad:
            angle, rate1 = drive.upper_rad, min(rate1, 0.0)
        elif angle <= drive.lower_rad:
            angle, rate1 = drive.lower_rad, max(rate1, 0.0)
        joints[i], rates[i] = angle, rate1

    change = config.track_accel_m_s2 * dt_s
    speeds0 = state.track_speeds_m_s
    speeds1 = np.array(
        [
            _ramp(
                float(speeds0[0]), lever[Function.TRACK_LEFT] * config.track_max_speed_m_s, change
            ),
            _ramp(
                float(speeds0[1]), lever[Function.TRACK_RIGHT] * config.track_max_speed_m_s, change
            ),
        ]
    )
    base = _skid_steer(state.base_xy_yaw, 0.5 * (speeds0 + speeds1), dt_s, config.track_gauge_m)

    lock = lever[Function.LOCK]
    direction = 1.0 if lock > LOCK_DEADBAND else -1.0 if lock < -LOCK_DEADBAND else 0.0
    travel = min(1.0, max(0.0, state.lock_travel + direction * dt_s / config.lock_travel_s))

    return MachineState(
        state.time_s + dt_s,
        _readonly(base),
        _readonly(joints),
        _readonly(rates),
        _readonly(speeds1),
        travel,
    )


def _skid_steer(base_xy_yaw: np.ndarray, speeds_m_s: np.ndarray, dt_s: float, gauge_m: float):
    """The base after ``dt_s`` at these (left, right) track speeds: forward at their mean, turning
    at their difference over the gauge, along the exact arc of a constant speed and turn rate."""
    x, y, yaw = (float(v) for v in base_xy_yaw)
    left, right = float(speeds_m_s[0]), float(speeds_m_s[1])
    forward = 0.5 * (left + right) * dt_s
    turn = (right - left) / gauge_m * dt_s
    half = 0.5 * turn
    chord = forward * (math.sin(half) / half if abs(half) > 1e-12 else 1.0)
    heading = yaw + half
    return np.array(
        [x + chord * math.cos(heading), y + chord * math.sin(heading), wrap_angle(yaw + turn)]
    )


def lever_words(robot: RobotModel) -> dict[Function, tuple[str, str, str]]:
    """Each lever's (name, +1 word, -1 word) as the page labels it, e.g. BOOM: ("boom", "up",
    "down"), from the robot's [controls]."""
    words: dict[Function, tuple[str, str, str]] = {
        Function.TRACK_LEFT: ("left track", "forward", "back"),
        Function.TRACK_RIGHT: ("right track", "forward", "back"),
        Function.LOCK: ("lock", "close", "open"),
    }
    for function, joint in zip(JOINT_FUNCTIONS, JOINT_NAMES):
        control = robot.controls.get(joint)
        if control is not None:
            words[function] = (control.name, control.increasing, control.decreasing)
        else:
            words[function] = (function.value.replace("_", " "), "+", "-")
    return {function: words[function] for function in Function}
