"""SHS-143 bundles through the spec path: the same observation, actions and targets as the
dual-policy controller, tick by tick, and every bundle refusal kept."""

from __future__ import annotations

import math

import numpy as np
import onnxruntime as ort
import pytest

from hal.robot.description import NUM_JOINTS
from hal.robot.pinocchio_model import RobotKinematics
from hal.types import RobotState
from policies.bundle import ObservationSizeError, load_bundle
from policies.bundle_spec import bundle_spec, spec_from_bundle
from policies.controller import ControllerContext, TaskCommand
from policies.dual_policy import DualPolicyController
from policies.importers import load_policy
from policies.observation import OBS_SIZE, ObservationBuilder
from policies.wbkr import K_T_SIZE, Wbkr, k_part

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


def test_a_bundle_through_the_spec_path_matches_the_reference_observation_and_mapping(synthetic_bundle, desc):
    """The dual-policy controller (the bundle's spec, run by the spec engine) against the SHS-143
    reference: `ObservationBuilder`, both actors run directly, q* = q0 + scale * clip(a)."""
    bundle = load_bundle(synthetic_bundle)
    dual = DualPolicyController(bundle)
    spec = bundle_spec(bundle)
    assert [n.spec.name for n in spec.networks] == ["arm", "body"]
    assert [n.input_size for n in spec.networks] == [OBS_SIZE, OBS_SIZE]
    assert len(dual.inputs) == 1  # both actors read one o_t, built once
    kin = RobotKinematics.build(desc)
    ref = ObservationBuilder(
        Wbkr(kin, "right", bundle.manifest.observation.wbkr_frames),
        bundle.obs_joint_idx,
        bundle.q0[bundle.obs_joint_idx],
    )
    sessions = {
        a: ort.InferenceSession(str(bundle.actor_path(a)), providers=["CPUExecutionProvider"]) for a in ("arm", "body")
    }
    cal = dual.config.calibration.support
    states = _states(desc, 40)
    dual.reset(states[0], CTX)
    heading = ref.wbkr.heading_from_imu(states[0].imu_quat)
    ref.activate(heading, dual.k_star, np.array(cal.n), cal.distance)
    kt = np.zeros(K_T_SIZE)
    ref.wbkr.measured(states[0].q, states[0].imu_quat, heading, kt)
    hand = kt[k_part("r_w_hand")] + kt[k_part("s")]
    prev = np.zeros(NUM_JOINTS)
    clip = bundle.manifest.action.clip
    for k, st in enumerate(states):
        cmd = None
        force = 0.0
        if k >= 10:
            hand = np.array([0.45, -0.2, 1.0 + 0.001 * k])
            force = float(k)
            cmd = TaskCommand(t=0.02 * k, p_hand_H=hand, force=force)
        t_dual = dual.step(st, cmd)
        obs = ref.build(st, hand, force, prev).copy()
        np.testing.assert_allclose(dual.observation, obs, rtol=0, atol=1e-12, err_msg=f"tick {k}")
        a = np.concatenate(
            [sessions[n].run(None, {"obs": obs[None].astype(np.float32)})[0][0] for n in ("arm", "body")]
        )
        if clip is not None:
            a = np.clip(a, -clip, clip)
        q = bundle.q0.copy()
        q[bundle.action_joint_idx] = (
            bundle.q0[bundle.action_joint_idx] + bundle.action_scale[bundle.action_joint_idx] * a
        )
        np.testing.assert_allclose(t_dual.q, q, rtol=0, atol=1e-6, err_msg=f"tick {k}")
        np.testing.assert_array_equal(t_dual.kp, bundle.kp)
        prev = a


def test_the_bundle_refusals_hold_through_the_spec_path(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["observation"].update(size=142))
    with pytest.raises(ObservationSizeError, match=r"observation\.size"):
        load_policy(bundle_copy)


def test_a_bundle_directory_loads_as_a_spec(synthetic_bundle):
    spec = spec_from_bundle(synthetic_bundle)
    assert spec.needs_task
    assert load_policy(synthetic_bundle).spec == spec.spec
