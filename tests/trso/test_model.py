"""The kinematic parametrisation x_s -> whole body, its Jacobians, hand contacts and k*."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.wbkr import reference_wbkr
from shs_runtime.trso.model import NQW, NXS, SupportModel, push_axis


def _random_x(model: SupportModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = model.q_lower + 0.1, model.q_upper - 0.1
    x_s = np.r_[
        rng.uniform(-0.3, 0.3, 2),
        rng.uniform(lo[model.i_ankle[0]], hi[model.i_ankle[0]]),
        rng.uniform(-0.3, 0.8),
        rng.uniform(lo[model.i_waist], hi[model.i_waist]),
        rng.uniform(lo[model.i_support], hi[model.i_support]),
    ]
    return x_s, rng.uniform(lo[model.i_working], hi[model.i_working])


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_feet_flat_at_p0_and_pelvis_pitch(support_model: SupportModel, seed: int):
    m = support_model
    x_s, q_w = _random_x(m, np.random.default_rng(seed))
    q = m.pin_q(x_s, q_w)
    m.kin.forward(q)
    soles = [m.kin.frame_pose(f"{s}_foot") for s in ("left", "right")]
    for T in soles:
        np.testing.assert_allclose(T.rotation, np.eye(3), atol=1e-9)  # flat and facing +x
        assert abs(T.translation[2]) < 1e-9
    mid = 0.5 * (soles[0].translation + soles[1].translation)
    np.testing.assert_allclose(mid, [x_s[0], x_s[1], 0.0], atol=1e-9)
    # fixed lateral spacing (the model's +-0.1185 m at zero roll), feet side by side
    np.testing.assert_allclose(soles[0].translation - soles[1].translation, [0.0, 0.237014, 0.0], atol=1e-6)
    R = m.kin.frame_pose("pelvis").rotation
    np.testing.assert_allclose(R, pin.utils.rpyToMatrix(0.0, x_s[3], 0.0), atol=1e-12)
    jq = m.joint_q(x_s, q_w)
    assert jq[m.i_ankle].tolist() == [x_s[2], x_s[2]]
    np.testing.assert_allclose(jq[m.i_hip] + jq[m.i_knee] + jq[m.i_ankle], -x_s[3])
    np.testing.assert_array_equal(jq[m.i_working], q_w)
    np.testing.assert_array_equal(jq[m.i_support], x_s[7:])


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_jacobians_match_finite_differences(support_model: SupportModel, seed: int):
    m = support_model
    x_s, q_w = _random_x(m, np.random.default_rng(seed))

    def f(x: np.ndarray) -> np.ndarray:
        sh = m.shared(x[:NXS], x[NXS:])
        sk = m.samples(x[:NXS], x[NXS:][None], sh)
        return np.concatenate([sh.p_s, sh.n_s, sk.com[0], sk.p_w[0], sk.n_w[0]])

    x0 = np.r_[x_s, q_w]
    h = 1e-6
    J_fd = np.column_stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(NXS + NQW)])
    sh = m.shared(x_s, q_w)
    sk = m.samples(x_s, q_w[None], sh)
    J = np.zeros_like(J_fd)
    J[0:3, :NXS], J[3:6, :NXS] = sh.J_ps, sh.J_ns
    J[6:9], J[9:12], J[12:15] = sk.J_com[0], sk.J_pw[0], sk.J_nw[0]
    np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_value_only_kinematics_agree(support_model: SupportModel):
    m = support_model
    x_s, q_w = _random_x(m, np.random.default_rng(3))
    a = m.shared(x_s, q_w, jacobians=False)
    b = m.shared(x_s, q_w)
    np.testing.assert_allclose(a.p_s, b.p_s)
    sa, sb = m.samples(x_s, q_w[None], a, jacobians=False), m.samples(x_s, q_w[None], b)
    np.testing.assert_allclose(sa.com, sb.com)
    np.testing.assert_allclose(sa.p_w, sb.p_w)
    np.testing.assert_allclose(sa.n_w, sb.n_w)


def test_hand_contact_is_the_capsule_cap_along_the_push_axis(support_model: SupportModel):
    m = support_model
    for side in ("left", "right"):
        a = push_axis(m.desc, side)
        # through the wrist-yaw joint and the far cap; ~7.6 deg towards the midline
        assert np.degrees(np.arccos(a[0])) == np.clip(np.degrees(np.arccos(a[0])), 7.0, 8.5)
        assert np.sign(a[1]) == (1.0 if side == "right" else -1.0)
        off = m.contact_offset[side]
        # palm site at x = 0.02 m in the hand frame; the cap centre at 0.09 m, radius 0.035 m
        np.testing.assert_allclose(off, [0.07, 0.02 * np.sign(a[1]), 0.0] + 0.035 * a, atol=2e-4)


def test_k_star_is_the_shared_wbkr_definition(support_model: SupportModel):
    m = support_model
    x_s, q_w = _random_x(m, np.random.default_rng(5))
    q = m.pin_q(x_s, q_w)
    k = m.k_star(x_s, q_w)
    np.testing.assert_allclose(k, reference_wbkr(m.kin, q, "right"))
    # k* only has shared keypoints: it does not depend on the working arm
    np.testing.assert_allclose(m.k_star(x_s, q_w + 0.3), k, atol=1e-12)
    kp = m.keypoints(x_s, q_w)
    np.testing.assert_allclose(k[:3], kp["pelvis"] - [x_s[0], x_s[1], 0.0], atol=1e-12)
    np.testing.assert_allclose(k[15:18], kp["left_palm"] - kp["pelvis"], atol=1e-12)
