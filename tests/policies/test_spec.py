"""Policy specs: the schema, the terms, history and post-processing, and every refusal naming its key."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
import yaml

from hal.robot.description import NUM_JOINTS
from hal.types import RobotState
from policies.controller import ControllerContext, TaskCommand
from policies.export import mlp_to_onnx
from policies.spec import METADATA_SPEC, SpecError, embed_spec, load_spec, parse_spec
from policies.spec_policy import SpecPolicyController
from policies.terms import TERMS


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True


CTX = ControllerContext(working_side="right", control_dt=0.02)
LEGS = [f"{s}_{j}_joint" for s in ("left", "right") for j in
        ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")]  # fmt: skip


def _linear(n_in: int, n_out: int, W: np.ndarray | None = None) -> onnx.ModelProto:
    """obs -> actions = obs @ W (one Gemm): the action shows exactly what the network saw."""
    W = np.zeros((n_in, n_out)) if W is None else W
    return mlp_to_onnx([(W.astype(np.float32), np.zeros(n_out, np.float32))])


def _spec(desc, **over: Any) -> dict[str, Any]:
    names = list(desc.joint_names)
    q0 = desc.keyframe_q()
    net = {
        "name": "policy",
        "file": "policy.onnx",
        "observation": [
            {"term": "base_ang_vel", "scale": 0.25},
            {"term": "projected_gravity"},
            {"term": "velocity_command"},
            {"term": "joint_pos_rel", "params": {"joints": LEGS}},
            {"term": "joint_vel", "params": {"joints": LEGS}, "scale": 0.05},
            {"term": "last_action"},
            {"term": "gait_phase", "params": {"period_s": 0.8}},
        ],
        "action": {"joints": LEGS, "scale": 0.25},
    }
    d = {
        "format": "shs-policy-spec", "version": 1, "name": "legs", "robot": desc.name, "control_hz": 50.0,
        "joints": names, "default_pose": dict(zip(names, q0.tolist(), strict=True)),
        "kp": dict.fromkeys(names, 40.0), "kd": dict.fromkeys(names, 2.0), "networks": [net],
    }  # fmt: skip
    d.update(over)
    return d


def _write(tmp: Path, d: dict[str, Any], model: onnx.ModelProto | None = None, n_in: int = 47) -> Path:
    onnx.save(
        model if model is not None else _linear(n_in, len(d["networks"][0]["action"].get("joints", [])) or NUM_JOINTS),
        str(tmp / "policy.onnx"),
    )
    p = tmp / "spec.yaml"
    p.write_text(yaml.dump(d, Dumper=_NoAliases, sort_keys=False))
    return p


def _state(desc, gyro=(0.1, -0.2, 0.3), pitch: float = 0.1) -> RobotState:
    return RobotState(
        stamp=0.0, tick=0, q=desc.keyframe_q() + 0.01, dq=np.full(NUM_JOINTS, 0.5), tau_est=np.zeros(NUM_JOINTS),
        temperature=np.full((NUM_JOINTS, 2), 30.0),
        imu_quat=np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]),
        imu_gyro=np.array(gyro), imu_acc=np.array([0.0, 0.0, 9.81]),
    )  # fmt: skip


def test_a_legs_only_spec_loads_with_its_layout(tmp_path, desc):
    s = load_spec(_write(tmp_path, _spec(desc)))
    (net,) = s.networks
    assert net.input_size == 3 + 3 + 3 + 12 + 12 + 12 + 2 == 47
    assert [(t["term"], t["offset"], t["size"]) for t in s.layout()[0]["terms"]] == [
        ("base_ang_vel", 0, 3), ("projected_gravity", 3, 3), ("velocity_command", 6, 3), ("joint_pos_rel", 9, 12),
        ("joint_vel", 21, 12), ("last_action", 33, 12), ("gait_phase", 45, 2),
    ]  # fmt: skip
    assert not s.needs_task
    assert s.driven.sum() == 12 and "held at the default pose" in s.notes[0]


def test_each_term_is_computed_post_processed_and_fed(tmp_path, desc):
    """An identity-like network (obs -> first 12 inputs) makes the input observable through the targets."""
    d = _spec(desc)
    s = load_spec(_write(tmp_path, d))
    ctrl = SpecPolicyController(s)
    st = _state(desc)
    ctrl.reset(st, CTX)
    ctrl.step(st, TaskCommand(t=0.0, base_velocity=np.array([0.5, -0.1, 0.2])))
    x = ctrl.networks[0].input[0].astype(float)
    np.testing.assert_allclose(x[0:3], 0.25 * np.array([0.1, -0.2, 0.3]), atol=1e-7)
    np.testing.assert_allclose(x[3:6], [math.sin(0.1), 0.0, -math.cos(0.1)], atol=1e-6)  # R^T (0, 0, -1), nose down
    np.testing.assert_allclose(x[6:9], [0.5, -0.1, 0.2], atol=1e-7)
    np.testing.assert_allclose(x[9:21], 0.01, atol=1e-6)
    np.testing.assert_allclose(x[21:33], 0.05 * 0.5, atol=1e-7)
    np.testing.assert_allclose(x[33:45], 0.0)  # a_{-1} = 0
    np.testing.assert_allclose(x[45:47], [0.0, 1.0], atol=1e-7)  # phase 0 at activation
    ctrl.step(st, None)
    np.testing.assert_allclose(
        ctrl.networks[0].input[0][45:47],
        [math.sin(2 * math.pi * 0.02 / 0.8), math.cos(2 * math.pi * 0.02 / 0.8)],
        atol=1e-6,
    )
    np.testing.assert_allclose(ctrl.networks[0].input[0][6:9], 0.0)  # no command: stand


def test_actions_map_by_name_with_offset_and_scale_and_feed_back(tmp_path, desc):
    W = np.zeros((47, 12))
    W[6, :] = 1.0  # every action = vx of the command
    d = _spec(desc)
    d["networks"][0]["action"].update(clip=0.4)
    s = load_spec(_write(tmp_path, d, _linear(47, 12, W)))
    ctrl = SpecPolicyController(s)
    st = _state(desc)
    ctrl.reset(st, CTX)
    t = ctrl.step(st, TaskCommand(t=0.0, base_velocity=np.array([0.6, 0.0, 0.0])))
    idx = desc.joint_indices(LEGS)
    np.testing.assert_allclose(t.q[idx], desc.keyframe_q()[idx] + 0.25 * 0.4, atol=1e-6)  # clipped to 0.4
    others = np.setdiff1d(np.arange(NUM_JOINTS), idx)
    np.testing.assert_array_equal(t.q[others], desc.keyframe_q()[others])  # held at the default pose
    np.testing.assert_array_equal(t.kp, np.full(NUM_JOINTS, 40.0))
    ctrl.step(st, None)
    np.testing.assert_allclose(ctrl.networks[0].input[0][33:45], 0.4)  # a_{t-1}, after the clip


@pytest.mark.parametrize("order", ["oldest_first", "newest_first"])
def test_history_is_term_major_backfilled_at_activation(tmp_path, desc, order):
    d = _spec(desc)
    d["networks"][0]["observation"] = [{"term": "velocity_command", "history": 3}, {"term": "gait_phase"}]
    d["networks"][0]["history_order"] = order
    s = load_spec(_write(tmp_path, d, n_in=11))
    ctrl = SpecPolicyController(s)
    st = _state(desc)
    ctrl.reset(st, CTX)
    frames = []
    for k in range(4):
        ctrl.step(st, TaskCommand(t=0.0, base_velocity=np.array([k, 10 + k, 20 + k], dtype=float)))
        frames.append(ctrl.networks[0].input[0][:9].reshape(3, 3)[:, 0].tolist())
    expect = [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3]]  # oldest first; backfilled with the first frame
    assert frames == (expect if order == "oldest_first" else [e[::-1] for e in expect])
    ctrl.reset(st, CTX)  # a new activation backfills again
    ctrl.step(st, TaskCommand(t=0.0, base_velocity=np.array([7.0, 0.0, 0.0])))
    assert ctrl.networks[0].input[0][:9].reshape(3, 3)[:, 0].tolist() == [7, 7, 7]


def test_clip_comes_before_scale_and_offset_first(tmp_path, desc):
    d = _spec(desc)
    d["networks"][0]["observation"] = [
        {"term": "velocity_command", "offset": [0.1, 0.0, 0.0], "clip": [-0.2, 0.2], "scale": [10.0, 1.0, 2.0]}
    ]
    s = load_spec(_write(tmp_path, d, n_in=3))
    ctrl = SpecPolicyController(s)
    st = _state(desc)
    ctrl.reset(st, CTX)
    ctrl.step(st, TaskCommand(t=0.0, base_velocity=np.array([0.5, -0.5, 0.1])))
    np.testing.assert_allclose(ctrl.networks[0].input[0], [2.0, -0.2, 0.2], atol=1e-6)


def test_the_spec_can_live_in_the_onnx_file(tmp_path, desc):
    d = _spec(desc)
    model = _linear(47, 12)
    embed_spec(model, parse_spec(d, "test"))
    p = tmp_path / "policy.onnx"
    onnx.save(model, str(p))
    s = load_spec(p)
    assert s.networks[0].input_size == 47 and s.path == p


def _refused(tmp_path: Path, d: dict[str, Any], n_in: int = 47, model: onnx.ModelProto | None = None) -> SpecError:
    with pytest.raises(SpecError) as exc:
        load_spec(_write(tmp_path, d, model, n_in))
    assert str(tmp_path) in str(exc.value)
    return exc.value


def test_an_unknown_term_is_refused_with_the_known_ones(tmp_path, desc):
    d = _spec(desc)
    d["networks"][0]["observation"][2] = {"term": "base_lin_vel"}
    e = _refused(tmp_path, d)
    assert e.key == "networks[0].observation[2].term" and e.found == "base_lin_vel"
    assert all(t in str(e.expected) for t in TERMS)


@pytest.mark.parametrize(
    ("edit", "key", "says"),
    [
        (lambda d: d.update(format="other"), "format", "not a policy spec"),
        (lambda d: d.update(version=9), "version", "unsupported spec version"),
        (lambda d: d.update(robot="h1"), "robot", "another robot"),
        (lambda d: d.update(colour="red"), "colour", "unknown key"),
        (lambda d: d["default_pose"].pop("left_knee_joint"), "default_pose", "missing"),
        (lambda d: d["default_pose"].update(left_knee_joint=3.0), "default_pose.left_knee_joint", "limits"),
        (lambda d: d["kp"].update(nose_joint=1.0), "kp.nose_joint", "not a joint"),
        (lambda d: d["kd"].update(left_knee_joint=-1.0), "kd.left_knee_joint", "out of range"),
        (lambda d: d.update(joints=["left_knee_joint", "left_knee_joint"]), "joints", "duplicate"),
        (
            lambda d: d["networks"][0]["action"].update(joints=[*LEGS[:11], "nose_joint"]),
            "networks[0].action.joints[11]",
            "not a joint",
        ),
        (lambda d: d["networks"][0].update(file="none.onnx"), "networks[0].file", "not found"),
        (
            lambda d: d["networks"][0]["observation"][3]["params"].update(period_s=1.0),
            "networks[0].observation[3].params.period_s",
            "unknown key",
        ),
        (
            lambda d: d["networks"][0]["observation"][6]["params"].update(period_s=0.0),
            "networks[0].observation[6].params.period_s",
            "out of range",
        ),
        (
            lambda d: d["networks"][0]["observation"][0].update(scale=[1.0, 2.0]),
            "networks[0].observation[0].scale",
            "one value per element",
        ),
        (
            lambda d: d["networks"][0]["observation"][0].update(clip=[1.0, -1.0]),
            "networks[0].observation[0].clip",
            "lo < hi",
        ),
        (
            lambda d: d["networks"][0]["observation"][0].update(history=0),
            "networks[0].observation[0].history",
            "out of range",
        ),
        (
            lambda d: d["networks"][0]["observation"][5].update(params={"networks": ["other"]}),
            "networks[0].observation[5].params.networks[0]",
            "unknown network",
        ),
        (
            lambda d: d["networks"][0]["action"].update(scale={"left_knee_joint": 0.5}),
            "networks[0].action.scale",
            "exactly the network's joints",
        ),
        (lambda d: d["networks"][0].update(input_name="x"), "networks[0].input_name", "no graph input"),
        (
            lambda d: (
                d["networks"][0]["normalizer"].update(kind="mean_std", mean=[0.0] * 3, std=[1.0] * 3)
                if "normalizer" in d["networks"][0]
                else d["networks"][0].update(normalizer={"kind": "mean_std", "mean": [0.0] * 3, "std": [1.0] * 3})
            ),
            "networks[0].normalizer.mean",
            "normaliser size",
        ),
        (
            lambda d: d.update(networks=[d["networks"][0], {**d["networks"][0], "name": "second"}]),
            "networks[1].action.joints",
            "driven by two networks",
        ),
    ],
)
def test_every_refusal_names_its_key(tmp_path, desc, edit, key, says):
    d = _spec(desc)
    edit(d)
    e = _refused(tmp_path, d)
    assert e.key == key, e
    assert says in str(e)


def test_an_input_of_the_wrong_size_names_the_spec_and_the_graph(tmp_path, desc):
    e = _refused(tmp_path, _spec(desc), model=_linear(48, 12))
    assert e.key == "graph.input[obs] (spec networks[0].observation: 47 values)"
    assert e.found == ["batch", 48]


def test_an_onnx_file_without_a_spec_is_refused(tmp_path):
    p = tmp_path / "bare.onnx"
    onnx.save(_linear(4, 2), str(p))
    with pytest.raises(SpecError, match=METADATA_SPEC):
        load_spec(p)


def test_the_action_clip_may_be_per_joint(tmp_path, desc):
    W = np.zeros((47, 12))
    W[6, :] = 1.0  # every action = the command's vx
    d = _spec(desc)
    d["networks"][0]["action"]["clip"] = {j: (0.1 if "knee" in j else 0.3) for j in LEGS}
    s = load_spec(_write(tmp_path, d, _linear(47, 12, W)))
    ctrl = SpecPolicyController(s)
    st = _state(desc)
    ctrl.reset(st, CTX)
    t = ctrl.step(st, TaskCommand(t=0.0, base_velocity=np.array([0.6, 0.0, 0.0])))
    for j in LEGS:
        i = desc.joint_index(j)
        assert t.q[i] == pytest.approx(desc.keyframe_q()[i] + 0.25 * (0.1 if "knee" in j else 0.3), abs=1e-6)
    d["networks"][0]["action"]["clip"] = {"left_knee_joint": 0.1}
    e = _refused(tmp_path, d)
    assert e.key == "networks[0].action.clip" and "exactly the network's joints" in str(e)
