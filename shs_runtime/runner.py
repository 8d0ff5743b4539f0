"""The runner: a 200 Hz PD layer and a 50 Hz controller layer on one thread of control.

Every PD tick (5 ms)::

    state   = backend.read()
    level   = supervisor.check(state, last_command)     # latching
    mode    = state machine (PASSIVE -> RAMP -> HOLD -> ACTIVE -> HOLD; fault -> DAMPING)
    targets = controller.step(state, task(t))  every 4th tick, in ACTIVE
    command = pd_layer.command(targets, state, mode)    # checks, clamps, rate limits
    backend.write(command); sinks.publish(record); clock.wait_next()

Whatever ends the loop (duration, stop request, exception, Ctrl-C, SIGTERM), the `finally`
block sends damping for `finally_damping_s` and closes the backend and the sinks.
"""

from __future__ import annotations

import enum
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.backend import Backend, Lifecycle, LockstepBackend
from hal.types import JointCommand, RobotState
from policies.controller import Controller, ControllerContext, JointTargets, TaskCommand
from policies.hold import HoldController
from safety.supervisor import Level, Supervisor
from safety.watchdogs import SafetyConfig, default_watchdogs, tilt_of
from shs_runtime.clock import Clock, SimClock, WallClock
from shs_runtime.config import require
from shs_runtime.errors import ShsError
from shs_runtime.robot.description import RobotDescription, default_description
from shs_runtime.robot.pinocchio_model import RobotKinematics
from shs_runtime.sinks import AsyncSink, Sink, TickRecord
from shs_runtime.timing import TimingStats

FloatArray = NDArray[np.float64]
TaskFn = Callable[[float], TaskCommand | None]


class Mode(enum.Enum):
    PASSIVE = "passive"
    RAMP = "ramp"
    HOLD = "hold"
    ACTIVE = "active"
    DAMPING = "damping"


class EngageRefused(ShsError):
    """The start pose is too far from the default pose, or the robot is tilted."""


@dataclass(frozen=True, kw_only=True)
class RunnerConfig:
    """Loop rates, ramp and engage limits."""

    pd_rate_hz: float = 200.0
    """PD layer rate [Hz]."""
    control_decimation: int = 4
    """Controller runs every this many PD ticks (200 / 4 = 50 Hz)."""
    ramp_duration: float = 2.0
    """RAMP: interpolate from the measured pose to the default pose over this time [s]."""
    hold_duration: float = 1.0
    """HOLD before ACTIVE when `auto_activate` [s]."""
    auto_activate: bool = True
    """Enter ACTIVE after the hold; otherwise stay in HOLD until `request_activate()`."""
    engage_max_joint_error: float = 1.6
    """Refuse to engage if any joint is farther than this from the default pose [rad]."""
    engage_max_tilt: float = 0.3
    """Refuse to engage if the pelvis is tilted more than this [rad]."""
    damping_kd: float = 5.0
    """kd of the damping reaction [Nm s/rad]."""
    finally_damping_s: float = 0.5
    """Damping sent repeatedly when the loop ends [s]."""
    max_target_step: float = 0.25
    """Cap on the change of a position target per PD tick [rad]."""
    limit_margin: float = 0.02
    """Targets are clamped to the joint limits minus this margin [rad]."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def validate(self, source: str) -> None:
        require(self.pd_rate_hz > 0, "must be > 0", source=source, key="pd_rate_hz", found=self.pd_rate_hz)
        require(self.control_decimation >= 1, "must be >= 1", source=source, key="control_decimation", found=self.control_decimation)
        require(self.ramp_duration > 0, "must be > 0", source=source, key="ramp_duration", found=self.ramp_duration)
        require(self.hold_duration >= 0, "must be >= 0", source=source, key="hold_duration", found=self.hold_duration)

    @property
    def pd_period(self) -> float:
        return 1.0 / self.pd_rate_hz


def smoothstep(x: float) -> float:
    """Quintic 0->1 blend with zero velocity and acceleration at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


class PdLayer:
    """Turns controller targets into the command written to the backend.

    Non-finite targets are rejected as a whole (the previous command is kept and the caller is
    told); position targets are clamped to the limits minus a margin and rate-limited.
    """

    def __init__(self, desc: RobotDescription, cfg: RunnerConfig) -> None:
        self.lower = desc.q_lower + cfg.limit_margin
        self.upper = desc.q_upper - cfg.limit_margin
        self.effort = desc.effort_limit
        self.max_step = cfg.max_target_step
        self.damping_kd = cfg.damping_kd
        self._last_q: FloatArray | None = None
        self._last: tuple[JointTargets, JointCommand] | None = None

    def reset(self) -> None:
        self._last_q = None
        self._last = None

    def command(self, targets: JointTargets) -> JointCommand | None:
        """The command for `targets`, or None if they are not finite."""
        if self._last is not None and self._last[0] is targets:
            # Same targets as last tick and already reached (not rate-limited): reuse.
            return self._last[1]
        if not targets.is_finite():
            return None
        q_goal = np.clip(targets.q, self.lower, self.upper)
        q = q_goal
        if self._last_q is not None:
            q = self._last_q + np.clip(q_goal - self._last_q, -self.max_step, self.max_step)
        self._last_q = q
        cmd = JointCommand(
            q=q,
            dq=targets.dq,
            kp=np.maximum(targets.kp, 0.0),
            kd=np.maximum(targets.kd, 0.0),
            tau_ff=np.clip(targets.tau_ff, -self.effort, self.effort),
        )
        self._last = (targets, cmd) if np.array_equal(q, q_goal) else None
        return cmd

    def damping(self, state: RobotState) -> JointCommand:
        self._last_q = None
        self._last = None
        return JointCommand.damping(state.q, self.damping_kd)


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
    faults: list[dict[str, Any]]
    safety: dict[str, Any]
    sinks: dict[str, Any]
    truth: dict[str, Any] = field(default_factory=dict)
    """Sim ground truth (sim backend only), for evaluation."""
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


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
    ) -> None:
        self.backend = backend
        self.config = config or RunnerConfig()
        self.desc = desc or default_description()
        self.hold = HoldController(self.desc)
        self.controller: Controller = controller or self.hold
        if clock is None:
            if isinstance(backend, LockstepBackend) and backend.capabilities.supports_lockstep:
                clock = SimClock(backend, self.config.pd_period)
            else:
                clock = WallClock(self.config.pd_period)
        self.clock = clock
        self.supervisor = supervisor or Supervisor(default_watchdogs(self.config.safety))
        self.task = task
        self._sinks = [AsyncSink(s) for s in sinks]
        self._inline = list(inline_sinks)
        self.pd = PdLayer(self.desc, self.config)
        self.kin = RobotKinematics.build(self.desc)
        self.working_side = working_side
        self.mode = Mode.PASSIVE
        self._stop = threading.Event()
        self._activate_requested = False
        self._reset_requested = False
        self.tick = 0
        self._mode_since = 0
        self._ramp_start_q: FloatArray | None = None
        self._targets: JointTargets | None = None
        self._last_cmd: JointCommand | None = None
        self.tick_stats = TimingStats()
        self.control_stats = TimingStats()
        self._mode_ticks = {m.value: 0 for m in Mode}
        self._pelvis_h: list[float] = []
        self._truth_h: list[float] = []
        self._truth_slip = 0.0
        self._foot0: FloatArray | None = None

    # -- operator requests (thread-safe flags read by the loop) ----------------------------
    def request_stop(self) -> None:
        self._stop.set()

    def request_activate(self) -> None:
        self._activate_requested = True

    def request_reset(self) -> None:
        """Operator reset: clears a latched fault; the robot re-engages through RAMP."""
        self._reset_requested = True

    def emergency_stop(self, source: str = "operator") -> None:
        """E-stop: damping from any state at the next tick."""
        self.supervisor.trip(self.tick, f"estop:{source}", Level.DAMP, "emergency stop")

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
            if self.backend.lifecycle is Lifecycle.UNCONFIGURED:
                self.backend.open()
            state = self.backend.read()
            self._check_engage(state)
            self.backend.activate()
            self._enter(Mode.RAMP, state)
            self.clock.start()
            compute_prev = 0.0
            while self.tick < n_ticks and not self._stop.is_set():
                t_start = time.perf_counter_ns()
                state = self.backend.read()
                cmd, control_tick = self._tick(state)
                if cmd is not None:
                    self.backend.write(cmd)
                    self._last_cmd = cmd
                record = TickRecord(
                    tick=self.tick,
                    t=self.tick * cfg.pd_period,
                    mode=self.mode.value,
                    state=state,
                    command=cmd,
                    control_tick=control_tick,
                    compute_s=compute_prev,
                    safety_level=self.supervisor.latched.name.lower(),
                )
                for sink in self._sinks:
                    sink.publish(record)
                compute_prev = (time.perf_counter_ns() - t_start) * 1e-9
                self.tick_stats.add(compute_prev)
                for inline in self._inline:
                    inline.publish(record)
                self._monitor(state)
                self._mode_ticks[self.mode.value] += 1
                self.tick += 1
                self.clock.wait_next()
        except EngageRefused as exc:
            error = f"engage refused: {exc}"
        except KeyboardInterrupt:
            error = "interrupted"
        except Exception as exc:  # any exception cancels motion; reported, then re-raised below
            error = f"{type(exc).__name__}: {exc}"
            self.supervisor.trip(self.tick, "runner", Level.DAMP, f"exception: {error}")
            self._finish()
            raise
        finally:
            for signum, handler in prev_handlers.items():
                signal.signal(signum, handler)
        self._finish()
        return self._summary(time.perf_counter() - wall0, error)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        del frame
        self.supervisor.trip(self.tick, "signal", Level.DAMP, f"signal {signal.Signals(signum).name}")
        self._stop.set()

    def _finish(self) -> None:
        """Send damping for a while, then release the backend; never raises."""
        if getattr(self, "_finished", False):
            return
        self._finished = True
        try:
            if self.backend.lifecycle is Lifecycle.ACTIVE:
                n = max(1, round(self.config.finally_damping_s / self.config.pd_period))
                for _ in range(n):
                    state = self.backend.read()
                    self.backend.write(self.pd.damping(state))
                    self.clock.wait_next()
                self.backend.deactivate()
        except Exception as exc:
            self.supervisor.trip(self.tick, "runner", Level.DAMP, f"while damping at exit: {exc}")
        finally:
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
        self.mode = mode
        self._mode_since = self.tick
        if mode is Mode.RAMP:
            self._ramp_start_q = np.array(state.q)
            self.pd.reset()
        elif mode is Mode.ACTIVE:
            ctx = ControllerContext(
                working_side=self.working_side,  # type: ignore[arg-type]
                control_dt=self.config.pd_period * self.config.control_decimation,
                q_default=self.hold.pose,
            )
            self.controller.reset(state, ctx)

    def _tick(self, state: RobotState) -> tuple[JointCommand | None, bool]:
        cfg = self.config
        level = self.supervisor.check(state, self._last_cmd, self.tick)
        if self._reset_requested:
            self._reset_requested = False
            if self.mode is Mode.DAMPING and state.is_finite():
                self.supervisor.reset()
                level = self.supervisor.check(state, self._last_cmd, self.tick)
                if level < Level.DAMP:
                    self._enter(Mode.RAMP, state)
        if level >= Level.DAMP and self.mode is not Mode.DAMPING:
            self._enter(Mode.DAMPING, state)
        elif level == Level.SOFT_STOP and self.mode is Mode.ACTIVE:
            self._enter(Mode.HOLD, state)
        if self.mode is Mode.DAMPING:
            return self.pd.damping(state), False

        elapsed = (self.tick - self._mode_since) * cfg.pd_period
        if self.mode is Mode.RAMP and elapsed >= cfg.ramp_duration:
            self._enter(Mode.HOLD, state)
        elif (
            self.mode is Mode.HOLD
            and level < Level.SOFT_STOP
            and self.controller is not self.hold
            and (self._activate_requested or (cfg.auto_activate and elapsed >= cfg.hold_duration))
        ):
            self._activate_requested = False
            self._enter(Mode.ACTIVE, state)

        # The 50 Hz phase is aligned to the mode change, so a controller runs on its first tick.
        control_tick = ((self.tick - self._mode_since) % cfg.control_decimation) == 0
        if self.mode is Mode.RAMP:
            alpha = smoothstep((self.tick - self._mode_since) * cfg.pd_period / cfg.ramp_duration)
            assert self._ramp_start_q is not None
            q_d = self._ramp_start_q + alpha * (self.hold.pose - self._ramp_start_q)
            if control_tick or self._targets is None:
                self._targets = self.hold.targets(q_d, state, ff_weight=alpha)
            else:
                self._targets = JointTargets(q=q_d, kp=self._targets.kp, kd=self._targets.kd, tau_ff=self._targets.tau_ff)
        elif control_tick or self._targets is None:
            t0 = time.perf_counter_ns()
            if self.mode is Mode.ACTIVE:
                command = self.task(self.tick * cfg.pd_period) if self.task else None
                try:
                    self._targets = self.controller.step(state, command)
                except Exception as exc:  # a failing controller is a fault, not a crash
                    self.supervisor.trip(self.tick, "controller", Level.DAMP, f"{type(exc).__name__}: {exc}")
                    self._enter(Mode.DAMPING, state)
                    return self.pd.damping(state), True
            else:
                self._targets = self.hold.step(state, None)
            self.control_stats.add((time.perf_counter_ns() - t0) * 1e-9)
        cmd = self.pd.command(self._targets)
        if cmd is None:
            self.supervisor.trip(self.tick, "command", Level.DAMP, "non-finite targets rejected")
            self._enter(Mode.DAMPING, state)
            return self.pd.damping(state), control_tick
        return cmd, control_tick

    def _monitor(self, state: RobotState) -> None:
        """Cheap run statistics: pelvis height from kinematics at 10 Hz, sim truth if any."""
        if self.tick % 20:
            return
        if state.is_finite():
            self._pelvis_h.append(self.kin.pelvis_height_from_feet(state.q, state.imu_quat))
        truth = getattr(self.backend, "truth", None)
        if truth is not None and self.backend.lifecycle is not Lifecycle.CLOSED:
            self._truth_h.append(float(truth.base_pos[2]))
            feet = np.concatenate([truth.foot_pos["left"][:2], truth.foot_pos["right"][:2]])
            if self._foot0 is None:
                self._foot0 = feet
            self._truth_slip = max(self._truth_slip, float(np.abs(feet - self._foot0).max()))

    def _summary(self, wall: float, error: str | None) -> RunSummary:
        h = np.array(self._pelvis_h) if self._pelvis_h else np.zeros(1)
        truth: dict[str, Any] = {}
        fell = False
        if self._truth_h:
            th = np.array(self._truth_h)
            truth = {
                "pelvis_height_min_m": float(th.min()),
                "pelvis_height_max_m": float(th.max()),
                "max_foot_slip_m": self._truth_slip,
            }
            fell = bool(th.min() < 0.5)
        faults = [e.as_dict() for e in self.supervisor.events if e.level >= Level.SOFT_STOP]
        return RunSummary(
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
            fell=fell or self.mode is Mode.DAMPING and any("tilt" in f["reason"] for f in faults),
            faults=faults,
            safety=self.supervisor.summary(),
            sinks={s.name: s.stats() for s in self._sinks},
            truth=truth,
            error=error,
        )
