"""WBKR (paper Sec. III-C): hand-computed values, invariances, measured vs full, vs MuJoCo."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.errors import UnknownNameError
from hal.robot.description import NUM_JOINTS, RobotDescription, quat_to_matrix
from hal.robot.pinocchio_model import RobotKinematics
from hal.sim.backend import SimBackend, SimConfig
from policies.wbkr import (
    K_STAR_PARTS,
    K_STAR_SIZE,
    K_T_PARTS,
    K_T_SIZE,
    HeadingFrame,
    KeypointFrames,
    Wbkr,
    quat_matrix_into,
    reference_wbkr,
    reference_wbkr_from_joints,
    rot_z,
    yaw_of,
)


def _T(pos, quat_wxyz=(1.0, 0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(quat_wxyz, dtype=float))
    T[:3, 3] = pos
    return T


def _chain(*links) -> np.ndarray:
    """Origin of the last frame of a chain of (pos, quat) body offsets, all joints at zero."""
    T = np.eye(4)
    for link in links:
        T = T @ _T(*link)
    return T[:3, 3]


# Body offsets typed from hal/robot/data/g1_29dof.json (parent frame, pos + quat).
HIP_PITCH = {"left": ((0.0, 0.064452, -0.1027),), "right": ((0.0, -0.064452, -0.1027),)}
HIP_ROLL = {
    "left": ((0.0, 0.052, -0.030465), (0.996179, 0.0, -0.087339, 0.0)),
    "right": ((0.0, -0.052, -0.030465), (0.996179, 0.0, -0.087339, 0.0)),
}
HIP_YAW = ((0.025001, 0.0, -0.12412),)
KNEE = {
    "left": ((-0.078273, 0.002149, -0.17734), (0.996179, 0.0, 0.087339, 0.0)),
    "right": ((-0.078273, -0.002149, -0.17734), (0.996179, 0.0, 0.087339, 0.0)),
}
ANKLE_PITCH = {"left": ((0.0, -9.4e-05, -0.30001),), "right": ((0.0, 9.4e-05, -0.30001),)}
ANKLE_ROLL = ((0.0, 0.0, -0.017558),)
SOLE = ((0.04, 0.0, -0.037),)
WAIST_ROLL = ((-0.003964, 0.0, 0.044),)
SHOULDER_PITCH = {
    "left": ((0.003956, 0.10022, 0.24778), (0.990264, 0.139201, 1.4e-05, -9.9e-05)),
    "right": ((0.003956, -0.10021, 0.24778), (0.990264, -0.139201, 1.4e-05, 9.9e-05)),
}
SHOULDER_ROLL = {
    "left": ((0.0, 0.038, -0.013831), (0.990268, -0.139172, 0.0, 0.0)),
    "right": ((0.0, -0.038, -0.013831), (0.990268, 0.139172, 0.0, 0.0)),
}
SHOULDER_YAW = {"left": ((0.0, 0.00624, -0.1032),), "right": ((0.0, -0.00624, -0.1032),)}
ELBOW = ((0.015783, 0.0, -0.080518),)
# elbow -> wrist roll (0.1, +-0.001888, -0.01) -> pitch (0.038) -> yaw (0.046) -> palm: the
# hand flange (0.06) plus the palm site (0.08 - 0.06) = 0.08 along the wrist-yaw x axis.
PALM_FROM_ELBOW = {"left": ((0.264, 0.001888, -0.01),), "right": ((0.264, -0.001888, -0.01),)}


def _zero_pose_points() -> dict[str, np.ndarray]:
    """Keypoints at q = 0, pelvis at the origin, by composing the JSON body offsets by hand."""
    p: dict[str, np.ndarray] = {"pel": np.zeros(3), "tor": _chain(WAIST_ROLL)}
    for side in ("left", "right"):
        leg = (HIP_PITCH[side], HIP_ROLL[side], HIP_YAW, KNEE[side], ANKLE_PITCH[side], ANKLE_ROLL, SOLE)
        p[f"foot_{side}"] = _chain(*leg)
        arm = (WAIST_ROLL, SHOULDER_PITCH[side])
        p[f"sh_{side}"] = _chain(*arm)
        p[f"el_{side}"] = _chain(*arm, SHOULDER_ROLL[side], SHOULDER_YAW[side], ELBOW)
        p[f"hand_{side}"] = _chain(*arm, SHOULDER_ROLL[side], SHOULDER_YAW[side], ELBOW, PALM_FROM_ELBOW[side])
    p["foot"] = 0.5 * (p["foot_left"] + p["foot_right"])
    return p


def test_layout_constants():
    assert (K_STAR_SIZE, K_T_SIZE) == (18, 21)
    assert len(K_STAR_PARTS) * 3 == K_STAR_SIZE
    assert len(K_T_PARTS) * 3 == K_T_SIZE
    assert K_T_PARTS[:6] == K_STAR_PARTS and K_T_PARTS[6] == "r_w_hand"


def test_zero_pose_hand_computed(kin):
    """k* and k_t at the zero pose equal the offsets composed by hand from the JSON chain."""
    p = _zero_pose_points()
    # Simple offsets, fully by hand: the torso origin is at the waist joints; the shoulder
    # pitch links sit 0.24778 m above it.
    np.testing.assert_allclose(p["tor"], [-0.003964, 0.0, 0.044], atol=1e-12)
    np.testing.assert_allclose(p["sh_left"], [-0.000008, 0.10022, 0.29178], atol=1e-12)
    np.testing.assert_allclose(p["sh_right"], [-0.000008, -0.10021, 0.29178], atol=1e-12)
    # Left-right symmetric legs: the foot midpoint is on the pelvis' sagittal plane.
    assert abs(p["foot"][1]) < 1e-12
    k_t_expected = np.concatenate([
        p["pel"] - p["foot"],
        p["tor"], p["sh_left"], p["sh_right"], p["el_left"], p["hand_left"], p["hand_right"],
    ])  # fmt: skip
    # Pelvis at an arbitrary place and heading: {H} is derived from the configuration.
    yaw = 0.9
    q_pin = kin.pin_q(np.zeros(NUM_JOINTS), np.array([2.0, -1.0, 0.3]), _quat_z(yaw))
    w = Wbkr(kin, "right")
    np.testing.assert_allclose(w.full(q_pin), k_t_expected, atol=1e-9)
    np.testing.assert_allclose(w.reference(q_pin), k_t_expected[:18], atol=1e-9)
    np.testing.assert_allclose(reference_wbkr_from_joints(kin, np.zeros(NUM_JOINTS)), k_t_expected[:18], atol=1e-9)
    # Magnitudes a reader can check: at q = 0 the pelvis stands 0.794 m above the soles (the
    # JSON's nominal base height is 0.793 m). The shoulder-pitch frame is rolled by
    # th = 2 asin(0.139201) = 16 deg, so the roll link's offset (0, 0.038, -0.013831) rises by
    # 0.038 sin th - 0.013831 cos th; the shoulder-roll frame rolls back by -16 deg, so the
    # yaw-link and elbow offsets (-0.1032, -0.080518) are vertical again.
    th = 2 * math.asin(0.139201)
    assert k_t_expected[2] == pytest.approx(0.7939, abs=5e-4)
    el_z = 0.29178 + 0.038 * math.sin(th) - 0.013831 * math.cos(th) - 0.1032 - 0.080518
    assert p["el_left"][2] == pytest.approx(el_z, abs=1e-4)
    assert k_t_expected[14] == pytest.approx(el_z, abs=1e-4)
    np.testing.assert_allclose(p["hand_left"] - p["el_left"], [0.264, 0.001888, -0.01], atol=1e-3)


def test_working_side_left_swaps_roles(kin):
    p = _zero_pose_points()
    k = reference_wbkr_from_joints(kin, np.zeros(NUM_JOINTS), working_side="left")
    np.testing.assert_allclose(k[6:9], p["sh_right"], atol=1e-9)  # supporting shoulder
    np.testing.assert_allclose(k[9:12], p["sh_left"], atol=1e-9)  # working shoulder
    np.testing.assert_allclose(k[12:15], p["el_right"], atol=1e-9)
    np.testing.assert_allclose(k[15:18], p["hand_right"], atol=1e-9)


def _quat_z(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip


def _random_attitude(rng: np.random.Generator, max_tilt: float = 0.4) -> np.ndarray:
    axis = np.array([*rng.normal(size=2), 0.0])
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(0, max_tilt)
    tilt = np.array([math.cos(ang / 2), *(math.sin(ang / 2) * axis)])
    return _qmul(_quat_z(rng.uniform(-math.pi, math.pi)), tilt)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    yaw=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 1)),
)
def test_reference_invariant_to_global_yaw_and_position(kin, seed, yaw, shift):
    """Moving and turning the whole support configuration does not change k*."""
    desc = kin.desc
    rng = np.random.default_rng(seed)
    q = rng.uniform(desc.q_lower, desc.q_upper)
    base = rng.normal(size=3)
    att = _random_attitude(rng)
    k0 = reference_wbkr(kin, kin.pin_q(q, base, att))
    moved = kin.pin_q(q, rot_z(yaw) @ base + np.array(shift), _qmul(_quat_z(yaw), att))
    np.testing.assert_allclose(reference_wbkr(kin, moved), k0, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), yaw=st.floats(-math.pi, math.pi))
def test_measured_invariant_to_initial_yaw(kin, seed, yaw):
    """k_t from encoders + IMU with {H} latched from the same IMU does not depend on the heading."""
    desc = kin.desc
    rng = np.random.default_rng(seed)
    q = rng.uniform(desc.q_lower, desc.q_upper)
    att = _random_attitude(rng)
    dq, gyro = rng.normal(size=NUM_JOINTS), rng.normal(size=3)
    w = Wbkr(kin)
    out0, v0, out1, v1 = np.zeros(21), np.zeros(3), np.zeros(21), np.zeros(3)
    w.measured(q, att, w.heading_from_imu(att), out0, dq=dq, gyro=gyro, out_v_w_sh=v0)
    turned = _qmul(_quat_z(yaw), att)
    w.measured(q, turned, w.heading_from_imu(turned), out1, dq=dq, gyro=gyro, out_v_w_sh=v1)
    np.testing.assert_allclose(out1, out0, atol=1e-9)
    np.testing.assert_allclose(v1, v0, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_measured_equals_full_configuration(kin, seed):
    """Placing the pelvis from the feet gives the WBKR of the true configuration, any base."""
    desc = kin.desc
    rng = np.random.default_rng(seed)
    q = rng.uniform(desc.q_lower, desc.q_upper)
    att = _random_attitude(rng)
    w = Wbkr(kin)
    heading = HeadingFrame(yaw=rng.uniform(-3, 3), origin=rng.normal(size=3))
    full = w.full(kin.pin_q(q, rng.normal(size=3) * 3, att), heading)
    out = np.zeros(21)
    w.measured(q, att, heading, out)
    np.testing.assert_allclose(out, full, atol=1e-12)
    # and the same from the foundation's base_from_feet placement
    np.testing.assert_allclose(w.full(kin.base_from_feet(q, att), heading), full, atol=1e-12)


def _quat_after(quat: np.ndarray, omega_body: np.ndarray, dt: float) -> np.ndarray:
    R = quat_to_matrix(quat) @ pin.exp3(omega_body * dt)
    qq = pin.Quaternion(R)
    return np.array([qq.w, qq.x, qq.y, qq.z])


@pytest.mark.parametrize("seed", range(5))
def test_working_shoulder_velocity_is_derivative_of_r_w_sh(kin, seed):
    desc = kin.desc
    rng = np.random.default_rng(seed)
    q = rng.uniform(desc.q_lower * 0.8, desc.q_upper * 0.8)
    att = _random_attitude(rng)
    dq, omega = rng.normal(size=NUM_JOINTS), rng.normal(size=3)
    w = Wbkr(kin)
    heading = w.heading_from_imu(att)
    h = 1e-6
    kp, km, out, v = np.zeros(21), np.zeros(21), np.zeros(21), np.zeros(3)
    w.measured(q + h * dq, _quat_after(att, omega, h), heading, kp)
    w.measured(q - h * dq, _quat_after(att, omega, -h), heading, km)
    w.measured(q, att, heading, out, dq=dq, gyro=omega, out_v_w_sh=v)
    np.testing.assert_allclose(v, (kp - km)[9:12] / (2 * h), atol=1e-6)


def test_heading_frame_has_zero_roll_and_pitch():
    att = _qmul(_quat_z(0.6), np.array([math.cos(0.15), math.sin(0.15), 0.0, 0.0]))  # 0.3 rad roll
    R = quat_to_matrix(att)
    h = HeadingFrame.from_pelvis_and_feet(R, np.array([1.0, 2.0, 0.05]), ground_z=0.0)
    assert yaw_of(R) == pytest.approx(0.6)
    np.testing.assert_allclose(h.world_R_H[:, 2], [0, 0, 1])
    np.testing.assert_allclose(h.origin, [1.0, 2.0, 0.0])
    p = np.array([0.3, -0.4, 1.2])
    np.testing.assert_allclose(h.point_to_world(h.point_to_H(p)), p)
    np.testing.assert_allclose(quat_matrix_into(att, np.zeros((3, 3))), R, atol=1e-15)


def test_unknown_keypoint_frame_lists_valid_names(kin):
    with pytest.raises(UnknownNameError, match="left_elbow_link") as e:
        Wbkr(kin, frames=KeypointFrames(hand="{side}_mitten"))
    assert e.value.key == "wbkr.frames.s_hand"


def test_measured_matches_mujoco_truth(desc: RobotDescription):
    """k_t from the sim's encoders + IMU equals the WBKR of MuJoCo's body and site positions."""
    backend = SimBackend(SimConfig(initial_yaw=0.7, initial_base_xy=(1.5, -2.0), initial_pose="stand"))
    backend.open()
    try:
        state = backend.read()
        m, d = backend.model, backend.data
        assert m is not None and d is not None

        def pos(name: str) -> np.ndarray:
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if bid >= 0:
                return np.array(d.xpos[bid])
            return np.array(d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)])

        pel = pos("pelvis")
        foot = 0.5 * (pos("left_foot") + pos("right_foot"))
        pelvis_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
        heading = HeadingFrame(yaw=yaw_of(np.array(d.xmat[pelvis_id]).reshape(3, 3)), origin=foot)
        names = [
            "torso_link", "left_shoulder_pitch_link", "right_shoulder_pitch_link",
            "left_elbow_link", "left_palm", "right_palm",
        ]  # fmt: skip
        truth = np.concatenate([heading.vector_to_H(pel - foot)] + [heading.vector_to_H(pos(n) - pel) for n in names])
        w = Wbkr(RobotKinematics.build(desc))
        out = np.zeros(21)
        w.measured(state.q, state.imu_quat, w.heading_from_imu(state.imu_quat), out)
        np.testing.assert_allclose(out, truth, atol=1e-6)
        assert heading.yaw == pytest.approx(0.7, abs=1e-3)
    finally:
        backend.close()


def test_imu_mounted_rotated_in_the_pelvis(desc: RobotDescription, kin):
    """An IMU site rotated in the pelvis: attitude and gyro are mapped back to the pelvis."""
    import dataclasses

    pelvis = desc.body("pelvis")
    imu_q = np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)])  # 0.4 rad about z
    sites = tuple(dataclasses.replace(s, quat_wxyz=imu_q) if s.name == "imu_in_pelvis" else s for s in pelvis.sites)
    bodies = tuple(dataclasses.replace(b, sites=sites) if b.name == "pelvis" else b for b in desc.bodies)
    rotated = RobotKinematics.build(dataclasses.replace(desc, bodies=bodies))
    rng = np.random.default_rng(7)
    q = rng.uniform(desc.q_lower, desc.q_upper)
    att, dq, omega = _random_attitude(rng), rng.normal(size=NUM_JOINTS), rng.normal(size=3)
    ref, v_ref = np.zeros(21), np.zeros(3)
    w = Wbkr(kin)
    w.measured(q, att, w.heading_from_imu(att), ref, dq=dq, gyro=omega, out_v_w_sh=v_ref)
    wr = Wbkr(rotated)
    assert not wr.imu_is_pelvis
    imu_att = _qmul(att, imu_q)  # world_R_imu = world_R_pelvis pelvis_R_imu
    gyro_imu = quat_to_matrix(imu_q).T @ omega
    out, v = np.zeros(21), np.zeros(3)
    wr.measured(q, imu_att, wr.heading_from_imu(imu_att), out, dq=dq, gyro=gyro_imu, out_v_w_sh=v)
    np.testing.assert_allclose(out, ref, atol=1e-12)
    np.testing.assert_allclose(v, v_ref, atol=1e-12)
