"""Operator inputs in a recording (e-stop, reset) are repeated at their ticks by the replay."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hal.replay.backend import ReplayBackend
from hal.sim.backend import SimBackend
from shs_runtime.cli.recording import description_bytes, repeat_operator
from shs_runtime.eval.replay import ReplayCheck
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import TickRecord
from shs_runtime.telemetry.recorder import McapRecorder, RunInfo

ESTOP_AT, RESET_AT = 500, 700


class Operator:
    """Presses the e-stop, then resets, from inside the loop (as the keyboard thread would)."""

    def __init__(self) -> None:
        self.runner: Runner | None = None

    def publish(self, record: TickRecord) -> None:
        assert self.runner is not None
        if record.tick == ESTOP_AT:
            self.runner.emergency_stop("keyboard")
        elif record.tick == RESET_AT:
            self.runner.request_reset()

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("op") / "estop.mcap"
    info = RunInfo(robot="unitree_g1_29dof_rev_1_0", robot_description=description_bytes(), working_side="right",
                   backend="sim", controller="hold", clock="lockstep", pd_period_s=0.005, has_wrench=True,
                   run_config={"runner": {"auto_activate": True}})
    rec = McapRecorder(path, info)
    op = Operator()
    runner = Runner(SimBackend(), config=RunnerConfig(), inline_sinks=[op, rec])
    op.runner = runner
    summary = runner.run(5.0, handle_signals=False)
    assert summary.safety["resets"] >= 1 and any(e["watchdog"] == "estop" for e in summary.safety["events"])
    return path


def replay(path: Path, *, repeat: bool) -> dict[str, Any]:
    backend = ReplayBackend(path)
    runner = Runner(backend, config=RunnerConfig(), inline_sinks=[ReplayCheck(backend)])
    backend.on_end = runner.request_stop
    if repeat:
        backend.on_operator = repeat_operator(runner)
    return runner.run(60.0, handle_signals=False).replay


def test_the_replay_repeats_the_e_stop_and_the_reset(recording):
    r = replay(recording, repeat=True)
    assert r["identical"] is True and r["ticks"] == 1000
    assert any(f"estop at tick {ESTOP_AT + 1}" in n and f"reset at tick {RESET_AT + 1}" in n for n in r["notes"])


def test_without_them_it_differs_from_the_e_stop_on(recording):
    r = replay(recording, repeat=False)
    assert r["first_difference_tick"] == ESTOP_AT + 1  # the tick that saw the e-stop
    assert r["first_mode_difference"]["recorded"] == "damping"
