"""Hardware-in-the-loop style: synthetic bundles in the real runner against the sim, lockstep."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hal.sim.backend import SimBackend, SimConfig
from policies.export import make_nan_on_upright_bundle, make_synthetic_bundle
from policies.task import SceneSurfaces, policy_for_scene
from shs_runtime.cli import run as shs_run
from shs_runtime.runner import Runner, RunnerConfig, RunSummary

FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25)


def _run(bundle: Path, duration: float = 3.0) -> tuple[RunSummary, object]:
    sim = SimConfig()
    sc = sim.scene
    surfaces = SceneSurfaces(
        task_center=sc.task_surface.center, task_normal=sc.task_surface.normal,
        support_center=sc.support_surface.center, support_normal=sc.support_surface.normal,
    )
    controller, task = policy_for_scene(bundle, surfaces, working_side="right", control_dt=0.02, pd_period=0.005)
    summary = Runner(SimBackend(sim), controller=controller, task=task, config=FAST).run(duration, handle_signals=False)
    return summary, controller


def test_synthetic_bundle_runs_end_to_end(synthetic_bundle):
    summary, controller = _run(synthetic_bundle)
    assert summary.controller == "policy"
    assert summary.error is None
    assert controller.ticks >= 100  # 2.25 s of ACTIVE at 50 Hz
    assert summary.modes["active"] > 0
    if summary.fell:  # an untrained policy may not balance: then the reaction must be a fault
        assert summary.faults and summary.final_mode == "damping"
    else:
        assert summary.final_mode == "active"


def test_a_policy_that_cannot_balance_ends_in_an_orderly_fault(tmp_path):
    bundle = make_synthetic_bundle(tmp_path / "wild", seed=2, out_gain=1.0, action_scale=0.5)
    summary, _ = _run(bundle)  # no exception
    assert summary.fell
    assert summary.final_mode == "damping"
    assert summary.faults and summary.error is None


def test_a_nan_policy_is_a_controller_fault(tmp_path):
    summary, controller = _run(make_nan_on_upright_bundle(tmp_path / "nan"), duration=1.5)
    assert summary.final_mode == "damping"
    fault = summary.faults[0]
    assert fault["watchdog"] == "controller"
    assert "PolicyOutputError" in fault["reason"] and "arm.onnx" in fault["reason"]
    assert controller.ticks == 0


def test_shs_run_with_a_policy_bundle(synthetic_bundle, tmp_path, capsys):
    out = tmp_path / "summary.json"
    rc = shs_run.main(["--backend", "sim", "--controller", "policy", "--bundle", str(synthetic_bundle),
                       "--duration", "4", "--summary-json", str(out)])
    summary = json.loads(out.read_text())
    assert summary["controller"] == "policy"
    assert rc == (1 if summary["fell"] or summary["faults"] else 0)
    assert "sim / policy" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--controller", "policy"], "--policy"),  # and no shipped bundle (below)
        (["--controller", "policy", "--bundle", "/nonexistent/bundle"], "bundle directory not found"),
    ],
)
def test_shs_run_refuses_before_motion(args, message, capsys, monkeypatch, tmp_path):
    import policies.bundle

    monkeypatch.setattr(policies.bundle, "SHIPPED_BUNDLE", tmp_path / "not_installed")
    assert shs_run.main(["--backend", "sim", "--duration", "1", *args]) == 2
    assert message in capsys.readouterr().err


def test_shs_run_refuses_a_working_side_mismatch(tmp_path, capsys):
    bundle = make_synthetic_bundle(tmp_path / "left", working_side="left")
    assert shs_run.main(["--controller", "policy", "--bundle", str(bundle), "--duration", "1"]) == 2
    assert "working side" in capsys.readouterr().err
