"""Writing bundles: MLPs to ONNX from numpy weights, contract stamping, synthetic bundles.

A trainer that exports its two actors to ONNX (e.g. ``torch.onnx.export``) calls
`write_bundle` with its manifest; the contract is then also stamped into each ONNX file's
``metadata_props`` so the loader can cross-check the joint order the network was exported
with. `make_synthetic_bundle` writes an untrained bundle (random 256-256-128 ELU MLPs) for
tests, the benchmark and `shs-policy check`.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import yaml
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

from hal.robot.description import RobotDescription, Side, default_description
from hal.schema import to_dict
from policies.bundle import (
    ACTOR_DIMS,
    BUNDLE_FORMAT,
    MANIFEST_FILE,
    METADATA_ACTOR,
    METADATA_JOINTS,
    METADATA_LAYOUT,
    METADATA_MANIFEST,
    METADATA_OBS_JOINTS,
    METADATA_WORKING_SIDE,
)
from policies.hold import HoldGains
from policies.observation import LAYOUT_NAME, OBS_SIZE, SHS143, layout_signature
from policies.wbkr import KeypointFrames

FloatArray = NDArray[np.float64]
Layer = tuple[NDArray[np.floating[Any]], NDArray[np.floating[Any]]]
"""(W, b) of one dense layer: W is (in, out), y = x W + b."""

DEFAULT_OPSET = 17
HIDDEN = (256, 256, 128)
"""Hidden sizes of the paper-scale actors."""


def mlp_to_onnx(
    layers: Sequence[Layer],
    *,
    input_name: str = "obs",
    output_name: str = "actions",
    activation: str = "Elu",
    opset: int = DEFAULT_OPSET,
    dynamic_batch: bool = True,
    baked_normalizer: tuple[FloatArray, FloatArray] | None = None,
    dtype: int = TensorProto.FLOAT,
) -> onnx.ModelProto:
    """An MLP (Gemm + activation, none after the last layer) as an ONNX model.

    Args:
        layers: dense layers in order.
        input_name: graph input name.
        output_name: graph output name.
        activation: ONNX activation op between layers (Elu: alpha 1).
        opset: ai.onnx opset.
        dynamic_batch: batch dimension symbolic ("batch") instead of 1.
        baked_normalizer: (mean, std) applied inside the graph, (x - mean) / std.
        dtype: element type of the graph input and output (tests use DOUBLE to trigger refusal).
    """
    np_dtype = np.float64 if dtype == TensorProto.DOUBLE else np.float32
    n_in = int(layers[0][0].shape[0])
    n_out = int(layers[-1][0].shape[1])
    batch: int | str = "batch" if dynamic_batch else 1
    inits: list[onnx.TensorProto] = []
    nodes: list[onnx.NodeProto] = []
    x = input_name
    if baked_normalizer is not None:
        mean, std = baked_normalizer
        inits += [
            numpy_helper.from_array(np.asarray(mean, np_dtype).reshape(1, -1), "norm_mean"),
            numpy_helper.from_array(np.asarray(std, np_dtype).reshape(1, -1), "norm_std"),
        ]
        nodes += [
            helper.make_node("Sub", [x, "norm_mean"], ["obs_centred"]),
            helper.make_node("Div", ["obs_centred", "norm_std"], ["obs_normalised"]),
        ]
        x = "obs_normalised"
    for i, (W, b) in enumerate(layers):
        last = i == len(layers) - 1
        inits += [
            numpy_helper.from_array(np.asarray(W, np_dtype), f"W{i}"),
            numpy_helper.from_array(np.asarray(b, np_dtype).reshape(-1), f"b{i}"),
        ]
        y = output_name if last else f"h{i}"
        nodes.append(helper.make_node("Gemm", [x, f"W{i}", f"b{i}"], [y if last else f"z{i}"]))
        if not last:
            nodes.append(helper.make_node(activation, [f"z{i}"], [y]))
        x = y
    graph = helper.make_graph(
        nodes,
        "shs_actor",
        [helper.make_tensor_value_info(input_name, dtype, [batch, n_in])],
        [helper.make_tensor_value_info(output_name, dtype, [batch, n_out])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)], producer_name="shs-runtime")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def random_mlp(
    rng: np.random.Generator,
    n_in: int,
    n_out: int,
    hidden: Sequence[int] = HIDDEN,
    out_gain: float = 0.01,
) -> list[Layer]:
    """Random dense layers (He-scaled hidden layers, last layer scaled by `out_gain`)."""
    sizes = [n_in, *hidden, n_out]
    layers: list[Layer] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        gain = out_gain if i == len(sizes) - 2 else 1.0
        W = rng.standard_normal((a, b)) * np.sqrt(2.0 / a) * gain
        layers.append((W.astype(np.float32), np.zeros(b, np.float32)))
    return layers


def stamp_contract(model: onnx.ModelProto, manifest: dict[str, Any], actor: str) -> None:
    """Write the bundle contract into the model's metadata_props (replacing `shs.*` keys)."""
    keep = [p for p in model.metadata_props if not p.key.startswith("shs.")]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    values = {
        METADATA_MANIFEST: json.dumps(manifest, sort_keys=True),
        METADATA_ACTOR: actor,
        METADATA_JOINTS: ",".join(manifest["actors"][actor]["joint_names"]),
        METADATA_OBS_JOINTS: ",".join(manifest["observation"]["joint_names"]),
        METADATA_LAYOUT: manifest["observation"]["layout"],
        METADATA_WORKING_SIDE: manifest["working_side"],
    }
    helper.set_model_props(model, {**{p.key: p.value for p in keep}, **values})


def write_bundle(
    directory: str | Path,
    manifest: dict[str, Any],
    models: dict[str, onnx.ModelProto],
    *,
    embed_contract: bool = True,
    write_manifest: bool = True,
) -> Path:
    """Write ``manifest.yaml`` and the two ONNX files into `directory` (created if needed).

    Args:
        directory: bundle directory.
        manifest: the manifest as plain data (schema of `policies.bundle.Manifest`).
        models: ONNX model per actor ("body", "arm").
        embed_contract: stamp the manifest into each file's metadata_props.
        write_manifest: False writes only the ONNX files (the contract then lives in them).
    """
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    for actor, model in models.items():
        m = onnx.ModelProto()
        m.CopyFrom(model)
        if embed_contract:
            stamp_contract(m, manifest, actor)
        onnx.save(m, str(root / manifest["actors"][actor]["file"]))
    if write_manifest:
        (root / MANIFEST_FILE).write_text(
            "# SHS dual-policy bundle manifest (see docs/policy_contract.md)\n"
            + yaml.safe_dump(manifest, sort_keys=False, default_flow_style=None, width=100)
        )
    return root


def default_manifest(
    desc: RobotDescription | None = None,
    *,
    working_side: Side = "right",
    observation_joint_names: Sequence[str] | None = None,
    action_scale: float = 0.25,
    action_clip: float | None = 5.0,
    normalizers: dict[str, tuple[FloatArray, FloatArray] | None] | None = None,
    provenance: dict[str, Any] | None = None,
    name: str = "synthetic",
) -> dict[str, Any]:
    """A complete manifest for the robot: knees-bent q0, stiff hold gains, motor-order joints.

    Args:
        desc: robot description.
        working_side: the working hand.
        observation_joint_names: joint order of q - q0 and dq (default: motor order).
        action_scale: one scale for every joint [rad].
        action_clip: action clip (None: no clip).
        normalizers: per actor (mean, std), or None for a baked normaliser (default: 0 / 1).
        provenance: free-form provenance.
        name: bundle name.
    """
    desc = desc or default_description()
    names = desc.joint_names
    arm = list(desc.arm_joints(working_side))
    body = [n for n in names if n not in arm]
    q0 = desc.keyframe_q("knees_bent_stand")
    kp, kd = HoldGains().gains(desc)
    norms = normalizers or {}
    actors: dict[str, Any] = {}
    for actor, joints in (("body", body), ("arm", arm)):
        nm = norms.get(actor, (np.zeros(OBS_SIZE), np.ones(OBS_SIZE)))
        normalizer: dict[str, Any] = (
            {"kind": "baked"} if nm is None else {"kind": "mean_std", "mean": _floats(nm[0]), "std": _floats(nm[1])}
        )
        actors[actor] = {
            "file": f"{actor}.onnx",
            "input_name": "obs",
            "output_name": "actions",
            "joint_names": joints,
            "normalizer": normalizer,
        }
    return {
        "format": BUNDLE_FORMAT,
        "version": 1,
        "name": name,
        "robot": desc.name,
        "working_side": working_side,
        "rates": {"policy_hz": 50.0, "pd_hz": 200.0},
        "observation": {
            "layout": LAYOUT_NAME,
            "size": OBS_SIZE,
            "slices": [{"name": n, "size": s} for n, s in layout_signature(SHS143)],
            "joint_names": list(observation_joint_names or names),
            "wbkr_frames": to_dict(KeypointFrames()),
        },
        "actors": actors,
        "action": {
            "q0": {n: round(float(v), 6) for n, v in zip(names, q0, strict=True)},
            "scale": float(action_scale),
            "kp": {n: round(float(v), 4) for n, v in zip(names, kp, strict=True)},
            "kd": {n: round(float(v), 4) for n, v in zip(names, kd, strict=True)},
            "clip": action_clip,
        },
        "provenance": provenance or {},
    }


def _floats(a: FloatArray) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


def make_synthetic_bundle(
    directory: str | Path,
    *,
    seed: int = 0,
    hidden: Sequence[int] = HIDDEN,
    out_gain: float = 0.01,
    working_side: Side = "right",
    baked: bool = False,
    embed_contract: bool = True,
    write_manifest: bool = True,
    desc: RobotDescription | None = None,
    **manifest_kwargs: Any,
) -> Path:
    """Write an untrained bundle: two random ELU MLPs (143 -> hidden -> 22 / 7).

    Args:
        directory: bundle directory.
        seed: weight seed.
        hidden: hidden layer sizes.
        out_gain: scale of the last layer (0 makes both actors output exactly 0).
        working_side: the working hand.
        baked: put the (unit) normaliser in the graph instead of the manifest.
        embed_contract: stamp the contract into metadata_props.
        write_manifest: write manifest.yaml (False: contract only in the ONNX files).
        desc: robot description.
        **manifest_kwargs: passed to `default_manifest`.
    """
    rng = np.random.default_rng(seed)
    mean, std = np.zeros(OBS_SIZE), np.ones(OBS_SIZE)
    normalizers: dict[str, tuple[FloatArray, FloatArray] | None] = {
        a: (None if baked else (mean, std)) for a in ACTOR_DIMS
    }
    manifest = default_manifest(
        desc,
        working_side=working_side,
        normalizers=normalizers,
        provenance={
            "tool": "policies.export.make_synthetic_bundle",
            "seed": seed,
            "hidden": list(hidden),
            "activation": "elu",
            "out_gain": out_gain,
            "trained": False,
        },
        **manifest_kwargs,
    )
    models = {
        actor: mlp_to_onnx(
            random_mlp(rng, OBS_SIZE, dim, hidden, out_gain),
            baked_normalizer=(mean, std) if baked else None,
        )
        for actor, dim in ACTOR_DIMS.items()
    }
    return write_bundle(directory, manifest, models, embed_contract=embed_contract, write_manifest=write_manifest)


def make_nan_on_upright_bundle(directory: str | Path) -> Path:
    """A fault-drill bundle whose arm actor outputs sqrt(projected gravity z).

    Finite on the loader's zero-observation warm-up, NaN as soon as the robot stands upright
    (g_z = -1): a real ONNX graph that exercises the non-finite-action path end to end.
    """
    from policies.observation import SLICES

    W = np.zeros((OBS_SIZE, 7), np.float32)
    W[SLICES["projected_gravity"].offset + 2, :] = 1.0
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "W"], ["z"]), helper.make_node("Sqrt", ["z"], ["actions"])],
        "nan_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", OBS_SIZE])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["batch", 7])],
        initializer=[numpy_helper.from_array(W, "W")],
    )
    arm = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    arm.ir_version = 8
    onnx.checker.check_model(arm)
    body = mlp_to_onnx(random_mlp(np.random.default_rng(0), OBS_SIZE, 22, (8,), out_gain=0.0))
    return write_bundle(directory, default_manifest(), {"arm": arm, "body": body})
