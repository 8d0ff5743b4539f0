"""Shared fixtures: the robot description and kinematics are built once per session."""

from __future__ import annotations

import pytest

from hal.robot.description import RobotDescription, default_description
from hal.robot.pinocchio_model import RobotKinematics


@pytest.fixture(scope="session")
def desc() -> RobotDescription:
    return default_description()


@pytest.fixture(scope="session")
def kin(desc: RobotDescription) -> RobotKinematics:
    return RobotKinematics.build(desc)
