"""Property tests of the command sanitiser: any input -> rejected (None) or a finite command
within every bound and rate-limited against the previous one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hal.robot.description import NUM_JOINTS, default_description
from hal.types import JointTargets
from safety.command import CommandSanitiser

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf - inf in the inputs, on purpose

DESC = default_description()
MARGIN, STEP, GAIN = 0.02, 0.05, 25.0

anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
vec = hnp.arrays(np.float64, NUM_JOINTS, elements=anything)
finite = hnp.arrays(np.float64, NUM_JOINTS, elements=st.floats(-1e6, 1e6))


def _sanitiser() -> CommandSanitiser:
    return CommandSanitiser(DESC, limit_margin=MARGIN, max_step=STEP, max_gain_scale=GAIN)


def _check_bounds(c) -> None:  # type: ignore[no-untyped-def]
    assert c.is_finite()
    assert np.all(c.q >= DESC.q_lower + MARGIN - 1e-12) and np.all(c.q <= DESC.q_upper - MARGIN + 1e-12)
    assert np.all(np.abs(c.dq) <= DESC.velocity_limit)
    assert np.all(np.abs(c.tau_ff) <= DESC.effort_limit)
    assert np.all((c.kp >= 0) & (c.kp <= DESC.reference_kp * GAIN))
    assert np.all((c.kd >= 0) & (c.kd <= DESC.reference_kd * GAIN))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(vec, vec, vec, vec, vec), min_size=1, max_size=8), st.none() | finite)
def test_any_input_is_rejected_or_finite_bounded_and_rate_limited(seq, seed_q):
    s = _sanitiser()
    s.reset(seed_q)
    prev = s.last_q
    for q, dq, kp, kd, tau in seq:
        t = JointTargets(q=q, kp=kp, kd=kd, tau_ff=tau, dq=dq)
        c = s.command(t)
        if not t.is_finite():
            assert c is None  # rejected as a whole, never clipped into a number
            continue
        if c is None:
            continue  # finite but summing to inf (|x| ~ 1e308): rejected, also safe
        _check_bounds(c)
        if prev is not None:
            assert np.abs(c.q - prev).max() <= STEP + 1e-12
        prev = c.q


@settings(max_examples=200, deadline=None)
@given(finite, finite)
def test_rate_limit_reaches_any_reachable_goal_without_overshoot(start, goal):
    s = _sanitiser()
    s.reset(start)
    lo, hi = DESC.q_lower + MARGIN, DESC.q_upper - MARGIN
    target = np.clip(goal, lo, hi)
    z = np.zeros(NUM_JOINTS)
    c = None
    for _ in range(int(np.ceil((hi - lo).max() / STEP)) + 2):
        c = s.command(JointTargets(q=goal, kp=z, kd=z))
        assert c is not None
    np.testing.assert_allclose(c.q, target, atol=1e-9)


def test_same_targets_object_reuses_the_command():
    s = _sanitiser()
    hold = JointTargets(q=DESC.keyframe_q("knees_bent_stand"), kp=DESC.reference_kp, kd=DESC.reference_kd)
    a = s.command(hold)
    assert s.command(hold) is a


def test_nan_never_passes_through_clip():
    s = _sanitiser()
    q = np.zeros(NUM_JOINTS)
    q[7] = np.nan
    assert s.command(JointTargets(q=q, kp=np.zeros(NUM_JOINTS), kd=np.zeros(NUM_JOINTS))) is None
