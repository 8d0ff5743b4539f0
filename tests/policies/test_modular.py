"""Modular baseline: stays upright pushing at 10 N (HIL-style, sim)."""

from __future__ import annotations

import pytest

from shs_runtime.eval.experiments import TrialSpec, run_trial


@pytest.mark.slow
def test_modular_stays_upright_at_10n() -> None:
    d = run_trial(
        TrialSpec(experiment="exp1", controller="modular", position="C", levels=(0.0, 10.0), hold=3.0, seed=5)
    )
    assert not d.fell
    m = d.in_window(d.windows[1])
    assert d.contact[m].mean() > 0.9
    assert abs(d.force[m].mean() - 10.0) < 3.0
