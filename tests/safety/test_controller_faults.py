"""SAFETY.md rows: NaN/Inf in policy output; extreme or jumping actions; controller overrun;
targets expire (stalled controller); a controller that raises. Real runner + sim, lockstep."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import shs_runtime.executor as executor_mod
from hal.sim.backend import SimConfig
from hal.types import JointTargets
from policies.export import make_nan_on_upright_bundle
from shs_runtime.runner import RunnerConfig

from ._harness import ACTIVE_FROM, FAST, StubController, is_damping, run

CONTROL = [ACTIVE_FROM + 4 * i for i in range(100)]  # control ticks in ACTIVE (50 Hz)
EXPIRY = 10  # 2.5 control periods of 4 PD ticks
K = 3  # overruns in a row -> soft stop


# -- row: NaN/Inf in policy output -> reject the whole action; damping ---------------------
def test_nan_targets_are_rejected_as_a_whole_and_damp_in_the_same_tick():
    ctrl = StubController("nan", at=3)
    r = run(1.2, controller=ctrl)
    bad_tick = CONTROL[2]
    assert r.first_mode("damping") == bad_tick
    e = r.first_event("command", "damp")
    assert e.tick == bad_tick and "rejected" in e.reason
    # Nothing of the NaN action was written: the tick's command is the damping command.
    rec = next(x for x in r.records if x.tick == bad_tick)
    assert is_damping(rec.command)
    assert all(c.is_finite() for c in r.written)


def test_an_onnx_policy_returning_nan_damps_at_its_first_step(tmp_path):
    from policies.task import SceneSurfaces, policy_for_scene

    sc = SimConfig().scene
    surfaces = SceneSurfaces(
        task_center=sc.task_surface.center,
        task_normal=sc.task_surface.normal,
        support_center=sc.support_surface.center,
        support_normal=sc.support_surface.normal,
    )
    controller, task = policy_for_scene(
        make_nan_on_upright_bundle(tmp_path / "nan"), surfaces, working_side="right", control_dt=0.02, pd_period=0.005
    )
    r = run(1.2, controller=controller, task=task)
    damp = r.first_mode("damping")
    assert damp == ACTIVE_FROM  # the first ACTIVE tick runs the policy, which returns NaN
    assert r.summary.final_mode == "damping"
    assert all(c.is_finite() for c in r.written)


# -- row: extreme or jumping actions -> clip to joint limits; cap the target change per tick
def _written_in(r, mode):
    return [(rec.command, rec.state) for rec in r.records if rec.mode == mode]


def test_extreme_alternating_actions_are_clipped_and_rate_limited():
    ctrl = StubController("huge", at=1)
    r = run(3.0, controller=ctrl)
    desc, cfg = r.runner.desc, FAST
    lo, hi = desc.q_lower + cfg.limit_margin, desc.q_upper - cfg.limit_margin
    cmds = [c for c, _ in _written_in(r, "active")]
    assert len(cmds) > 300
    q = np.array([c.q for c in cmds])
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    assert np.abs(np.diff(q, axis=0)).max() <= cfg.max_target_step + 1e-12
    # A +-100 rad square wave becomes a +-0.1 rad triangle (0.05 rad per tick, 4 ticks per
    # action); the robot stays up and nothing trips.
    assert np.ptp(q[:, 22]) == pytest.approx(4 * cfg.max_target_step)
    assert not r.summary.fell and r.summary.final_mode == "active" and not r.summary.faults


def test_a_one_step_jump_of_every_target_is_absorbed_by_the_rate_limit():
    ctrl = StubController("glitch", at=5)  # +100 rad on all 29 joints for one control period
    r = run(2.0, controller=ctrl)
    glitch = CONTROL[4]
    before = next(rec.command for rec in r.records if rec.tick == glitch - 1)
    during = [rec.command for rec in r.records if glitch <= rec.tick < glitch + 4]
    for k, c in enumerate(during, start=1):
        assert np.abs(c.q - before.q).max() <= k * FAST.max_target_step + 1e-12
    assert not r.summary.fell and not r.summary.faults


def test_targets_beyond_the_joint_limit_are_clamped_to_the_limit_minus_the_margin():
    ctrl = StubController("beyond", at=1)  # right elbow target 10 rad
    r = run(2.5, controller=ctrl)
    hi = r.runner.desc.q_upper[25] - FAST.limit_margin
    q_cmd = np.array([c.q[25] for c, _ in _written_in(r, "active")])
    assert q_cmd.max() == pytest.approx(hi)
    q_meas = np.array([s.q[25] for _, s in _written_in(r, "active")])
    assert q_meas.max() < r.runner.desc.q_upper[25]  # reached the clamp, never the hard limit
    assert not r.summary.faults  # clamping is the reaction; no soft stop needed
    # The operator is told exactly when a joint comes within the warn margin of its limit.
    near = q_meas.max() > r.runner.desc.q_upper[25] - 0.05
    assert bool(r.events("joint_limits")) == near


# -- row: controller overrun (> 20 ms) -> PD keeps the last target; K in a row -> soft stop
class FakeClock:
    """Deterministic stand-in for the executor's wall clock: the stub 'takes' `cost` seconds."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class SlowController(StubController):
    def __init__(self, clock: FakeClock, cost: float, at: int) -> None:
        super().__init__(None)
        self.clock, self.cost, self.slow_from = clock, cost, at

    def step(self, state, command):  # type: ignore[no-untyped-def]
        out = super().step(state, command)
        if self.calls >= self.slow_from:
            self.clock.t += self.cost
        return out


TIMED = dataclasses.replace(FAST, lockstep_overruns=True)
"""Lockstep with controller time charged in simulated time (the drill; off by default)."""


def test_k_controller_overruns_in_a_row_soft_stop_exactly_on_time(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(executor_mod, "_clock", clock)
    ctrl = SlowController(clock, cost=0.025, at=3)  # 25 ms per step from the 3rd call
    r = run(3.5, controller=ctrl, config=TIMED)
    c3 = CONTROL[2]  # 158: first slow step; ready 5 ticks later (25 ms); overrun seen at +4 (20 ms)
    warn = r.first_event("timing", "warn")
    assert warn.tick == c3 + 4 and warn.values["overruns_in_row"] == 1
    # While it computes, the PD layer keeps writing the last targets.
    held = [rec.command.q for rec in r.records if c3 <= rec.tick < c3 + 5]
    assert all(np.array_equal(held[0], q) for q in held)
    # Slow steps start at 158, 166, 174 (the worker is busy at 162 and 170): the third
    # overrun is seen at 178 = the detection threshold; the soft stop starts in that tick.
    stop = r.first_event("timing", "soft_stop")
    assert stop.tick == c3 + 16 + 4 and stop.values["overruns_in_row"] == K
    assert r.first_mode("soft_stop") == stop.tick
    assert r.first_mode("damping") is None  # the targets never expired: overruns are not a stall
    assert r.modes() == ["ramp", "hold", "active", "soft_stop", "hold"]
    assert r.summary.safety["latched"] == "soft_stop" and not r.summary.fell


def test_a_controller_that_sleeps_past_its_budget_soft_stops():
    """The literal drill: the stub really sleeps 22 ms per step (lockstep charges the time)."""
    ctrl = StubController("sleep", at=1, sleep_s=0.022)
    r = run(3.0, controller=ctrl, config=TIMED)
    stop = r.first_event("timing", "soft_stop")
    assert stop.values["overruns_in_row"] == K
    assert r.first_mode("soft_stop") == stop.tick
    assert stop.tick <= ACTIVE_FROM + 3 * 8 + 4 + 1  # three 8-tick cycles, threshold + 1 tick
    assert r.first_mode("damping") is None and not r.summary.fell


def test_by_default_lockstep_ignores_controller_wall_time_for_reproducible_runs():
    ctrl = StubController("sleep", at=1, sleep_s=0.022)
    r = run(1.5, controller=ctrl)
    assert r.summary.final_mode == "active" and not r.events("timing")


# -- row: targets expire (no new target for ~2 policy periods) -> damping -------------------
def test_a_stalled_controller_is_damped_when_its_targets_expire():
    ctrl = StubController("stall", at=3)
    try:
        r = run(1.5, controller=ctrl, config=dataclasses.replace(FAST, lockstep_stall_s=0.2))
    finally:
        ctrl.release.set()
    last_new = CONTROL[1]  # the 2nd step was the last to return
    damp = r.first_mode("damping")
    assert damp == last_new + EXPIRY + 1, f"damping at {damp}"
    e = r.first_event("targets", "damp")
    assert e.tick == damp and e.values["target_age_ticks"] == EXPIRY + 1
    # Until then the PD layer kept the last targets (no motion toward anything new).
    held = [rec.command.q for rec in r.records if last_new <= rec.tick < damp]
    assert all(np.array_equal(held[0], q) for q in held)
    assert all(is_damping(rec.command) for rec in r.records if rec.tick >= damp)


# -- a controller that raises: a fault, not a crash -----------------------------------------
def test_a_controller_exception_damps_in_the_same_tick():
    ctrl = StubController("raise", at=2)
    r = run(1.0, controller=ctrl)
    assert r.first_mode("damping") == CONTROL[1]
    e = r.first_event("controller", "damp")
    assert "stub controller failed" in e.reason and e.tick == CONTROL[1]
    assert r.summary.error is None


def test_inline_controller_mode_keeps_the_old_single_thread_path():
    ctrl = StubController("nan", at=2)
    r = run(1.0, controller=ctrl, config=RunnerConfig(ramp_duration=0.5, hold_duration=0.25, controller_thread=False))
    assert r.first_mode("damping") == CONTROL[1]


def test_targets_type_is_the_controller_contract():
    assert {f.name for f in dataclasses.fields(JointTargets)} >= {"q", "kp", "kd", "tau_ff", "dq"}
