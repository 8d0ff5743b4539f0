"""A user controller for the tests: a plain class outside the runtime's packages.

`shs-run --controller user_controller_example:CrouchHold --config cfg.yaml` with
``controller_options: {crouch: 0.05}`` holds the standing pose with the knees bent a little more,
through the runtime's PD layer and safety like any controller.
"""

from __future__ import annotations

import numpy as np

from hal.robot.description import default_description
from hal.types import JointTargets, RobotState
from policies.controller import ControllerContext, TaskCommand
from policies.hold import HoldController


class CrouchHold:
    """Holds the knees-bent stand with `crouch` rad more knee flexion (and hip/ankle to match)."""

    last: CrouchHold | None = None
    """The last one built (the tests look at what it was told)."""

    def __init__(self, crouch: float = 0.0) -> None:
        CrouchHold.last = self
        desc = default_description()
        pose = desc.keyframe_q("knees_bent_stand").copy()
        for side in ("left", "right"):
            pose[desc.joint_index(f"{side}_knee_joint")] += 2 * crouch
            pose[desc.joint_index(f"{side}_hip_pitch_joint")] -= crouch
            pose[desc.joint_index(f"{side}_ankle_pitch_joint")] -= crouch
        self.hold = HoldController(desc, pose=pose)
        self.pose = pose
        self.steps = 0
        self.commands: list[np.ndarray | None] = []

    @property
    def name(self) -> str:
        return "crouch-hold"

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self.hold.reset(state, context)

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        self.steps += 1
        if len(self.commands) < 3:
            self.commands.append(None if command is None else command.base_velocity)
        return self.hold.step(state, command)


def not_a_controller() -> object:
    return object()
