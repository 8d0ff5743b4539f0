"""A short recording made by the real recorder (2 s of the hold in the lockstep sim)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hal.sim.backend import SimBackend
from shs_runtime.cli.recording import description_bytes
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import ListSink
from shs_runtime.telemetry.recorder import McapRecorder, RunInfo

TICKS = 400


def run_info(**changes: object) -> RunInfo:
    info = dict(robot="unitree_g1_29dof_rev_1_0", robot_description=description_bytes(), working_side="right",
                backend="sim", controller="hold", clock="lockstep", pd_period_s=0.005, has_wrench=True,
                run_config={"controller": "hold"})
    return RunInfo(**{**info, **changes})  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def records() -> list:
    """The `TickRecord`s of 2 s (ramp) of the hold in the lockstep sim."""
    sink = ListSink()
    Runner(SimBackend(), config=RunnerConfig(), inline_sinks=[sink]).run(TICKS * 0.005, handle_signals=False)
    return sink.records


@pytest.fixture(scope="session")
def recording(tmp_path_factory: pytest.TempPathFactory, records: list) -> Path:
    path = tmp_path_factory.mktemp("replay") / "ramp.mcap"
    rec = McapRecorder(path, run_info())
    for r in records:
        rec.publish(r)
    rec.close()
    return path
