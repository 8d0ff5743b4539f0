"""The runner against the sim backend in lockstep: state machine, PD layer, faults, timing."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.mathutil import smoothstep
from hal.robot.description import NUM_JOINTS
from hal.sim.backend import SimBackend, SimConfig
from hal.types import JointTargets, RobotState
from policies.controller import ControllerContext, TaskCommand
from policies.hold import HoldController
from shs_runtime.clock import WallClock
from shs_runtime.runner import Mode, PdLayer, Runner, RunnerConfig
from shs_runtime.sinks import AsyncSink, ListSink, TickRecord

FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25)


class ScriptedController:
    """Holds the default pose; can be told to fail at a given call."""

    name = "scripted"

    def __init__(self, fail_at: int | None = None, nan_at: int | None = None) -> None:
        self.hold = HoldController()
        self.calls = 0
        self.resets = 0
        self.fail_at = fail_at
        self.nan_at = nan_at
        self.commands: list[TaskCommand | None] = []

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self.resets += 1
        self.context = context

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        self.calls += 1
        self.commands.append(command)
        if self.fail_at is not None and self.calls >= self.fail_at:
            raise RuntimeError("controller blew up")
        t = self.hold.step(state, None)
        if self.nan_at is not None and self.calls >= self.nan_at:
            q = np.array(t.q)
            q[3] = np.nan
            return JointTargets(q=q, kp=t.kp, kd=t.kd)
        return t


def _run(controller=None, config=FAST, duration=1.5, sim_cfg=None, task=None):
    backend = SimBackend(sim_cfg or SimConfig())
    sink = ListSink()
    runner = Runner(backend, controller=controller, config=config, inline_sinks=[sink], task=task)
    summary = runner.run(duration, handle_signals=False)
    return runner, summary, sink.records


def _modes(records: list[TickRecord]) -> list[str]:
    out: list[str] = []
    for r in records:
        if not out or out[-1] != r.mode:
            out.append(r.mode)
    return out


def test_state_machine_ramp_hold_active():
    ctrl = ScriptedController()
    _runner, summary, records = _run(ctrl, task=lambda t: TaskCommand(t=t, force=5.0))
    assert _modes(records) == ["ramp", "hold", "active"]
    assert summary.modes["ramp"] == 100 and summary.modes["hold"] == 50
    assert ctrl.resets == 1 and ctrl.context.control_dt == pytest.approx(0.02)
    # The controller runs at 50 Hz: every 4th PD tick of ACTIVE.
    active = [r for r in records if r.mode == "active"]
    assert ctrl.calls == sum(r.control_tick for r in active) == len(active) // 4 + (len(active) % 4 > 0)
    assert ctrl.commands[0] is not None and ctrl.commands[0].force == 5.0
    assert summary.faults == [] and not summary.fell and summary.error is None


def test_hold_controller_alone_stays_in_hold():
    _, summary, records = _run(None, duration=1.0)
    assert _modes(records) == ["ramp", "hold"]
    assert summary.controller == "hold"


def test_ramp_starts_without_a_torque_step():
    """First command reproduces the measured pose with zero feedforward: ~zero torque."""
    _, _, records = _run(None, duration=0.6)
    first = records[0]
    s, c = first.state, first.command
    assert c is not None
    tau0 = c.kp * (c.q - s.q) + c.tau_ff
    assert np.abs(tau0).max() < 1e-9
    taus = np.array([r.command.kp * (r.command.q - r.state.q) + r.command.tau_ff for r in records if r.mode == "ramp"])
    # Commanded torque changes smoothly: no tick-to-tick jump bigger than a few Nm.
    assert np.abs(np.diff(taus, axis=0)).max() < 5.0


def test_controller_exception_is_an_orderly_latched_fault():
    ctrl = ScriptedController(fail_at=3)
    _runner, summary, records = _run(ctrl, duration=2.0)
    assert summary.final_mode == "damping"
    assert any(f["watchdog"] == "controller" and "blew up" in f["reason"] for f in summary.faults)
    damped = [r for r in records if r.mode == "damping"]
    assert damped and all(np.all(r.command.kp == 0) and np.all(r.command.kd > 0) for r in damped)
    assert all(np.all(r.command.tau_ff == 0) for r in damped)
    # Latched: stays damping to the end although the next call would not fail.
    assert records[-1].mode == "damping"


def test_non_finite_targets_are_rejected_as_a_whole():
    ctrl = ScriptedController(nan_at=2)
    _, summary, records = _run(ctrl, duration=2.0)
    assert summary.final_mode == "damping"
    assert any("non-finite" in f["reason"] for f in summary.faults)
    assert all(r.command.is_finite() for r in records if r.command is not None)


def test_operator_reset_re_engages_through_ramp():
    ctrl = ScriptedController(fail_at=1)
    backend = SimBackend(SimConfig())
    sink = ListSink()
    runner = Runner(backend, controller=ctrl, config=FAST, inline_sinks=[sink])

    class ResetOnce:
        def publish(self, r: TickRecord) -> None:
            if r.mode == "damping" and not getattr(self, "done", False):
                self.done = True
                ctrl.fail_at = None
                runner.request_reset()

        def close(self) -> None:
            pass

    runner._inline.append(ResetOnce())
    runner.run(2.5, handle_signals=False)
    modes = _modes(sink.records)
    # The controller fails on its first call, so the first ACTIVE tick already damps.
    assert modes[:3] == ["ramp", "hold", "damping"]
    assert modes[3:] == ["ramp", "hold", "active"]


def test_engage_refuses_a_far_start_pose():
    offset = np.zeros(NUM_JOINTS)
    offset[15] = -2.0  # left shoulder pitch far from the default pose
    backend = SimBackend(SimConfig(initial_joint_offset=tuple(offset)))
    runner = Runner(backend, config=FAST)
    summary = runner.run(1.0, handle_signals=False)
    assert summary.error is not None and "left_shoulder_pitch_joint" in summary.error
    assert summary.ticks == 0 and backend.lifecycle.value == "closed"


def test_engage_refuses_a_tilted_robot():
    backend = SimBackend(SimConfig())
    backend.open()
    backend.data.qpos[3:7] = [np.cos(0.3), np.sin(0.3), 0.0, 0.0]  # 0.6 rad roll
    backend.reset = lambda: None  # keep the tilt
    import mujoco

    mujoco.mj_forward(backend.model, backend.data)
    backend._history.clear()
    backend._history.append(backend._measure())
    summary = Runner(backend, config=FAST).run(1.0, handle_signals=False)
    assert summary.error is not None and "tilted" in summary.error


def test_fall_is_detected_and_damped():
    """Pushing hard on the pelvis topples the robot; the tilt watchdog damps and latches."""
    backend = SimBackend(SimConfig())
    sink = ListSink()

    class Push:
        def publish(self, r: TickRecord) -> None:
            if r.tick == 150:
                backend.apply_external_force("pelvis", np.array([0.0, 400.0, 0.0]))
            if r.tick == 200:
                backend.apply_external_force("pelvis", np.zeros(3))

        def close(self) -> None:
            pass

    runner = Runner(backend, config=FAST, inline_sinks=[sink, Push()])
    summary = runner.run(3.0, handle_signals=False)
    assert summary.final_mode == "damping"
    assert any(f["watchdog"] == "motion" for f in summary.faults)


def test_lockstep_runs_are_identical():
    runs = [_run(ScriptedController(), duration=1.2)[2] for _ in range(2)]
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a.state.q, b.state.q)
        np.testing.assert_array_equal(a.command.q, b.command.q)


def test_finally_sends_damping_for_half_a_second():
    backend = SimBackend(SimConfig())
    runner = Runner(backend, config=FAST)
    written = []
    original = backend.write
    backend.write = lambda cmd: (written.append(cmd), original(cmd))[1]  # type: ignore[method-assign]
    runner.run(0.2, handle_signals=False)
    tail = written[-100:]
    assert len(written) == 40 + 100
    assert all(np.all(c.kp == 0) and np.all(c.kd > 0) for c in tail)
    assert backend.lifecycle.value == "closed"


# -- PD layer ----------------------------------------------------------------------------
def test_pd_layer_clamps_to_limits_and_caps_rate(desc):
    cfg = RunnerConfig(max_target_step=0.1, limit_margin=0.02)
    pd = PdLayer(desc, cfg)
    z = np.zeros(NUM_JOINTS)
    first = pd.command(JointTargets(q=z, kp=z + 10, kd=z + 1))
    assert first is not None
    far = desc.q_upper + 1.0
    c = pd.command(JointTargets(q=far, kp=z + 10, kd=z + 1, tau_ff=z + 1e3))
    assert c is not None
    assert np.all(np.abs(c.q - first.q) <= 0.1 + 1e-12)
    for _ in range(200):
        c = pd.command(JointTargets(q=far, kp=z + 10, kd=z + 1, tau_ff=z + 1e3))
    assert np.all(c.q <= desc.q_upper - 0.02 + 1e-12)
    np.testing.assert_allclose(c.tau_ff, desc.effort_limit)
    bad = z.copy()
    bad[0] = np.inf
    assert pd.command(JointTargets(q=bad, kp=z, kd=z)) is None


def test_smoothstep_endpoints():
    assert smoothstep(0.0) == 0.0 and smoothstep(1.0) == 1.0 and smoothstep(2.0) == 1.0
    assert smoothstep(0.5) == pytest.approx(0.5)


# -- clocks and sinks ---------------------------------------------------------------------
def test_wall_clock_keeps_absolute_deadlines(monkeypatch):
    """Deadlines are start + k * period: a late tick is counted and skipped, no drift."""
    now = [0]
    monkeypatch.setattr("time.perf_counter_ns", lambda: now[0])
    monkeypatch.setattr("time.sleep", lambda s: now.__setitem__(0, now[0] + int(s * 1e9)))
    clock = WallClock(period=0.005, spin_s=0.0)
    clock.start()
    for _ in range(10):
        now[0] += 1_000_000  # 1 ms of work
        clock.wait_next()
    assert now[0] == 10 * 5_000_000 and clock.overruns == 0
    now[0] += 12_000_000  # a 12 ms stall: misses the next deadlines
    clock.wait_next()
    assert clock.overruns == 1
    clock.wait_next()
    assert now[0] % 5_000_000 == 0  # back on the original grid


def test_blocking_sink_never_blocks_the_loop():
    import threading

    gate = threading.Event()

    class Stuck:
        def publish(self, r: TickRecord) -> None:
            gate.wait()

        def close(self) -> None:
            pass

    backend = SimBackend(SimConfig())
    runner = Runner(backend, config=FAST, sinks=[Stuck()])
    runner._sinks[0]._maxlen = 50
    summary = runner.run(1.0, handle_signals=False)
    gate.set()
    assert summary.ticks == 200
    stats = next(iter(summary.sinks.values()))
    assert stats["dropped"] > 100


def test_failing_sink_is_reported_not_fatal():
    class Broken:
        def publish(self, r: TickRecord) -> None:
            raise OSError("disk full")

        def close(self) -> None:
            pass

    sink = AsyncSink(Broken())
    backend = SimBackend(SimConfig())
    runner = Runner(backend, config=FAST)
    runner._sinks.append(sink)
    summary = runner.run(0.5, handle_signals=False)
    assert summary.ticks == 100 and "disk full" in summary.sinks["Broken"]["error"]


def test_runner_in_real_time_with_wall_clock():
    backend = SimBackend(SimConfig(realtime=True))
    runner = Runner(backend, config=FAST)
    assert isinstance(runner.clock, WallClock)
    summary = runner.run(0.5, handle_signals=False)
    assert summary.ticks == 100 and summary.error is None
    assert summary.modes["ramp"] == 100


def test_mode_enum_values_are_the_summary_keys():
    assert {m.value for m in Mode} == {"passive", "ramp", "hold", "handover", "active", "soft_stop", "damping"}


def test_inline_evaluators_contribute_to_the_summary_in_order():
    calls: list[tuple[str, int, object]] = []

    class Evaluation:
        def __init__(self, name: str) -> None:
            self.name, self.records = name, 0

        def publish(self, record: TickRecord) -> None:
            self.records += 1

        def close(self) -> None:
            pass

        def contribute(self, summary) -> None:  # type: ignore[no-untyped-def]
            calls.append((self.name, self.records, summary.task.get("by")))
            summary.task = {"by": self.name}

    summary = Runner(SimBackend(SimConfig()), config=FAST, inline_sinks=[Evaluation("a"), Evaluation("b")]).run(
        0.5, handle_signals=False
    )
    assert calls == [("a", 100, None), ("b", 100, "a")] and summary.task == {"by": "b"}
    assert summary.truth == {} and not summary.fell  # the loop itself never reads sim truth


# -- real-time scheduling of the loop ------------------------------------------------------------
class SchedulerSeen:
    """Inline sink: the scheduling policy of the thread that runs the loop."""

    def __init__(self) -> None:
        self.policies: set[int] = set()

    def publish(self, record: TickRecord) -> None:
        del record
        self.policies.add(os.sched_getscheduler(0))

    def close(self) -> None:
        pass


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler") or os.geteuid() != 0, reason="SCHED_FIFO needs root")
def test_realtime_priority_runs_the_wall_clock_loop_under_sched_fifo():
    seen = SchedulerSeen()
    runner = Runner(SimBackend(SimConfig(realtime=True)), config=RunnerConfig(realtime_priority=10),
                    inline_sinks=[seen])
    t = threading.Thread(target=runner.run, args=(0.1,), kwargs={"handle_signals": False})  # not pytest's thread
    t.start()
    t.join(30.0)
    assert seen.policies == {os.SCHED_FIFO}
    assert os.sched_getscheduler(0) != os.SCHED_FIFO  # this thread untouched


def test_a_refused_realtime_priority_ends_the_run_before_anything_opens(monkeypatch):
    def refuse(pid: int, policy: int, param: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    backend = SimBackend(SimConfig(realtime=True))
    runner = Runner(backend, config=RunnerConfig(realtime_priority=50))
    with pytest.raises(ConfigError, match="realtime_priority") as err:
        runner.run(0.1, handle_signals=False)
    assert "Operation not permitted" in str(err.value) and not runner.started


def test_lockstep_runs_ignore_the_realtime_priority(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: pytest.fail("lockstep must not change the scheduler"))
    summary = Runner(SimBackend(SimConfig()), config=RunnerConfig(realtime_priority=50)).run(0.05)
    assert summary.error is None
