"""The hand-over: a controller with its own start pose and gains (`policies.controller.HandOver`)
is reached from the hold's targets by a blend (mode HANDOVER), never by a step; controllers
without the protocol start exactly as before; faults during the blend react as everywhere."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.robot.description import default_description
from hal.schema import from_dict
from hal.sim.backend import SimBackend, SimConfig
from hal.types import JointCommand, JointTargets, RobotState
from policies.controller import ControllerContext, HandOver, TaskCommand
from policies.hold import HoldController
from safety.supervisor import FaultKind, Level
from shs_runtime.runner import HandOverBlend, Mode, Runner, RunnerConfig
from shs_runtime.sinks import TickRecord

DESC = default_description()
FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25, handover_duration=1.0, finally_damping_s=0.02)
RAMP_TICKS, HOLD_TICKS, HANDOVER_TICKS = 100, 50, 200
SLOPE = 15.0 / 8.0
"""The quintic smoothstep's largest slope: the blend's change per tick is at most SLOPE / ticks of its span."""


def _locomotion_start() -> JointTargets:
    """A velocity policy's start (unitree_rl_lab-like): legs at hip pitch -0.1, knee 0.3, ankle
    -0.2 with kp 100/150/40, kd 2/4/2; everything else at the hold pose, reference gains."""
    hold = HoldController(DESC)
    q, kp, kd = np.array(hold.pose), np.array(DESC.reference_kp), np.array(DESC.reference_kd)
    for side in ("left", "right"):
        for joint, (q_j, kp_j, kd_j) in {
            "hip_pitch": (-0.1, 100.0, 2.0),
            "hip_roll": (0.0, 100.0, 2.0),
            "hip_yaw": (0.0, 100.0, 2.0),
            "knee": (0.3, 150.0, 4.0),
            "ankle_pitch": (-0.2, 40.0, 2.0),
            "ankle_roll": (0.0, 40.0, 2.0),
        }.items():
            i = DESC.joint_index(f"{side}_{joint}_joint")
            q[i], kp[i], kd[i] = q_j, kp_j, kd_j
    return JointTargets(q=q, kp=kp, kd=kd)


class FixedPose:
    """Returns one set of targets every step (no `hand_over`: the runtime's start)."""

    name = "fixed"

    def __init__(self, targets: JointTargets) -> None:
        self.targets = targets
        self.resets: list[int] = []
        self.steps: list[int] = []
        self.runner: Runner | None = None

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self.resets.append(self.runner.tick if self.runner is not None else -1)

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        self.steps.append(self.runner.tick if self.runner is not None else -1)
        return self.targets


class HandingOver(FixedPose):
    """`FixedPose` that asks to start from its own targets."""

    name = "handing_over"

    def __init__(self, targets: JointTargets, start: JointTargets | str | None = "same") -> None:
        super().__init__(targets)
        self.start = targets if isinstance(start, str) else start
        self.asked = 0

    def hand_over(self) -> JointTargets | None:
        self.asked += 1
        return self.start


class Records:
    """Inline sink keeping every record; `at[tick]` runs a callable at that tick (fault injection)."""

    def __init__(self) -> None:
        self.records: list[TickRecord] = []
        self.at: dict[int, object] = {}

    def publish(self, record: TickRecord) -> None:
        self.records.append(record)
        action = self.at.get(record.tick)
        if callable(action):
            action()

    def close(self) -> None:
        pass

    def modes(self) -> list[str]:
        out: list[str] = []
        for r in self.records:
            if not out or out[-1] != r.mode:
                out.append(r.mode)
        return out

    def commands(self, mode: str | None = None) -> list[JointCommand]:
        return [r.command for r in self.records if r.command is not None and (mode is None or r.mode == mode)]


def _run(controller: FixedPose, config: RunnerConfig = FAST, **kw):  # type: ignore[no-untyped-def]
    sink = Records()
    runner = Runner(SimBackend(SimConfig()), controller=controller, config=config, inline_sinks=[sink], **kw)
    controller.runner = runner
    return runner, sink


def _go(runner: Runner, sink: Records, duration: float = 2.0, at: dict[int, object] | None = None):  # type: ignore[no-untyped-def]
    sink.at.update(at or {})
    return runner.run(duration, handle_signals=False)


def test_the_controller_is_protocol_checked():
    assert isinstance(HandingOver(_locomotion_start()), HandOver)
    assert not isinstance(FixedPose(_locomotion_start()), HandOver)
    assert not isinstance(HoldController(DESC), HandOver)


def test_a_distant_pose_and_gains_are_reached_without_a_step():
    start = _locomotion_start()
    ctrl = HandingOver(start)
    runner, sink = _run(ctrl)
    summary = _go(runner, sink, duration=2.0)
    assert sink.modes() == ["ramp", "hold", "handover", "active"], sink.modes()
    assert summary.modes["handover"] == HANDOVER_TICKS and summary.modes["hold"] == HOLD_TICKS
    first_active = RAMP_TICKS + HOLD_TICKS + HANDOVER_TICKS
    # The controller is asked once, reset and stepped only after the blend, on the first ACTIVE tick.
    assert ctrl.asked == 1 and ctrl.resets == [first_active] and ctrl.steps[0] == first_active

    hold = HoldController(DESC)
    hold_t = hold.step(sink.records[0].state, None)
    span = {f: np.abs(getattr(start, f) - getattr(hold_t, f)) for f in ("q", "kp", "kd", "tau_ff")}
    assert span["kp"].max() > 200.0 and span["q"].max() > 0.3 and span["tau_ff"].max() > 5.0  # distant
    # From the last HOLD tick through the blend to the first ACTIVE ticks: every per-tick change
    # is bounded by the blend's slope (positions also by the PD layer's rate cap).
    cmds = [r.command for r in sink.records[first_active - HANDOVER_TICKS - 1 : first_active + 8]]
    assert sink.records[first_active - HANDOVER_TICKS - 1].mode == "hold"
    for f in ("q", "kp", "kd", "tau_ff"):
        bound = SLOPE / HANDOVER_TICKS * span[f] + 1e-9
        for a, b in itertools.pairwise(cmds):
            assert a is not None and b is not None
            step = np.abs(getattr(b, f) - getattr(a, f))
            assert np.all(step <= bound), (f, float((step - bound).max()))
    assert max(float(np.abs(b.q - a.q).max()) for a, b in itertools.pairwise(cmds)) < FAST.max_target_step
    # The blend starts at the hold's targets and ends exactly on the controller's.
    last_hold = sink.records[first_active - HANDOVER_TICKS - 1].command
    assert last_hold is not None and np.array_equal(last_hold.kp, hold_t.kp)
    for tick in (first_active - 1, first_active):  # the last HANDOVER tick and the first ACTIVE tick
        c = sink.records[tick].command
        assert c is not None
        assert np.array_equal(c.q, start.q) and np.array_equal(c.kp, start.kp) and np.array_equal(c.kd, start.kd)
        assert np.array_equal(c.tau_ff, np.zeros_like(start.q))
    assert sink.records[first_active].mode == "active" and sink.records[first_active - 1].mode == "handover"
    # The supervisor never saw a controller during the blend (no target-expiry watchdog armed).
    assert summary.faults == [] and summary.error is None


def test_the_hand_over_comes_before_each_activation_asked_for():
    ctrl = HandingOver(_locomotion_start())
    runner, sink = _run(ctrl, config=dataclasses.replace(FAST, auto_activate=False))
    summary = _go(runner, sink, duration=2.2, at={200: runner.request_activate})
    assert sink.modes() == ["ramp", "hold", "handover", "active"]
    assert summary.modes["handover"] == HANDOVER_TICKS and ctrl.resets == [201 + HANDOVER_TICKS]


def test_a_controller_without_the_protocol_starts_as_before():
    """No HANDOVER, and the same commands, tick for tick, as a hand-over controller with the
    hand-over off (`handover_duration: 0`) or one whose `hand_over()` gives None (the runtime's)."""
    start = _locomotion_start()
    runs = []
    for ctrl, cfg in (
        (FixedPose(start), FAST),
        (HandingOver(start), dataclasses.replace(FAST, handover_duration=0.0)),
        (HandingOver(start, start=None), FAST),
    ):
        runner, sink = _run(ctrl, config=cfg)
        summary = _go(runner, sink, duration=1.0)
        assert sink.modes() == ["ramp", "hold", "active"] and summary.modes["handover"] == 0
        assert ctrl.resets == [RAMP_TICKS + HOLD_TICKS]
        runs.append(sink.commands())
    assert isinstance(runs[0][0], JointCommand)
    first = runs[0]
    for other in runs[1:]:
        assert len(other) == len(first)
        for a, b in zip(first, other, strict=True):
            for f in ("q", "dq", "kp", "kd", "tau_ff"):
                assert np.array_equal(getattr(a, f), getattr(b, f))
    # The step the hand-over removes: at activation the gains jump from the hold's to the controller's.
    hold_kp = runs[0][RAMP_TICKS + HOLD_TICKS - 1].kp
    assert np.abs(runs[0][RAMP_TICKS + HOLD_TICKS].kp - hold_kp).max() > 200.0


@pytest.mark.parametrize("fault", ["estop", "soft_stop"])
def test_a_fault_during_the_hand_over_reacts_as_everywhere(fault):
    ctrl = HandingOver(_locomotion_start())
    runner, sink = _run(ctrl)
    mid = RAMP_TICKS + HOLD_TICKS + HANDOVER_TICKS // 2

    def inject() -> None:
        if fault == "estop":
            runner.emergency_stop("test")
        else:
            runner.supervisor.trip(runner.tick, "test", Level.SOFT_STOP, "injected", kind=FaultKind.TORQUE)

    summary = _go(runner, sink, duration=3.5, at={mid: inject})
    after = sink.records[mid + 1]
    assert ctrl.resets == [] and ctrl.steps == []  # the controller never started
    if fault == "estop":
        assert sink.modes() == ["ramp", "hold", "handover", "damping"]
        assert after.mode == "damping" and after.command is not None
        assert np.all(after.command.kp == 0.0) and np.all(after.command.kd > 0.0)  # damping, next tick
        assert summary.final_mode == "damping"
    else:
        # Back to the hold by the soft stop's blend (from the last command), then HOLD, latched.
        assert sink.modes() == ["ramp", "hold", "handover", "soft_stop", "hold"], sink.modes()
        assert after.mode == "soft_stop" and summary.safety["latched"] == "soft_stop"
        cmds = sink.commands()
        steps = [float(np.abs(b.kp - a.kp).max()) for a, b in itertools.pairwise(cmds[mid - 2 :])]
        assert max(steps) < 50.0  # a blend, no step back to the hold gains


def test_a_failing_hand_over_is_a_controller_fault():
    class Broken(HandingOver):
        def hand_over(self) -> JointTargets | None:
            raise RuntimeError("no pose")

    broken = Broken(_locomotion_start())
    runner, sink = _run(broken)
    summary = _go(runner, sink, duration=1.0)
    assert sink.modes() == ["ramp", "hold", "damping"] and broken.resets == []
    assert summary.safety["kind"] == FaultKind.CONTROLLER_ERROR.value and "no pose" in summary.faults[0]["reason"]

    q = np.array(_locomotion_start().q)
    q[3] = np.nan
    ctrl = HandingOver(_locomotion_start(), start=JointTargets(q=q, kp=DESC.reference_kp, kd=DESC.reference_kd))
    runner, sink = _run(ctrl)
    summary = _go(runner, sink, duration=1.0)
    assert sink.modes() == ["ramp", "hold", "damping"] and "non-finite" in summary.faults[0]["reason"]


def test_the_activation_check_is_asked_before_and_after_the_hand_over():
    asked: list[int] = []

    def check(state: RobotState) -> str | None:
        asked.append(runner.tick)
        return None

    ctrl = HandingOver(_locomotion_start())
    runner, sink = _run(ctrl, activation_check=check)
    _go(runner, sink, duration=1.8)
    assert asked == [RAMP_TICKS + HOLD_TICKS, RAMP_TICKS + HOLD_TICKS + HANDOVER_TICKS]

    ctrl = HandingOver(_locomotion_start())
    runner, sink = _run(ctrl, activation_check=lambda s: "feet moved")
    summary = _go(runner, sink, duration=1.5)
    assert sink.modes() == ["ramp", "hold"] and ctrl.asked == 0  # nothing moved towards the controller's pose
    assert summary.error == "activation refused: feet moved"


def test_the_blend():
    hold = HoldController(DESC)
    a = hold.step(None, None)  # type: ignore[arg-type]
    b = _locomotion_start()
    blend = HandOverBlend(a, b, 10)
    assert blend.at(9) is blend.end and blend.at(50) is blend.end and np.array_equal(blend.at(9).q, b.q)
    seq = [a] + [blend.at(k) for k in range(10)]
    for f in ("q", "kp", "kd", "tau_ff"):
        span = np.abs(getattr(b, f) - getattr(a, f))
        for x, y in itertools.pairwise(seq):
            assert np.all(np.abs(getattr(y, f) - getattr(x, f)) <= SLOPE / 10 * span + 1e-12)
    assert np.all(blend.at(4).dq == 0.0)


def test_the_duration_is_configuration():
    assert RunnerConfig().handover_duration == 1.0
    assert from_dict(RunnerConfig, {"handover_duration": 2.5}).handover_duration == 2.5
    with pytest.raises(ConfigError, match="handover_duration"):
        from_dict(RunnerConfig, {"handover_duration": -1.0}, source="run.yaml")
    assert Mode.HANDOVER.value == "handover"
