"""Everything the console reads from ``assets/``, loaded once and checked (for ``demo``, ``serve``,
the benchmark scripts and the tests)."""

from __future__ import annotations

from dataclasses import dataclass

from console.config import (
    attachment_names,
    load_attachment,
    load_calibration,
    load_console_settings,
    load_robot,
)
from console.core.model import Attachment, RobotModel
from console.core.sensing import JointEstimator
from console.core.stages import Tolerances
from console.core.tracking import TrackingSettings
from console.description.shapes import RobotShape, load_robot_shape


@dataclass(frozen=True)
class ConsoleConfigs:
    robot: RobotModel
    attachments: dict[str, Attachment]  # every attachment type with a config file, by name
    estimator: JointEstimator  # sensor frames to joint angles, with this machine's calibration
    shape: RobotShape  # what the robot looks like
    tracking: TrackingSettings
    tolerances: Tolerances
    paper_times_s: dict[str, dict[str, float]]  # the paper's Table 3: column -> stage -> seconds


def load_console_configs() -> ConsoleConfigs:
    """Read ``assets/``; raises console.config.ConfigError naming the bad value."""
    robot = load_robot()
    settings = load_console_settings()
    return ConsoleConfigs(
        robot=robot,
        attachments={name: load_attachment(name) for name in attachment_names()},
        estimator=JointEstimator(robot, load_calibration(robot)),
        shape=load_robot_shape(),
        tracking=settings.tracking,
        tolerances=settings.tolerances,
        paper_times_s=settings.paper_times_s,
    )
