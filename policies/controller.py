"""The controller contract: `reset(state, context)` and `step(state, command) -> JointTargets`.

A controller runs at the control rate (50 Hz) on the latest `RobotState` and the task command;
it returns joint-space targets (`hal.types.JointTargets`) for the 200 Hz PD layer. It sees only
what the robot reports (no sim ground truth). Exceptions it raises are faults: the runner
damps and latches.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.robot.description import NUM_JOINTS, Side
from hal.schema import Range
from hal.types import JointTargets, RobotState

FloatArray = NDArray[np.float64]


LinearSpeed = Annotated[float, Range(-3.0, 3.0)]
"""A commanded base speed [m/s] (the G1 walks at up to ~2 m/s)."""
YawRate = Annotated[float, Range(-3.0, 3.0)]
"""A commanded yaw rate [rad/s]."""


@dataclass(frozen=True, slots=True)
class TaskCommand:
    """The task command at one control tick: the working hand's position and force in {H}, and
    a base-velocity command for locomotion."""

    t: float
    """Task time since activation [s]."""
    p_hand_H: FloatArray | None = None
    """Target working-hand position in {H} [m]; None when no task is active."""
    force: float = 0.0
    """Target normal force on the task surface [N] (pushing into it is positive)."""
    normal_H: FloatArray | None = None
    """Task-surface outward unit normal in {H}."""
    base_velocity: FloatArray | None = None
    """Commanded base velocity (vx forward, vy left [m/s], yaw rate [rad/s]) in the robot's
    heading frame, for locomotion policies; None: no velocity command (stand)."""


@dataclass(frozen=True, kw_only=True)
class ControllerContext:
    """What a controller is told at activation (the task-activation data of DESIGN.md)."""

    working_side: Side = "right"
    control_dt: float = 0.02
    """Control period [s]."""
    q_default: FloatArray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    """The runtime's default standing pose [rad], motor order."""


def check_working_side(context: ControllerContext, built_for: Side) -> None:
    """Refuse an activation for another working side than the controller was built for.

    Raises:
        ConfigError: naming `working_side`, the side expected and the side found.
    """
    if context.working_side != built_for:
        raise ConfigError(
            "working side differs from the one the controller was built for",
            source="ControllerContext",
            key="working_side",
            expected=built_for,
            found=context.working_side,
        )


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


@runtime_checkable
class TelemetrySource(Protocol):
    """A controller that reports what it computed, for the telemetry `control` channel.

    Optional: the runner checks `isinstance(controller, TelemetrySource)` once. It calls
    `telemetry()` only while no step is in flight (after a result, before the next step is
    submitted), so the controller's buffers are quiet; the mapping must not alias buffers the
    next `step` overwrites (return copies), because the record outlives the call.
    """

    def telemetry(self) -> Mapping[str, Any] | None:
        """Named values of the last step (arrays, numbers, strings), or None."""
        ...


@runtime_checkable
class HandOver(Protocol):
    """A controller that expects to start from its own pose and gains, not the runtime's.

    Optional: the runner checks `isinstance(controller, HandOver)` once. Before each activation
    it asks `hand_over()` and, over `RunnerConfig.handover_duration`, blends the hold's targets
    (pose, kp, kd, the standing feedforward) into the ones returned (mode HANDOVER), and only
    then calls `reset` and the first `step`: a policy trained from its default pose and gains
    starts there, without a step in position, stiffness or torque.
    """

    def hand_over(self) -> JointTargets | None:
        """The targets to start from: `q` the pose [rad], `kp` [Nm/rad], `kd` [Nm s/rad] and
        `tau_ff` [Nm] (usually zero), motor order; `dq` is ignored (the blend ends at rest).
        None: the runtime's own (no hand-over). Called on the loop thread, never during a step:
        keep it cheap and return constant arrays."""
        ...
