"""Policy specs: a declarative description of any G1 joint-space ONNX policy.

A spec (YAML, format ``shs-policy-spec`` version 1, read through `hal.schema`; or the same
content as JSON in an ONNX file's ``shs.spec`` metadata) says everything the runtime needs to
run a policy trained elsewhere, without Python:

    format: shs-policy-spec
    version: 1
    name: g1-walk
    robot: unitree_g1_29dof_rev_1_0
    control_hz: 50
    joints: [left_hip_pitch_joint, ...]      # the policy's joint order (default of every per-joint term)
    default_pose: {left_hip_pitch_joint: -0.1, ...}   # all 29 [rad]; undriven joints are held here
    kp: {...all 29...}                       # [Nm/rad]
    kd: {...all 29...}                       # [Nm s/rad]
    networks:
      - name: policy
        file: policy.onnx                    # relative to the spec file
        observation:                         # the input, term by term, in order
          - {term: base_ang_vel, scale: 0.25}
          - {term: projected_gravity}
          - {term: velocity_command}
          - {term: joint_pos_rel}
          - {term: joint_vel, scale: 0.05}
          - {term: last_action}
          - {term: gait_phase, params: {period_s: 0.8}}
        action: {joints: [...], scale: 0.25, clip: 100}   # q* = offset + scale * a
        normalizer: {kind: identity}

Each term (`policies.terms.TERMS`) gives ``x``; the network sees ``clip(x - offset) * scale``
per element (clip first, as Isaac Lab does), stacked over `history` ticks oldest first
(Isaac Lab's order; ``history_order: newest_first`` for the other convention), term after
term. `load_spec` refuses anything inconsistent before a session exists or the robot moves:
every refusal is a `SpecError` naming the file, the key, and expected vs found.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import onnx
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.robot.description import RobotDescription, Side, default_description
from hal.schema import MaxLen, Range, from_dict, load_yaml, parse_json
from policies.bundle import (
    MAX_JOINTS,
    MAX_OPSET,
    ActionScale,
    BundleError,
    Damping,
    JointAngle,
    NormalizerSpec,
    OnnxInfo,
    OnnxSignatureError,
    Stiffness,
    check_tensor,
    load_onnx_model,
    onnx_metadata,
)
from policies.terms import TERMS, BuildContext, Term, make_term
from policies.wbkr import KeypointFrames

FloatArray = NDArray[np.float64]

SPEC_FORMAT = "shs-policy-spec"
SPEC_VERSIONS = (1,)
"""Spec format versions this runtime reads."""
METADATA_SPEC = "shs.spec"
"""ONNX metadata_props key: the whole spec as JSON (its networks' `file` relative to the ONNX file)."""
MIN_OPSET = 7
"""Oldest opset read: ONNX Runtime's oldest; Isaac Lab's and older mjlab exporters write 11
(SHS bundles, exported here, need 13)."""
MAX_NETWORKS = 8
MAX_TERMS = 64
MAX_HISTORY = 64
JointNames = Annotated[tuple[str, ...], MaxLen(MAX_JOINTS)]
ActionClip = Annotated[float, Range(0.0, 1000.0, lo_open=True)]
"""A bound on |a| [action units]."""
Number = Annotated[float, Range(-1e6, 1e6)]
PerElement = Number | Annotated[tuple[Number, ...], MaxLen(4096)]
"""One value for every element of a term, or one per element."""


class SpecError(BundleError):
    """A policy spec is refused. Carries `source` (file), `key`, `expected`, `found`."""


# ---------------------------------------------------------------------------------------
# schema
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TermSpec:
    """One observation term of a network's input and its post-processing."""

    term: str
    """A name in `policies.terms.TERMS`."""
    params: dict[str, Any] = field(default_factory=dict)
    """The term's own parameters (e.g. `joints`, `period_s`)."""
    offset: PerElement = 0.0
    """Subtracted first."""
    clip: Annotated[tuple[Number, Number], MaxLen(2)] | None = None
    """[lo, hi] applied after the offset, before the scale (None: no clip)."""
    scale: PerElement = 1.0
    """Multiplies last."""
    history: Annotated[int, Range(1, MAX_HISTORY)] = 1
    """Ticks stacked (1: the current one only)."""

    def validate(self, source: str) -> None:
        if self.clip is not None and not self.clip[0] < self.clip[1]:
            raise ConfigError(
                "clip must be [lo, hi] with lo < hi",
                source=source,
                key="clip",
                expected="lo < hi",
                found=list(self.clip),
            )


@dataclass(frozen=True, kw_only=True)
class ActionMapSpec:
    """How one network's output becomes joint-position targets: ``q* = offset + scale * clip(a)``."""

    joints: JointNames | None = None
    """The joints of the output, in output order (default: the spec's `joints`)."""
    scale: ActionScale | Annotated[dict[str, ActionScale], MaxLen(MAX_JOINTS)] = 1.0
    """[rad per action unit]: one value, or per joint name (every joint of `joints`)."""
    offset: Literal["default_pose"] | Annotated[dict[str, JointAngle], MaxLen(MAX_JOINTS)] = "default_pose"
    """The target at zero action: the spec's default pose, or per joint name [rad]."""
    clip: ActionClip | Annotated[dict[str, ActionClip], MaxLen(MAX_JOINTS)] | None = None
    """|a| clipped to this before the mapping and the `last_action` term: one value, or per joint
    name (every joint of `joints`); None: no clip."""


@dataclass(frozen=True, kw_only=True)
class NetworkSpec:
    """One ONNX network: its file, tensors, input terms and what it drives."""

    name: Annotated[str, MaxLen(64)]
    file: str
    """ONNX file, relative to the spec file's directory."""
    input_name: str | None = None
    """The graph input fed the observation (default: its only input)."""
    output_name: str | None = None
    """The graph output read as the action (default: its only output)."""
    observation: Annotated[tuple[TermSpec, ...], MaxLen(MAX_TERMS)]
    history_order: Literal["oldest_first", "newest_first"] = "oldest_first"
    action: ActionMapSpec = field(default_factory=ActionMapSpec)
    normalizer: NormalizerSpec = field(default_factory=lambda: NormalizerSpec(kind="identity"))
    """Applied to the whole input after the terms' own scaling (``mean_std``: one mean/std per input
    element); ``baked`` and ``identity`` feed it as built."""


@dataclass(frozen=True, kw_only=True)
class PolicySpec:
    """The whole spec (``*.yaml`` or ONNX ``shs.spec``)."""

    format: str = SPEC_FORMAT
    version: Annotated[int, Range(1, 1000)] = 1
    name: Annotated[str, MaxLen(128)] = ""
    robot: str
    """Robot description name the policy was trained for."""
    control_hz: Annotated[float, Range(0.0, 1000.0, lo_open=True)] = 50.0
    """The rate the networks were trained at [Hz]."""
    working_side: Side = "right"
    """The working hand (read by the SHS terms only)."""
    joints: JointNames
    """The policy's joint order."""
    default_pose: Annotated[dict[str, JointAngle], MaxLen(MAX_JOINTS)]
    """[rad] per joint name, every joint of the robot."""
    kp: Annotated[dict[str, Stiffness], MaxLen(MAX_JOINTS)]
    """PD stiffness per joint name [Nm/rad], every joint of the robot."""
    kd: Annotated[dict[str, Damping], MaxLen(MAX_JOINTS)]
    """PD damping per joint name [Nm s/rad], every joint of the robot."""
    networks: Annotated[tuple[NetworkSpec, ...], MaxLen(MAX_NETWORKS)]
    """Run in this order every tick."""
    wbkr_frames: KeypointFrames = field(default_factory=KeypointFrames)
    """Keypoint frames of the WBKR terms (SHS)."""
    provenance: dict[str, Any] = field(default_factory=dict)
    """How the policy was made: free-form, reported only."""


# ---------------------------------------------------------------------------------------
# the loaded spec
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class InputSlot:
    """Where one term sits in a network's input."""

    term: Term
    spec: TermSpec
    offset: int
    """First element in the input."""
    size: int
    """The term's size (one tick)."""
    history: int
    offset_values: FloatArray
    clip: tuple[float, float] | None
    scale: FloatArray

    @property
    def stop(self) -> int:
        return self.offset + self.size * self.history


@dataclass(frozen=True, kw_only=True)
class LoadedNetwork:
    spec: NetworkSpec
    onnx: OnnxInfo
    slots: tuple[InputSlot, ...]
    input_size: int
    action_idx: NDArray[np.intp]
    """Motor index of each output element."""
    action_scale: FloatArray
    action_offset: FloatArray
    """Per output element [rad]."""
    action_clip: FloatArray | None = None
    """|a| bound per output element (None: no clip)."""
    mean: FloatArray | None = None
    std: FloatArray | None = None


@dataclass(frozen=True, kw_only=True)
class LoadedSpec:
    """A validated spec, every per-joint quantity in motor order."""

    path: Path
    """The file the spec was read from (YAML, ONNX, or a bundle's manifest)."""
    spec: PolicySpec
    networks: tuple[LoadedNetwork, ...]
    default_pose: FloatArray
    kp: FloatArray
    kd: FloatArray
    driven: NDArray[np.bool_]
    """Motor joints some network drives (the others are held at the default pose)."""
    notes: tuple[str, ...] = ()

    @property
    def control_dt(self) -> float:
        return 1.0 / self.spec.control_hz

    @property
    def needs_task(self) -> bool:
        """An SHS spec: some term reads the task reference (k*, calibration)."""
        return any(s.term.needs_task for n in self.networks for s in n.slots)

    def layout(self) -> list[dict[str, Any]]:
        """Per network, its input term by term (for `shs-policy inspect`)."""
        return [
            {
                "network": n.spec.name,
                "file": str(n.onnx.path),
                "input": n.onnx.input_name,
                "input_size": n.input_size,
                "output": n.onnx.output_name,
                "action_joints": list(n.spec.action.joints or self.spec.joints),
                "terms": [
                    {
                        "offset": s.offset,
                        "size": s.size,
                        "history": s.history,
                        "term": s.spec.term,
                        "unit": type(s.term).unit,
                        "frame": type(s.term).frame,
                        "scale": compact_values(s.scale),
                        "offset_value": compact_values(s.offset_values),
                        "clip": list(s.clip) if s.clip else None,
                        "params": dict(s.spec.params),
                    }
                    for s in n.slots
                ],
            }
            for n in self.networks
        ]


def compact_values(v: FloatArray) -> float | list[float]:
    """One number when every element is the same, else the list (for reports)."""
    return float(v[0]) if v.size and np.all(v == v[0]) else [float(x) for x in v]


# ---------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------
def parse_spec(data: Any, source: str) -> PolicySpec:
    """The schema pass (keys, types, ranges), as a `SpecError`."""
    try:
        spec = from_dict(PolicySpec, data, source=source)
    except SpecError:
        raise
    except ConfigError as exc:
        raise SpecError(exc.message, source=exc.source, key=exc.key, expected=exc.expected, found=exc.found) from exc
    if spec.format != SPEC_FORMAT:
        raise SpecError("not a policy spec", source=source, key="format", expected=SPEC_FORMAT, found=spec.format)
    if spec.version not in SPEC_VERSIONS:
        raise SpecError(
            "unsupported spec version",
            source=source,
            key="version",
            expected=f"one of {list(SPEC_VERSIONS)}",
            found=spec.version,
        )
    return spec


def load_spec(path: str | Path, desc: RobotDescription | None = None) -> LoadedSpec:
    """Load and validate a spec: a YAML file, or an ONNX file carrying ``shs.spec``.

    Raises:
        SpecError: anything inconsistent (naming the file, the key, expected and found).
    """
    p = Path(path)
    if p.suffix.lower() == ".onnx":
        meta = onnx_metadata(load_onnx_model(p, "file"))
        text = meta.get(METADATA_SPEC)
        if text is None:
            raise SpecError(
                "the ONNX file carries no policy spec",
                source=str(p),
                key=f"metadata_props[{METADATA_SPEC}]",
                expected="a spec (or write one: shs-policy spec --from FILE)",
                found=f"keys {sorted(meta)[:8]}",
            )
        data = parse_json(text, f"{p} (metadata_props[{METADATA_SPEC}])")
        return check_spec(parse_spec(data, str(p)), p, desc)
    if not p.is_file():
        raise SpecError(
            "spec file not found", source=str(p), key="file", expected="a policy spec YAML file", found=str(p)
        )
    try:
        data = load_yaml(p, what="policy spec")
    except ConfigError as exc:
        raise SpecError(exc.message, source=exc.source, key=exc.key, expected=exc.expected, found=exc.found) from exc
    return check_spec(parse_spec(data, str(p)), p, desc)


def check_spec(spec: PolicySpec, path: Path, desc: RobotDescription | None = None) -> LoadedSpec:
    """Resolve `spec` (read from `path`) against the robot and its ONNX files."""
    desc = desc or default_description()
    src = str(path)
    if spec.robot != desc.name:
        raise SpecError("spec is for another robot", source=src, key="robot", expected=desc.name, found=spec.robot)
    _names(spec.joints, desc, src, "joints")
    default_pose = _per_joint(spec.default_pose, desc, src, "default_pose")
    lo, hi = desc.q_lower, desc.q_upper
    for i, jn in enumerate(desc.joint_names):
        if not lo[i] <= default_pose[i] <= hi[i]:
            raise SpecError(
                "default pose outside the joint's limits",
                source=src,
                key=f"default_pose.{jn}",
                expected=f"[{lo[i]:.3f}, {hi[i]:.3f}] rad",
                found=default_pose[i],
            )
    kp = _per_joint(spec.kp, desc, src, "kp")
    kd = _per_joint(spec.kd, desc, src, "kd")
    if not spec.networks:
        raise SpecError("no networks", source=src, key="networks", expected="at least one network")
    names = [net.name for net in spec.networks]
    if len(set(names)) != len(names):
        raise SpecError(
            "duplicate network name", source=src, key="networks", found=next(x for x in names if names.count(x) > 1)
        )
    sizes = {}
    for i, n in enumerate(spec.networks):
        joints = n.action.joints if n.action.joints is not None else spec.joints
        _names(joints, desc, src, f"networks[{i}].action.joints")
        sizes[n.name] = len(joints)
    ctx = BuildContext(
        desc=desc,
        joint_names=spec.joints,
        default_pose=default_pose,
        action_sizes=sizes,
        working_side=spec.working_side,
    )
    driven = np.zeros(len(desc.joint_names), dtype=bool)
    owner: dict[str, str] = {}
    loaded = []
    notes: list[str] = []
    for i, n in enumerate(spec.networks):
        key = f"networks[{i}]"
        joints = n.action.joints if n.action.joints is not None else spec.joints
        for j in joints:
            if j in owner:
                raise SpecError(
                    "a joint is driven by two networks",
                    source=src,
                    key=f"{key}.action.joints",
                    expected=f"{j} in one network only",
                    found=f"{owner[j]} and {n.name}",
                )
            owner[j] = n.name
        idx = desc.joint_indices(joints)
        driven[idx] = True
        slots, size = _slots(n, ctx, src, key)
        scale = _action_values(n.action.scale, joints, src, f"{key}.action.scale")
        offset = (
            default_pose[idx]
            if n.action.offset == "default_pose"
            else _action_values(n.action.offset, joints, src, f"{key}.action.offset")
        )
        clip = None if n.action.clip is None else _action_values(n.action.clip, joints, src, f"{key}.action.clip")
        info = _check_network(path.parent / n.file, n, size, len(joints), src=src, key=key)
        mean = std = None
        if n.normalizer.kind == "mean_std":
            mean = np.array(n.normalizer.mean, dtype=np.float64)
            std = np.array(n.normalizer.std, dtype=np.float64)
            for what, v in (("mean", mean), ("std", std)):
                if v.shape != (size,):
                    raise SpecError(
                        "wrong normaliser size",
                        source=src,
                        key=f"{key}.normalizer.{what}",
                        expected=f"{size} values (the input size)",
                        found=f"{v.size} values",
                    )
        elif n.normalizer.mean or n.normalizer.std:
            raise SpecError(
                f"mean/std given for a '{n.normalizer.kind}' normaliser",
                source=src,
                key=f"{key}.normalizer.kind",
                expected="mean_std (or drop mean/std)",
                found=n.normalizer.kind,
            )
        loaded.append(
            LoadedNetwork(
                spec=n,
                onnx=info,
                slots=slots,
                input_size=size,
                action_idx=idx,
                action_scale=scale,
                action_offset=offset,
                action_clip=clip,
                mean=mean,
                std=std,
            )
        )
    if not driven.any():
        raise SpecError("no joint is driven", source=src, key="networks")
    held = [desc.joint_names[i] for i in np.flatnonzero(~driven)]
    if held:
        notes.append(f"held at the default pose (no network drives them): {', '.join(held)}")
    return LoadedSpec(
        path=path,
        spec=spec,
        networks=tuple(loaded),
        default_pose=default_pose,
        kp=kp,
        kd=kd,
        driven=driven,
        notes=tuple(notes),
    )


def _names(names: tuple[str, ...], desc: RobotDescription, src: str, key: str) -> None:
    known = set(desc.joint_names)
    for i, n in enumerate(names):
        if n not in known:
            raise SpecError(
                "not a joint of the robot",
                source=src,
                key=f"{key}[{i}]",
                expected=f"one of {list(desc.joint_names)}",
                found=n,
            )
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise SpecError("duplicate joint name", source=src, key=key, found=n)
        seen.add(n)
    if not names:
        raise SpecError("no joints", source=src, key=key, expected="at least one joint name")


def _per_joint(values: dict[str, float], desc: RobotDescription, src: str, key: str) -> FloatArray:
    """A mapping over every joint of the robot, in motor order."""
    for n in values:
        if n not in desc.joint_names:
            raise SpecError(
                "not a joint of the robot",
                source=src,
                key=f"{key}.{n}",
                expected=f"one of {list(desc.joint_names)}",
                found=n,
            )
    missing = [n for n in desc.joint_names if n not in values]
    if missing:
        raise SpecError(
            f"{len(missing)} joint(s) missing",
            source=src,
            key=key,
            expected=f"every joint of the robot ({len(desc.joint_names)})",
            found=f"no {', '.join(missing[:4])}" + (", ..." if len(missing) > 4 else ""),
        )
    return np.array([float(values[n]) for n in desc.joint_names])


def _action_values(v: float | dict[str, float], joints: tuple[str, ...], src: str, key: str) -> FloatArray:
    if not isinstance(v, dict):
        return np.full(len(joints), float(v))
    extra = [n for n in v if n not in joints]
    missing = [n for n in joints if n not in v]
    if extra or missing:
        raise SpecError(
            "per-joint values must name exactly the network's joints",
            source=src,
            key=key,
            expected=f"{len(joints)} joints",
            found=(f"extra {extra[:3]}" if extra else f"missing {missing[:3]}"),
        )
    return np.array([float(v[n]) for n in joints])


def _per_element(v: float | tuple[float, ...], size: int, src: str, key: str) -> FloatArray:
    if isinstance(v, tuple):
        if len(v) != size:
            raise SpecError(
                "one value per element of the term",
                source=src,
                key=key,
                expected=f"a number or {size} numbers",
                found=f"{len(v)} numbers",
            )
        return np.array(v, dtype=float)
    return np.full(size, float(v))


def _slots(n: NetworkSpec, ctx: BuildContext, src: str, key: str) -> tuple[tuple[InputSlot, ...], int]:
    slots = []
    offset = 0
    if not n.observation:
        raise SpecError(
            "no observation terms", source=src, key=f"{key}.observation", expected=f"terms from {sorted(TERMS)}"
        )
    for j, t in enumerate(n.observation):
        tkey = f"{key}.observation[{j}]"
        try:
            term = make_term(t.term, t.params, ctx, n.name, source=src, key=tkey)
        except SpecError:
            raise
        except ConfigError as exc:
            raise SpecError(
                exc.message, source=exc.source, key=exc.key, expected=exc.expected, found=exc.found
            ) from exc
        slots.append(
            InputSlot(
                term=term,
                spec=t,
                offset=offset,
                size=term.size,
                history=t.history,
                offset_values=_per_element(t.offset, term.size, src, f"{tkey}.offset"),
                clip=None if t.clip is None else (float(t.clip[0]), float(t.clip[1])),
                scale=_per_element(t.scale, term.size, src, f"{tkey}.scale"),
            )
        )
        offset += term.size * t.history
    return tuple(slots), offset


def _check_network(path: Path, n: NetworkSpec, in_size: int, out_size: int, *, src: str, key: str) -> OnnxInfo:
    try:
        return _read_network(path, n, in_size, out_size, src=src, key=key)
    except SpecError:
        raise
    except BundleError as exc:  # the ONNX checks shared with bundles: one error type for a spec
        raise SpecError(exc.message, source=exc.source, key=exc.key, expected=exc.expected, found=exc.found) from exc


def _read_network(path: Path, n: NetworkSpec, in_size: int, out_size: int, *, src: str, key: str) -> OnnxInfo:
    if not path.is_file():
        raise SpecError(
            "network file not found", source=src, key=f"{key}.file", expected="an existing ONNX file", found=str(path)
        )
    file = str(path)
    model = load_onnx_model(path, f"{key}.file")
    try:
        onnx.checker.check_model(model)
    except onnx.checker.ValidationError as exc:
        raise OnnxSignatureError(f"invalid ONNX graph: {str(exc).splitlines()[0]}", source=file, key="graph") from exc
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), None)
    if opset is None or not MIN_OPSET <= opset <= MAX_OPSET:
        raise OnnxSignatureError(
            "unsupported opset",
            source=file,
            key="opset_import[ai.onnx]",
            expected=f"{MIN_OPSET}..{MAX_OPSET}",
            found=opset,
        )
    init = {i.name for i in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in init]
    outputs = list(model.graph.output)
    vi_in = _pick(inputs, n.input_name, file, f"{key}.input_name", "input")
    vi_out = _pick(outputs, n.output_name, file, f"{key}.output_name", "output")
    if len(inputs) != 1:
        raise OnnxSignatureError(
            "the runtime feeds one input (recurrent state is not supported yet)",
            source=file,
            key="graph.input",
            expected="one input",
            found=[i.name for i in inputs],
        )
    shape_in = check_tensor(
        vi_in,
        in_size,
        file,
        f"graph.input[{vi_in.name}] (spec {key}.observation: {in_size} values)",
        kind="input",
        size_error=OnnxSignatureError,
    )
    shape_out = check_tensor(
        vi_out,
        out_size,
        file,
        f"graph.output[{vi_out.name}] (spec {key}.action.joints: {out_size} joints)",
        kind="output",
        size_error=OnnxSignatureError,
    )
    return OnnxInfo(
        path=path,
        sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        opset=int(opset),
        ir_version=int(model.ir_version),
        producer=f"{model.producer_name} {model.producer_version}".strip(),
        input_name=vi_in.name,
        input_shape=shape_in,
        output_name=vi_out.name,
        output_shape=shape_out,
        metadata=onnx_metadata(model),
    )


def _pick(vis: list[onnx.ValueInfoProto], name: str | None, file: str, key: str, kind: str) -> onnx.ValueInfoProto:
    names = [v.name for v in vis]
    if name is None:
        if len(vis) != 1:
            raise OnnxSignatureError(
                f"the graph has {len(vis)} {kind}s: name the one to use",
                source=file,
                key=key,
                expected=f"one of {names}",
            )
        return vis[0]
    for v in vis:
        if v.name == name:
            return v
    raise OnnxSignatureError(
        f"no graph {kind} of that name", source=file, key=key, expected=f"one of {names}", found=name
    )


def spec_to_dict(spec: PolicySpec) -> dict[str, Any]:
    """Plain data of a spec (for YAML or ``shs.spec`` metadata)."""
    from hal.schema import to_dict

    return dict(to_dict(spec))


def embed_spec(model: onnx.ModelProto, spec: PolicySpec) -> None:
    """Stamp `spec` into `model`'s metadata_props (``shs.spec``), replacing an older one."""
    props = [p for p in model.metadata_props if p.key != METADATA_SPEC]
    del model.metadata_props[:]
    model.metadata_props.extend(props)
    entry = model.metadata_props.add()
    entry.key = METADATA_SPEC
    entry.value = json.dumps(spec_to_dict(spec), separators=(",", ":"))
