"""Importers: policy specs from the export conventions of the open G1 training frameworks.

- **unitree_rl_lab** (`deploy.yaml` beside `policy.onnx`; a training run's `params/deploy.yaml`
  + `exported/policy.onnx`): joint order from `joint_ids_map` (Isaac Lab order -> SDK motor
  index), gains in SDK order, default pose, action scale/offset and joint terms in Isaac Lab
  order, each observation term's scale, clip and history; its Python `slice` tag for "all
  joints" is read as such.
- **mjlab** (ONNX `metadata_props`: `joint_names`, `joint_stiffness`, `joint_damping`,
  `default_joint_pos`, `action_scale`, `observation_names`, optional `observation_terms_*`):
  the observation normaliser is in the graph; the control rate is not recorded (50 Hz, the
  convention of every mjlab G1 task); a term the robot cannot measure (`base_lin_vel`) is
  marked for the user to fill in.

`import_policy(path)` gives the spec as plain data plus what could not be read (`Imported.missing`,
each a key and why); `shs-policy spec --from FILE` writes it as YAML with those parts marked
``FILL_IN: ...``, which `load_spec` refuses by key until they are filled in. `load_policy(path)`
is what `shs-run --policy` calls: a spec YAML, an ONNX file (its own ``shs.spec``, else its
framework metadata), a unitree_rl_lab run or export directory, or an SHS bundle directory.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.errors import ConfigError
from hal.robot.description import RobotDescription, default_description
from hal.schema import parse_yaml, read_text
from policies.bundle import MANIFEST_FILE, is_bundle_dir, load_onnx_model, onnx_metadata
from policies.spec import METADATA_SPEC, SPEC_FORMAT, LoadedSpec, SpecError, check_spec, load_spec, parse_spec

FILL_IN = "FILL_IN"
"""Prefix of a value an importer could not determine (refused by `load_spec` until replaced)."""

#: unitree_rl_lab / Isaac Lab observation term -> this runtime's term.
UNITREE_RL_LAB_TERMS = {
    "base_ang_vel": "base_ang_vel",
    "projected_gravity": "projected_gravity",
    "velocity_commands": "velocity_command",
    "joint_pos_rel": "joint_pos_rel",
    "joint_pos": "joint_pos",
    "joint_vel_rel": "joint_vel",
    "joint_vel": "joint_vel",
    "last_action": "last_action",
    "gait_phase": "gait_phase",
}
#: mjlab observation term -> (this runtime's term, or None: not measurable on the robot).
MJLAB_TERMS: dict[str, str | None] = {
    "base_ang_vel": "base_ang_vel",
    "projected_gravity": "projected_gravity",
    "joint_pos": "joint_pos_rel",  # mjlab's `joint_pos` term is joint_pos_rel (q - default)
    "joint_vel": "joint_vel",
    "actions": "last_action",
    "command": "velocity_command",
    "twist": "velocity_command",
    "base_lin_vel": None,
    # Term names are the task config's own: Isaac Lab's mdp names are common too.
    "velocity_commands": "velocity_command",
    "joint_pos_rel": "joint_pos_rel",
    "joint_vel_rel": "joint_vel",
    "last_action": "last_action",
    "gait_phase": "gait_phase",
}
MJLAB_GAIT_PERIOD_KEY = "gait_period"
"""Not an mjlab key: the period [s] of a `gait_phase` term, when an exporter records it."""
MJLAB_UNMEASURABLE = {
    "base_lin_vel": "the base's linear velocity is not reported by the robot (it needs a state estimator)"
}
MJLAB_DEFAULT_HZ = 50.0
_SLICE_TAG = re.compile(r"!!python/object/apply:builtins\.slice\s*\[\s*null\s*,\s*null\s*,\s*null\s*\]")


@dataclass(kw_only=True)
class Imported:
    """A spec as plain data, and what the source did not say."""

    spec: dict[str, Any]
    path: Path
    """Where `spec`'s network files are relative to (the spec's own path)."""
    framework: str
    missing: list[tuple[str, str]] = field(default_factory=list)
    """(key, why) of every value marked FILL_IN."""
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------
# dispatch
# ---------------------------------------------------------------------------------------
def load_policy(path: str | Path, desc: RobotDescription | None = None) -> LoadedSpec:
    """The policy at `path` as a checked spec (see the module docstring for what `path` may be).

    Raises:
        SpecError: unreadable, inconsistent, or an import with parts only the user can fill in
            (naming them, and `shs-policy spec --from` to write a spec to complete).
    """
    p = Path(path)
    if is_bundle_dir(p):
        from policies.bundle_spec import spec_from_bundle  # SHS bundles keep their own loader

        return spec_from_bundle(p, desc)
    if p.suffix.lower() in (".yaml", ".yml") and p.is_file() and _is_spec_yaml(p):
        return load_spec(p, desc)
    if p.suffix.lower() == ".onnx" and p.is_file() and METADATA_SPEC in onnx_metadata(load_onnx_model(p, "file")):
        return load_spec(p, desc)
    imp = import_policy(p, desc)
    if imp.missing:
        key, why = imp.missing[0]
        raise SpecError(
            f"the {imp.framework} export does not say everything the runtime needs ({len(imp.missing)} part(s)): {why}",
            source=str(p),
            key=key,
            expected=f"a spec: shs-policy spec --from {p} --out spec.yaml, then fill in the {FILL_IN} parts",
        )
    return check_spec(parse_spec(imp.spec, str(imp.path)), imp.path, desc)


def import_policy(path: str | Path, desc: RobotDescription | None = None) -> Imported:
    """Read a framework export at `path` into spec data (nothing checked against the ONNX yet)."""
    desc = desc or default_description()
    p = Path(path)
    if p.is_dir():
        for deploy, onnx_file in (
            (p / "params" / "deploy.yaml", p / "exported" / "policy.onnx"),
            (p / "deploy.yaml", p / "policy.onnx"),
        ):
            if deploy.is_file():
                return import_unitree_rl_lab(deploy, onnx_file, desc)
        raise SpecError(
            "not a policy directory",
            source=str(p),
            key="path",
            expected=f"{MANIFEST_FILE} (SHS bundle), deploy.yaml + policy.onnx, or "
            "params/deploy.yaml + exported/policy.onnx (unitree_rl_lab)",
            found=sorted(x.name for x in p.iterdir())[:8],
        )
    if not p.is_file():
        raise SpecError(
            "policy file not found",
            source=str(p),
            key="path",
            expected="a spec YAML, an ONNX file or a policy directory",
            found=str(p),
        )
    if p.suffix.lower() in (".yaml", ".yml"):
        return import_unitree_rl_lab(p, p.parent / "policy.onnx", desc)
    if p.suffix.lower() == ".onnx":
        meta = onnx_metadata(load_onnx_model(p, "file"))
        if "joint_names" in meta and "observation_names" in meta:
            return import_mjlab(p, meta, desc)
        beside = next(
            (d for d in (p.parent / "deploy.yaml", p.parent.parent / "params" / "deploy.yaml") if d.is_file()), None
        )
        if beside is not None:
            return import_unitree_rl_lab(beside, p, desc)
        raise SpecError(
            "the ONNX file says nothing about how to run it",
            source=str(p),
            key="metadata_props",
            expected=f"{METADATA_SPEC} (a policy spec), mjlab metadata (joint_names, "
            "observation_names, ...), or a unitree_rl_lab deploy.yaml beside it",
            found=f"keys {sorted(meta)[:8]}",
        )
    raise SpecError(
        "unknown policy file type",
        source=str(p),
        key="path",
        expected="*.yaml (a spec or a unitree_rl_lab deploy.yaml), *.onnx or a directory",
        found=p.suffix,
    )


def _is_spec_yaml(p: Path) -> bool:
    text = read_text(p, what="policy file")
    try:
        data = parse_yaml(_SLICE_TAG.sub("null", text), str(p))
    except ConfigError:
        return SPEC_FORMAT in text  # a broken spec: load_spec says why; else the importer does
    return isinstance(data, dict) and data.get("format") == SPEC_FORMAT


def _base_spec(desc: RobotDescription, name: str, provenance: dict[str, Any]) -> dict[str, Any]:
    return {"format": SPEC_FORMAT, "version": 1, "name": name, "robot": desc.name, "provenance": provenance}


def _floats(v: Any, n: int, src: str, key: str) -> list[float]:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return [float(v)] * n
    if (
        not isinstance(v, list)
        or len(v) != n
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    ):
        raise SpecError(
            "expected a list of numbers",
            source=src,
            key=key,
            expected=f"{n} numbers",
            found=f"{len(v)} values" if isinstance(v, list) else v,
        )
    return [float(x) for x in v]


# ---------------------------------------------------------------------------------------
# unitree_rl_lab
# ---------------------------------------------------------------------------------------
def import_unitree_rl_lab(deploy: Path, onnx_file: Path, desc: RobotDescription) -> Imported:
    """A unitree_rl_lab `deploy.yaml` (+ its `policy.onnx`) as spec data."""
    src = str(deploy)
    text = _SLICE_TAG.sub("null", read_text(deploy, what="unitree_rl_lab deploy.yaml"))
    d = parse_yaml(text, src)
    if not isinstance(d, dict):
        raise SpecError("expected a mapping", source=src, key="(top level)", found=type(d).__name__)
    for k in ("joint_ids_map", "stiffness", "damping", "default_joint_pos", "actions", "observations"):
        if k not in d:
            raise SpecError("missing key of a unitree_rl_lab deploy.yaml", source=src, key=k)
    sdk = desc.joint_names
    ids = d["joint_ids_map"]
    if not isinstance(ids, list) or not all(isinstance(i, int) and 0 <= i < len(sdk) for i in ids):
        raise SpecError(
            "expected SDK motor indices",
            source=src,
            key="joint_ids_map",
            expected=f"integers 0..{len(sdk) - 1}",
            found=ids if not isinstance(ids, list) else ids[:8],
        )
    if len(set(ids)) != len(ids):
        raise SpecError(
            "duplicate motor index", source=src, key="joint_ids_map", found=next(i for i in ids if ids.count(i) > 1)
        )
    joints = [sdk[i] for i in ids]  # the policy's (Isaac Lab) joint order
    n = len(joints)
    kp_sdk = _floats(d["stiffness"], len(sdk), src, "stiffness")
    kd_sdk = _floats(d["damping"], len(sdk), src, "damping")
    q_default = _floats(d["default_joint_pos"], n, src, "default_joint_pos")
    default_pose = {name: 0.0 for name in sdk}  # joints the policy does not cover: held at 0 (noted)
    default_pose.update(dict(zip(joints, q_default, strict=True)))
    spec = _base_spec(
        desc,
        f"unitree_rl_lab:{deploy.parent.parent.name if deploy.parent.name == 'params' else deploy.parent.name}",
        {"framework": "unitree_rl_lab", "deploy_yaml": str(deploy), "imported": True},
    )
    step_dt = d.get("step_dt", 0.02)
    if not isinstance(step_dt, int | float) or isinstance(step_dt, bool) or step_dt <= 0:
        raise SpecError(
            "expected a control period [s]", source=src, key="step_dt", expected="a number > 0", found=step_dt
        )
    spec.update(
        control_hz=round(1.0 / float(step_dt), 6),
        joints=joints,
        default_pose=default_pose,
        kp=dict(zip(sdk, kp_sdk, strict=True)),
        kd=dict(zip(sdk, kd_sdk, strict=True)),
    )
    acts = d["actions"]
    if not isinstance(acts, dict) or list(acts) != ["JointPositionAction"]:
        raise SpecError(
            "only one JointPositionAction is supported",
            source=src,
            key="actions",
            expected="{JointPositionAction: ...}",
            found=list(acts) if isinstance(acts, dict) else acts,
        )
    a = acts["JointPositionAction"]
    a_ids = a.get("joint_ids")
    if a_ids is not None:
        if not isinstance(a_ids, list) or not all(isinstance(i, int) and 0 <= i < n for i in a_ids):
            raise SpecError(
                "expected joint indices into joint_ids_map",
                source=src,
                key="actions.JointPositionAction.joint_ids",
                expected=f"integers 0..{n - 1} or null",
                found=a_ids,
            )
        a_joints = [joints[i] for i in a_ids]
    else:
        a_joints = joints
    scale = _floats(a.get("scale", 1.0), len(a_joints), src, "actions.JointPositionAction.scale")
    offset = _floats(a.get("offset", [0.0] * len(a_joints)), len(a_joints), src, "actions.JointPositionAction.offset")
    action: dict[str, Any] = {
        "joints": a_joints,
        "scale": dict(zip(a_joints, scale, strict=True)),
        "offset": dict(zip(a_joints, offset, strict=True)),
    }
    imp = Imported(spec=spec, path=deploy, framework="unitree_rl_lab")
    if a.get("clip") is not None:
        imp.missing.append(
            (
                "actions.JointPositionAction.clip",
                "per-joint target clip is not supported yet (the runtime clamps targets to the joint limits)",
            )
        )
    obs = d["observations"]
    if not isinstance(obs, dict) or not obs:
        raise SpecError("expected observation terms", source=src, key="observations", found=obs)
    terms = []
    for name, cfg in obs.items():
        key = f"observations.{name}"
        cfg = cfg or {}  # noqa: PLW2901 - an empty term is `name:` with nothing after it
        if not isinstance(cfg, dict):
            raise SpecError("expected a mapping", source=src, key=key, found=cfg)
        ours = UNITREE_RL_LAB_TERMS.get(name)
        t: dict[str, Any] = {"term": ours if ours else f"{FILL_IN}: {name} (no such term in this runtime)"}
        if ours is None:
            imp.missing.append(
                (key, f"observation term '{name}' has no equivalent here (known: {sorted(UNITREE_RL_LAB_TERMS)})")
            )
        params = cfg.get("params") or {}
        if ours == "gait_phase" and isinstance(params, dict) and "period" in params:
            t["params"] = {"period_s": params["period"]}
        if ours in ("joint_pos_rel", "joint_pos", "joint_vel") and isinstance(params, dict):
            jids = (
                (params.get("asset_cfg") or {}).get("joint_ids") if isinstance(params.get("asset_cfg"), dict) else None
            )
            if isinstance(jids, list):
                t["params"] = {"joints": [joints[i] for i in jids]}
        if cfg.get("scale") is not None:
            t["scale"] = cfg["scale"]
        if cfg.get("clip") is not None:
            t["clip"] = cfg["clip"]
        hist = cfg.get("history_length", 1)
        t["history"] = max(1, int(hist)) if isinstance(hist, int) and not isinstance(hist, bool) else hist
        terms.append(t)
    spec["networks"] = [
        {
            "name": "policy",
            "file": os.path.relpath(onnx_file, deploy.parent),
            "observation": terms,
            "action": action,
            "normalizer": {"kind": "baked"},  # Isaac Lab's exporter puts any normaliser in the graph
        }
    ]
    held = [j for j in desc.joint_names if j not in a_joints]
    if held:
        imp.notes.append(f"not driven (held at the default pose): {', '.join(held)}")
    return imp


# ---------------------------------------------------------------------------------------
# mjlab
# ---------------------------------------------------------------------------------------
def import_mjlab(onnx_file: Path, meta: dict[str, str], desc: RobotDescription) -> Imported:
    """An mjlab export's ONNX `metadata_props` as spec data."""
    src = str(onnx_file)

    def csv(key: str) -> list[str]:
        return [x.strip() for x in meta.get(key, "").split(",") if x.strip()]

    def nums(key: str, n: int) -> list[float]:
        vals = csv(key)
        try:
            out = [float(v) for v in vals]
        except ValueError:
            raise SpecError(
                "expected comma-separated numbers",
                source=src,
                key=f"metadata_props[{key}]",
                found=meta.get(key, "")[:60],
            ) from None
        if len(out) == 1 and n > 1:
            out *= n
        if len(out) != n:
            raise SpecError(
                "one value per joint",
                source=src,
                key=f"metadata_props[{key}]",
                expected=f"{n} values",
                found=f"{len(out)} values",
            )
        return out

    joints = csv("joint_names")
    n = len(joints)
    imp = Imported(
        spec=_base_spec(
            desc,
            f"mjlab:{onnx_file.stem}",
            {"framework": "mjlab", "onnx": src, "run_path": meta.get("run_path", ""), "imported": True},
        ),
        path=onnx_file,
        framework="mjlab",
    )
    default = nums("default_joint_pos", n)
    kp, kd = nums("joint_stiffness", n), nums("joint_damping", n)
    scale = nums("action_scale", n)
    pose = {j: 0.0 for j in desc.joint_names}
    pose.update(dict(zip(joints, default, strict=True)))
    gains_kp = dict.fromkeys(desc.joint_names, 0.0)
    gains_kd = dict.fromkeys(desc.joint_names, 0.0)
    gains_kp.update(dict(zip(joints, kp, strict=True)))
    gains_kd.update(dict(zip(joints, kd, strict=True)))
    imp.spec.update(control_hz=MJLAB_DEFAULT_HZ, joints=joints, default_pose=pose, kp=gains_kp, kd=gains_kd)
    imp.notes.append(f"control rate not recorded by mjlab: {MJLAB_DEFAULT_HZ:g} Hz assumed (its G1 tasks' convention)")
    names = csv("observation_names")
    if not names:
        raise SpecError("no observation names", source=src, key="metadata_props[observation_names]")
    scales, clips, hists = (csv(f"observation_terms_{k}") for k in ("scale", "clip", "history_length"))
    terms = []
    for i, name in enumerate(names):
        key = f"networks[0].observation[{i}]"
        ours = MJLAB_TERMS.get(name)
        if ours is None:
            why = MJLAB_UNMEASURABLE.get(
                name, f"no equivalent term here (known: {sorted(k for k, v in MJLAB_TERMS.items() if v)})"
            )
            terms.append({"term": f"{FILL_IN}: {name}: {why}"})
            imp.missing.append((f"{key}.term", f"observation term '{name}': {why}"))
            continue
        t: dict[str, Any] = {"term": ours}
        if ours == "gait_phase":
            period = meta.get(MJLAB_GAIT_PERIOD_KEY)
            if period is None:
                t["params"] = {"period_s": f"{FILL_IN}: the gait period [s]"}
                imp.missing.append((f"{key}.params.period_s", "the gait phase's period is not recorded"))
            else:
                t["params"] = {"period_s": float(period)}
        if i < len(scales) and scales[i] not in ("1.000", "1.0", "1"):
            parts = [float(x) for x in scales[i].split(";")]
            t["scale"] = parts[0] if len(parts) == 1 else parts
        if i < len(clips) and clips[i] not in ("-inf;inf",):
            lo, _, hi = clips[i].partition(";")
            t["clip"] = [float(lo), float(hi)]
        if i < len(hists):
            h = round(float(hists[i]))
            if h > 1:
                t["history"] = h
        terms.append(t)
    imp.spec["networks"] = [
        {
            "name": "policy",
            "file": onnx_file.name,
            "observation": terms,
            "action": {"joints": joints, "scale": dict(zip(joints, scale, strict=True))},
            "normalizer": {"kind": "baked"},  # mjlab's exporter puts the normaliser in the graph
        }
    ]
    held = [j for j in desc.joint_names if j not in joints]
    if held:
        imp.notes.append(f"not driven (held at 0 rad with zero gains: fill in default_pose/kp/kd): {', '.join(held)}")
        for j in held:
            imp.missing.append((f"kp.{j}", f"{j} is not in the export: give its hold gains"))
    return imp


def spec_yaml(imp: Imported) -> str:
    """The imported spec as YAML, with a header listing what is to be filled in."""
    import yaml

    head = [
        f"# Policy spec imported from a {imp.framework} export by shs-policy spec --from.",
        "# Check it, fill in every FILL_IN, then: shs-policy inspect THIS_FILE",
    ]
    head += [f"# FILL_IN {k}: {why}" for k, why in imp.missing]
    head += [f"# note: {n}" for n in imp.notes]

    class NoAliases(yaml.SafeDumper):  # specs are read without YAML aliases
        def ignore_aliases(self, data: Any) -> bool:
            return True

    body = yaml.dump(_plain(imp.spec), Dumper=NoAliases, sort_keys=False, default_flow_style=None, width=110)
    return "\n".join(head) + "\n" + body


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v
