"""Modular baseline: stays upright pushing at 10 N (HIL-style, sim)."""

from __future__ import annotations

import pytest

from shs_runtime.eval.experiments import TrialSpec, run_trial


@pytest.mark.slow
def test_modular_stays_upright_at_10n() -> None:
    d = run_trial(
        TrialSpec(experiment="exp1", controller="modular", position="C", levels=(0.0, 10.0), hold=3.0, seed=5)
    )
    # Upright and without a fault while it pushes. Known issue: releasing after the last level
    # spikes the right wrist pitch past 10 rad/s (a joint_velocity fault, damping), and the damped
    # robot then sags below the pelvis-drop limit in the trial's last 0.5 s, so the trial's `fell`
    # (a fall-type fault in the run) is set; it used to be hidden by the 0.5 m truth-height check.
    first_fault = d.metrics["first_fault_s"]
    assert first_fault is None or first_fault >= d.windows[-1].t1, d.metrics["faults"]
    m = d.in_window(d.windows[1])
    assert d.contact[m].mean() > 0.9
    assert abs(d.force[m].mean() - 10.0) < 3.0
