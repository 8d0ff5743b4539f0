"""The `Backend` protocol every hardware backend implements (sim, G1 over DDS, replay).

Lifecycle (ros2_control style)::

    UNCONFIGURED --open()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
         any --fault--> ERROR;  any --close()--> CLOSED

In INACTIVE the state is readable but `write` is refused, so nothing can move the robot
before the runner has checked the start pose. `close` is idempotent and always safe.

Timing models differ per backend, and the protocol covers all three:
- sim (lockstep): `read` returns the state after the last `advance`; the `SimClock` calls
  `advance(dt)` once per PD tick, so runs are deterministic.
- sim (real time) and G1: state arrives asynchronously (G1 ~500 Hz); `read` returns the
  latest sample without blocking; `advance` is not supported (`supports_lockstep` False).
- replay: `read` returns the recorded state for the current replay time; `write` records
  what the controller sent so it can be compared with the original.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from hal.types import JointCommand, RobotState


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"
    CLOSED = "closed"


@dataclass(frozen=True, kw_only=True)
class Capabilities:
    """What a backend can do; the runner and tests adapt to these, never to a type check."""

    name: str
    """Backend name as selected on the command line (sim, g1, replay)."""
    has_wrench: bool
    """State carries a working-wrist wrench."""
    is_simulated: bool
    """True for sim and replay: nothing physical moves."""
    supports_lockstep: bool
    """`advance(dt)` is available and the clock may drive physics."""
    reports_temperature: bool = True
    reports_battery: bool = False


@runtime_checkable
class Backend(Protocol):
    """A source of `RobotState` and a sink of `JointCommand`."""

    @property
    def capabilities(self) -> Capabilities: ...

    @property
    def lifecycle(self) -> Lifecycle: ...

    def open(self) -> None:
        """UNCONFIGURED -> INACTIVE: connect, start receiving state."""

    def activate(self) -> None:
        """INACTIVE -> ACTIVE: commands are accepted from now on."""

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE."""

    def read(self) -> RobotState:
        """Latest state; never blocks. Raises `BackendError` before `open`."""
        ...

    def write(self, command: JointCommand) -> None:
        """Send a command; raises `BackendError` unless ACTIVE."""

    def close(self) -> None:
        """Release everything; idempotent."""


@runtime_checkable
class LockstepBackend(Backend, Protocol):
    """A backend whose time the runner's clock drives (the sim in lockstep)."""

    def advance(self, dt: float) -> None:
        """Advance the backend's time by `dt` [s] with the last written command applied."""
