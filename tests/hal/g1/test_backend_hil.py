"""The real G1 backend over DDS on loopback, against the sim bridge in a subprocess."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from hal.backend import Backend, Lifecycle
from hal.errors import BackendError
from hal.g1.backend import G1Backend
from hal.g1.config import G1Config
from hal.types import JointCommand
from safety.config import SafetyConfig, StateLimits, TimingLimits
from safety.watchdogs import tilt_of
from shs_runtime.bridge import BridgeProcess, loopback_test_domain
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import TickRecord

DOMAIN = loopback_test_domain()
SIM = G1Config(domain_id=DOMAIN, network_interface="lo", expected_mode_machine=0, connect_timeout_s=30.0)
"""Generous timeouts: discovery on a loaded machine can take seconds."""
TOLERANT = SafetyConfig(
    state=StateLimits(stale_ticks=200, stale_warn_ticks=100), timing=TimingLimits(loop_overrun_limit=1_000_000)
)
"""Real time on a loaded 2-core machine, where the bridge can go without CPU for hundreds of ms:
tolerate 1 s without a fresh frame and count late ticks only (the stale-state reaction is tested
over DDS in tests/safety/test_dds_rows.py, the thresholds in lockstep)."""


@pytest.fixture
def bridge():
    with BridgeProcess(DOMAIN) as b:
        yield b
    assert b.proc is not None and b.proc.poll() is not None


def _no_g1_threads() -> bool:
    return not [t for t in threading.enumerate() if t.name.startswith("g1-")]


def test_state_arrives_and_commands_are_refused_until_active(bridge):
    backend = G1Backend(SIM)
    assert isinstance(backend, Backend)
    caps = backend.capabilities
    assert caps.name == "g1" and not caps.supports_lockstep and not caps.has_wrench
    try:
        backend.open()
        assert backend.lifecycle is Lifecycle.INACTIVE and backend.mode_machine == 0
        s1 = backend.read()
        assert backend.read() is s1 or backend.read().tick > s1.tick
        deadline = time.monotonic() + 10.0
        while backend.read().tick <= s1.tick + 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        s2 = backend.read()
        assert s2.tick > s1.tick and s2.stamp > s1.stamp
        assert s2.q.shape == (29,) and s2.temperature.shape == (29, 2)
        assert abs(np.linalg.norm(s2.imu_quat) - 1.0) < 1e-5 and tilt_of(s2.imu_quat) < 0.05
        assert s2.imu_acc[2] > 9.0, "gravity reads +z at rest"
        f = backend.frames
        assert f.accepted > 0 and f.bad_crc == 0 and f.malformed == 0
        with pytest.raises(BackendError, match="refused in state inactive"):
            backend.write(JointCommand.damping(s2.q))
        backend.activate()
        with pytest.raises(BackendError, match="non-finite"):
            backend.write(JointCommand.damping(s2.q, kd=float("nan")))
        backend.write(JointCommand.damping(s2.q))
        assert backend.commands_sent == 1
    finally:
        backend.close()
        backend.close()
    assert backend.lifecycle is Lifecycle.CLOSED and _no_g1_threads()
    with pytest.raises(BackendError, match="open"):
        backend.read()


class StateLog:
    def __init__(self) -> None:
        self.tilt: list[float] = []
        self.modes: list[str] = []

    def publish(self, r: TickRecord) -> None:
        self.modes.append(r.mode)
        if r.tick % 10 == 0:
            self.tilt.append(tilt_of(r.state.imu_quat))

    def close(self) -> None:
        pass


@pytest.mark.slow
def test_runner_ramps_and_holds_the_sim_robot_over_dds(bridge):
    backend = G1Backend(SIM)
    log = StateLog()
    cfg = replace(RunnerConfig(ramp_duration=1.5), safety=TOLERANT)
    summary = Runner(backend, config=cfg, inline_sinks=[log]).run(4.0, handle_signals=False)
    assert summary.error is None and summary.faults == [], summary.faults
    assert summary.backend == "g1" and summary.final_mode == "hold"
    assert "ramp" in log.modes and log.modes[-1] == "hold"
    # The pelvis leans ~0.12 rad while the arms come up (as in lockstep), then stands upright.
    assert max(log.tilt) < 0.25 and log.tilt[-1] < 0.03, "stays upright"
    assert summary.pelvis_height_est["min_m"] > 0.6, summary.pelvis_height_est
    assert summary.safety["frames"]["accepted"] > 0
    assert backend.commands_sent >= summary.ticks and _no_g1_threads()
    bridge.stop()
    applied = [ln for ln in bridge.output if "commands_applied" in ln]
    assert applied and "commands_applied=0," not in applied[-1] and "commands_bad_crc=0," in applied[-1]
