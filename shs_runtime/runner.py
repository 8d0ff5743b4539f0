"""The runner: a 200 Hz PD layer and a 50 Hz controller layer, supervised every tick.

Every PD tick (5 ms)::

    state   = frames.accept(backend.read())          # repeated / backwards ticks dropped
    level   = supervisor.check_state(state)          # latching; e-stop; may skip the controller
    mode    = react(level)                           # DAMPING / PASSIVE / SOFT_STOP
    targets = per mode: ramp, hold, hand-over blend, soft-stop blend, or the ACTIVE controller's latest
    (derate: the supervisor's scale multiplies the task's force command, rate-limited)
    command = sanitiser.command(targets)             # finite, clamped, rate-limited
    level   = supervisor.check_command(state, command)   # expiry, overruns, rejected targets
    backend.write(command); sinks.publish(record); clock.wait_next()

Modes: PASSIVE -> RAMP -> HOLD -> [HANDOVER ->] ACTIVE -> HOLD; SOFT_STOP (a blend to the hold
pose, then HOLD); DAMPING and PASSIVE (motors off) after a fault. Latched levels clear only on
an operator reset (`request_reset`), which re-engages through RAMP after the engage check.

Hand-over: a controller implementing `policies.controller.HandOver` (a policy trained from its
own default pose and gains) is not started on the hold's targets. Its activation first enters
HANDOVER: for `RunnerConfig.handover_duration` the runner blends the hold's targets (pose, kp,
kd, the standing feedforward) into the controller's `hand_over()` targets (smoothstep; the PD
layer's rate cap still applies), and only then resets it and enters ACTIVE, on the final blend
targets. The controller does not run during HANDOVER (its watchdogs, target expiry and
controller overruns, stay off, as in HOLD); a SOFT_STOP-level fault blends back to the hold
(SOFT_STOP, then HOLD), a DAMP-level one damps, as in every mode.

Activation gate: an `activation_check` given to the runner is asked right before every entry
into ACTIVE, with the state the controller would be reset with (e.g. `shs-run` checks that the
robot stands as it did when its surface calibration was measured), and, for a hand-over, also
before HANDOVER starts (nothing moves towards the controller's pose for a refused activation).
A reason refuses: the runner stays in HOLD (or at the end of the hand-over), ends the run
(damping, as always) and reports "activation refused: <reason>" as `RunSummary.error`.

The ACTIVE controller runs on a worker thread (`shs_runtime.executor`): the PD layer keeps
the last targets while it computes, counts its overruns, and damps when its targets expire.
Whatever ends the loop (duration, stop request, exception, Ctrl-C, SIGTERM), the `finally`
path sends damping for `finally_damping_s` and closes the backend and the sinks.

Backend failures during the run: a `BackendError` from `backend.read()` in the loop (the G1
backend's foreign writer, dead receive thread, changed robot type) is a fault, not a crash: the
supervisor trips (DAMP, watchdog "backend"), the loop keeps damping from the last state. Fault
exit: once a fault at DAMP or worse is latched and no fresh state has arrived for
`fault_exit_s` (the robot gone, or every read failing), the run ends with `RunSummary.error`
saying so (its damping counts towards `finally_damping_s`). In lockstep the state can only be
missing by fault injection, so there only failing reads end the run this way. Any other
exception propagates after the `finally` path; once the backend was active, `Runner.failed`
holds the summary of what the run did.

Tick timing: lockstep runs on `SimClock`; a wall-clock run on a `FrameSource` backend (the G1)
with `frame_sync` starts each tick right after a new state frame (`FrameClock`), else on
`WallClock`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Annotated, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hal.backend import Backend, Lifecycle, LockstepBackend
from hal.errors import BackendError, ConfigError, ShsError
from hal.mathutil import smoothstep
from hal.robot.description import RobotDescription, Side, default_description, other_side
from hal.robot.pinocchio_model import RobotKinematics
from hal.schema import Range, to_dict
from hal.timing import TimingStats
from hal.types import JointCommand, JointTargets, RobotState, frozen
from policies.controller import Controller, ControllerContext, HandOver, TaskCommand, TelemetrySource
from policies.hold import HoldController
from safety.command import CommandSanitiser
from safety.config import SafetyConfig
from safety.frames import FrameGate
from safety.reactions import DerateFilter, SoftStop
from safety.supervisor import FaultKind, Level, Supervisor
from safety.watchdogs import build_supervisor, tilt_of
from shs_runtime.clock import Clock, FrameClock, FrameSource, SimClock, WallClock
from shs_runtime.executor import ControllerExecutor, StepResult
from shs_runtime.sinks import AsyncSink, ControlSample, Sink, TickRecord

FloatArray = NDArray[np.float64]
TaskFn = Callable[[float], TaskCommand | None]
ActivationCheck = Callable[[RobotState], str | None]
"""Asked before each entry into ACTIVE (and before a hand-over starts) with the current state: None
lets the controller start, a reason (one line, for the operator) refuses the activation and ends
the run."""

__all__ = [
    "ActivationCheck", "EngageRefused", "Evaluator", "HandOverBlend", "Mode", "PdLayer", "RunSummary", "Runner",
    "RunnerConfig", "TaskFn",
]


class Mode(enum.Enum):
    PASSIVE = "passive"
    """Motors off: before engaging, and after a PASSIVE-level fault."""
    RAMP = "ramp"
    HOLD = "hold"
    HANDOVER = "handover"
    """Blending the hold's targets into the controller's own (`policies.controller.HandOver`)
    before its activation; the controller does not run yet."""
    ACTIVE = "active"
    SOFT_STOP = "soft_stop"
    """Blending to the hold pose after a SOFT_STOP-level fault (then HOLD, latched)."""
    DAMPING = "damping"


class EngageRefused(ShsError):  # noqa: N818 - public name, reads as the event
    """The start pose is too far from the default pose, or the robot is tilted."""


@dataclass(frozen=True, kw_only=True)
class RunnerConfig:
    """Loop rates, ramp and engage limits, the PD layer's command limits, safety thresholds."""

    pd_rate_hz: Annotated[float, Range(0.0, 10_000.0, lo_open=True)] = 200.0
    """PD layer rate [Hz]."""
    control_decimation: Annotated[int, Range(1, 1000)] = 4
    """Controller runs every this many PD ticks (200 / 4 = 50 Hz)."""
    ramp_duration: Annotated[float, Range(0.0, 60.0, lo_open=True)] = 2.0
    """RAMP: interpolate from the measured pose to the default pose over this time [s]."""
    hold_duration: Annotated[float, Range(0.0, 3600.0)] = 1.0
    """HOLD before ACTIVE when `auto_activate` [s]."""
    auto_activate: bool = True
    """Enter ACTIVE after the hold; otherwise stay in HOLD until `request_activate()`."""
    handover_duration: Annotated[float, Range(0.0, 60.0)] = 1.0
    """HANDOVER: for a controller with its own start pose and gains (`policies.controller.HandOver`),
    blend from the hold's targets to them over this time before it starts [s]; 0: no hand-over
    (the controller starts on the hold's targets, as one without the protocol)."""
    engage_max_joint_error: Annotated[float, Range(0.0, 2 * math.pi, lo_open=True)] = 1.6
    """Refuse to engage if any joint is farther than this from the default pose [rad]."""
    engage_max_tilt: Annotated[float, Range(0.0, math.pi / 2, lo_open=True)] = 0.3
    """Refuse to engage if the pelvis is tilted more than this [rad]."""
    damping_kd: Annotated[float, Range(0.0, 20.0, lo_open=True)] = 5.0
    """kd of the damping reaction [Nm s/rad] (common G1 practice: 3..8)."""
    finally_damping_s: Annotated[float, Range(0.0, 60.0)] = 0.5
    """Damping sent repeatedly when the loop ends [s]."""
    fault_exit_s: Annotated[float, Range(0.0, 3600.0, lo_open=True)] = 2.0
    """After a latched fault (DAMP or worse) with no fresh state for this long (the robot gone,
    the backend's reads failing), damping all along, the run ends [s] (lockstep: failing reads
    only)."""
    frame_sync: bool = True
    """Wall clock on a backend that streams state (the G1): start each PD tick right after a
    new state frame, within `frame_sync_window_s` before its deadline (`FrameClock`); False:
    plain deadlines (`WallClock`). No effect in lockstep or on the sim."""
    frame_sync_window_s: Annotated[float, Range(0.0, 0.05)] = 0.0025
    """How long before a tick's deadline a new frame may start it [s]: at least one state
    period (2 ms at 500 Hz) so that one always falls in it; capped at the PD period."""
    realtime_priority: Annotated[int, Range(1, 99)] | None = None
    """On a wall clock: run the loop thread under SCHED_FIFO at this priority (Linux; root or
    CAP_SYS_NICE), and with it the threads it starts (the backend's receive thread, the
    controller's worker), so other load on the machine cannot delay a tick; None: the
    default scheduler. A refusal ends the run before anything opens."""
    max_target_step: Annotated[float, Range(0.0, 0.5, lo_open=True)] = 0.05
    """Cap on the change of a position target per PD tick [rad] (0.05 = 10 rad/s)."""
    limit_margin: Annotated[float, Range(0.0, 0.2, hi_open=True)] = 0.02
    """Targets are clamped to the joint limits minus this margin [rad]."""
    max_gain_scale: Annotated[float, Range(0.0, 100.0, lo_open=True)] = 25.0
    """kp and kd are capped at this multiple of the reference gains."""
    controller_thread: bool = True
    """Run the ACTIVE controller on a worker thread (a stalled controller can not stall the PD
    layer); False calls it inline (no overrun or stall protection)."""
    controller_wait_s: Annotated[float, Range(0.0, 1.0)] = 0.003
    """Wall clock: the longest the submitting tick waits for the controller [s]."""
    lockstep_stall_s: Annotated[float, Range(0.0, 3600.0, lo_open=True)] = 1.0
    """Lockstep: wall time after which a controller step counts as stalled [s]."""
    lockstep_overruns: bool = False
    """Lockstep: charge a controller step slower than the budget in simulated time (late by its
    duration, counted as an overrun, as on the robot): for drills and tests. Off by default, so
    lockstep runs stay bit-for-bit reproducible on a loaded machine; stalls are always detected,
    and with a wall clock (robot, real-time sim) overruns always count."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    @property
    def pd_period(self) -> float:
        return 1.0 / self.pd_rate_hz


class PdLayer(CommandSanitiser):
    """The runner's command sanitiser, configured from `RunnerConfig` (see `safety.command`)."""

    def __init__(self, desc: RobotDescription, cfg: RunnerConfig) -> None:
        super().__init__(
            desc,
            limit_margin=cfg.limit_margin,
            max_step=cfg.max_target_step,
            max_gain_scale=cfg.max_gain_scale,
            damping_kd=cfg.damping_kd,
        )


@dataclass
class RunSummary:
    """What a run did; `as_dict()` is the `--summary-json` document."""

    backend: str
    controller: str
    duration_s: float
    ticks: int
    control_ticks: int
    final_mode: str
    modes: dict[str, int]
    """Ticks spent in each mode."""
    tick_compute: dict[str, float]
    """Loop compute per PD tick (read to write, excluding the wait) [us]."""
    controller_compute: dict[str, float]
    """Controller `step` time [us]."""
    overruns: int
    wall_time_s: float
    pelvis_height_est: dict[str, float]
    """Pelvis height above the feet from joint encoders + IMU (both backends) [m]."""
    fell: bool
    """The robot fell: a fall-type fault (`safety.supervisor.FALL_KINDS`: tilt, pelvis drop) in
    this run; an `Evaluator` may add its own evidence (the sim truth's pelvis height)."""
    faults: list[dict[str, Any]]
    """Events at SOFT_STOP or worse (each with its `kind`)."""
    safety: dict[str, Any]
    """Supervisor state: latched level, kind and reason, every event, frame counts, its own cost."""
    sinks: dict[str, Any]
    truth: dict[str, Any] = field(default_factory=dict)
    """Sim ground-truth statistics, from the evaluation sink `shs_runtime.eval.truth.TruthSink`
    (sim only; empty without it)."""
    task: dict[str, Any] = field(default_factory=dict)
    """Task results of an evaluated job (the main job's e_f, e_tan...), from its evaluation sink;
    empty otherwise."""
    replay: dict[str, Any] = field(default_factory=dict)
    """Replay backend only: the recomputed commands compared with the recorded ones
    (`shs_runtime.eval.replay.ReplayCheck`); empty otherwise."""
    calibration: dict[str, Any] = field(default_factory=dict)
    """The surface calibration the ACTIVE controller was told, filled in by the caller that chose
    it (`shs-run`: origin measured / file / recording / scene, file, method, distances, fit
    residuals, the whole document); empty when none was used (the hold)."""
    error: str | None = None
    """Why the run ended early: an exception, a signal, a refused engage ("engage refused: ...")
    or a refused activation ("activation refused: ...", see `Runner(activation_check=...)`)."""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@runtime_checkable
class Evaluator(Protocol):
    """An inline sink that evaluates the run and adds its results to the `RunSummary`.

    Given to the runner in `inline_sinks` (it sees every `TickRecord`, in the loop). When the
    run ends the runner calls `contribute` on each, in order, so a later evaluator sees what an
    earlier one added (e.g. a task evaluation sees the truth-based `fell`).
    """

    def publish(self, record: TickRecord) -> None: ...

    def close(self) -> None: ...

    def contribute(self, summary: RunSummary) -> None:
        """Add this evaluation's results to `summary` (its own field, e.g. `truth` or `task`)."""
        ...


_PASSIVE = JointCommand.passive()
_CONTROLLER_FAULTS = frozenset(
    {
        FaultKind.CONTROLLER_OVERRUN,
        FaultKind.LOOP_OVERRUN,
        FaultKind.TARGETS_EXPIRED,
        FaultKind.NON_FINITE_TARGETS,
        FaultKind.CONTROLLER_ERROR,
    }
)
"""Fault kinds that mean the controller itself can not be trusted to release the push."""


class HandOverBlend:
    """The HANDOVER targets: `start` (the hold's) blended into `end` (the controller's
    `hand_over()`) over `ticks` PD ticks with a smoothstep, every field (q, kp, kd, tau_ff; dq 0).

    The change per tick of any field is at most 15/8 / `ticks` of its span (the quintic
    smoothstep's largest slope); the last tick (`ticks - 1`) gives `end`'s values exactly.
    """

    def __init__(self, start: JointTargets, end: JointTargets, ticks: int) -> None:
        self.ticks = ticks
        self.start = start
        self.end = JointTargets(q=end.q, kp=end.kp, kd=end.kd, tau_ff=end.tau_ff)  # ends at rest
        self._span = tuple(b - a for a, b in zip(self._fields(start), self._fields(self.end), strict=True))

    @staticmethod
    def _fields(t: JointTargets) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return t.q, t.kp, t.kd, t.tau_ff

    def at(self, k: int) -> JointTargets:
        """The targets of the `k`-th HANDOVER tick (0 is the first)."""
        if k >= self.ticks - 1:
            return self.end
        a = smoothstep((k + 1) / self.ticks)
        q, kp, kd, tau = (frozen(x + a * d) for x, d in zip(self._fields(self.start), self._span, strict=True))
        return JointTargets(q=q, kp=kp, kd=kd, tau_ff=tau)


class Runner:
    """Owns the loop, the state machine and the backend's lifecycle during a run."""

    def __init__(
        self,
        backend: Backend,
        *,
        controller: Controller | None = None,
        config: RunnerConfig | None = None,
        clock: Clock | None = None,
        supervisor: Supervisor | None = None,
        task: TaskFn | None = None,
        sinks: Sequence[Sink] = (),
        inline_sinks: Sequence[Sink] = (),
        desc: RobotDescription | None = None,
        working_side: str = "right",
        activation_check: ActivationCheck | None = None,
    ) -> None:
        """
        Args:
            activation_check: asked right before each entry into ACTIVE (see `ActivationCheck`);
                a reason keeps the robot in HOLD and ends the run with `RunSummary.error`
                "activation refused: <reason>". An exception raised by the check refuses too.
        """
        self.backend = backend
        self.config = cfg = config or RunnerConfig()
        self.desc = desc or default_description()
        self.hold = HoldController(self.desc)
        self.controller: Controller = controller or self.hold
        self._telemetry = self.controller.telemetry if isinstance(self.controller, TelemetrySource) else None
        """The controller's extras for the `control` channel, read only while its worker is idle."""
        self._hand_over = (
            self.controller.hand_over
            if isinstance(self.controller, HandOver) and self.controller is not self.hold and cfg.handover_duration > 0
            else None
        )
        """The controller's `hand_over` (None: it starts on the hold's targets)."""
        self._blend: HandOverBlend | None = None
        """The current (or last) hand-over's targets."""
        self._control: ControlSample | None = None
        """This tick's control sample (None on most ticks: no allocation)."""
        self._control_extras: Any = None
        self._submitted_task: TaskCommand | None = None
        if clock is None:
            if isinstance(backend, LockstepBackend) and backend.capabilities.supports_lockstep:
                clock = SimClock(backend, cfg.pd_period)
            elif cfg.frame_sync and isinstance(backend, FrameSource):
                clock = FrameClock(backend, cfg.pd_period, cfg.frame_sync_window_s)
            else:
                clock = WallClock(cfg.pd_period)
        self.clock = clock
        self._lockstep = isinstance(clock, SimClock)
        self.supervisor = supervisor or build_supervisor(
            cfg.safety, self.desc, pd_period=cfg.pd_period, control_decimation=cfg.control_decimation
        )
        self.estop = self.supervisor.estop
        """E-stop latch: `runner.estop.trigger(source)` from any thread damps at the next tick."""
        self.loop = self.supervisor.loop
        self.frames = FrameGate()
        self.task = task
        self._sinks = [s if isinstance(s, AsyncSink) else AsyncSink(s) for s in sinks]
        self._inline = list(inline_sinks)
        if not (self._sinks or self._inline):
            self._telemetry = None  # nobody receives records: don't copy the controller's extras
        self.pd = PdLayer(self.desc, cfg)
        self.kin = RobotKinematics.build(self.desc)
        self.working_side = working_side
        side: Side = "left" if working_side == "left" else "right"
        self._working = self.desc.joint_indices(self.desc.arm_joints(side))
        self._supporting = self.desc.joint_indices(self.desc.arm_joints(other_side(side)))
        rc = cfg.safety.reactions
        self.derate = DerateFilter(rc.derate_rate, cfg.pd_period)
        self._derate_min = 1.0
        budget = cfg.safety.timing.controller_budget_s
        self._overrun_budget = budget if cfg.lockstep_overruns or not self._lockstep else math.inf
        """Controller steps longer than this [s] are overruns (inf: never, lockstep without timing)."""
        self._budget_ticks = (
            max(1, math.ceil(budget / cfg.pd_period - 1e-9)) if math.isfinite(self._overrun_budget) else 1 << 62
        )
        self._executor: ControllerExecutor | None = None
        self._soft_stop: SoftStop | None = None
        self._soft_since = 0
        self._release_ticks = 0
        self._active_since_soft_stop = False
        self.mode = Mode.PASSIVE
        self._stop = threading.Event()
        self._signal: int | None = None
        self._activate_requested = False
        self._reset_requested = False
        self.activation_check = activation_check
        self.activation_refused: str | None = None
        """Why the activation gate refused ACTIVE (None: it never did)."""
        self.tick = 0
        self._mode_since = 0
        self._ramp_start_q: FloatArray | None = None
        self._ramp_span_of: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._targets: JointTargets | None = None
        self._last_cmd: JointCommand | None = None
        self._state: RobotState | None = None
        self._clock_overruns = 0
        self.tick_stats = TimingStats()
        self.control_stats = TimingStats()
        self.safety_stats = TimingStats()
        """Supervisor time per tick (both phases, frame gate included) [s]."""
        self._mode_ticks = {m.value: 0 for m in Mode}
        self._pelvis_h: list[float] = []
        self._fresh = False
        """This tick's frame was new (the frame gate accepted it)."""
        self._last_fresh_tick = 0
        self._damp_since: int | None = None
        """First tick of the current latched DAMP-or-worse fault (None: none latched)."""
        self._read_error: str | None = None
        """The backend's last read failure (None: the last read succeeded)."""
        self._exit_ticks = max(1, round(cfg.fault_exit_s / cfg.pd_period))
        self._fault_exited = False
        self.started = False
        """The backend became active (motion may have been commanded)."""
        self.failed: RunSummary | None = None
        """After `run` raised once the backend was active: the summary of what the run did."""

    # -- operator requests (thread-safe flags read by the loop) ----------------------------
    def request_stop(self) -> None:
        self._stop.set()

    def request_activate(self) -> None:
        self._activate_requested = True

    def request_reset(self) -> None:
        """Operator reset: clears latched faults that have recovered; re-engages through RAMP."""
        self._reset_requested = True

    def emergency_stop(self, source: str = "operator") -> None:
        """E-stop from any thread: damping at the next tick, latched until an operator reset."""
        self.estop.trigger(source)

    # -- the loop --------------------------------------------------------------------------
    def run(self, duration: float, *, handle_signals: bool = True) -> RunSummary:
        """Run for `duration` [s] of runner time; always ends in damping and closes."""
        cfg = self.config
        n_ticks = round(duration / cfg.pd_period)
        error: str | None = None
        prev_handlers: dict[int, Any] = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                prev_handlers[sig] = signal.signal(sig, self._on_signal)
        wall0 = time.perf_counter()
        try:
            if cfg.realtime_priority is not None and not self._lockstep:
                set_realtime_priority(cfg.realtime_priority)  # before open: its threads inherit it
            if self.backend.lifecycle is Lifecycle.UNCONFIGURED:
                self.backend.open()
            state = self.backend.read()
            self._check_engage(state)
            if self.controller is not self.hold and cfg.controller_thread:
                self._executor = ControllerExecutor(
                    self.controller,
                    lockstep=self._lockstep,
                    pd_period=cfg.pd_period,
                    budget_s=self._overrun_budget,
                    wall_wait_s=cfg.controller_wait_s,
                    lockstep_stall_s=cfg.lockstep_stall_s,
                )
            self.backend.activate()
            self.started = True
            self._enter(Mode.RAMP, state)
            self._state = state
            self.clock.start()
            compute_prev = 0.0
            while self.tick < n_ticks and not self._stop.is_set():
                t_start = time.perf_counter_ns()
                try:
                    raw = self.backend.read()
                    self._read_error = None
                except BackendError as exc:  # a fault: damp from the last state, end by the fault exit
                    raw = self._read_failed(exc)
                cmd, control_tick = self._tick(raw)
                self.backend.write(cmd)
                self._last_cmd = cmd
                assert self._state is not None
                record = TickRecord(
                    tick=self.tick,
                    t=self.tick * cfg.pd_period,
                    mode=self.mode.value,
                    state=self._state,
                    command=cmd,
                    control_tick=control_tick,
                    compute_s=compute_prev,
                    safety_level=self.supervisor.latched.name.lower(),
                    events=self.supervisor.drain_events(),
                    derate=self.derate.scale,
                    frame_ok=raw is self._state,
                    control=self._control,
                    extras=self._control_extras,
                )
                for sink in self._sinks:
                    sink.publish(record)
                compute_prev = (time.perf_counter_ns() - t_start) * 1e-9
                self.tick_stats.add(compute_prev)
                for inline in self._inline:
                    inline.publish(record)
                self._monitor(self._state)
                self._mode_ticks[self.mode.value] += 1
                if self._fault_exit_due():
                    self.tick += 1
                    break
                self.tick += 1
                self.clock.wait_next()
                overruns = self.clock.overruns
                self.loop.loop_overruns_in_row = (
                    self.loop.loop_overruns_in_row + 1 if overruns > self._clock_overruns else 0
                )
                self._clock_overruns = overruns
            if self._signal is not None:
                name = signal.Signals(self._signal).name
                self.supervisor.trip(self.tick, "signal", Level.DAMP, f"signal {name}", kind=FaultKind.SIGNAL)
                error = f"interrupted by {name}"
            elif self.activation_refused is not None:
                error = f"activation refused: {self.activation_refused}"
            elif self._fault_exited:
                sup = self.supervisor
                error = (
                    f"no fresh state for {self.config.fault_exit_s:g} s after the fault "
                    f"({sup.latched_kind.value}: {sup.latched_reason}): the run ended"
                )
        except EngageRefused as exc:
            error = f"engage refused: {exc}"
        except KeyboardInterrupt:
            error = "interrupted"
            self.supervisor.trip(self.tick, "signal", Level.DAMP, "KeyboardInterrupt", kind=FaultKind.SIGNAL)
        except Exception as exc:  # any exception cancels motion; reported, then re-raised below
            error = f"{type(exc).__name__}: {exc}"
            self.supervisor.trip(self.tick, "runner", Level.DAMP, f"exception: {error}", kind=FaultKind.EXCEPTION)
            self._finish()
            if self.started:
                self.failed = self._summary(time.perf_counter() - wall0, error)
            raise
        finally:
            for signum, handler in prev_handlers.items():
                signal.signal(signum, handler)
        self._finish()
        return self._summary(time.perf_counter() - wall0, error)

    def _read_failed(self, exc: BackendError) -> RobotState:
        """A failed read: trip once per distinct failure; the last state stands in (no new frame)."""
        reason = f"{type(exc).__name__}: {exc}"
        if reason != self._read_error:
            self.supervisor.trip(self.tick, "backend", Level.DAMP, f"read failed: {reason}", kind=FaultKind.EXCEPTION)
        self._read_error = reason
        assert self._state is not None
        return self._state

    def _fault_exit_due(self) -> bool:
        """True when a latched DAMP-or-worse fault has gone `fault_exit_s` without fresh state."""
        if self._fresh:
            self._last_fresh_tick = self.tick
        if self.supervisor.latched < Level.DAMP:
            self._damp_since = None
            return False
        if self._damp_since is None:
            self._damp_since = self.tick
        if self._lockstep and self._read_error is None:
            return False  # lockstep state is missing only by fault injection: the run goes on
        if self.tick - max(self._last_fresh_tick, self._damp_since) + 1 < self._exit_ticks:
            return False
        self._fault_exited = True
        return True

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        # Only flags here: the handler runs between two bytecodes of the loop.
        del frame
        self._signal = signum
        self._stop.set()

    def _finish(self) -> None:
        """Send damping (or keep motors off after a PASSIVE fault) for a while, then release
        the backend and the sinks; never raises."""
        if getattr(self, "_finished", False):
            return
        self._finished = True
        try:
            if self.backend.lifecycle is Lifecycle.ACTIVE:
                cfg = self.config
                damping_s = cfg.finally_damping_s
                if self._fault_exited:  # it has damped for fault_exit_s already
                    damping_s = max(0.0, damping_s - cfg.fault_exit_s)
                n = max(1, round(damping_s / cfg.pd_period))
                passive = self.mode is Mode.PASSIVE
                q_last = self._state.q if self._state is not None else np.zeros(len(self.desc.joint_names))
                read_failed = self._read_error is not None  # already in the events
                for _ in range(n):
                    if passive:
                        cmd = _PASSIVE
                    else:
                        try:
                            state = self.backend.read()
                            q_last = state.q
                        except Exception as exc:  # still damp: kp = 0 makes q irrelevant
                            if not read_failed:
                                self.supervisor.trip(
                                    self.tick,
                                    "runner",
                                    Level.DAMP,
                                    f"read while damping at exit: {exc}",
                                    kind=FaultKind.EXCEPTION,
                                )
                            read_failed = True
                        cmd = JointCommand.damping(q_last, self.config.damping_kd)
                    self.backend.write(cmd)
                    self.clock.wait_next()
                self.backend.deactivate()
        except Exception as exc:
            self.supervisor.trip(
                self.tick, "runner", Level.DAMP, f"while damping at exit: {exc}", kind=FaultKind.EXCEPTION
            )
        finally:
            if self._executor is not None:
                self._executor.close()
            self.backend.close()
            for sink in self._sinks:
                sink.close()
            for inline in self._inline:
                inline.close()

    def _check_engage(self, state: RobotState) -> None:
        cfg = self.config
        if not state.is_finite():
            raise EngageRefused("state is not finite")
        tilt = tilt_of(state.imu_quat)
        if tilt > cfg.engage_max_tilt:
            raise EngageRefused(f"pelvis tilted {tilt:.2f} rad > {cfg.engage_max_tilt} rad")
        err = np.abs(state.q - self.hold.pose)
        j = int(np.argmax(err))
        if err[j] > cfg.engage_max_joint_error:
            raise EngageRefused(
                f"{self.desc.joint_names[j]} is {err[j]:.2f} rad from the default pose "
                f"(limit {cfg.engage_max_joint_error} rad)"
            )

    def _enter(self, mode: Mode, state: RobotState) -> None:
        loop = self.loop
        self._active_since_soft_stop = self.mode is Mode.ACTIVE
        self.mode = mode
        self._mode_since = self.tick
        loop.controller_active = mode is Mode.ACTIVE
        if mode is Mode.RAMP:
            self._ramp_start_q = np.array(state.q)
            self._targets = None
            self.pd.reset(state.q)
        elif mode is Mode.ACTIVE:
            ctx = ControllerContext(
                working_side=self.working_side,  # type: ignore[arg-type]
                control_dt=self.config.pd_period * self.config.control_decimation,
                q_default=self.hold.pose,
            )
            self.controller.reset(state, ctx)
            loop.target_age_ticks = 0
            loop.overruns_in_row = 0
        elif mode is Mode.SOFT_STOP:
            # Let a healthy controller release the push first (force command -> 0), then blend.
            rc = self.config.safety.reactions
            healthy = self.supervisor.latched_kind not in _CONTROLLER_FAULTS
            self._release_ticks = round(rc.release_duration_s / self.config.pd_period) if healthy else 0
            from_active = self._active_since_soft_stop
            if from_active and self._release_ticks > 0:
                self._soft_stop = None
                loop.controller_active = True
            else:
                self._soft_stop = self._plan_soft_stop(state)
                self._soft_since = self.tick

    def _plan_soft_stop(self, state: RobotState) -> SoftStop:
        rc = self.config.safety.reactions
        dt = self.config.pd_period
        hold = self.hold.targets(self.hold.pose, state, ff_weight=1.0)
        start = self._last_cmd
        if start is None or not start.enable.all():
            start = JointCommand(
                q=state.q, dq=np.zeros_like(state.q), kp=hold.kp, kd=hold.kd, tau_ff=np.zeros_like(state.q)
            )
        braced = bool(np.abs(start.q[self._supporting] - self.hold.pose[self._supporting]).max() > rc.braced_tolerance)
        return SoftStop(
            start,
            hold,
            self._working,
            self._supporting,
            braced=braced,
            withdraw_ticks=max(1, round(rc.withdraw_duration_s / dt)),
            blend_ticks=max(1, round(rc.soft_stop_duration_s / dt)),
        )

    # -- one tick --------------------------------------------------------------------------
    def _tick(self, raw: RobotState) -> tuple[JointCommand, bool]:
        sup = self.supervisor
        t0 = time.perf_counter_ns()
        self._control = self._control_extras = None
        state, self._fresh = self.frames.accept(raw)
        level = sup.check_state(state, self.tick)
        t_sup = time.perf_counter_ns() - t0
        self._state = state
        if self._reset_requested:
            self._reset_requested = False
            level = self._operator_reset(state)
        self._react(level, state)
        self.loop.targets_rejected = False
        cmd, control_tick = self._command(state)
        t1 = time.perf_counter_ns()
        level2 = sup.check_command(state, cmd, self.tick)
        t_sup += time.perf_counter_ns() - t1
        if (level2 > level or cmd is None) and self._react(level2, state):
            cmd, _ = self._command(state)  # the reaction takes effect in this same tick
        if cmd is None:  # never write nothing silently
            sup.trip(self.tick, "command", Level.DAMP, "no valid command", kind=FaultKind.NON_FINITE_TARGETS)
            self._enter(Mode.DAMPING, state)
            cmd = self.pd.damping(state)
        self.safety_stats.add(t_sup * 1e-9)
        return cmd, control_tick

    def _react(self, level: Level, state: RobotState) -> bool:
        """Enter the mode the latched level demands; True when the mode changed."""
        mode = self.mode
        if level >= Level.PASSIVE:
            if mode is not Mode.PASSIVE:
                self._enter(Mode.PASSIVE, state)
                return True
        elif level >= Level.DAMP:
            if mode is not Mode.DAMPING and mode is not Mode.PASSIVE:
                self._enter(Mode.DAMPING, state)
                return True
        elif level >= Level.SOFT_STOP and (mode is Mode.ACTIVE or mode is Mode.HANDOVER):
            self._enter(Mode.SOFT_STOP, state)
            return True
        return False

    def _command(self, state: RobotState) -> tuple[JointCommand | None, bool]:
        """This tick's command for the current mode (None: targets rejected)."""
        cfg = self.config
        scale = self.derate.update(self.supervisor.derate)
        self._derate_min = min(self._derate_min, scale)
        if self.mode is Mode.PASSIVE:
            return _PASSIVE, False
        if self.mode is Mode.DAMPING:
            return self.pd.damping(state), False
        elapsed = (self.tick - self._mode_since) * cfg.pd_period
        if self.mode is Mode.RAMP and elapsed >= cfg.ramp_duration:
            self._enter(Mode.HOLD, state)
        elif self.mode is Mode.SOFT_STOP:
            if self._soft_stop is None and (self.tick - self._mode_since >= self._release_ticks or self._released()):
                self._soft_stop = self._plan_soft_stop(state)  # released: blend from here
                self._soft_since = self.tick
                self.loop.controller_active = False
            if self._soft_stop is not None and self._soft_stop.done(self.tick - self._soft_since):
                self._enter(Mode.HOLD, state)
        elif self.mode is Mode.HANDOVER:
            assert self._blend is not None
            if self.tick - self._mode_since >= self._blend.ticks and self._activation_allowed(state):
                self._enter(Mode.ACTIVE, state)  # on the blend's end targets: no step
        if (
            self.mode is Mode.HOLD
            and self.supervisor.latched < Level.SOFT_STOP
            and self.controller is not self.hold
            and (
                self._activate_requested
                or (cfg.auto_activate and (self.tick - self._mode_since) * cfg.pd_period >= cfg.hold_duration)
            )
            and not (self._executor is not None and self._executor.busy)
        ):
            self._activate_requested = False
            if self._activation_allowed(state) and not self._activate(state):
                return self.pd.damping(state), False  # the controller's hand-over failed: tripped

        # The 50 Hz phase is aligned to the mode change, so a controller runs on its first tick.
        control_tick = ((self.tick - self._mode_since) % cfg.control_decimation) == 0
        if self.mode is Mode.RAMP:
            alpha = smoothstep((self.tick - self._mode_since) * cfg.pd_period / cfg.ramp_duration)
            assert self._ramp_start_q is not None
            q_d = frozen(self._ramp_start_q + alpha * self._ramp_span())
            if control_tick or self._targets is None:
                self._targets = self.hold.targets(q_d, state, ff_weight=alpha)
            else:
                self._targets = JointTargets(
                    q=q_d, kp=self._targets.kp, kd=self._targets.kd, tau_ff=self._targets.tau_ff
                )
            targets = self._targets
        elif self.mode is Mode.SOFT_STOP and self._soft_stop is None:
            # Release: the controller runs on, its force command ramping to zero, then without
            # a task (it lets go and stands up).
            k = (self.tick - self._mode_since) * cfg.pd_period / cfg.safety.reactions.release_ramp_s
            active = self._active_targets(state, control_tick, scale * (1.0 - smoothstep(k)), task=k < 1.0)
            if active is None:
                self._enter(Mode.DAMPING, state)
                return self.pd.damping(state), control_tick
            targets = active
        elif self.mode is Mode.SOFT_STOP:
            assert self._soft_stop is not None
            targets = self._soft_stop.at(self.tick - self._soft_since)
            self._targets = targets
        elif self.mode is Mode.HANDOVER:
            assert self._blend is not None
            targets = self._targets = self._blend.at(self.tick - self._mode_since)
            if control_tick:
                self._control = ControlSample("handover", self.tick, None, targets)
        elif self.mode is Mode.ACTIVE:
            active = self._active_targets(state, control_tick, scale)
            if active is None:  # the controller failed: already tripped
                self._enter(Mode.DAMPING, state)
                return self.pd.damping(state), control_tick
            targets = active
        else:
            if control_tick or self._targets is None:
                t0 = time.perf_counter_ns()
                self._targets = self.hold.step(state, None)
                self.control_stats.add((time.perf_counter_ns() - t0) * 1e-9)
                self._control = ControlSample(self.hold.name, self.tick, None, self._targets)
            targets = self._targets
        cmd = self.pd.command(targets)
        if cmd is None:
            self.loop.targets_rejected = True
        return cmd, control_tick

    def _ramp_span(self) -> FloatArray:
        """hold pose - ramp start [rad]: the same numbers every ramp tick, computed once."""
        pose = self.hold.pose
        span = self._ramp_span_of
        if span is None or span[0] is not pose or span[1] is not self._ramp_start_q:
            assert self._ramp_start_q is not None
            span = self._ramp_span_of = (pose, self._ramp_start_q, pose - self._ramp_start_q)
        return span[2]

    def _activate(self, state: RobotState) -> bool:
        """Leave HOLD for the controller: through HANDOVER when it asks for one, else straight into
        ACTIVE. False when its `hand_over` failed (raised, or gave non-finite targets): tripped
        (DAMP, `controller_error`) and in DAMPING."""
        if self._hand_over is None:
            self._enter(Mode.ACTIVE, state)
            return True
        try:
            end = self._hand_over()
            if end is not None and not isinstance(end, JointTargets):
                raise TypeError(f"hand_over() returned {type(end).__name__}, not JointTargets or None")
            if end is not None and not end.is_finite():
                raise ValueError("hand_over() returned non-finite targets")
        except Exception as exc:  # a failing controller is a fault, not a crash
            self.supervisor.trip(
                self.tick,
                "controller",
                Level.DAMP,
                f"hand-over: {type(exc).__name__}: {exc}",
                kind=FaultKind.CONTROLLER_ERROR,
            )
            self._enter(Mode.DAMPING, state)
            return False
        if end is None:  # the runtime's pose and gains: nothing to blend
            self._enter(Mode.ACTIVE, state)
            return True
        ticks = max(1, round(self.config.handover_duration / self.config.pd_period))
        self._blend = HandOverBlend(self.hold.step(state, None), end, ticks)
        self._enter(Mode.HANDOVER, state)
        return True

    def _activation_allowed(self, state: RobotState) -> bool:
        """The activation gate: False (and the run ends, in HOLD) when the check refuses."""
        if self.activation_check is None:
            return True
        if self.activation_refused is not None:
            return False
        try:
            reason = self.activation_check(state)
        except Exception as exc:  # a failing check refuses, it does not crash the loop
            reason = f"the activation check failed: {type(exc).__name__}: {exc}"
        if reason is None:
            return True
        self.activation_refused = reason
        self._stop.set()
        return False

    def _released(self) -> bool:
        """The releasing controller has let go (force ramped out) and its targets are back near
        the hold pose."""
        rc = self.config.safety.reactions
        if (self.tick - self._mode_since) * self.config.pd_period < rc.release_ramp_s:
            return False
        t = self._targets
        return t is not None and float(np.abs(t.q - self.hold.pose).max()) < rc.release_tolerance

    def _task_command(self, scale: float, task: bool = True) -> TaskCommand | None:
        command = self.task(self.tick * self.config.pd_period) if self.task and task else None
        if command is not None and scale < 1.0:
            command = dataclasses.replace(command, force=command.force * scale)
        return command

    def _active_targets(
        self, state: RobotState, control_tick: bool, scale: float, task: bool = True
    ) -> JointTargets | None:
        """The ACTIVE controller's latest targets (derated); None when the controller failed."""
        loop = self.loop
        ex = self._executor
        budget = self._overrun_budget
        new: JointTargets | None = None
        if ex is None:
            if control_tick:
                t0 = time.perf_counter()
                command = self._task_command(scale, task)
                try:
                    new = self.controller.step(state, command)
                except Exception as exc:  # a failing controller is a fault, not a crash
                    self.supervisor.trip(
                        self.tick,
                        "controller",
                        Level.DAMP,
                        f"{type(exc).__name__}: {exc}",
                        kind=FaultKind.CONTROLLER_ERROR,
                    )
                    return None
                d = time.perf_counter() - t0
                self.control_stats.add(d)
                loop.last_step_s = d
                loop.overruns_in_row = loop.overruns_in_row + 1 if d > budget else 0
                self._sample(new, self.tick, command)
        else:
            # A late result first (it frees the worker), then this tick's step, if due. Each
            # result is sampled for telemetry as it is taken, while the worker is idle.
            results = [self._take(ex.poll(self.tick))]
            if control_tick and not ex.busy:
                self._submitted_task = self._task_command(scale, task)
                ex.submit(state, self._submitted_task, self.tick)
                results.append(self._take(ex.poll(self.tick)))
            for res in results:
                if res is None:
                    continue
                self.control_stats.add(res.duration_s)
                loop.last_step_s = res.duration_s
                if res.error is not None:
                    e = res.error
                    self.supervisor.trip(
                        self.tick, "controller", Level.DAMP, f"{type(e).__name__}: {e}", kind=FaultKind.CONTROLLER_ERROR
                    )
                    return None
                if res.duration_s <= budget:
                    loop.overruns_in_row = 0
                elif not res.overrun_counted:
                    loop.overruns_in_row += 1
                new = res.targets
            if ex.busy and not ex.overrun_counted and self.tick - ex.submitted_tick >= self._budget_ticks:
                ex.overrun_counted = True
                loop.overruns_in_row += 1
        if new is not None:
            self._targets = new
            loop.target_age_ticks = 0
        else:
            loop.target_age_ticks += 1
        targets = self._targets
        assert targets is not None
        # The derate acts on the task command only (`_task_command`): the controller lowers the
        # force at its own rate and rebalances the whole body for it (lean, support force).
        # Softening the working arm instead would drop its share of the load at once while the
        # body still leans for the full force (that tipped the robot at 70 N), and an arm that
        # holds itself against gravity through its gains would sag.
        return targets

    def _take(self, res: StepResult | None) -> StepResult | None:
        """A finished step's result, sampled for the `control` channel (the worker is idle now)."""
        if res is not None and res.targets is not None:
            self._sample(res.targets, res.submitted_tick, self._submitted_task)
        return res

    def _sample(self, targets: JointTargets, submitted_tick: int, task: TaskCommand | None) -> None:
        self._control = ControlSample(self.controller.name, submitted_tick, task, targets)
        self._control_extras = self._telemetry() if self._telemetry is not None else None

    def _operator_reset(self, state: RobotState) -> Level:
        sup = self.supervisor
        if not state.is_finite():
            sup.trip(
                self.tick,
                "operator",
                max(sup.latched, Level.DAMP),
                "reset refused: state is not finite",
                kind=FaultKind.RESET_REFUSED,
            )
            return sup.latched
        faulted = self.mode in (Mode.DAMPING, Mode.PASSIVE)
        sup.reset(self.tick)
        level = sup.check_state(state, self.tick)
        if faulted and level >= Level.SOFT_STOP:
            # Something has not recovered: the robot stays where it is, and the log says why.
            if level < Level.DAMP:
                sup.trip(
                    self.tick,
                    "operator",
                    Level.DAMP,
                    f"reset refused: {sup.latched_reason}",
                    kind=FaultKind.RESET_REFUSED,
                )
            return sup.latched
        if faulted:
            try:
                self._check_engage(state)
            except EngageRefused as exc:
                sup.trip(self.tick, "operator", Level.DAMP, f"reset refused: {exc}", kind=FaultKind.RESET_REFUSED)
                return sup.latched
            self._enter(Mode.RAMP, state)
        elif self.mode is Mode.HOLD:
            self._mode_since = self.tick  # the hold time before activation starts again
        return level

    def _monitor(self, state: RobotState) -> None:
        """Cheap loop statistics (both backends): pelvis height from encoders + IMU at 10 Hz."""
        if self.tick % 20:
            return
        if state.is_finite():
            self._pelvis_h.append(self.kin.pelvis_height_from_feet(state.q, state.imu_quat))

    def _summary(self, wall: float, error: str | None) -> RunSummary:
        """The loop's summary, then each inline `Evaluator`'s contribution (in order)."""
        h = np.array(self._pelvis_h) if self._pelvis_h else np.zeros(1)
        faults = [e.as_dict() for e in self.supervisor.events if e.level >= Level.SOFT_STOP]
        safety = self.supervisor.summary()
        safety["frames"] = self.frames.stats.as_dict()
        safety["compute"] = self.safety_stats.summary_us()
        safety["derate_applied_min"] = self._derate_min
        safety["config"] = to_dict(self.config.safety)
        summary = RunSummary(
            backend=self.backend.capabilities.name,
            controller=self.controller.name,
            duration_s=self.tick * self.config.pd_period,
            ticks=self.tick,
            control_ticks=self.control_stats.count,
            final_mode=self.mode.value,
            modes=dict(self._mode_ticks),
            tick_compute=self.tick_stats.summary_us(),
            controller_compute=self.control_stats.summary_us(),
            overruns=self.clock.overruns,
            wall_time_s=wall,
            pelvis_height_est={"min_m": float(h.min()), "max_m": float(h.max())},
            fell=self.supervisor.fell,
            faults=faults,
            safety=safety,
            sinks={s.name: s.stats() for s in self._sinks},
            error=error,
        )
        for inline in self._inline:
            if isinstance(inline, Evaluator):
                inline.contribute(summary)
        return summary


def set_realtime_priority(priority: int) -> None:
    """SCHED_FIFO at `priority` for the calling thread (threads it starts inherit it).

    Raises:
        ConfigError: the system refuses (no privilege, or not Linux), naming the key.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        raise ConfigError(
            f"cannot run the loop under SCHED_FIFO: {getattr(exc, 'strerror', None) or exc} (needs Linux and root or "
            "CAP_SYS_NICE, e.g. `sudo setcap cap_sys_nice+ep` on the interpreter)",
            source="runner",
            key="realtime_priority",
            expected="a priority the system grants, or null",
            found=priority,
        ) from exc
