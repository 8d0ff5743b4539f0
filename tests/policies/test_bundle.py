"""Bundle loading: a valid bundle loads, and every refusal names file, key, expected and found."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto

from hal.errors import ConfigError
from policies.bundle import (
    BundleError,
    BundleFileError,
    ContractMismatchError,
    DtypeError,
    JointNamesError,
    ManifestError,
    NormalizerError,
    ObservationSizeError,
    OnnxSignatureError,
    load_bundle,
)
from policies.export import make_synthetic_bundle, mlp_to_onnx, random_mlp, stamp_contract

from .conftest import edit_manifest, read_manifest


def _raises(exc_type: type[BundleError], bundle: Path, *, file: str, key: str, expected=None, found=None):
    """Load `bundle`, expect `exc_type` (exactly), check the message names everything."""
    with pytest.raises(BundleError) as info:
        load_bundle(bundle)
    err = info.value
    assert type(err) is exc_type, f"{type(err).__name__}: {err}"
    text = str(err)
    assert file in (err.source or "") and file in text, text
    assert err.key is not None and key in err.key and key in text, text
    if expected is not None:
        assert expected in str(err.expected) and "expected" in text, text
    if found is not None:
        assert found in str(err.found) and "found" in text, text
    return err


# -- valid bundles --------------------------------------------------------------------------
def test_synthetic_bundle_loads_and_maps_by_name(synthetic_bundle, desc):
    b = load_bundle(synthetic_bundle)
    assert b.working_side == "right" and b.policy_dt == pytest.approx(0.02)
    assert b.notes == ()
    names = [desc.joint_names[i] for i in b.action_joint_idx]
    assert names[:7] == list(desc.arm_joints("right"))
    assert sorted(b.action_joint_idx.tolist()) == list(range(29))
    np.testing.assert_allclose(b.q0, desc.keyframe_q())
    assert b.onnx["arm"].input_shape == ("batch", 143) and b.onnx["arm"].output_shape == ("batch", 7)
    assert b.onnx["body"].output_shape == ("batch", 22)
    assert b.onnx["body"].opset == 17 and len(b.onnx["body"].sha256) == 64


def test_contract_from_metadata_without_manifest(bundle_copy):
    (bundle_copy / "manifest.yaml").unlink()
    b = load_bundle(bundle_copy)
    assert "metadata_props" in b.contract_source and "body.onnx" in b.contract_source
    assert b.manifest.actors.arm.joint_names[0] == "right_shoulder_pitch_joint"


def test_static_batch_and_baked_normaliser_load(tmp_path):
    make_synthetic_bundle(tmp_path / "b", baked=True)
    b = load_bundle(tmp_path / "b")
    assert b.normalizer("arm") is None and b.manifest.actors.body.normalizer.kind == "baked"
    model = mlp_to_onnx(random_mlp(np.random.default_rng(0), 143, 7, (8,)), dynamic_batch=False)
    stamp_contract(model, read_manifest(tmp_path / "b"), "arm")
    onnx.save(model, str(tmp_path / "b" / "arm.onnx"))
    assert load_bundle(tmp_path / "b").onnx["arm"].input_shape == (1, 143)


def test_bundle_without_metadata_loads_with_a_note(tmp_path):
    make_synthetic_bundle(tmp_path / "b", embed_contract=False)
    b = load_bundle(tmp_path / "b")
    assert any("could not be cross-checked" in n for n in b.notes)


# -- missing / unreadable files -------------------------------------------------------------
def test_missing_onnx_file(bundle_copy):
    (bundle_copy / "arm.onnx").unlink()
    _raises(BundleFileError, bundle_copy, file="manifest.yaml", key="actors.arm.file",
            expected="existing ONNX file", found=str(bundle_copy / "arm.onnx"))


def test_missing_bundle_directory(tmp_path):
    with pytest.raises(BundleFileError, match="not found"):
        load_bundle(tmp_path / "nope")


def test_no_manifest_and_no_metadata(tmp_path):
    make_synthetic_bundle(tmp_path / "b", embed_contract=False)
    (tmp_path / "b" / "manifest.yaml").unlink()
    _raises(BundleFileError, tmp_path / "b", file="body.onnx", key="metadata_props.shs.manifest")


def test_corrupt_onnx_file(bundle_copy):
    (bundle_copy / "body.onnx").write_bytes(b"\x08\x07garbage, not a protobuf")
    _raises(BundleFileError, bundle_copy, file="body.onnx", key="actors.body.file", expected="ONNX model")


# -- joint names ----------------------------------------------------------------------------
def test_two_joint_names_swapped_in_manifest_vs_onnx(bundle_copy):
    def swap(m):
        j = m["actors"]["body"]["joint_names"]
        j[1], j[2] = j[2], j[1]

    err = _raises(ContractMismatchError, edit_manifest(bundle_copy, swap), file="body.onnx",
                  key="actors.body.joint_names")
    assert "left_hip_roll_joint" in str(err) and "left_hip_yaw_joint" in str(err)
    assert "different order" in str(err)


def test_two_observation_joints_swapped(bundle_copy):
    def swap(m):
        j = m["observation"]["joint_names"]
        j[0], j[6] = j[6], j[0]

    err = _raises(ContractMismatchError, edit_manifest(bundle_copy, swap), file=".onnx",
                  key="observation.joint_names")
    assert "right_hip_pitch_joint" in str(err)


def test_joint_swapped_between_arm_and_body(bundle_copy):
    def swap(m):
        a, b = m["actors"]["arm"]["joint_names"], m["actors"]["body"]["joint_names"]
        i = b.index("left_elbow_joint")
        a[3], b[i] = b[i], a[3]

    _raises(JointNamesError, edit_manifest(bundle_copy, swap), file="manifest.yaml",
            key="actors.arm.joint_names[3]", found="left_elbow_joint")


def test_q0_of_two_joints_swapped(bundle_copy):
    def swap(m):
        q0 = m["action"]["q0"]
        a, b = "left_hip_pitch_joint", "left_ankle_pitch_joint"  # both within the other's limits
        q0[a], q0[b] = q0[b], q0[a]

    _raises(ContractMismatchError, edit_manifest(bundle_copy, swap), file="body.onnx", key="action.q0")


def test_unknown_joint_name_lists_the_valid_ones(bundle_copy):
    def rename(m):
        m["observation"]["joint_names"][4] = "left_ankle_joint"

    err = _raises(JointNamesError, edit_manifest(bundle_copy, rename), file="manifest.yaml",
                  key="observation.joint_names[4]", found="left_ankle_joint")
    assert "Available joints: left_hip_pitch_joint" in str(err)


def test_duplicate_joint_name(bundle_copy):
    def dup(m):
        m["actors"]["body"]["joint_names"][5] = m["actors"]["body"]["joint_names"][0]

    err = _raises(JointNamesError, edit_manifest(bundle_copy, dup), file="manifest.yaml",
                  key="actors.body.joint_names[5]", found="left_hip_pitch_joint")
    assert "duplicate" in str(err)


def test_wrong_number_of_joints(bundle_copy):
    def drop(m):
        m["actors"]["arm"]["joint_names"].pop()

    err = _raises(JointNamesError, edit_manifest(bundle_copy, drop), file="manifest.yaml",
                  key="actors.arm.joint_names", expected="7 names", found="6")
    assert "missing: right_wrist_yaw_joint" in str(err)


def test_per_joint_map_missing_a_joint(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["action"]["kp"].pop("waist_yaw_joint"))
    _raises(JointNamesError, bundle_copy, file="manifest.yaml", key="action.kp", expected="all 29")


def test_working_side_left_needs_left_arm_joints(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m.update(working_side="left"))
    _raises(JointNamesError, bundle_copy, file="manifest.yaml", key="actors.arm.joint_names[0]",
            found="right_shoulder_pitch_joint")


# -- observation size / layout ----------------------------------------------------------------
def _replace_onnx(bundle: Path, actor: str, model: onnx.ModelProto, *, stamp: bool = True) -> None:
    if stamp:
        stamp_contract(model, read_manifest(bundle), actor)
    onnx.save(model, str(bundle / f"{actor}.onnx"))


def test_wrong_observation_size_in_onnx(bundle_copy):
    model = mlp_to_onnx(random_mlp(np.random.default_rng(0), 142, 22, (8,)))
    _replace_onnx(bundle_copy, "body", model)
    _raises(ObservationSizeError, bundle_copy, file="body.onnx", key="graph.input[obs]",
            expected="[1, 143]", found="142")


def test_wrong_observation_size_in_manifest(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["observation"].update(size=142))
    _raises(ObservationSizeError, bundle_copy, file="manifest.yaml", key="observation.size",
            expected="143", found="142")


def test_observation_slices_differ(bundle_copy):
    def reorder(m):
        s = m["observation"]["slices"]
        s[0], s[1] = s[1], s[0]

    _raises(ObservationSizeError, edit_manifest(bundle_copy, reorder), file="manifest.yaml",
            key="observation.slices[0]", expected="base_ang_vel", found="projected_gravity")


def test_unknown_layout(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["observation"].update(layout="shs-150"))
    _raises(ObservationSizeError, bundle_copy, file="manifest.yaml", key="observation.layout",
            expected="shs-143", found="shs-150")


# -- dtypes, names, shapes, opset -------------------------------------------------------------
def test_wrong_dtype(bundle_copy):
    model = mlp_to_onnx(random_mlp(np.random.default_rng(0), 143, 7, (8,)), dtype=TensorProto.DOUBLE)
    _replace_onnx(bundle_copy, "arm", model)
    _raises(DtypeError, bundle_copy, file="arm.onnx", key="graph.input[obs]",
            expected="tensor(float)", found="tensor(double)")


def test_wrong_action_size(bundle_copy):
    shutil.copy(bundle_copy / "body.onnx", bundle_copy / "arm.onnx")  # files mixed up
    _raises(OnnxSignatureError, bundle_copy, file="arm.onnx", key="graph.output[actions]",
            expected="[1, 7]", found="22")


def test_wrong_input_name(bundle_copy):
    model = mlp_to_onnx(random_mlp(np.random.default_rng(0), 143, 7, (8,)), input_name="observation")
    _replace_onnx(bundle_copy, "arm", model)
    _raises(OnnxSignatureError, bundle_copy, file="arm.onnx", key="graph.input", expected="obs",
            found="observation")


def test_old_opset(bundle_copy):
    model = mlp_to_onnx(random_mlp(np.random.default_rng(0), 143, 7, (8,)), opset=11)
    _replace_onnx(bundle_copy, "arm", model)
    _raises(OnnxSignatureError, bundle_copy, file="arm.onnx", key="opset_import", expected="13..",
            found="11")


def test_onnx_exported_for_the_other_actor(bundle_copy):
    model = onnx.load(str(bundle_copy / "arm.onnx"))
    manifest = read_manifest(bundle_copy)
    stamp_contract(model, manifest, "arm")
    for p in model.metadata_props:
        if p.key == "shs.actor":
            p.value = "body"
    onnx.save(model, str(bundle_copy / "arm.onnx"))
    _raises(ContractMismatchError, bundle_copy, file="arm.onnx", key="shs.actor", expected="arm",
            found="body")


# -- normalisers ------------------------------------------------------------------------------
def test_nan_normaliser(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["actors"]["body"]["normalizer"]["mean"].__setitem__(17, math.nan))
    err = _raises(NormalizerError, bundle_copy, file="manifest.yaml",
                  key="actors.body.normalizer.mean[17]", expected="[-10000, 10000]", found="nan")
    assert "joint_pos_rel[11]" in str(err) and "finite" in str(err)


def test_zero_std(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["actors"]["arm"]["normalizer"]["std"].__setitem__(140, 0.0))
    _raises(NormalizerError, bundle_copy, file="manifest.yaml", key="actors.arm.normalizer.std[140]",
            expected="(0, 10000]", found="0.0")


def test_wrong_normaliser_size(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["actors"]["arm"]["normalizer"]["std"].pop())
    _raises(NormalizerError, bundle_copy, file="manifest.yaml", key="actors.arm.normalizer.std",
            expected="143 values", found="142 values")


# -- schema and values ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("edit", "key", "expected", "found"),
    [
        (lambda m: m.update(version=2), "version", "[1]", "2"),
        (lambda m: m.update(format="something"), "format", "shs-policy-bundle", "something"),
        (lambda m: m.update(robot="h1"), "robot", "unitree_g1_29dof", "h1"),
        (lambda m: m.update(colour="red"), "colour", None, None),
        (lambda m: m.update(working_side="middle"), "working_side", "left", "middle"),
        (lambda m: m["rates"].update(pd_hz=190.0), "rates.pd_hz", None, "190.0"),
        (lambda m: m["action"].update(scale=-0.25), "action.scale", "(0, 2]", "-0.25"),
        (lambda m: m["action"].update(clip=0.0), "action.clip", "(0, 100]", "0.0"),
        (lambda m: m["action"]["q0"].update(left_knee_joint=3.0), "action.q0.left_knee_joint", "within", "3.0"),
        (lambda m: m["action"]["kd"].update(waist_yaw_joint=-1.0), "action.kd.waist_yaw_joint", "[0, 160]", "-1.0"),
        (lambda m: m["action"]["kp"].update(waist_yaw_joint="stiff"), "action.kp", None, "stiff"),
        (lambda m: m["actors"]["arm"].pop("joint_names"), "actors.arm.joint_names", None, None),
        (lambda m: m["actors"]["body"]["normalizer"].update(kind="zscore"), "actors.body.normalizer.kind",
         "mean_std", "zscore"),
    ],
)
def test_manifest_schema_refusals(bundle_copy, edit, key, expected, found):
    _raises(ManifestError, edit_manifest(bundle_copy, edit), file="manifest.yaml", key=key,
            expected=expected, found=found)


def test_every_refusal_is_a_config_error(bundle_copy):
    (bundle_copy / "arm.onnx").unlink()
    with pytest.raises(ConfigError):
        load_bundle(bundle_copy)
