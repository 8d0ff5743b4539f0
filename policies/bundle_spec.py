"""SHS-143 dual-policy bundles as policy specs: the paper's contract in the spec language.

`bundle_spec(bundle)` writes a loaded bundle (`policies.bundle.load_bundle`, which keeps every
SHS-143 refusal) as a `PolicySpec`: two networks, the working arm's (pi_w) then the body's
(pi_b), both reading the same twelve terms of `SHS143` in order, `last_action` being the
combined [a_w, a_b]; the manifest's q0, scale, gains, clip and normalisers. The spec path then
builds exactly the observation `ObservationBuilder` builds (a test compares them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hal.robot.description import RobotDescription
from policies.bundle import MANIFEST_FILE, PolicyBundle, load_bundle
from policies.observation import SHS143
from policies.spec import LoadedSpec, PolicySpec, check_spec, parse_spec


def bundle_spec_dict(bundle: PolicyBundle) -> dict[str, Any]:
    """The bundle's contract as spec data."""
    m = bundle.manifest
    a = m.action
    terms: list[dict[str, Any]] = []
    for s in SHS143:
        term = "last_action" if s.name == "prev_action" else s.name
        t: dict[str, Any] = {"term": term}
        if term == "last_action":
            t["params"] = {"networks": ["arm", "body"]}
        elif term in ("joint_pos_rel", "joint_vel"):
            t["term"] = "joint_vel" if s.name == "joint_vel" else "joint_pos_rel"
            t["params"] = {"joints": list(m.observation.joint_names)}
        terms.append(t)
    networks = []
    for actor in ("arm", "body"):
        act = getattr(m.actors, actor)
        scale = a.scale if isinstance(a.scale, float) else {j: a.scale[j] for j in act.joint_names}
        networks.append({
            "name": actor,
            "file": act.file,
            "input_name": act.input_name,
            "output_name": act.output_name,
            "observation": terms,
            "action": {"joints": list(act.joint_names), "scale": scale, "clip": a.clip},
            "normalizer": {"kind": act.normalizer.kind, "mean": list(act.normalizer.mean),
                           "std": list(act.normalizer.std), "clip": act.normalizer.clip},
        })  # fmt: skip
    return {
        "format": "shs-policy-spec",
        "version": 1,
        "name": m.name or bundle.path.name,
        "robot": m.robot,
        "control_hz": m.rates.policy_hz,
        "working_side": m.working_side,
        "joints": list(m.observation.joint_names),
        "default_pose": dict(a.q0),
        "kp": dict(a.kp),
        "kd": dict(a.kd),
        "networks": networks,
        "wbkr_frames": {
            "pelvis": m.observation.wbkr_frames.pelvis,
            "torso": m.observation.wbkr_frames.torso,
            "shoulder": m.observation.wbkr_frames.shoulder,
            "elbow": m.observation.wbkr_frames.elbow,
            "hand": m.observation.wbkr_frames.hand,
            "foot": m.observation.wbkr_frames.foot,
        },
        "provenance": {"bundle": str(bundle.path), **dict(m.provenance)},
    }


def bundle_spec(bundle: PolicyBundle, desc: RobotDescription | None = None) -> LoadedSpec:
    """The loaded bundle as a checked spec (its ONNX files re-checked against the spec's sizes)."""
    src = str(bundle.path / MANIFEST_FILE)
    spec: PolicySpec = parse_spec(bundle_spec_dict(bundle), src)
    return check_spec(spec, bundle.path / MANIFEST_FILE, desc)


def spec_from_bundle(path: str | Path, desc: RobotDescription | None = None) -> LoadedSpec:
    """Load the bundle directory at `path` (every SHS-143 refusal) and give it as a spec."""
    return bundle_spec(load_bundle(path, desc), desc)
