"""The dual-policy controller: one observation, two actors, mapping by name, feedback, reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.surfaces import SurfaceCalibration, SurfacePlane
from hal.errors import ConfigError
from hal.robot.description import NUM_JOINTS
from hal.types import RobotState
from policies.bundle import PolicyOutputError, load_bundle
from policies.controller import Controller, ControllerContext, TaskCommand
from policies.dual_policy import DualPolicyConfig, DualPolicyController, SupportReference
from policies.export import default_manifest, make_nan_on_upright_bundle, mlp_to_onnx, random_mlp, write_bundle
from policies.observation import SLICES
from policies.task import SceneSurfaces, check_runtime_match, policy_for_scene
from policies.wbkr import reference_wbkr_from_joints

from .conftest import constant_bundle


def _state(desc, yaw: float = 0.0, q=None) -> RobotState:
    return RobotState(
        stamp=0.0,
        tick=0,
        q=desc.keyframe_q() if q is None else q,
        dq=np.zeros(NUM_JOINTS),
        tau_est=np.zeros(NUM_JOINTS),
        temperature=np.full((NUM_JOINTS, 2), 30.0),
        imu_quat=np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]),
        imu_gyro=np.zeros(3),
        imu_acc=np.array([0.0, 0.0, 9.81]),
    )


CTX = ControllerContext(working_side="right", control_dt=0.02)


def test_is_a_controller(synthetic_bundle):
    c = DualPolicyController(load_bundle(synthetic_bundle))
    assert isinstance(c, Controller) and c.name == "policy"


def test_constant_actions_map_by_name_into_motor_order(tmp_path, desc):
    """q* = q0 + scale * a with a_t = [a_w, a_b] in the manifest's (non-motor) joint order."""
    a_arm = np.linspace(-0.5, 0.5, 7)
    a_body = np.linspace(-1.0, 1.0, 22)
    obs_order = list(reversed(desc.joint_names))
    path = constant_bundle(
        tmp_path / "b", a_arm, a_body, observation_joint_names=obs_order, action_scale=0.2, action_clip=0.8
    )
    bundle = load_bundle(path)
    c = DualPolicyController(bundle)
    st = _state(desc)
    c.reset(st, CTX)
    t = c.step(st, TaskCommand(t=0.0, p_hand_H=np.array([0.5, -0.2, 1.0]), force=10.0))
    a = np.clip(np.concatenate([a_arm, a_body]), -0.8, 0.8)  # clip applies
    names = list(bundle.manifest.actors.arm.joint_names + bundle.manifest.actors.body.joint_names)
    q0 = desc.keyframe_q()
    for k, n in enumerate(names):
        j = desc.joint_index(n)
        assert t.q[j] == pytest.approx(q0[j] + 0.2 * a[k], abs=1e-6), n
    np.testing.assert_allclose(t.kp, bundle.kp)
    np.testing.assert_allclose(t.kd, bundle.kd)
    np.testing.assert_allclose(t.tau_ff, 0.0)
    # a_{t-1} is fed back: the next observation carries the (clipped) action
    c.step(st, None)
    np.testing.assert_allclose(c.observation[SLICES["prev_action"].offset :][:29], a, atol=1e-6)
    # q - q0 uses the observation order
    np.testing.assert_allclose(c.builder.slice("joint_pos_rel"), 0.0, atol=1e-12)


def test_reset_zeroes_previous_action_and_latches_heading(tmp_path, desc):
    path = constant_bundle(tmp_path / "b", np.full(7, 0.1), np.full(22, 0.1))
    c = DualPolicyController(load_bundle(path))
    c.reset(_state(desc), CTX)
    c.step(_state(desc), None)
    c.step(_state(desc), None)
    assert np.abs(c.observation[64:93]).max() > 0.05
    c.reset(_state(desc, yaw=1.2), CTX)
    assert c.heading.yaw == pytest.approx(1.2)
    np.testing.assert_allclose(c.observation[64:93], 0.0)  # a_{-1} = 0 at activation
    c.step(_state(desc, yaw=1.2), None)
    # first observation after activation: a_{-1} = 0 again
    np.testing.assert_allclose(c.builder.slice("prev_action"), 0.0)


def test_observation_slices_at_activation(tmp_path, desc, kin):
    path = constant_bundle(tmp_path / "b", np.zeros(7), np.zeros(22))
    sup = SupportReference(base_quat_wxyz=(math.cos(0.1), 0.0, math.sin(0.1), 0.0))  # 0.2 rad lean
    cal = SurfaceCalibration(support_surface=SurfacePlane(normal_H=(-1.0, 0.0, 0.0), distance_m=0.42))
    cfg = DualPolicyConfig(calibration=cal, support=sup)
    c = DualPolicyController(load_bundle(path), cfg)
    st = _state(desc, yaw=0.5)
    c.reset(st, CTX)
    c.step(st, TaskCommand(t=0.0, p_hand_H=np.array([0.5, -0.2, 1.0]), force=20.0))
    k_star = reference_wbkr_from_joints(kin, desc.keyframe_q(), np.array(sup.base_quat_wxyz))
    np.testing.assert_allclose(c.builder.slice("k_star"), k_star, atol=1e-12)
    np.testing.assert_allclose(c.builder.slice("hand_target_rel_pelvis"), np.array([0.5, -0.2, 1.0]) - k_star[:3])
    assert c.builder.slice("hand_target_force")[0] == 20.0
    assert c.builder.slice("surface_distance")[0] == 0.42
    # with no task command the working hand is asked to stay where it was at activation
    c.reset(st, CTX)
    c.step(st, None)
    k_t = c.builder.slice("k_t")
    hand_H = k_t[18:21] + k_t[0:3]  # r_w,hand + s: the foot midpoint is the {H} origin
    np.testing.assert_allclose(c.builder.slice("hand_target_rel_pelvis"), hand_H - k_star[:3], atol=1e-12)
    assert c.builder.slice("hand_target_force")[0] == 0.0


def test_normaliser_is_applied_per_actor(tmp_path, desc):
    rng = np.random.default_rng(0)
    mean_b, std_b = rng.normal(size=143), rng.uniform(0.5, 2.0, 143)
    manifest = default_manifest(normalizers={"body": (mean_b, std_b), "arm": (np.zeros(143), np.ones(143))})
    models = {
        "arm": mlp_to_onnx(random_mlp(rng, 143, 7, (8,))),
        "body": mlp_to_onnx(random_mlp(rng, 143, 22, (8,))),
    }
    c = DualPolicyController(load_bundle(write_bundle(tmp_path / "b", manifest, models)))
    st = _state(desc)
    c.reset(st, CTX)
    c.step(st, None)
    np.testing.assert_allclose(c.body.input[0], (c.observation - mean_b) / std_b, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(c.arm.input[0], c.observation, rtol=1e-6, atol=1e-6)


def test_non_finite_action_raises_naming_the_file(tmp_path, desc):
    c = DualPolicyController(load_bundle(make_nan_on_upright_bundle(tmp_path / "b")))
    c.reset(_state(desc), CTX)
    with pytest.raises(PolicyOutputError, match=r"arm\.onnx: non-finite action for right_shoulder_pitch_joint"):
        c.step(_state(desc), None)


def test_working_side_or_rate_mismatch_faults_at_the_first_step(synthetic_bundle, desc):
    c = DualPolicyController(load_bundle(synthetic_bundle))
    c.reset(_state(desc), ControllerContext(working_side="left", control_dt=0.02))
    with pytest.raises(ConfigError, match="working_side"):
        c.step(_state(desc), None)
    c.reset(_state(desc), ControllerContext(working_side="right", control_dt=0.01))
    with pytest.raises(ConfigError, match=r"rates\.policy_hz"):
        c.step(_state(desc), None)
    c.reset(_state(desc), CTX)
    c.step(_state(desc), None)


def test_runtime_match_is_checked_before_motion(synthetic_bundle):
    b = load_bundle(synthetic_bundle)
    with pytest.raises(ConfigError, match="working side"):
        check_runtime_match(b, working_side="left", control_dt=0.02, pd_period=0.005)
    with pytest.raises(ConfigError, match="policy rate"):
        check_runtime_match(b, working_side="right", control_dt=0.025, pd_period=0.005)
    with pytest.raises(ConfigError, match="PD rate"):
        check_runtime_match(b, working_side="right", control_dt=0.02, pd_period=0.004)


def test_policy_for_scene_builds_task_and_calibration(synthetic_bundle):
    # The robot stands at x = 1 facing -x; the panels at x = 0.5 face it (+x normals).
    scene = SceneSurfaces(
        task_center=(0.5, -0.2, 1.0),
        task_normal=(1.0, 0.0, 0.0),
        support_center=(0.5, 0.35, 1.0),
        support_normal=(1.0, 0.0, 0.0),
        start_xy=(1.0, 0.0),
        start_yaw=math.pi,
    )
    c, task = policy_for_scene(synthetic_bundle, scene, working_side="right", control_dt=0.02, pd_period=0.005)
    np.testing.assert_allclose(task.p_hand_H, (0.5, 0.2, 1.0), atol=1e-12)  # ahead, to the right
    np.testing.assert_allclose(task.normal_H, (-1.0, 0.0, 0.0), atol=1e-12)
    cal = c.config.calibration
    assert cal.support_surface.distance == pytest.approx(0.5)
    np.testing.assert_allclose(cal.support_surface.normal_H, (-1.0, 0.0, 0.0), atol=1e-12)
    cmd = task(1.0)
    assert cmd.force == 15.0 and cmd.t == 1.0
    behind = SceneSurfaces(
        task_center=(0.5, -0.2, 1.0),
        task_normal=(-1.0, 0.0, 0.0),
        support_center=(0.5, 0.35, 1.0),
        support_normal=(-1.0, 0.0, 0.0),
        start_xy=(1.0, 0.0),
    )
    with pytest.raises(ConfigError, match="behind the support surface"):
        policy_for_scene(synthetic_bundle, behind, working_side="right", control_dt=0.02, pd_period=0.005)


def test_step_latency_is_recorded(synthetic_bundle, desc):
    c = DualPolicyController(load_bundle(synthetic_bundle))
    c.reset(_state(desc), CTX)
    for _ in range(5):
        c.step(_state(desc), None)
    rep = c.report()
    assert rep["ticks"] == 5
    assert set(rep["latency_us"]) == {"observation", "arm", "body", "step"}
    assert all(v["p50_us"] > 0 for v in rep["latency_us"].values())
    assert len(rep["action_range"]) == 29


def test_onnxruntime_refusing_a_graph_is_a_bundle_error_naming_the_file(synthetic_bundle, monkeypatch):
    # ONNX Runtime's own exception types are not public API: whatever it raises is named and chained.
    import onnxruntime as ort

    from policies.bundle import OnnxSignatureError

    class OrtFail(Exception):  # noqa: N818 - named like onnxruntime's private pybind exception types
        pass

    def refuse(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise OrtFail("[ONNXRuntimeError] : 1 : FAIL : Load model failed\nsecond line")

    bundle = load_bundle(synthetic_bundle)
    monkeypatch.setattr(ort, "InferenceSession", refuse)
    with pytest.raises(OnnxSignatureError, match=r"cannot load the model: OrtFail: \[ONNXRuntimeError\]") as exc:
        DualPolicyController(bundle)
    assert str(exc.value.source).endswith("arm.onnx") and exc.value.key == "graph"
    assert "second line" not in str(exc.value) and isinstance(exc.value.__cause__, OrtFail)
