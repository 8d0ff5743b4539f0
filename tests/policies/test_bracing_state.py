"""The bracing controller's state schedule: no clock of its own, and it braces and tracks in the sim.

The state schedule is the teacher `shs-train` imitates. Its labels are only consistent if its
output is a function of what the student observes: the state, the command and the previous
executed targets (a_{t-1}). The first test checks that: a controller stepped through a run,
and a fresh one told only that tick's inputs, give the same targets.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterator

import numpy as np
import pytest

from hal.robot.description import NUM_JOINTS, default_description
from hal.types import RobotState
from policies.bracing import BracingConfig, BracingController, Phase
from policies.controller import ControllerContext, TaskCommand
from shs_runtime.eval import experiments
from shs_runtime.eval.experiments import TrialSpec, bundled_region, run_trial, support_reference, surface_calibration

STATE = BracingConfig(schedule="state")


def _controller() -> BracingController:
    reg = bundled_region("T1")
    ref = support_reference(reg, "shs")
    return BracingController(ref, surface_calibration(reg, ref.foot_midpoint_world), STATE)


def _states(c: BracingController, n: int) -> Iterator[RobotState]:
    """Measured states along stand -> bow -> support configuration, then held there, with noise."""
    rng = np.random.default_rng(3)
    stand = np.asarray(default_description().keyframe_q("knees_bent_stand"))
    for i in range(n):
        u = min(2.0, 2.5 * i / 170)
        q = stand + u * (c.q_bow - stand) if u < 1.0 else c.q_bow + (u - 1.0) * (c.q_ready - c.q_bow)
        yield RobotState(
            stamp=0.02 * i,
            tick=4 * i,
            q=q + rng.normal(0.0, 0.003, NUM_JOINTS),
            dq=rng.normal(0.0, 0.02, NUM_JOINTS),
            tau_est=np.zeros(NUM_JOINTS),
            temperature=np.full((NUM_JOINTS, 2), 40.0),
            imu_quat=np.array([1.0, 0.0, 0.0, 0.0]),
            imu_gyro=np.zeros(3),
            imu_acc=np.array([0.0, 0.0, 9.81]),
        )


def test_the_state_schedule_has_no_clock() -> None:
    run, fresh = _controller(), _controller()
    context = ControllerContext(control_dt=0.02, working_side="right")
    n = 170  # braced from tick 136 (u = 2); commands from tick 150
    states = list(_states(run, n))
    run.reset(states[0], context)
    p = np.asarray(run.work_centre_H)
    command = TaskCommand(t=0.0, p_hand_H=p, force=20.0, normal_H=np.asarray(run.cal_task.n))
    phases = set()
    last: np.ndarray | None = None
    for i, state in enumerate(states):
        cmd = command if i >= 150 else None
        q_run = np.asarray(run.step(state, cmd).q)
        # a controller that never saw this run: reset at the same activation, told a_{t-1} only
        fresh.reset(states[0], context)
        fresh.t = 0.02 * i  # the diagnostics' clock; nothing the schedule reads
        if last is not None:
            fresh.executed(last)
        q_fresh = np.asarray(fresh.step(state, cmd).q)
        np.testing.assert_array_equal(q_fresh, q_run, err_msg=f"tick {i} ({run.phase.value})")
        assert fresh.phase is run.phase
        phases.add(run.phase)
        last = q_run
    assert {Phase.APPROACH, Phase.BRACE, Phase.READY, Phase.REACH} <= phases


def test_the_clock_schedule_does_have_one() -> None:
    """The contrast (and that the test above can fail): on the clock a fresh controller differs."""
    clock = dataclasses.replace(STATE, schedule="clock")
    reg = bundled_region("T1")
    ref = support_reference(reg, "shs")
    cal = surface_calibration(reg, ref.foot_midpoint_world)
    run, fresh = BracingController(ref, cal, clock), BracingController(ref, cal, clock)
    context = ControllerContext(control_dt=0.02, working_side="right")
    states = list(_states(run, 40))
    run.reset(states[0], context)
    for state in states[:-1]:
        run.step(state, None)
    fresh.reset(states[0], context)
    assert not np.array_equal(np.asarray(fresh.step(states[-1], None).q), np.asarray(run.step(states[-1], None).q))


@pytest.fixture
def state_teacher(monkeypatch: pytest.MonkeyPatch) -> None:
    """The experiments' bracing controller on the state schedule."""
    monkeypatch.setattr(experiments, "BracingConfig", functools.partial(BracingConfig, schedule="state"))


@pytest.mark.slow
@pytest.mark.usefixtures("state_teacher")
def test_the_state_teacher_braces_and_tracks_a_figure_eight_at_25n() -> None:
    d = run_trial(TrialSpec(experiment="exp2", controller="bracing", force=25.0, seed=1, cycles=2))
    assert not d.fell
    assert d.metrics["has_window"]
    assert d.metrics["e_f"] < 6.0  # the clock teacher: 3.7 N over three trials
    assert d.metrics["e_tan"] < 0.02
    assert d.metrics["contact_fraction"] > 0.9
