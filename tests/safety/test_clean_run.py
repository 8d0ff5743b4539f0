"""No false positives: clean lockstep runs trip nothing (the 60 s one is marked slow)."""

from __future__ import annotations

import json

import pytest

from hal.sim.backend import SimConfig
from shs_runtime.cli.run import main
from shs_runtime.runner import RunnerConfig

from ._harness import StubController, run


@pytest.mark.slow
def test_a_clean_60_s_run_has_zero_trips():
    """Ramp, hold, then 57 s of ACTIVE through the threaded controller path, default thresholds."""
    r = run(60.0, controller=StubController(), config=RunnerConfig())
    s = r.summary
    assert s.ticks == 12000 and s.modes["active"] == 12000 - 600
    assert s.safety["trips"] == 0 and s.faults == [] and s.safety["latched"] == "ok"
    assert s.safety["events"] == []  # not even a warning
    assert s.safety["frames"]["dropped"] == 0 and not s.fell and s.error is None


def test_a_clean_run_with_sensor_noise_has_zero_trips():
    from hal.sim.backend import NoiseConfig

    noise = NoiseConfig(q=5e-4, dq=0.02, gyro=0.005, acc=0.05, wrench_force=0.5)
    r = run(10.0, controller=StubController(), config=RunnerConfig(), sim=SimConfig(noise=noise, seed=3))
    assert r.summary.safety["trips"] == 0 and r.summary.faults == []


def test_shs_run_shows_the_supervisor_state(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["--backend", "sim", "--controller", "hold", "--duration", "3", "--summary-json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "safety       ok" in text and "supervisor   reaction none, trips 0" in text
    assert "safety cost  p50" in text and "events       0" in text
    s = json.loads(out.read_text())["safety"]
    assert s["latched"] == "ok" and s["events"] == [] and s["watchdogs"][0] == "state_fresh"
    assert set(s["levels"]) >= {"state_fresh", "motion", "torque", "temperature", "targets"}


def test_shs_run_prints_every_verdict_change_and_writes_it_to_the_json(tmp_path, capsys):
    cfg = tmp_path / "run.yaml"
    cfg.write_text("controller: hold\nsim:\n  ambient_temperature: 65.0\n")  # every casing warns
    out = tmp_path / "s.json"
    assert main(["--config", str(cfg), "--duration", "1", "--summary-json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "shs-run: tick 0: temperature ok -> warn" in text  # printed live
    events = json.loads(out.read_text())["safety"]["events"]
    assert events[0]["watchdog"] == "temperature" and events[0]["level"] == "warn"
    assert set(events[0]) == {"tick", "watchdog", "kind", "level", "previous", "reason", "values", "reaction"}
    assert events[0]["kind"] == "temperature"
