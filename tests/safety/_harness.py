"""Shared harness of the fault-injection suite: the real runner, the sim backend in lockstep,
faults scheduled in PD ticks, every tick recorded.

In lockstep the runner's tick k reads the backend state of tick k, so a fault scheduled at
`start=k` (see `hal.sim.faults`) is first seen by the supervisor at runner tick k.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hal.sim.backend import SimBackend, SimConfig
from hal.sim.faults import Fault
from hal.types import JointCommand, JointTargets, RobotState
from policies.controller import ControllerContext, TaskCommand
from policies.hold import HoldController
from safety.supervisor import Event
from safety.watchdogs import tilt_of
from shs_runtime.runner import Runner, RunnerConfig, RunSummary, TaskFn
from shs_runtime.sinks import ListSink, Sink, TickRecord

FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25)
"""Ramp ticks 0..99, hold 100..149, ACTIVE from tick 150 (with an external controller)."""
ACTIVE_FROM = 150
BRACE_JOINTS = [15, 16, 18]
"""Left shoulder pitch, shoulder roll, elbow."""
BRACE_POSE = [-1.2, 0.4, 1.0]
"""Puts the left palm at ~(0.41, 0.20, 1.06) m: on the support panel moved 10 cm closer."""
BRACE_SURFACE = (-0.10, 0.0, 0.0)
DAMP_KD = (3.0, 8.0)


@dataclass
class Run:
    """A finished run: the runner, its backend, the summary and every tick's record."""

    runner: Runner
    backend: SimBackend
    summary: RunSummary
    records: list[TickRecord]
    written: list[JointCommand] = field(default_factory=list)
    """Every command the backend received, including the final damping."""

    def first(self, pred: Callable[[TickRecord], bool]) -> int | None:
        """Tick of the first record satisfying `pred`."""
        return next((r.tick for r in self.records if pred(r)), None)

    def first_mode(self, mode: str) -> int | None:
        return self.first(lambda r: r.mode == mode)

    def events(self, watchdog: str | None = None) -> list[Event]:
        return [e for r in self.records for e in r.events if watchdog is None or e.watchdog == watchdog]

    def first_event(self, watchdog: str, level: str | None = None) -> Event:
        for e in self.events(watchdog):
            if level is None or e.level.name.lower() == level:
                return e
        raise AssertionError(f"no {watchdog} event at level {level}; events: {[str(e) for e in self.events()]}")

    def modes(self) -> list[str]:
        out: list[str] = []
        for r in self.records:
            if not out or out[-1] != r.mode:
                out.append(r.mode)
        return out

    def fell(self) -> bool:
        return self.summary.fell


def run(
    duration: float,
    *,
    controller: object | None = None,
    faults: Sequence[Fault] = (),
    sim: SimConfig | None = None,
    config: RunnerConfig = FAST,
    task: TaskFn | None = None,
    sinks: Sequence[Sink] = (),
    inline: Sequence[Sink] = (),
    handle_signals: bool = False,
) -> Run:
    """Run the real runner against the sim in lockstep with `faults` scheduled."""
    backend = SimBackend(sim or SimConfig())
    backend.faults.add(*faults)
    written: list[JointCommand] = []
    original = backend.write

    def write(cmd: JointCommand) -> None:
        written.append(cmd)
        original(cmd)

    backend.write = write  # type: ignore[method-assign]
    sink = ListSink()
    runner = Runner(
        backend,
        controller=controller,  # type: ignore[arg-type]
        config=config,
        task=task,
        sinks=sinks,
        inline_sinks=[sink, *inline],
    )
    for s in inline:
        bind = getattr(s, "bind", None)
        if bind is not None:
            bind(runner)
    summary = runner.run(duration, handle_signals=handle_signals)
    return Run(runner, backend, summary, sink.records, written)


def is_damping(c: JointCommand | None) -> bool:
    return (
        c is not None
        and bool(np.all(c.kp == 0))
        and bool(np.all((c.kd >= DAMP_KD[0]) & (c.kd <= DAMP_KD[1])))
        and bool(np.all(c.tau_ff == 0))
        and bool(c.enable.all())
    )


def is_passive(c: JointCommand | None) -> bool:
    return c is not None and not bool(c.enable.any())


def commanded_torque(c: JointCommand, s: RobotState, effort: np.ndarray) -> np.ndarray:
    """What the motor driver applies for command `c` at state `s` [Nm] (disabled: 0)."""
    tau = c.kp * (c.q - s.q) + c.kd * (c.dq - s.dq) + c.tau_ff
    return np.where(c.enable, np.clip(tau, -effort, effort), 0.0)


def tilt(r: TickRecord) -> float:
    return tilt_of(r.state.imu_quat)


class StubController:
    """Holds the stand in ACTIVE; misbehaves on demand from its `at`-th call (1-based).

    kind: "nan" (NaN in one target), "huge" (+-100 rad on the working arm, alternating),
    "glitch" (+100 rad on every joint for one call), "sleep" (sleeps `sleep_s` per call),
    "stall" (blocks until `release`), "raise" (raises), "brace" (supporting arm forward onto a
    support panel moved to x = 0.40 m: `BRACE_SURFACE`), "beyond" (working elbow
    target far past its upper limit), or None (well behaved).
    """

    name = "stub"

    def __init__(
        self, kind: str | None = None, at: int = 1, sleep_s: float = 0.0, arm: Sequence[int] = range(22, 29)
    ) -> None:
        self.hold = HoldController()
        self.kind = kind
        self.at = at
        self.sleep_s = sleep_s
        self.arm = list(arm)
        self.calls = 0
        self.release = threading.Event()
        self.commands: list[TaskCommand | None] = []
        self.call_ticks: list[float] = []

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self.context = context

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        self.calls += 1
        self.commands.append(command)
        t = self.hold.step(state, None)
        if self.kind is None or self.calls < self.at:
            return t
        q = np.array(t.q)
        if self.kind == "nan":
            q[3] = np.nan
        elif self.kind == "huge":
            q[self.arm] += 100.0 if self.calls % 2 else -100.0
        elif self.kind == "glitch":
            if self.calls == self.at:
                q += 100.0
        elif self.kind == "sleep":
            time.sleep(self.sleep_s)
        elif self.kind == "stall":
            self.release.wait(30.0)
        elif self.kind == "raise":
            raise RuntimeError("stub controller failed")
        elif self.kind == "beyond":
            q[25] = 10.0
        elif self.kind == "brace":
            q[BRACE_JOINTS] = BRACE_POSE
        return JointTargets(q=q, kp=t.kp, kd=t.kd, tau_ff=t.tau_ff)


PRESS_JOINT = 28
"""The right wrist yaw (5 Nm motor): pressed against its upper limit (1.61 rad), which blocks
it like a wall, without moving the robot's mass around."""
PRESS_LIMIT = 1.61
LEVER = 0.05
"""Wrist torque per newton of the commanded hand force [Nm/N]: 80 N -> 4 Nm, 80 % of 5 Nm."""


class PressController(StubController):
    """Presses the working wrist into its joint limit with feedforward `LEVER * command.force`
    (the limit stands in for a task surface: the motor's torque follows the force command);
    with no task command it stands (the hold)."""

    name = "press"

    def __init__(self) -> None:
        super().__init__(None)
        self.forces: list[float] = []

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        self.calls += 1
        self.commands.append(command)
        t = self.hold.step(state, None)
        if command is None:
            return t
        self.forces.append(command.force)
        q = np.array(t.q)
        q[PRESS_JOINT] = PRESS_LIMIT
        tau = np.array(t.tau_ff)
        tau[PRESS_JOINT] += LEVER * command.force
        return JointTargets(q=q, kp=t.kp, kd=t.kd, tau_ff=tau)


def force_ramp(f_max: float, t0: float, t1: float) -> TaskFn:
    """Task: working-hand force from 0 at runner time t0 to `f_max` [N] at t1, then held."""

    def task(t: float) -> TaskCommand:
        a = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        return TaskCommand(t=t, force=f_max * a)

    return task


class Hook:
    """An inline sink calling `fn(record)` every tick (to act on the loop from inside a test)."""

    def __init__(self, fn: Callable[[TickRecord], None]) -> None:
        self.fn = fn
        self.closed = False

    def publish(self, record: TickRecord) -> None:
        self.fn(record)

    def close(self) -> None:
        self.closed = True


class At:
    """An inline sink that calls `fn(runner)` once, after the record of runner tick `tick`."""

    def __init__(self, tick: int, fn: Callable[[Runner], None]) -> None:
        self.tick = tick
        self.fn = fn
        self.runner: Runner | None = None

    def bind(self, runner: Runner) -> None:
        self.runner = runner

    def publish(self, record: TickRecord) -> None:
        if record.tick == self.tick:
            assert self.runner is not None
            self.fn(self.runner)

    def close(self) -> None:
        pass
