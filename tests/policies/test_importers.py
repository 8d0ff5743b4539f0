"""Importers: a unitree_rl_lab export and mjlab metadata become specs; what they do not say is
marked for the user and refused by key until filled in."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import yaml

from policies.export import mlp_to_onnx
from policies.importers import FILL_IN, import_policy, load_policy
from policies.spec import SpecError
from shs_runtime.cli.policy import main as policy_main

DATA = Path(__file__).resolve().parents[1] / "data" / "policies"
RL_LAB = DATA / "unitree_rl_lab_g1_velocity"
MJLAB_META = json.loads((DATA / "mjlab_g1_flat_velocity_metadata.json").read_text())


def test_the_unitree_rl_lab_export_imports_with_isaac_lab_joint_order(desc):
    spec = load_policy(RL_LAB)
    (net,) = spec.networks
    assert net.input_size == 480 and net.onnx.input_shape == (1, 480)
    ids = yaml.safe_load((RL_LAB / "deploy.yaml").read_text().split("stiffness")[0].replace("joint_ids_map:", "x:"))[
        "x"
    ]
    assert list(net.action_idx) == ids  # output i drives SDK motor joint_ids_map[i]
    assert spec.spec.joints[1] == "right_hip_pitch_joint"  # Isaac Lab order interleaves the legs
    # Gains are in SDK order in deploy.yaml, the default pose in Isaac Lab order: both land by name.
    assert spec.kp[desc.joint_index("left_knee_joint")] == 150.0
    assert spec.kp[desc.joint_index("waist_yaw_joint")] == 200.0
    assert spec.default_pose[desc.joint_index("left_elbow_joint")] == pytest.approx(0.97)
    assert spec.default_pose[desc.joint_index("right_shoulder_roll_joint")] == pytest.approx(-0.25)
    terms = [(s.spec.term, s.size, s.history, float(s.scale[0])) for s in net.slots]
    assert terms == [
        ("base_ang_vel", 3, 5, 0.2),
        ("projected_gravity", 3, 5, 1.0),
        ("velocity_command", 3, 5, 1.0),
        ("joint_pos_rel", 29, 5, 1.0),
        ("joint_vel", 29, 5, 0.05),
        ("last_action", 29, 5, 1.0),
    ]
    np.testing.assert_allclose(net.action_scale, 0.25)
    np.testing.assert_allclose(net.action_offset, spec.default_pose[net.action_idx])
    assert spec.driven.all() and spec.control_dt == pytest.approx(0.02)


@pytest.mark.parametrize("layout", ["flat", "run"])
def test_every_unitree_rl_lab_location_is_found(tmp_path, layout):
    if layout == "flat":
        root = Path(shutil.copytree(RL_LAB, tmp_path / "policy"))
        paths = [root, root / "deploy.yaml", root / "policy.onnx"]
    else:
        root = tmp_path / "run"
        (root / "params").mkdir(parents=True)
        (root / "exported").mkdir()
        shutil.copy(RL_LAB / "deploy.yaml", root / "params" / "deploy.yaml")
        shutil.copy(RL_LAB / "policy.onnx", root / "exported" / "policy.onnx")
        paths = [root, root / "exported" / "policy.onnx"]
    for p in paths:
        assert load_policy(p).networks[0].input_size == 480, p


def _deploy(tmp_path: Path, edit) -> Path:
    root = Path(shutil.copytree(RL_LAB, tmp_path / "policy"))
    text = (root / "deploy.yaml").read_text().replace("!!python/object/apply:builtins.slice [null, null, null]", "null")
    d = yaml.safe_load(text)
    edit(d)
    (root / "deploy.yaml").write_text(yaml.safe_dump(d, sort_keys=False))
    return root


@pytest.mark.parametrize(
    ("edit", "key", "says"),
    [
        (lambda d: d.pop("joint_ids_map"), "joint_ids_map", "missing key"),
        (lambda d: d.update(joint_ids_map=[0] * 29), "joint_ids_map", "duplicate motor index"),
        (lambda d: d.update(joint_ids_map=[*list(range(28)), 40]), "joint_ids_map", "SDK motor indices"),
        (lambda d: d.update(stiffness=[1.0] * 3), "stiffness", "list of numbers"),
        (lambda d: d.update(step_dt=0), "step_dt", "control period"),
        (lambda d: d["actions"].update(Other={}), "actions", "one JointPositionAction"),
    ],
)
def test_a_bad_deploy_yaml_is_refused_by_key(tmp_path, edit, key, says):
    root = _deploy(tmp_path, edit)
    with pytest.raises(SpecError) as exc:
        load_policy(root)
    assert exc.value.key == key and says in str(exc.value) and "deploy.yaml" in str(exc.value)


def test_a_term_the_runtime_lacks_is_marked_and_refused_with_the_way_out(tmp_path):
    root = _deploy(tmp_path, lambda d: d["observations"].update(height_scan={"scale": [1.0], "history_length": 1}))
    imp = import_policy(root)
    assert imp.missing and imp.missing[0][0] == "observations.height_scan"
    with pytest.raises(SpecError) as exc:
        load_policy(root)
    assert exc.value.key == "observations.height_scan" and "shs-policy spec --from" in str(exc.value)


def _mjlab(tmp_path: Path, meta: dict[str, str], n_in: int) -> Path:
    model = mlp_to_onnx([(np.zeros((n_in, 29), np.float32), np.zeros(29, np.float32))], dynamic_batch=False, opset=18)
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    p = tmp_path / "2026-12-18_walk.onnx"
    onnx.save(model, str(p))
    return p


def test_mjlab_metadata_without_base_lin_vel_runs_as_is(tmp_path, desc):
    meta = {**MJLAB_META, "observation_names": "base_ang_vel,projected_gravity,joint_pos,joint_vel,actions,command"}
    for k in (
        "observation_terms_scale",
        "observation_terms_flatten_history_dim",
        "observation_terms_history_length",
        "observation_terms_clip",
    ):
        meta[k] = ",".join(meta[k].split(",")[1:])
    spec = load_policy(_mjlab(tmp_path, meta, 96))
    (net,) = spec.networks
    assert [s.spec.term for s in net.slots] == [
        "base_ang_vel",
        "projected_gravity",
        "joint_pos_rel",
        "joint_vel",
        "last_action",
        "velocity_command",
    ]
    assert net.input_size == 96 and net.spec.normalizer.kind == "baked"
    assert spec.kp[desc.joint_index("left_hip_roll_joint")] == pytest.approx(99.098)
    assert net.action_scale[desc.joint_names.index("left_wrist_pitch_joint")] == pytest.approx(0.075)
    assert spec.control_dt == pytest.approx(0.02)


def test_mjlab_base_lin_vel_is_marked_for_the_user(tmp_path, capsys):
    p = _mjlab(tmp_path, MJLAB_META, 99)
    with pytest.raises(SpecError) as exc:
        load_policy(p)
    assert exc.value.key == "networks[0].observation[0].term" and "state estimator" in str(exc.value)
    out = tmp_path / "spec.yaml"
    assert policy_main(["spec", "--from", str(p), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "1 part(s) to fill in" in err and "base_lin_vel" in err
    text = out.read_text()
    assert f"term: '{FILL_IN}: base_lin_vel" in text or f'term: "{FILL_IN}: base_lin_vel' in text
    assert policy_main(["inspect", str(out)]) == 2  # refused until filled in
    assert "unknown observation term" in capsys.readouterr().err
    assert policy_main(["spec", "--from", str(p), "--out", str(out)]) == 2  # no overwrite without --force
    assert "key '--out'" in capsys.readouterr().err


def test_shs_policy_inspect_and_spec_round_trip(tmp_path, capsys):
    assert policy_main(["inspect", str(RL_LAB)]) == 0
    text = capsys.readouterr().out
    assert "obs[1, 480] -> actions[1, 29]" in text
    assert "   335   29    5  last_action" in text
    out = tmp_path / "sub" / "spec.yaml"
    out.parent.mkdir()
    assert policy_main(["spec", "--from", str(RL_LAB / "deploy.yaml"), "--out", str(out)]) == 0
    capsys.readouterr()
    assert policy_main(["inspect", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (
        d["networks"][0]["input_size"] == 480
        and Path(d["networks"][0]["file"]).resolve() == (RL_LAB / "policy.onnx").resolve()
    )
    assert policy_main(["terms", "--json"]) == 0
    assert {t["name"] for t in json.loads(capsys.readouterr().out)} >= {"gait_phase", "velocity_command", "k_star"}


def test_shs_policy_check_runs_any_policy_on_the_empty_floor(capsys):
    assert policy_main(["check", str(RL_LAB), "--seconds", "3", "--velocity", "0.4", "0", "0", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["ok"] and r["policy_ticks"] == 150 and not r["run"]["fell"]
    assert r["run"]["truth"]["base_velocity"]["vx"] > 0.15
    assert set(r["latency_us"]) == {"observation", "policy", "step"}
