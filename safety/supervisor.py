"""The safety supervisor: independent watchdogs, escalating and latching verdicts.

Every PD tick the runner calls `Supervisor.check(state, command, tick)` with the latest state
and the command about to be written. Each `Watchdog` returns a `Verdict`; the supervisor keeps
the most severe level seen since the last operator `reset()` (verdicts latch: a fault that
clears by itself does not release the robot), and records an `Event` whenever a watchdog's
level changes.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from hal.types import JointCommand, RobotState


class Level(enum.IntEnum):
    """Severity of a verdict; the runner's reaction grows with it."""

    OK = 0
    WARN = 1
    """Report only."""
    DERATE = 2
    """Scale down the working-hand force command and torque-heavy targets."""
    SOFT_STOP = 3
    """Ramp to a safe hold pose (withdraw the working arm first when braced)."""
    DAMP = 4
    """kp = 0, kd > 0, tau = 0 on every joint."""
    PASSIVE = 5
    """Motors off."""


@dataclass(frozen=True, slots=True)
class Verdict:
    """One watchdog's judgement of one tick."""

    level: Level
    reason: str = ""
    values: dict[str, Any] = field(default_factory=dict)


OK = Verdict(Level.OK)


@dataclass(frozen=True, slots=True)
class Event:
    """A change of a watchdog's level."""

    tick: int
    """PD tick index of the runner when it happened."""
    watchdog: str
    level: Level
    previous: Level
    reason: str
    values: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        return {
            "tick": self.tick,
            "watchdog": self.watchdog,
            "level": self.level.name.lower(),
            "previous": self.previous.name.lower(),
            "reason": self.reason,
            "values": {k: _plain(v) for k, v in self.values.items()},
        }


def _plain(v: Any) -> Any:
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


@runtime_checkable
class Watchdog(Protocol):
    """Small, independent check. `check` must be cheap: it runs at 200 Hz."""

    name: str

    def check(self, state: RobotState, command: JointCommand | None, tick: int) -> Verdict: ...

    def reset(self) -> None: ...


class Supervisor:
    """Runs watchdogs every tick; latches the worst level until `reset`."""

    def __init__(self, watchdogs: Iterable[Watchdog]) -> None:
        self.watchdogs: list[Watchdog] = list(watchdogs)
        self.events: list[Event] = []
        self._levels: dict[str, Level] = {w.name: Level.OK for w in self.watchdogs}
        self.latched: Level = Level.OK
        self.latched_reason: str = ""

    def check(self, state: RobotState, command: JointCommand | None, tick: int) -> Level:
        """Evaluate every watchdog; return the latched (worst since reset) level."""
        for w in self.watchdogs:
            v = w.check(state, command, tick)
            prev = self._levels[w.name]
            if v.level != prev:
                self._levels[w.name] = v.level
                self.events.append(Event(tick, w.name, v.level, prev, v.reason, v.values))
            if v.level > self.latched:
                self.latched = v.level
                self.latched_reason = f"{w.name}: {v.reason}"
        return self.latched

    def trip(self, tick: int, source: str, level: Level, reason: str, values: dict[str, Any] | None = None) -> None:
        """Raise the latched level from outside a watchdog (exceptions, e-stop inputs)."""
        prev = self._levels.get(source, Level.OK)
        self._levels[source] = level
        self.events.append(Event(tick, source, level, prev, reason, values or {}))
        if level > self.latched:
            self.latched = level
            self.latched_reason = f"{source}: {reason}"

    def reset(self) -> None:
        """Operator reset: clear the latch and every watchdog's memory."""
        for w in self.watchdogs:
            w.reset()
        self._levels = dict.fromkeys(self._levels, Level.OK)
        self.latched = Level.OK
        self.latched_reason = ""

    @property
    def levels(self) -> dict[str, Level]:
        """Current (unlatched) level per watchdog."""
        return dict(self._levels)

    def summary(self) -> dict[str, Any]:
        return {
            "latched": self.latched.name.lower(),
            "reason": self.latched_reason,
            "watchdogs": [w.name for w in self.watchdogs],
            "events": [e.as_dict() for e in self.events],
        }


def names(watchdogs: Sequence[Watchdog]) -> list[str]:
    return [w.name for w in watchdogs]
