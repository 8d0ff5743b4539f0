"""The controller contract: `reset(state, context)` and `step(state, command) -> JointTargets`.

A controller runs at the control rate (50 Hz) on the latest `RobotState` and the task command;
it returns joint-space targets for the 200 Hz PD layer. It sees only what the robot reports
(no sim ground truth). Exceptions it raises are faults: the runner damps and latches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hal.robot.description import NUM_JOINTS, Side
from hal.types import RobotState

FloatArray = NDArray[np.float64]


def _ro(a: object, name: str) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    if arr.shape != (NUM_JOINTS,):
        raise ValueError(f"JointTargets.{name}: expected shape (29,), found {arr.shape}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True)
class JointTargets:
    """Desired joint-space targets from a controller, motor order.

    The PD layer turns these into the `JointCommand` it writes: it checks them, clamps them to
    the joint limits, caps their rate of change, and the safety layer may override them.
    """

    q: FloatArray
    """Desired joint positions q* [rad]."""
    kp: FloatArray
    """Stiffness [Nm/rad]."""
    kd: FloatArray
    """Damping [Nm s/rad]."""
    tau_ff: FloatArray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """Feedforward torque [Nm]."""
    dq: FloatArray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """Desired joint velocities [rad/s]."""

    def __post_init__(self) -> None:
        for name in ("q", "kp", "kd", "tau_ff", "dq"):
            object.__setattr__(self, name, _ro(getattr(self, name), name))

    def is_finite(self) -> bool:
        # One reduction per array: a sum is non-finite iff a term is.
        return math.isfinite(self.q.sum() + self.kp.sum() + self.kd.sum() + self.tau_ff.sum() + self.dq.sum())


@dataclass(frozen=True, slots=True)
class TaskCommand:
    """The working-hand position-force command at one control tick, in {H}."""

    t: float
    """Task time since activation [s]."""
    p_hand_H: FloatArray | None = None
    """Target working-hand position in {H} [m]; None when no task is active."""
    force: float = 0.0
    """Target normal force on the task surface [N] (pushing into it is positive)."""
    normal_H: FloatArray | None = None
    """Task-surface outward unit normal in {H}."""


@dataclass(frozen=True, kw_only=True)
class ControllerContext:
    """What a controller is told at activation (the task-activation data of DESIGN.md)."""

    working_side: Side = "right"
    control_dt: float = 0.02
    """Control period [s]."""
    q_default: FloatArray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """The runtime's default standing pose [rad], motor order."""


@runtime_checkable
class Controller(Protocol):
    """A 50 Hz joint-space controller."""

    @property
    def name(self) -> str: ...

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        """Re-initialise at activation (clear history, latch frames)."""

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        """Return joint targets for the next control period."""
        ...
