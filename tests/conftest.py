"""Shared fixtures: the robot and attachment of record, loaded from assets/."""

import math

import pytest

from console.config import load_attachment, load_robot
from console.core.model import Attachment, RobotModel

# SPEC 2.4: the hammer lying flat.
RZ_T0 = math.radians(73.5)


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return load_robot()


@pytest.fixture(scope="session")
def hammer() -> Attachment:
    return load_attachment("breaker_hammer")
