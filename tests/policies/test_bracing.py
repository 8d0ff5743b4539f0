"""Bracing controller: unit checks and hardware-in-the-loop-style runs against the sim."""

from __future__ import annotations

import numpy as np
import pytest

from hal.mathutil import smoothstep
from hal.robot.description import default_description, quat_to_matrix
from policies.bracing import BracingConfig, hand_tip, remove_yaw
from policies.wbkr import yaw_of
from shs_runtime.eval.experiments import TrialSpec, run_trial


def test_hand_tip_is_the_distal_cap() -> None:
    tip = hand_tip(default_description(), "right")
    assert tip.radius == pytest.approx(0.035)
    assert tip.offset[0] > 0.08  # towards the knuckles
    assert np.linalg.norm(tip.push_axis) == pytest.approx(1.0)


def test_yaw_helpers() -> None:
    q = np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)])
    assert yaw_of(quat_to_matrix(q)) == pytest.approx(0.4)
    assert yaw_of(quat_to_matrix(remove_yaw(q, 0.4))) == pytest.approx(0.0, abs=1e-12)
    assert smoothstep(0.0) == 0.0 and smoothstep(1.0) == 1.0 and smoothstep(0.5) == pytest.approx(0.5)


def test_config_validation_names_the_key() -> None:
    from hal.errors import ConfigError

    with pytest.raises(ConfigError, match="force_rate"):
        BracingConfig(force_rate=0.0).validate("test")


@pytest.mark.slow
def test_braced_robot_holds_40n_at_the_centre_for_5s() -> None:
    spec = TrialSpec(
        experiment="exp1",
        controller="bracing",
        position="C",
        levels=(0.0, 40.0, 40.0, 40.0),
        hold=2.5,
        settle=0.0,
        seed=3,
    )
    d = run_trial(spec)
    assert not d.fell
    w0, w1 = d.windows[1], d.windows[3]
    m = (d.t >= w0.t0 + 1.0) & (d.t < w1.t1)  # 6.5 s at 40 N, after the 0.5 s force ramp
    assert d.contact[m].all(), "lost contact"
    assert abs(d.force[m].mean() - 40.0) < 3.0
    assert d.force[m].std() < 2.0
    # No slipping: the hand stays on its target within a centimetre.
    tang = d.p_hand[m] - d.p_target[m]
    tang -= np.outer(tang @ d.normal_H, d.normal_H)
    assert np.linalg.norm(tang, axis=1).max() < 0.01


@pytest.mark.slow
def test_figure_eight_at_25n_keeps_contact() -> None:
    d = run_trial(TrialSpec(experiment="exp2", controller="bracing", force=25.0, seed=4, cycles=4))
    assert not d.fell
    assert d.metrics["has_window"]
    # Contact throughout the steady-state window W (cycles 2-4), in the sense of the paper's
    # sim criterion: the stable-contact window never ends, i.e. contact is never lost for more
    # than 0.1 s (stick-slip makes the hand hop for a few ticks at a time).
    m = d.in_window(d.windows[0])
    c, t = d.contact[m], d.t[m]
    lost = np.flatnonzero(~c)
    longest, run = 0.0, 0
    for k in range(len(lost)):
        run = run + 1 if k > 0 and lost[k] == lost[k - 1] + 1 else 1
        longest = max(longest, run * float(np.median(np.diff(t))))
    assert longest <= 0.1, f"contact lost for {longest:.2f} s"
    assert d.metrics["contact_fraction"] > 0.8
