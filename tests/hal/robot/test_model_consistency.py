"""The MuJoCo and Pinocchio models are built from one description and must agree exactly."""

from __future__ import annotations

import json
from importlib import resources

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hal.robot.description import NUM_JOINTS, RobotDescription
from hal.robot.mujoco_model import build_robot_spec
from hal.sim.scene import SceneConfig, build_scene

FACTS = json.loads(resources.files("hal.robot").joinpath("data/g1_29dof.json").read_text())


@pytest.fixture(scope="module")
def mj(desc: RobotDescription) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = build_robot_spec(desc).compile()
    return model, mujoco.MjData(model)


def _random_config(desc: RobotDescription, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = rng.uniform(desc.q_lower, desc.q_upper)
    base = rng.normal(size=3)
    quat = rng.normal(size=4)
    return q, base, quat / np.linalg.norm(quat)


@pytest.mark.parametrize("seed", range(10))
def test_body_and_site_poses_agree(desc, kin, mj, seed):
    model, data = mj
    q, base, quat = _random_config(desc, np.random.default_rng(seed))
    data.qpos[:] = np.concatenate([base, quat, q])
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    q_pin = kin.pin_q(q, base, quat)
    kin.forward(q_pin)
    for b in range(1, model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        T = kin.frame_pose(name)
        np.testing.assert_allclose(T.translation, data.xpos[b], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(T.rotation, data.xmat[b].reshape(3, 3), atol=1e-6, err_msg=name)
    for s in range(model.nsite):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, s)
        T = kin.frame_pose(name)
        np.testing.assert_allclose(T.translation, data.site_xpos[s], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(T.rotation, data.site_xmat[s].reshape(3, 3), atol=1e-6, err_msg=name)
    np.testing.assert_allclose(kin.com(q_pin), data.subtree_com[1], atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_mass_matrix_agrees(desc, kin, mj, seed):
    """Same inertials and armature: the joint-space inertia must match too (joint block)."""
    model, data = mj
    q, base, quat = _random_config(desc, np.random.default_rng(100 + seed))
    data.qpos[:] = np.concatenate([base, quat, q])
    mujoco.mj_forward(model, data)
    M_mj = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M_mj)
    M_pin = pin.crba(kin.model, kin.data, kin.pin_q(q, base, quat))
    M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
    # Free-flyer velocities differ in frame convention; the joint block does not.
    np.testing.assert_allclose(M_pin[6:, 6:], M_mj[6:, 6:], atol=1e-6)


def test_total_mass(desc, kin, mj):
    model, _ = mj
    assert kin.total_mass() == pytest.approx(FACTS["total_mass_kg"], abs=1e-3)
    assert float(model.body_mass.sum()) == pytest.approx(kin.total_mass(), abs=1e-6)
    assert desc.total_mass_kg == pytest.approx(33.3411)


def test_joint_order_is_unitree_motor_order(desc):
    facts = sorted(FACTS["actuators"]["joints"], key=lambda j: j["motor_index"])
    assert desc.joint_names == tuple(j["name"] for j in facts)
    assert len(desc.joint_names) == NUM_JOINTS
    assert desc.joint_names[0] == "left_hip_pitch_joint"
    assert desc.joint_names[12] == "waist_yaw_joint"
    assert desc.joint_names[22] == "right_shoulder_pitch_joint"


def test_limits_efforts_gains_pinned_to_facts(desc, mj, kin):
    model, _ = mj
    ranges = {j["name"]: j["range"] for b in FACTS["bodies"] for j in b["joints"] if j["type"] == "hinge"}
    for i, act in enumerate(sorted(FACTS["actuators"]["joints"], key=lambda j: j["motor_index"])):
        name = act["name"]
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        np.testing.assert_allclose(model.jnt_range[jid], ranges[name], err_msg=name)  # radians, not degrees
        np.testing.assert_allclose([desc.q_lower[i], desc.q_upper[i]], ranges[name])
        assert model.actuator_forcerange[i].tolist() == [-act["effort_limit_nm"], act["effort_limit_nm"]]
        assert model.dof_armature[model.jnt_dofadr[jid]] == pytest.approx(act["armature_kgm2"])
        assert desc.reference_kp[i] == act["reference_kp"]
        assert desc.reference_kd[i] == act["reference_kd"]
        pin_id = kin.model.getJointId(name)
        assert kin.model.effortLimit[kin.model.joints[pin_id].idx_v] == act["effort_limit_nm"]
    # A few numbers pinned by hand, so a changed data file cannot pass silently.
    knee = desc.joint_index("left_knee_joint")
    ankle = desc.joint_index("right_ankle_pitch_joint")
    wrist = desc.joint_index("right_wrist_yaw_joint")
    assert desc.effort_limit[knee] == 139.0 and desc.effort_limit[ankle] == 50.0 and desc.effort_limit[wrist] == 5.0
    assert desc.reference_kp[ankle] == pytest.approx(28.501246)
    assert desc.q_upper[knee] == pytest.approx(2.8798)


def test_reference_gains_follow_from_armature(desc):
    """kp = armature * (2 pi 10 Hz)^2, kd = 2 * 2.0 * armature * 2 pi 10 Hz (the data file's note)."""
    w = 2 * np.pi * 10.0
    np.testing.assert_allclose(desc.reference_kp, desc.armature * w**2, rtol=1e-5)
    np.testing.assert_allclose(desc.reference_kd, 4.0 * desc.armature * w, rtol=1e-5)


def test_pd_actuator_realises_the_pd_law(desc):
    """ctrl = kp q* + kd dq* + tau_ff with bias (0, -kp, -kd) gives the motor-driver PD law."""
    model = build_scene(desc, SceneConfig()).compile()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    data.qpos[7:] = rng.uniform(desc.q_lower, desc.q_upper) * 0.3
    data.qvel[6:] = rng.normal(size=NUM_JOINTS) * 0.1
    kp, kd = desc.reference_kp, desc.reference_kd
    q_d, tau_ff = np.zeros(NUM_JOINTS), rng.normal(size=NUM_JOINTS)
    data.ctrl[:] = kp * q_d + tau_ff
    mujoco.mj_forward(model, data)
    expected = np.clip(kp * (q_d - data.qpos[7:]) - kd * data.qvel[6:] + tau_ff, -desc.effort_limit, desc.effort_limit)
    np.testing.assert_allclose(data.actuator_force, expected, atol=1e-9)


def test_hand_split_keeps_mass_and_adds_ft_flange(desc, kin):
    hand = desc.body("right_hand_link")
    assert hand.inertial is None and hand.joint is None and hand.parent == "right_wrist_yaw_link"
    assert {s.name for s in hand.sites} == {"right_palm", "right_wrist_ft"}
    assert kin.model.existFrame("right_wrist_ft")
