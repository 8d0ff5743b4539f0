"""The SHS-143 layout table and the observation builder."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from hal.robot.description import NUM_JOINTS
from hal.types import RobotState
from policies.observation import (
    LAYOUT_NAME,
    OBS_SIZE,
    SHS143,
    SLICES,
    ObservationBuilder,
    format_layout,
    layout_signature,
    layout_table,
)
from policies.wbkr import HeadingFrame, Wbkr

#: The paper's order (Sec. III-D, the actor observation equation), with sizes.
PAPER_ORDER = [
    ("base_ang_vel", 3),
    ("projected_gravity", 3),
    ("joint_pos_rel", 29),
    ("joint_vel", 29),
    ("prev_action", 29),
    ("hand_target_rel_pelvis", 3),
    ("hand_target_force", 1),
    ("support_normal", 3),
    ("surface_distance", 1),
    ("k_star", 18),
    ("k_t", 21),
    ("working_shoulder_vel", 3),
]


def test_layout_order_and_sizes_follow_the_paper():
    assert layout_signature() == PAPER_ORDER
    assert LAYOUT_NAME == "shs-143"
    # u_t = 64, c_w = 4
    assert sum(s.size for s in SHS143[:4]) == 64
    assert SLICES["hand_target_rel_pelvis"].size + SLICES["hand_target_force"].size == 4


def test_layout_offsets_are_contiguous_and_total_143():
    offset = 0
    for s in SHS143:
        assert s.offset == offset, s.name
        offset += s.size
    assert offset == OBS_SIZE == 143
    assert len({s.name for s in SHS143}) == len(SHS143)


def test_layout_table_is_data_with_units_and_sources():
    rows = layout_table()
    assert [r["name"] for r in rows] == [n for n, _ in PAPER_ORDER]
    for r in rows:
        assert set(r) == {"name", "size", "offset", "unit", "symbol", "source"}
        assert r["unit"] and r["source"]
    assert SLICES["k_t"].unit == "m" and SLICES["joint_vel"].unit == "rad/s"
    text = format_layout()
    assert "working_shoulder_vel" in text and "143" in text.splitlines()[-1]


def _state(desc, rng, quat=(1.0, 0.0, 0.0, 0.0)) -> RobotState:
    return RobotState(
        stamp=0.0,
        tick=0,
        q=desc.keyframe_q() + 0.05 * rng.standard_normal(NUM_JOINTS),
        dq=rng.standard_normal(NUM_JOINTS),
        tau_est=np.zeros(NUM_JOINTS),
        temperature=np.full((NUM_JOINTS, 2), 30.0),
        imu_quat=np.asarray(quat),
        imu_gyro=np.array([0.1, -0.2, 0.3]),
        imu_acc=np.array([0.0, 0.0, 9.81]),
    )


@pytest.fixture
def builder(kin, desc):
    order = np.arange(NUM_JOINTS)[::-1].copy()  # a policy order different from motor order
    q0 = desc.keyframe_q()
    return ObservationBuilder(Wbkr(kin, "right"), order, q0[order]), order, q0


def test_builder_fills_every_slice(builder, desc, kin):
    b, order, q0 = builder
    rng = np.random.default_rng(3)
    yaw = 0.4
    st = _state(desc, rng, quat=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
    w = b.wbkr
    heading = w.heading_from_imu(st.imu_quat)
    k_star = np.arange(18) / 100.0 + 0.01
    b.activate(heading, k_star, np.array([-1.0, 0.0, 0.0]), 0.45)
    prev = rng.standard_normal(NUM_JOINTS)
    p_hand = np.array([0.5, -0.2, 1.0])
    obs = b.build(st, p_hand, 12.0, prev)
    assert obs is b.obs and obs.shape == (143,)
    v = b.slice
    np.testing.assert_allclose(v("base_ang_vel"), st.imu_gyro)
    np.testing.assert_allclose(v("projected_gravity"), [0, 0, -1], atol=1e-12)  # upright, any yaw
    np.testing.assert_allclose(v("joint_pos_rel"), st.q[order] - q0[order])
    np.testing.assert_allclose(v("joint_vel"), st.dq[order])
    np.testing.assert_allclose(v("prev_action"), prev)
    np.testing.assert_allclose(v("hand_target_rel_pelvis"), p_hand - k_star[:3])
    assert v("hand_target_force")[0] == 12.0
    np.testing.assert_allclose(v("support_normal"), [-1, 0, 0])
    assert v("surface_distance")[0] == 0.45
    np.testing.assert_allclose(v("k_star"), k_star)
    k_t, vsh = np.zeros(21), np.zeros(3)
    w.measured(st.q, st.imu_quat, heading, k_t, dq=st.dq, gyro=st.imu_gyro, out_v_w_sh=vsh)
    np.testing.assert_allclose(v("k_t"), k_t)
    np.testing.assert_allclose(v("working_shoulder_vel"), vsh)


def test_projected_gravity_of_a_pitched_pelvis(builder, desc):
    b, _, _ = builder
    pitch = 0.3  # nose down about +y
    st = _state(desc, np.random.default_rng(0), quat=(math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0))
    b.activate(HeadingFrame(), np.zeros(18), np.array([-1.0, 0.0, 0.0]), 0.5)
    b.build(st, np.zeros(3), 0.0, np.zeros(NUM_JOINTS))
    np.testing.assert_allclose(b.slice("projected_gravity"), [math.sin(pitch), 0.0, -math.cos(pitch)], atol=1e-12)


def test_activate_rejects_bad_constants(builder):
    b, _, _ = builder
    with pytest.raises(ValueError, match="k_star"):
        b.activate(HeadingFrame(), np.zeros(17), np.array([-1.0, 0, 0]), 0.5)
    with pytest.raises(ValueError, match="n_S_H"):
        b.activate(HeadingFrame(), np.zeros(18), np.array([-2.0, 0, 0]), 0.5)
    with pytest.raises(ValueError, match="d_hat"):
        b.activate(HeadingFrame(), np.zeros(18), np.array([-1.0, 0, 0]), math.nan)


def test_build_allocates_almost_nothing(builder, desc):
    """The hot path writes into preallocated buffers; only small library temporaries remain."""
    b, _, _ = builder
    st = _state(desc, np.random.default_rng(1))
    b.activate(HeadingFrame(), np.zeros(18), np.array([-1.0, 0, 0]), 0.5)
    p, prev = np.zeros(3), np.zeros(NUM_JOINTS)
    for _ in range(5):
        b.build(st, p, 0.0, prev)
    # Only what the builder's calls allocate (a frame of policies/observation.py on the stack):
    # under pytest-xdist the worker's own threads allocate meanwhile too (4.9 kB once in CI).
    ours = [tracemalloc.Filter(True, "*/policies/observation.py", all_frames=True)]
    tracemalloc.start(64)
    before = tracemalloc.take_snapshot().filter_traces(ours)
    for _ in range(200):
        b.build(st, p, 0.0, prev)
    after = tracemalloc.take_snapshot().filter_traces(ours)
    tracemalloc.stop()
    growth = sum(s.size_diff for s in after.compare_to(before, "filename"))
    assert growth < 4096  # nothing accumulates across ticks
