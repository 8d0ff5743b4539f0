"""SAFETY.md rows: tilt > 1.0 rad, |dq| > 10 rad/s, |gyro| > 6 rad/s, pelvis drop (push with
xfrc_applied, remove the support surface); joint position beyond the limit; start from a far
or tilted pose, and the smooth ramp otherwise. Real runner + sim, lockstep."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.robot.description import NUM_JOINTS
from hal.robot.pinocchio_model import RobotKinematics
from hal.sim import faults as fx
from hal.sim.backend import SimConfig
from safety.config import SafetyConfig
from safety.supervisor import FaultKind
from shs_runtime.runner import RunnerConfig

from ._harness import ACTIVE_FROM, StubController, commanded_torque, is_damping, run, tilt

LIMITS = SafetyConfig().motion


def _oracle(r, kin: RobotKinematics) -> tuple[int | None, str]:
    """First tick at which the recorded state crosses a motion threshold, judged here."""
    for rec in r.records:
        s = rec.state
        if tilt(rec) > LIMITS.max_tilt:
            return rec.tick, "tilt"
        if math.sqrt(float(s.imu_gyro @ s.imu_gyro)) > LIMITS.max_gyro:
            return rec.tick, "gyro"
        if np.abs(s.dq).max() > LIMITS.max_joint_velocity:
            return rec.tick, "dq"
        if kin.pelvis_height_from_feet(s.q, s.imu_quat) < LIMITS.min_pelvis_height:
            return rec.tick, "pelvis"
    return None, ""


@pytest.mark.parametrize(
    ("push", "expect"),
    [
        (fx.Push(start=120, duration=40, force=(0.0, 400.0, 0.0)), ("pelvis_height", "pelvis", "pelvis_drop")),  # shove
        (fx.Push(start=120, duration=30, torque=(0.0, 0.0, 300.0)), ("motion", "gyro", "body_rate")),  # spin
        (
            fx.Push(start=120, duration=3, body="right_hand_link", force=(0.0, -300.0, 300.0)),
            ("motion", "dq", "joint_velocity"),
        ),  # knock
        (fx.Push(start=120, duration=100, force=(0.0, 0.0, -2500.0)), ("motion", "dq", "joint_velocity")),  # crush
    ],
    ids=["shove", "spin", "knock", "crush"],
)
def test_fall_and_runaway_damp_in_the_tick_the_threshold_is_crossed(push, expect, kin):
    r = run(1.5, faults=[push])
    crossed, what = _oracle(r, kin)
    assert crossed is not None and what == expect[1]
    damp = r.first_mode("damping")
    assert damp == crossed, f"crossed at {crossed}, damping at {damp}"  # latency 0 (bound: +1)
    assert r.first_event(expect[0], "damp").tick == damp
    assert r.first_event(expect[0], "damp").kind.value == expect[2] in r.summary.safety["fault_kinds"]
    assert all(is_damping(rec.command) for rec in r.records if rec.tick >= damp)


def test_tilt_alone_damps_in_the_tick_it_passes_1_rad(kin):
    cfg = RunnerConfig(
        ramp_duration=0.5, hold_duration=0.25, safety=SafetyConfig(motion=LIMITS.__class__(min_pelvis_height=0.0))
    )
    r = run(2.0, config=cfg, faults=[fx.Push(start=120, duration=40, force=(0.0, 400.0, 0.0))])
    crossed = next(rec.tick for rec in r.records if tilt(rec) > 1.0)
    assert r.first_event("motion", "damp").tick == crossed == r.first_mode("damping")
    assert r.first_event("motion", "damp").kind is FaultKind.TILT and "tilt" in r.first_event("motion", "damp").reason
    assert r.summary.fell and r.summary.safety["kind"] == "tilt"


@pytest.mark.slow
def test_removing_the_support_surface_under_a_braced_robot(kin):
    """The model-based SHS controller leans on the support panel, which then disappears while
    the body is shoved towards it (with TRSO's T1 stance, 0.65 m from the panels, losing the
    panel alone is caught by the stance). Each reaction comes in the tick its threshold is
    crossed (judged here from the recorded states): a joint driven past its limit in the stumble
    -> soft stop; a fall -> damping."""
    from shs_runtime.eval.experiments import make_controller

    ctrl, foot, ready = make_controller("bracing", "T1")
    t_braced = RunnerConfig().ramp_duration + RunnerConfig().hold_duration + ready  # ~9.4 s
    removed = round((t_braced + 0.6) * 200)
    r = run(
        12.0,
        controller=ctrl,
        sim=SimConfig(initial_base_xy=foot),
        config=RunnerConfig(),
        faults=[
            fx.RemoveSurface(start=removed, which="support_surface"),
            fx.Push(start=removed, duration=None, body="torso_link", force=(150.0, 0.0, 0.0)),  # shoved on
        ],
    )
    before = [rec for rec in r.records if removed - 100 <= rec.tick < removed]
    assert before and all(rec.mode == "active" and rec.safety_level in ("ok", "warn") for rec in before)
    lim = SafetyConfig().joint_limits.hard_tolerance
    desc = r.runner.desc
    beyond = r.first(lambda rec: float(np.minimum(rec.state.q - desc.q_lower, desc.q_upper - rec.state.q).min()) < -lim)
    crossed, what = _oracle(r, kin)
    assert crossed is not None and crossed > removed, "the robot did not fall"
    assert r.first_mode("damping") == crossed, f"{what} crossed at {crossed}"
    if beyond is not None and beyond < crossed:
        assert r.first_event("joint_limits", "soft_stop").tick == beyond == r.first_mode("soft_stop")


# -- row: joint position beyond limit - margin -> clamp targets; beyond the hard limit -> soft stop
def test_a_joint_beyond_its_hard_limit_soft_stops_and_the_robot_stays_up():
    onset = ACTIVE_FROM + 50
    r = run(
        4.5,
        controller=StubController(),
        faults=[fx.SetField(start=onset, duration=5, name="q", index=25, value=2.09 + 0.1)],
    )
    e = r.first_event("joint_limits", "soft_stop")
    assert e.tick == onset and e.values["joint"] == "right_elbow_joint" and e.kind is FaultKind.JOINT_LIMIT
    assert r.first_mode("soft_stop") == onset
    # Release (the controller lets go for 1 s), blend (2 s), then hold: latched, no re-activation.
    assert r.modes() == ["ramp", "hold", "active", "soft_stop", "hold"]
    assert r.first_mode("hold") is not None and r.records[-1].mode == "hold"
    assert not r.summary.fell


def test_an_absurd_joint_reading_damps():
    r = run(1.0, faults=[fx.SetField(start=120, duration=1, name="q", index=3, value=5.0)])
    assert r.first_event("joint_limits", "damp").tick == 120 == r.first_mode("damping")
    assert r.first_event("joint_limits", "damp").kind is FaultKind.IMPLAUSIBLE_READING


# -- row: start from a far or tilted pose -> refuse to engage; ramp over 2-3 s otherwise -----
def test_a_far_start_pose_is_refused_before_any_command():
    offset = np.zeros(NUM_JOINTS)
    offset[3] = 1.8  # left knee far from the stand
    r = run(1.0, sim=SimConfig(initial_joint_offset=tuple(offset)))
    assert r.summary.error is not None and "left_knee_joint" in r.summary.error
    assert r.written == [] and r.summary.ticks == 0 and r.backend.lifecycle.value == "closed"


def test_a_tilted_start_is_refused_before_any_command():
    r = run(1.0, sim=SimConfig(initial_pitch=0.4))
    assert r.summary.error is not None and "tilted" in r.summary.error
    assert r.written == [] and r.summary.ticks == 0


def test_the_ramp_takes_2_s_and_has_no_step_in_commanded_torque():
    r = run(3.0, config=RunnerConfig(), sim=SimConfig(initial_pose="arms_down"))
    effort = r.runner.desc.effort_limit
    ramp = [rec for rec in r.records if rec.mode == "ramp"]
    assert len(ramp) == 400  # 2 s at 200 Hz
    taus = np.array([commanded_torque(rec.command, rec.state, effort) for rec in r.records])
    # Before engaging the motors were off (zero torque): the first command must be ~zero too.
    assert np.abs(taus[0]).max() < 1e-6
    # Tick to tick, no joint's commanded torque jumps by more than 3 % of its limit, through
    # the ramp and the RAMP -> HOLD transition.
    steps = np.abs(np.diff(taus, axis=0)) / effort
    assert steps.max() < 0.03, f"largest step {steps.max():.3f} of the limit at tick {np.argmax(steps.max(axis=1))}"
    assert not r.summary.faults


def test_ramp_into_active_and_soft_stop_have_no_torque_step():
    onset = ACTIVE_FROM + 50
    r = run(
        3.5, controller=StubController(), faults=[fx.SetField(start=onset, duration=5, name="q", index=25, value=2.2)]
    )
    effort = r.runner.desc.effort_limit
    # Exclude the five ticks whose elbow reading was falsified (the driver would see that q).
    recs = [rec for rec in r.records if not onset <= rec.tick < onset + 6]
    taus = np.array([commanded_torque(rec.command, rec.state, effort) for rec in recs])
    assert (np.abs(np.diff(taus, axis=0)) / effort).max() < 0.03
