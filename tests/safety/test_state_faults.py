"""SAFETY.md rows: no fresh state; tick frozen, repeated or going backwards; NaN/Inf or a
non-unit quaternion in the state. Injected into the real runner + sim in lockstep."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hal.sim import faults as fx

from ._harness import ACTIVE_FROM, StubController, is_damping, run

S = 120  # fault onset: in HOLD (ramp 0..99)
STALE = 4  # SafetyConfig.state.stale_ticks


# -- row: no fresh state for > ~20 ms (4 PD ticks) -> damping, latched --------------------
def test_no_fresh_state_damps_after_4_ticks_and_latches():
    r = run(1.2, faults=[fx.DropFrames(start=S, duration=30)])
    damp = r.first_mode("damping")
    assert damp is not None
    # Ticks S..S+3 are 1..4 ticks without a fresh frame (warn from 2); tick S+4 is the 5th.
    assert damp - S == STALE, f"damping at tick {damp}, frames stopped at {S}"
    assert damp - S <= STALE + 1  # the suite's latency bound: threshold + at most one tick
    e = r.first_event("state_fresh", "damp")
    assert e.tick == damp and e.values["stale_ticks"] == STALE + 1 and e.reaction == "damp"
    assert e.kind.value == "stale_state" and r.summary.faults[0]["kind"] == "stale_state"
    assert r.first_event("state_fresh", "warn").tick == S + 1
    # Damping is kp 0, kd 3..8, tau 0 on every joint, and it latches: frames came back at S+30.
    assert all(is_damping(rec.command) for rec in r.records if rec.tick >= damp)
    assert r.records[-1].mode == "damping" and r.summary.safety["latched"] == "damp"
    assert r.summary.safety["frames"]["no_new_frame"] == 30


def test_a_short_dropout_warns_but_does_not_damp():
    r = run(1.0, faults=[fx.DropFrames(start=S, duration=STALE)])
    assert r.first_mode("damping") is None
    assert r.first_event("state_fresh", "warn").tick == S + 1
    assert r.summary.safety["frames"]["dropped"] == STALE
    assert not r.summary.faults


# -- row: tick frozen, repeated or going backwards -> drop the frame, count it; persistent -> stale
def test_frozen_tick_frames_are_dropped_and_persistent_ones_end_in_damping():
    r = run(1.2, faults=[fx.FreezeTick(start=S, duration=None)])
    st = r.summary.safety["frames"]
    assert st["repeated_tick"] > 0 and st["accepted"] == S
    # The controller and the watchdogs keep the last accepted frame (the data is not used).
    assert all(rec.state.tick == (S - 1) * 5 for rec in r.records if rec.tick >= S)
    assert not any(rec.frame_ok for rec in r.records if rec.tick >= S)
    assert r.first_mode("damping") - S == STALE


def test_backwards_frames_are_dropped_and_counted():
    r = run(1.0, faults=[fx.DelayFrames(start=S, duration=10, lag=3)])
    st = r.summary.safety["frames"]
    # Onset: frames from 3, 2 and 1 ticks ago: two go backwards, one is the last frame again.
    assert st["backwards"] == 2 and st["no_new_frame"] == 1
    assert r.first_mode("damping") is None and not r.summary.faults
    # Ticks never went backwards for the controller.
    ticks = [rec.state.tick for rec in r.records]
    assert all(b >= a for a, b in itertools.pairwise(ticks))


def test_shuffled_frames_are_dropped_one_by_one_without_damping():
    r = run(1.0, faults=[fx.ShuffleFrames(start=S, duration=40)])
    assert r.summary.safety["frames"]["backwards"] == 20
    assert r.first_mode("damping") is None


def test_a_tick_that_went_backwards_for_good_ends_in_stale_damping():
    # The robot's counter restarted (a reboot): every later frame is older than the last one.
    r = run(1.0, faults=[fx.SetField(start=S, duration=None, name="tick", value=0)])
    assert r.summary.safety["frames"]["repeated_tick"] + r.summary.safety["frames"]["backwards"] > 0
    assert r.first_mode("damping") - S == STALE


# -- row: NaN/Inf or a non-unit quaternion in the state -> skip the controller; damping; latch
@pytest.mark.parametrize(
    ("name", "index", "value"),
    [
        ("q", 3, math.nan),
        ("dq", 10, math.inf),
        ("tau_est", 0, -math.inf),
        ("imu_gyro", 1, math.nan),
        ("imu_acc", 2, math.nan),
        ("temperature", (22, 1), math.nan),
        ("imu_quat", None, (0.8, 0.0, 0.0, 0.0)),
        ("imu_quat", None, (1.0, 0.5, 0.0, 0.0)),
    ],
)
def test_broken_state_skips_the_controller_and_damps_in_the_same_tick(name, index, value):
    onset = ACTIVE_FROM + 21  # in ACTIVE, one tick after a control tick
    ctrl = StubController()
    r = run(1.2, controller=ctrl, faults=[fx.SetField(start=onset, duration=1, name=name, index=index, value=value)])
    damp = r.first_mode("damping")
    assert damp == onset, f"{name}: damping at {damp}"
    e = r.first_event("state_finite", "damp")
    assert e.tick == onset
    assert name in e.reason or "quaternion" in e.reason
    assert e.kind.value == ("implausible_reading" if name == "imu_quat" else "non_finite")
    # The controller never saw the broken state (nor anything after it: latched).
    calls_before = sum(1 for rec in r.records if rec.tick < onset and rec.mode == "active" and rec.control_tick)
    assert ctrl.calls == calls_before
    assert all(is_damping(rec.command) for rec in r.records if rec.tick >= onset)
    assert r.records[-1].mode == "damping"
    # No non-finite number ever reached the backend.
    assert all(c.is_finite() for c in r.written)


def test_a_non_finite_state_never_poisons_the_filters():
    """After a NaN frame the torque window and the heat model are still finite."""
    r = run(1.0, faults=[fx.SetField(start=S, duration=1, name="tau_est", value=math.nan)])
    torque = next(w for w in r.runner.supervisor.watchdogs if w.name == "torque")
    temp = next(w for w in r.runner.supervisor.watchdogs if w.name == "temperature")
    assert np.all(np.isfinite(torque.util))  # type: ignore[attr-defined]
    assert np.all(np.isfinite(temp.predictor.estimate))  # type: ignore[attr-defined]
