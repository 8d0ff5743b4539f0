"""The arm_sdk backend over DDS on loopback, against the sim bridge emulating the onboard controller.

The weight ramps are checked on the wire: the bridge records the weight of every rt/arm_sdk
frame it receives (`weights` on its stdin). One DDS participant per process: these tests use
the run's domain (`loopback_test_domain()`), like the other in-process G1 tests.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from hal.backend import Backend, Lifecycle
from hal.errors import BackendError
from hal.g1.arm_sdk import ArmSdkConfig, G1ArmSdkBackend, upper_body_joints
from hal.g1.backend import ForeignWriterError
from hal.g1.config import G1Config
from hal.types import JointCommand
from safety.config import SafetyConfig, StateLimits, TimingLimits
from safety.watchdogs import tilt_of
from shs_runtime.bridge import BridgeProcess, loopback_test_domain
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import TickRecord

DOMAIN = loopback_test_domain()
SIM = G1Config(domain_id=DOMAIN, network_interface="lo", expected_mode_machine=0, connect_timeout_s=30.0)
TOLERANT = SafetyConfig(
    state=StateLimits(stale_ticks=200, stale_warn_ticks=100), timing=TimingLimits(loop_overrun_limit=1_000_000)
)
"""As tests/hal/g1/test_backend_hil.py: real time on a loaded 2-core machine."""
SLOW_CONTROLLER = replace(
    TOLERANT,
    timing=TimingLimits(
        loop_overrun_limit=1_000_000, overrun_limit=1_000_000, controller_budget_s=1.0, target_expiry_periods=100.0
    ),
)
"""For a controller sharing two loaded cores with the bridge: its steps may take 100 ms (the
overrun and expiry reactions are tested in lockstep)."""
RAMP = ArmSdkConfig(enabled=True, ramp_up_s=1.0, ramp_down_s=1.0)
SIM_ARM = replace(SIM, arm_sdk=RAMP)


def _weights(bridge: BridgeProcess) -> np.ndarray:
    return np.array(json.loads(bridge.query("weights", "weights ")))


def _wait_until_matched(bridge: BridgeProcess, kind: str = "arm_sdk", timeout: float = 10.0) -> None:
    """Until the bridge's reader has matched our writer, it drops our frames (discovery matches the
    two sides independently; the backend waits only for its own side)."""
    deadline = time.monotonic() + timeout
    while json.loads(bridge.query("matched", "matched "))[kind] < 1:
        assert time.monotonic() < deadline, f"the bridge matched no {kind} writer within {timeout:g} s"
        time.sleep(0.02)


def _bridge_line(bridge: BridgeProcess, prefix: str) -> str:
    lines = [ln for ln in bridge.output if ln.startswith(prefix)]
    assert lines, bridge.output[-20:]
    return lines[-1][len(prefix) :]


def _no_g1_threads() -> bool:
    return not [t for t in threading.enumerate() if t.name.startswith("g1-")]


def _check_ramps(w: np.ndarray, max_step: float) -> tuple[int, int]:
    """Up from ~0 to 1, then down to 0, smoothly: (index of the first 1, index of the last 1)."""
    assert w.size > 0
    steps = np.abs(np.diff(w))
    assert steps.max() <= max_step + 1e-6, f"a weight step of {steps.max():.4f} on the wire (limit {max_step:.4f})"
    assert w[0] <= max_step + 1e-6, "the weight starts at ~0"
    top = np.flatnonzero(w >= 1.0 - 1e-6)
    assert top.size, f"the weight never reached 1 (max {w.max():.3f})"
    first, last = int(top[0]), int(top[-1])
    assert np.all(np.diff(w[: first + 1]) >= -1e-6), "rises monotonically"
    assert np.all(np.diff(w[last:]) <= 1e-6), "falls monotonically"
    assert w[-1] == 0.0, "ends at 0: the onboard controller has the arms back"
    return first, last


class Log:
    def __init__(self) -> None:
        self.tilt: list[float] = []
        self.modes: list[str] = []
        self.last: TickRecord | None = None

    def publish(self, r: TickRecord) -> None:
        self.modes.append(r.mode)
        self.last = r
        if r.tick % 10 == 0:
            self.tilt.append(tilt_of(r.state.imu_quat))

    def close(self) -> None:
        pass


@pytest.fixture
def onboard():
    with BridgeProcess(DOMAIN, ["--onboard", "--onboard-ramp", "1.5"]) as b:
        yield b
    assert b.proc is not None and b.proc.poll() is not None


def test_arm_sdk_backend_lifecycle_and_what_it_sends(onboard):
    backend = G1ArmSdkBackend(SIM_ARM)
    assert isinstance(backend, Backend)
    assert backend.commanded_joints == tuple(range(12, 29)) and backend.capabilities.name == "g1"
    try:
        backend.open()
        assert backend.lifecycle is Lifecycle.INACTIVE
        _wait_until_matched(onboard)
        s = backend.read()
        with pytest.raises(BackendError, match="refused in state inactive"):
            backend.write(JointCommand.damping(s.q))
        backend.activate()
        backend.write(JointCommand.damping(s.q))  # a release before anything was engaged: nothing to send
        assert backend.commands_sent == 0 and backend.weight == 0.0
        z = np.zeros(29)
        hold = JointCommand(q=s.q, dq=z, kp=np.full(29, 40.0), kd=np.full(29, 1.0), tau_ff=z)
        for _ in range(3):
            backend.write(hold)
        assert backend.commands_sent == 3 and 0 < backend.weight < 0.01
    finally:
        backend.close()  # ramps the weight back down
        backend.close()
    assert backend.lifecycle is Lifecycle.CLOSED and backend.weight == 0.0 and backend.release_error is None
    assert _no_g1_threads()
    w = _weights(onboard)
    assert w.size >= 4 and w[-1] == 0.0 and np.abs(np.diff(w)).max() <= backend.ramp.max_step + 1e-6
    onboard.stop()
    assert "lowcmd_ignored=0," in _bridge_line(onboard, "bridge: BridgeStats")


@pytest.mark.slow
def test_runner_through_arm_sdk_ramps_the_weight_on_the_wire_and_the_bridge_keeps_the_legs(onboard):
    backend = G1ArmSdkBackend(SIM_ARM)
    log = Log()
    cfg = replace(RunnerConfig(ramp_duration=1.5), safety=TOLERANT)
    summary = Runner(backend, config=cfg, inline_sinks=[log]).run(4.0, handle_signals=False)
    assert summary.error is None and summary.faults == [], summary.faults
    assert summary.final_mode == "hold" and "ramp" in log.modes
    assert max(log.tilt) < 0.25 and log.tilt[-1] < 0.05, "stands upright"
    assert summary.pelvis_height_est["min_m"] > 0.6, summary.pelvis_height_est
    assert backend.weight == 0.0 and backend.release_error is None and _no_g1_threads()
    w = _weights(onboard)
    first, last = _check_ramps(w, backend.ramp.max_step)
    assert first >= RAMP.up_frames - 2, "ramped over the configured time, not stepped"
    assert w.size - last >= RAMP.down_frames - 2
    # The arms reached the hold pose through the blend; the legs were the bridge's all along.
    assert log.last is not None
    q = log.last.state.q
    hold = Runner(backend).hold.pose  # the runner's hold pose (a fresh runner: nothing runs)
    assert np.abs(q - hold).max() < 0.15
    onboard.stop()
    stats = json.loads(_bridge_line(onboard, "bridge: arm_sdk "))
    assert stats["frames"] == w.size and stats["last"] == 0.0 and stats["max"] == 1.0
    assert "lowcmd_ignored=0," in _bridge_line(onboard, "bridge: BridgeStats")


@pytest.mark.slow
def test_an_estop_mid_run_ramps_the_weight_down_never_steps(onboard):
    backend = G1ArmSdkBackend(SIM_ARM)
    log = Log()
    runner = Runner(backend, config=replace(RunnerConfig(ramp_duration=1.0), safety=TOLERANT), inline_sinks=[log])
    timer = threading.Timer(2.5, runner.emergency_stop, args=("test",))
    timer.start()
    try:
        summary = runner.run(5.0, handle_signals=False)
    finally:
        timer.cancel()
    assert summary.final_mode == "damping", summary.modes
    assert any(f["kind"] == "estop" for f in summary.faults), summary.faults
    w = _weights(onboard)
    _, last = _check_ramps(w, backend.ramp.max_step)
    # Damped from 2.5 s of 5 s: the weight was 0 well before the end, and stayed there.
    zeros = np.flatnonzero(w[last:] == 0.0)
    assert zeros.size and w.size - (last + zeros[0]) > 50, "released long before the run ended"
    assert summary.pelvis_height_est["min_m"] > 0.6, "the onboard controller took the arms back standing"
    assert log.tilt[-1] < 0.05


def test_a_second_arm_sdk_writer_is_refused_before_ours_exists(onboard):
    onboard.send("rogue arm_sdk")
    backend = G1ArmSdkBackend(replace(SIM_ARM, discovery_wait_s=1.0))
    with pytest.raises(ForeignWriterError, match="rt/arm_sdk writer"):
        backend.open()
    assert backend.lifecycle is Lifecycle.ERROR
    backend.close()
    assert _no_g1_threads()
    assert _weights(onboard).size == 0, "nothing was sent"


@pytest.mark.slow
def test_an_arm_sdk_writer_appearing_mid_run_damps_and_ramps_down(onboard):
    backend = G1ArmSdkBackend(SIM_ARM)
    runner = Runner(backend, config=replace(RunnerConfig(ramp_duration=1.0), safety=TOLERANT))
    timer = threading.Timer(2.5, onboard.send, args=("rogue arm_sdk",))
    timer.start()
    try:
        summary = runner.run(5.0, handle_signals=False)
    finally:
        timer.cancel()
    assert summary.final_mode == "damping"
    assert any("rt/arm_sdk writer" in str(f.get("reason", "")) for f in summary.faults), summary.faults
    _check_ramps(_weights(onboard), backend.ramp.max_step)


def test_the_arm_sdk_joints_match_the_bridge(desc):
    assert tuple(upper_body_joints(desc)) == G1ArmSdkBackend(SIM).commanded_joints


@pytest.mark.slow
def test_modular_through_arm_sdk_reaches_the_task_surface():
    """The Modular baseline (lower body: the onboard controller's) through arm_sdk, in-process.

    No F/T source here (the backend is not wrapped in `hal.ft.WithWrench`), so the force loop
    sees 0 N: the task commands 0 N (the PI loop then holds depth 0), and the hand must be on the
    surface at the commanded point. With the wrist F/T served by the bridge and a 10 N task:
    test_modular_run.py."""
    import pinocchio as pin

    from policies.bracing import state_in_H
    from policies.modular import ModularConfig, ModularController
    from shs_runtime.eval.experiments import MODULAR_FOOT_MIDPOINT, TrialSpec, build_task, nominal_calibration

    foot = MODULAR_FOOT_MIDPOINT
    args = ["--onboard", "--onboard-ramp", "1.5", "--base-xy", str(foot[0]), str(foot[1])]
    ctrl = ModularController(nominal_calibration("modular", "T1"), ModularConfig(lower_body="onboard"))
    spec = TrialSpec(experiment="exp1", controller="modular", position="C", levels=(0.0,), hold=2.0, settle=1.0)
    task = build_task(spec, foot, ctrl.ready_time)
    log = Log()
    with BridgeProcess(DOMAIN, args) as bridge:
        backend = G1ArmSdkBackend(SIM_ARM)
        runner = Runner(backend, controller=ctrl, task=task, config=replace(RunnerConfig(), safety=SLOW_CONTROLLER),
                        inline_sinks=[log])  # fmt: skip
        summary = runner.run(task.t_end, handle_signals=False)
        w = _weights(bridge)
    assert summary.error is None and summary.faults == [], summary.faults
    assert summary.final_mode == "active" and summary.pelvis_height_est["min_m"] > 0.6
    _check_ramps(w, backend.ramp.max_step)
    assert log.last is not None
    state = log.last.state
    assert state.wrench is None, "no F/T source attached: the force loop is open"
    qp = state_in_H(ctrl.kin, np.asarray(state.q), np.asarray(state.imu_quat), ctrl.yaw0)
    pin.forwardKinematics(ctrl.kin.model, ctrl.kin.data, qp)
    pin.updateFramePlacements(ctrl.kin.model, ctrl.kin.data)
    tip = ctrl.kin.data.oMf[ctrl.arm.tip_id].translation
    plane = ctrl.cal_task
    gap = float(plane.n @ tip + plane.distance) - ctrl.arm.radius
    assert abs(gap) < 0.01, f"hand {gap * 100:.1f} cm in front of the surface, expected on it"
    cmd = task(task.t_end - 0.1)
    assert cmd is not None and cmd.p_hand_H is not None
    along = np.asarray(cmd.p_hand_H) - tip
    along -= (plane.n @ along) * plane.n
    assert np.linalg.norm(along) < 0.03, f"hand {np.linalg.norm(along) * 100:.1f} cm from the commanded point"


class ModeByFrame:
    """Inline sink: (LowState tick, mode) of every runner tick."""

    def __init__(self) -> None:
        self.ticks: list[tuple[int, str]] = []

    def publish(self, r: TickRecord) -> None:
        self.ticks.append((r.state.tick, r.mode))

    def close(self) -> None:
        pass


@pytest.mark.slow
@pytest.mark.parametrize("arm_sdk", [True], ids=["arm_sdk"])  # rt/lowcmd: tests/safety/test_estop.py
def test_the_remote_estop_acts_within_one_tick_over_dds(arm_sdk):
    """The G1 remote's e-stop button (select) pressed on the wire: the runner damps at the first
    tick that reads the frame carrying the press, or the next; in arm_sdk mode the damping is a
    release: the weight ramps down, never steps."""
    from hal.g1.backend import G1Backend
    from hal.g1.remote import RemoteState

    with BridgeProcess(DOMAIN, ["--onboard", "--onboard-ramp", "1.5"] if arm_sdk else []) as bridge:
        backend: G1Backend = G1ArmSdkBackend(SIM_ARM) if arm_sdk else G1Backend(SIM)
        modes = ModeByFrame()
        runner = Runner(backend, config=replace(RunnerConfig(ramp_duration=1.0), safety=TOLERANT),
                        inline_sinks=[modes])
        assert backend.attach_estop(runner.estop.trigger) is not None
        pressed_at: list[int] = []

        def on_remote(remote: RemoteState) -> None:
            if remote.pressed("select") and not pressed_at:
                pressed_at.append(backend._last_tick)  # the frame that carries the press

        backend.add_remote_listener(on_remote)
        timer = threading.Timer(2.5, bridge.send, args=("remote select",))
        timer.start()
        try:
            summary = runner.run(4.0, handle_signals=False)
        finally:
            timer.cancel()
        weights = _weights(bridge) if arm_sdk else None
    assert pressed_at, "the press never reached the backend"
    assert summary.final_mode == "damping" and any(f["kind"] == "estop" for f in summary.faults), summary.faults
    seen = next(i for i, (tick, _) in enumerate(modes.ticks) if tick >= pressed_at[0])
    damped = next(i for i, (_, mode) in enumerate(modes.ticks) if mode == "damping")
    assert damped - seen <= 1, (seen, damped, modes.ticks[max(0, seen - 2) : seen + 3])
    if weights is not None:
        _check_ramps(weights, backend.ramp.max_step)  # type: ignore[attr-defined]
        assert weights[-1] == 0.0
