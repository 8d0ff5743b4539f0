"""A dual policy that takes over once the robot is braced (the shipped bundle's way of running).

The bracing controller on its state schedule (`BracingConfig(schedule="state")`, the teacher
the bundle was trained on) walks the robot from standing into the support configuration;
from the first tick it is braced and ready (`BRACED_PHASES`) the SHS dual policy drives:
it holds the brace under the task's load and tracks the position-force commands. Before the
hand-over the policy runs every tick in shadow with its a_{t-1} set to the targets actually
executed, so its first own o_t is what it saw in training (`shs_runtime.train.collect` uses the
same rule). A bundle says it runs this way in its provenance: ``takes_over: braced``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hal.types import JointTargets, RobotState
from policies.bracing import BracingConfig, BracingController, Phase
from policies.controller import ControllerContext, TaskCommand
from policies.dual_policy import DualPolicyController

BRACED_PHASES = frozenset({Phase.READY, Phase.REACH, Phase.PRESS, Phase.TRACK})
"""Teacher phases in which the robot leans on its supporting hand at the support configuration."""
TAKES_OVER_BRACED = "braced"
"""The provenance value (key ``takes_over``) of a bundle trained to take over once braced."""
APPROACH_CONFIG = BracingConfig(schedule="state")
"""The bracing controller that brings the robot into the brace (the training's teacher)."""


def takes_over_braced(provenance: dict[str, Any]) -> bool:
    """Whether a bundle's provenance says it takes over once braced."""
    return provenance.get("takes_over") == TAKES_OVER_BRACED


class BracedPolicyController:
    """The bracing controller until braced, then the dual policy (see the module docstring)."""

    def __init__(self, approach: BracingController, policy: DualPolicyController) -> None:
        self.approach = approach
        self.policy = policy
        self.name = policy.name
        self.braced_at: float | None = None
        """Controller time of the hand-over [s] (None: not yet)."""
        self._t = 0.0
        self._dt = 0.02

    # the dual policy's attributes the runtime reads (config, report, ticks, observation ...)
    def __getattr__(self, item: str) -> Any:
        return getattr(self.policy, item)

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self.approach.reset(state, context)
        self.policy.reset(state, context)
        self.braced_at = None
        self._t = 0.0
        self._dt = context.control_dt

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        self._t += self._dt
        mine = self.policy.step(state, command)
        if self.braced_at is not None:
            return mine
        theirs = self.approach.step(state, command)
        if self.approach.phase in BRACED_PHASES:
            self.braced_at = self._t
            return mine
        q = set_last_action(self.policy, np.asarray(theirs.q))  # within the policy's clip, as in training
        self.approach.executed(q)
        return JointTargets(q=q, kp=mine.kp, kd=mine.kd)


def set_last_action(policy: DualPolicyController, q: np.ndarray) -> np.ndarray:
    """Set the policy's a_{t-1} buffers to the action that executes targets `q` (clipped as its
    own would be); returns the executed targets (the clip applied)."""
    out = np.array(q, dtype=float)
    for n in policy.networks:
        net = n.net
        a = (out[net.action_idx] - net.action_offset) / net.action_scale
        if n.clip is not None:
            a = np.clip(a, -n.clip, n.clip)
        n.action[:] = a
        out[net.action_idx] = net.action_offset + net.action_scale * a
    return out
