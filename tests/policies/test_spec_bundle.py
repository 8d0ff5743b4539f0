"""SHS-143 bundles through the spec path: the same observation, actions and targets as the
dual-policy controller, tick by tick, and every bundle refusal kept."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.robot.description import NUM_JOINTS
from hal.types import RobotState
from policies.bundle import ObservationSizeError, load_bundle
from policies.bundle_spec import bundle_spec, spec_from_bundle
from policies.controller import ControllerContext, TaskCommand
from policies.dual_policy import DualPolicyController
from policies.importers import load_policy
from policies.observation import OBS_SIZE
from policies.spec_policy import SpecPolicyController
from policies.terms import TaskReference

from .conftest import edit_manifest

CTX = ControllerContext(working_side="right", control_dt=0.02)


def _states(desc, n: int, seed: int = 0) -> list[RobotState]:
    """A wandering but plausible state sequence: joints around the stand, a tilting IMU."""
    rng = np.random.default_rng(seed)
    q0 = desc.keyframe_q()
    out = []
    for k in range(n):
        yaw, pitch = 0.3 + 0.01 * k, 0.05 * math.sin(0.2 * k)
        qw = np.array(
            [
                math.cos(yaw / 2) * math.cos(pitch / 2),
                -math.sin(yaw / 2) * math.sin(pitch / 2),
                math.cos(yaw / 2) * math.sin(pitch / 2),
                math.sin(yaw / 2) * math.cos(pitch / 2),
            ]
        )
        out.append(RobotState(
            stamp=0.02 * k, tick=20 * k, q=q0 + 0.05 * rng.standard_normal(NUM_JOINTS),
            dq=0.3 * rng.standard_normal(NUM_JOINTS), tau_est=np.zeros(NUM_JOINTS),
            temperature=np.full((NUM_JOINTS, 2), 30.0), imu_quat=qw / np.linalg.norm(qw),
            imu_gyro=0.2 * rng.standard_normal(3), imu_acc=np.array([0.0, 0.0, 9.81]),
        ))  # fmt: skip
    return out


def test_a_bundle_as_a_spec_builds_the_same_observation_and_targets(synthetic_bundle, desc):
    bundle = load_bundle(synthetic_bundle)
    dual = DualPolicyController(bundle)
    spec = bundle_spec(bundle)
    assert [n.spec.name for n in spec.networks] == ["arm", "body"]
    assert [n.input_size for n in spec.networks] == [OBS_SIZE, OBS_SIZE]
    cal = dual.config.calibration.support
    ctrl = SpecPolicyController(
        spec,
        TaskReference(
            k_star=dual.k_star,
            support_normal_H=np.array(cal.n),
            surface_distance=cal.distance,
            pelvis_ref_H=dual.k_star[:3].copy(),
        ),
    )
    states = _states(desc, 40)
    dual.reset(states[0], CTX)
    ctrl.reset(states[0], CTX)
    for k, st in enumerate(states):
        cmd = (
            None
            if k < 10
            else TaskCommand(t=0.02 * k, p_hand_H=np.array([0.45, -0.2, 1.0 + 0.001 * k]), force=float(k))
        )
        t_dual = dual.step(st, cmd)
        t_spec = ctrl.step(st, cmd)
        for n in ctrl.networks:
            np.testing.assert_allclose(
                n.input[0],
                dual.observation.astype(np.float32),
                rtol=0,
                atol=1e-6,
                err_msg=f"tick {k}, {n.net.spec.name}",
            )
        np.testing.assert_array_equal(t_spec.q, t_dual.q)
        np.testing.assert_array_equal(t_spec.kp, t_dual.kp)
        np.testing.assert_array_equal(t_spec.kd, t_dual.kd)


def test_the_bundle_refusals_hold_through_the_spec_path(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["observation"].update(size=142))
    with pytest.raises(ObservationSizeError, match=r"observation\.size"):
        load_policy(bundle_copy)


def test_a_bundle_directory_loads_as_a_spec(synthetic_bundle):
    spec = spec_from_bundle(synthetic_bundle)
    assert spec.needs_task
    assert load_policy(synthetic_bundle).spec == spec.spec
