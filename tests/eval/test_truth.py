"""The sim-truth evaluation sink: statistics, the fall threshold, its contribution to the summary."""

from __future__ import annotations

import pytest

from hal.sim.backend import SimBackend, SimConfig
from shs_runtime.eval.truth import TruthConfig, TruthSink
from shs_runtime.runner import Runner, RunnerConfig

FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25)


def _run(config: TruthConfig | None = None, estop_at: int | None = None, seconds: float = 1.0):  # type: ignore[no-untyped-def]
    backend = SimBackend(SimConfig())
    truth = TruthSink(backend, config)
    runner = Runner(backend, config=FAST, inline_sinks=[truth])
    if estop_at is not None:

        class EStopAt:
            def publish(self, record) -> None:  # type: ignore[no-untyped-def]
                if record.tick == estop_at:
                    runner.emergency_stop("test")

            def close(self) -> None:
                pass

        runner._inline.append(EStopAt())
    return runner.run(seconds, handle_signals=False), truth


def test_a_standing_robot_did_not_fall_and_its_statistics_are_in_the_summary():
    summary, truth = _run()
    assert len(truth.pelvis_height) == 10  # 200 ticks, every 20th
    t = summary.truth
    assert set(t) == {"pelvis_height_min_m", "pelvis_height_max_m", "max_foot_slip_m", "fell", "fall_height_m",
                      "base_velocity"}
    assert 0.6 < t["pelvis_height_min_m"] <= t["pelvis_height_max_m"] < 0.9
    assert t["max_foot_slip_m"] < 0.005 and t["fell"] is False and summary.fell is False


def test_the_fall_threshold_is_configuration_and_the_truth_only_adds_a_fall():
    summary, _ = _run(TruthConfig(fall_height_m=0.85))  # above the standing pelvis: counts as fallen
    assert summary.truth["fell"] is True and summary.truth["fall_height_m"] == 0.85
    assert summary.fell is True and summary.faults == []  # no safety fault: the truth's evidence alone


def test_a_robot_damped_to_the_floor_fell_by_the_truth_and_by_its_fault_kinds():
    summary, _ = _run(estop_at=300, seconds=5.0)
    assert summary.truth["fell"] is True and summary.truth["pelvis_height_min_m"] < 0.3
    kinds = summary.safety["fault_kinds"]
    assert kinds[0] == "estop" and ("tilt" in kinds or "pelvis_drop" in kinds) and summary.fell


def test_the_config_is_checked_when_built_in_code_and_read_from_the_run_config():
    from hal.errors import ConfigError
    from hal.schema import from_dict
    from shs_runtime.cli.run import RunConfig

    with pytest.raises(ConfigError, match="every_ticks"):
        TruthSink(SimBackend(SimConfig()), TruthConfig(every_ticks=0))
    assert from_dict(RunConfig, {"truth": {"fall_height_m": 0.4}}).truth.fall_height_m == 0.4
    with pytest.raises(ConfigError, match=r"truth\.fall_height_m"):
        from_dict(RunConfig, {"truth": {"fall_height_m": -1.0}}, source="run.yaml")
