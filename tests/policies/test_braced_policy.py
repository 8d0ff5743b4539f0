"""`BracedPolicyController`: the bracing controller until braced, then the dual policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from policies.braced_policy import APPROACH_CONFIG, BRACED_PHASES, BracedPolicyController
from policies.bracing import BracingController
from policies.bundle import load_bundle
from policies.controller import ControllerContext, TaskCommand
from policies.dual_policy import DualPolicyConfig, DualPolicyController, SupportReference
from shs_runtime.eval.experiments import bundled_region, make_controller, support_reference, surface_calibration

from .conftest import constant_bundle, edit_manifest
from .test_bracing_state import _states


def _composite(bundle: Path) -> BracedPolicyController:
    reg = bundled_region("T1")
    ref = support_reference(reg, "shs")
    cal = surface_calibration(reg, ref.foot_midpoint_world)
    policy = DualPolicyController(load_bundle(bundle), DualPolicyConfig(
        calibration=cal, support=SupportReference(joint_q=tuple(float(v) for v in ref.q_support))))
    return BracedPolicyController(BracingController(ref, cal, APPROACH_CONFIG), policy)


def test_the_policy_takes_over_at_the_first_braced_tick(tmp_path: Path) -> None:
    a_arm, a_body = np.full(7, 0.3), np.full(22, -0.2)
    ctrl = _composite(constant_bundle(tmp_path / "b", a_arm, a_body))
    states = list(_states(ctrl.approach, 170))
    ctrl.reset(states[0], ControllerContext(control_dt=0.02, working_side="right"))
    own = np.array(ctrl.policy.bundle.q0, dtype=float)
    for n, a in zip(ctrl.policy.networks, (a_arm, a_body), strict=True):
        own[n.net.action_idx] = n.net.action_offset + n.net.action_scale * a
    command = TaskCommand(t=0.0, p_hand_H=np.asarray(ctrl.approach.work_centre_H), force=20.0,
                          normal_H=np.asarray(ctrl.approach.cal_task.n))
    before = after = 0
    for i, state in enumerate(states):
        q = np.asarray(ctrl.step(state, command if i >= 150 else None).q)
        if ctrl.braced_at is None:
            before += 1
            assert ctrl.approach.phase not in BRACED_PHASES
            assert not np.allclose(q, own)
            for n in ctrl.policy.networks:  # a_{t-1}: the executed targets' action
                np.testing.assert_allclose(n.net.action_offset + n.net.action_scale * n.action, q[n.net.action_idx],
                                           atol=1e-5)
        else:
            after += 1
            np.testing.assert_allclose(q, own, atol=1e-5)
    assert before > 50 and after > 10


def test_a_bundle_trained_to_take_over_braced_runs_that_way(tmp_path: Path) -> None:
    plain = constant_bundle(tmp_path / "plain", np.zeros(7), np.zeros(22))
    ctrl, _, _ = make_controller("policy", "T1", str(plain))
    assert isinstance(ctrl, DualPolicyController)
    braced = constant_bundle(tmp_path / "braced", np.zeros(7), np.zeros(22))
    edit_manifest(braced, lambda m: m.__setitem__("provenance", {"takes_over": "braced"}))
    ctrl, _, ready = make_controller("policy", "T1", str(braced))
    assert isinstance(ctrl, BracedPolicyController) and ready == APPROACH_CONFIG.ready_time
