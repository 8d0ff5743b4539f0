"""Robot description and kinematics. Imports nothing else from the project."""

from hal.robot.description import (
    NUM_JOINTS,
    SIDES,
    RobotDescription,
    Side,
    default_description,
    load_description,
    other_side,
)

__all__ = [
    "NUM_JOINTS",
    "SIDES",
    "RobotDescription",
    "Side",
    "default_description",
    "load_description",
    "other_side",
]
