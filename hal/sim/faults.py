"""Fault injection for the sim backend (tests and drills).

Faults are scheduled in backend PD ticks: a fault with `start = k` is in effect from the state
of tick k on (the state the runner reads at its tick k in lockstep) for `duration` ticks
(`None`: until the end of the run). Two kinds:

- state faults change what `read()` delivers, the way a bad link or a firmware bug would:
  `DropFrames` (no new frame: the last one is delivered again), `FreezeTick` (fresh data, the
  tick counter stuck), `DelayFrames` (old frames: the tick goes backwards), `ShuffleFrames`
  (every other frame is an old one), `SetField` (any field, e.g. NaN into `q`, a non-unit
  quaternion, `motor_error` bits, `battery_soc`), `MotorError`, `Battery`;
- physical faults change the simulated world: `Push` (`xfrc_applied`), `RemoveSurface`,
  `MoveSurface`, `SetTemperature`, `HeatMotor`.

Controller-side faults (stall, NaN or huge actions, sleeping) are test controllers, not
backend faults. With no fault scheduled the injector costs one truth test per tick.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hal.types import RobotState

if TYPE_CHECKING:
    from hal.sim.backend import SimBackend

Surface = Literal["task_surface", "support_surface"]
JointRef = int | str


@dataclass(frozen=True, kw_only=True)
class Fault:
    """Base: a fault active from backend tick `start` for `duration` ticks."""

    start: int
    """First affected backend PD tick."""
    duration: int | None = 1
    """Number of affected ticks; None lasts until the end of the run."""

    def active(self, tick: int) -> bool:
        return tick >= self.start and (self.duration is None or tick < self.start + self.duration)

    @property
    def end(self) -> int | None:
        """First tick no longer affected (None: never)."""
        return None if self.duration is None else self.start + self.duration


# -- state faults --------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class StateFault(Fault):
    """Changes the delivered state frame."""

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        raise NotImplementedError


@dataclass(frozen=True, kw_only=True)
class DropFrames(StateFault):
    """No new frame arrives: the last delivered frame is delivered again (same tick)."""

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        return ctx.last_delivered if ctx.last_delivered is not None else frame


@dataclass(frozen=True, kw_only=True)
class FreezeTick(StateFault):
    """Fresh data, but the robot tick counter is stuck at the last value before `start`."""

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        frozen = ctx.frozen_tick.setdefault(self, ctx.last_delivered.tick if ctx.last_delivered else frame.tick)
        return frame.with_fields(tick=frozen)


@dataclass(frozen=True, kw_only=True)
class DelayFrames(StateFault):
    """Frames arrive `lag` ticks old: at the onset the tick goes backwards."""

    lag: int = 3

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        return ctx.raw(tick - self.lag) or frame


@dataclass(frozen=True, kw_only=True)
class ShuffleFrames(StateFault):
    """Reordered delivery: every other frame is the one from two ticks earlier."""

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        if (tick - self.start) % 2 == 1:
            return ctx.raw(tick - 2) or frame
        return frame


@dataclass(frozen=True, kw_only=True)
class SetField(StateFault):
    """Overwrite a state field (or one element of it) with `value`, e.g. NaN."""

    name: str
    """RobotState field: q, dq, tau_est, temperature, imu_quat, imu_gyro, imu_acc, motor_error,
    battery_soc, tick or stamp."""
    value: Any = math.nan
    index: int | tuple[int, ...] | None = None
    """Element to overwrite; None overwrites the whole field (broadcast)."""

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        old = getattr(frame, self.name)
        if isinstance(old, np.ndarray):
            new = np.array(old)
            if self.index is None:
                new[...] = self.value
            else:
                new[self.index] = self.value
            return frame.with_fields(**{self.name: new})
        return frame.with_fields(**{self.name: self.value})


@dataclass(frozen=True, kw_only=True)
class MotorError(StateFault):
    """A motor reports error bits (G1 `motorstate`; 0x200 winding, 0x80 casing overheat)."""

    joint: JointRef
    bits: int

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        err = np.array(frame.motor_error)
        err[ctx.joint(self.joint)] |= np.uint32(self.bits)
        return frame.with_fields(motor_error=err)


@dataclass(frozen=True, kw_only=True)
class Battery(StateFault):
    """The backend reports a battery state of charge [0..1]."""

    soc: float

    def apply(self, frame: RobotState, tick: int, ctx: _FrameContext) -> RobotState:
        return frame.with_fields(battery_soc=self.soc)


# -- physical faults -----------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class PhysicalFault(Fault):
    """Changes the simulated world at `start` (and undoes it at the end, where that applies)."""

    def begin(self, sim: SimBackend) -> None:
        raise NotImplementedError

    def finish(self, sim: SimBackend) -> None:
        """Undo at the end of `duration` (default: nothing to undo)."""


@dataclass(frozen=True, kw_only=True)
class Push(PhysicalFault):
    """An external force [N] (and torque [Nm]) at a body's CoM, world frame, via xfrc_applied."""

    body: str = "pelvis"
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def begin(self, sim: SimBackend) -> None:
        sim.apply_external_force(self.body, np.array(self.force), np.array(self.torque))

    def finish(self, sim: SimBackend) -> None:
        sim.apply_external_force(self.body, np.zeros(3), np.zeros(3))


@dataclass(frozen=True, kw_only=True)
class RemoveSurface(PhysicalFault):
    """The support (or task) surface disappears; restored at the end of `duration`."""

    which: Surface = "support_surface"
    duration: int | None = None

    def begin(self, sim: SimBackend) -> None:
        sim.set_surface_enabled(self.which, False)

    def finish(self, sim: SimBackend) -> None:
        sim.set_surface_enabled(self.which, True)


@dataclass(frozen=True, kw_only=True)
class MoveSurface(PhysicalFault):
    """A surface moves by `delta` [m] (world frame) at `start` (permanently)."""

    which: Surface = "support_surface"
    delta: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration: int | None = None

    def begin(self, sim: SimBackend) -> None:
        sim.move_surface(self.which, np.array(self.delta))


@dataclass(frozen=True, kw_only=True)
class SetTemperature(PhysicalFault):
    """Set a motor's temperatures [deg C] in the thermal model (it evolves from there)."""

    joint: JointRef
    casing: float | None = None
    winding: float | None = None

    def begin(self, sim: SimBackend) -> None:
        sim.thermal.set_temperature(sim.desc_joint(self.joint), self.casing, self.winding)


@dataclass(frozen=True, kw_only=True)
class HeatMotor(PhysicalFault):
    """Extra heating of a motor [deg C/s] for `duration` ticks (a blocked fan, a hot day)."""

    joint: JointRef
    winding_rate: float = 1.0
    casing_rate: float = 0.0
    duration: int | None = None

    def begin(self, sim: SimBackend) -> None:
        sim.thermal.heat(sim.desc_joint(self.joint), self.casing_rate, self.winding_rate)

    def finish(self, sim: SimBackend) -> None:
        sim.thermal.heat(sim.desc_joint(self.joint), 0.0, 0.0)


# -- the injector --------------------------------------------------------------------------
@dataclass
class _FrameContext:
    """What state faults may look at: raw frames by tick and the last delivered frame."""

    joint: Any
    """Resolves a joint name or index to the motor index."""
    history: collections.deque[tuple[int, RobotState]] = field(default_factory=lambda: collections.deque(maxlen=64))
    """(backend tick, undisturbed frame), oldest first."""
    last_delivered: RobotState | None = None
    frozen_tick: dict[Fault, int] = field(default_factory=dict)

    def raw(self, tick: int) -> RobotState | None:
        """The undisturbed frame of backend tick `tick`, if still in the history."""
        if not self.history:
            return None
        idx = len(self.history) - 1 - (self.history[-1][0] - tick)
        return self.history[idx][1] if 0 <= idx < len(self.history) else None


class FaultInjector:
    """Schedules faults on a `SimBackend`; the backend calls it every tick."""

    def __init__(self, sim: SimBackend) -> None:
        self._sim = sim
        self._state: list[StateFault] = []
        self._physical: list[PhysicalFault] = []
        self._ctx = _FrameContext(joint=sim.desc_joint)
        self._cache: tuple[int, RobotState, RobotState] | None = None
        self.log: list[tuple[int, str]] = []
        """(tick, description) of every fault onset and end, for test messages."""

    def add(self, *faults: Fault) -> FaultInjector:
        """Schedule faults; returns self so calls chain."""
        for f in faults:
            if isinstance(f, StateFault):
                self._state.append(f)
            elif isinstance(f, PhysicalFault):
                self._physical.append(f)
            else:
                raise TypeError(f"not a fault: {f!r}")
        return self

    def clear(self) -> None:
        self._state.clear()
        self._physical.clear()

    @property
    def scheduled(self) -> bool:
        return bool(self._state or self._physical)

    def on_tick(self, tick: int) -> None:
        """Physical faults starting or ending at backend tick `tick` (before it is measured)."""
        for f in self._physical:
            if f.start == tick:
                f.begin(self._sim)
                self.log.append((tick, f"begin {f!r}"))
            elif f.end == tick:
                f.finish(self._sim)
                self.log.append((tick, f"end {f!r}"))

    def record(self, tick: int, frame: RobotState) -> None:
        """Keep the undisturbed frame of backend tick `tick` (for delayed and shuffled delivery)."""
        if self._state:
            self._ctx.history.append((tick, frame))

    def deliver(self, frame: RobotState, tick: int) -> RobotState:
        """The frame `read()` returns at backend tick `tick` (stable within a tick)."""
        if not self._state:
            return frame
        if self._cache is not None and self._cache[0] == tick and self._cache[1] is frame:
            return self._cache[2]
        out = frame
        for f in self._state:
            if f.active(tick):
                out = f.apply(out, tick, self._ctx)
        self._ctx.last_delivered = out
        self._cache = (tick, frame, out)
        return out
