"""SHS dual-policy bundles: the manifest schema, the loader and its refusals.

A bundle is a directory::

    manifest.yaml   the contract (format version, robot, observation layout, joint orders,
                    q0, action scale, kp/kd, normalisers, clip, rates, working side, provenance)
    body.onnx       pi_b: o_t (1x143) -> a_b (1x22)   legs, waist, supporting arm
    arm.onnx        pi_w: o_t (1x143) -> a_w (1x7)    working arm

Each ONNX file may carry the contract in its ``metadata_props`` (see `METADATA_*`): the full
manifest as JSON under ``shs.manifest`` plus flat keys for exporters that only stamp the joint
order. With a manifest, every contract the ONNX files carry is cross-checked against it (two
swapped joint names are refused); without one, the contract is read from ``body.onnx``.

`load_bundle` refuses anything inconsistent before a session is created or the robot moves.
Every refusal is a `BundleError` subclass naming the file, the key, and expected vs found.
All per-joint quantities are mapped by name into the runtime's motor order here.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import onnx
from numpy.typing import NDArray

from hal.errors import ConfigError, ShsError
from hal.robot.description import NUM_JOINTS, RobotDescription, Side, default_description
from hal.schema import MaxLen, Range, from_dict, load_yaml, parse_json, to_dict
from policies.observation import LAYOUT_NAME, OBS_SIZE, SHS143, layout_signature
from policies.wbkr import KeypointFrames

FloatArray = NDArray[np.float64]

BUNDLE_FORMAT = "shs-policy-bundle"
FORMAT_VERSIONS = (1,)
"""Bundle format versions this runtime reads."""
MANIFEST_FILE = "manifest.yaml"
MAX_ONNX_BYTES = 256 << 20
"""Largest policy file read [bytes] (a 256-256-128 actor is ~0.5 MB)."""
MIN_OPSET = 13
MAX_OPSET = int(onnx.defs.onnx_opset_version())
ACTOR_DIMS = {"arm": 7, "body": 22}
"""Action size per actor: the working arm (a_w) and legs + waist + supporting arm (a_b)."""

METADATA_MANIFEST = "shs.manifest"
"""metadata_props key: the full manifest as JSON (same schema as manifest.yaml)."""
METADATA_ACTOR = "shs.actor"
"""metadata_props key: "arm" or "body"."""
METADATA_JOINTS = "shs.joint_names"
"""metadata_props key: the actor's action joint names, comma-separated, in output order."""
METADATA_OBS_JOINTS = "shs.observation_joint_names"
"""metadata_props key: observation joint order (q - q0 and dq), comma-separated."""
METADATA_LAYOUT = "shs.observation_layout"
"""metadata_props key: observation layout name (``shs-143``)."""
METADATA_WORKING_SIDE = "shs.working_side"

MAX_KP = 2500.0
"""Largest PD stiffness a manifest may give [Nm/rad]: 25 x the G1's largest reference kp (99),
the PD layer's default gain cap (`RunnerConfig.max_gain_scale`), which still applies per joint."""
MAX_KD = 160.0
"""Largest PD damping a manifest may give [Nm s/rad]: 25 x the G1's largest reference kd (6.3)."""
MAX_JOINTS = 64
"""Longest joint list or per-joint mapping read (the G1 has 29)."""
Stiffness = Annotated[float, Range(0.0, MAX_KP)]
Damping = Annotated[float, Range(0.0, MAX_KD)]
JointAngle = Annotated[float, Range(-math.pi, math.pi)]
"""A joint position [rad] (each joint's own limits are checked against the robot)."""
ActionScale = Annotated[float, Range(0.0, 2.0, lo_open=True)]
"""Radians per action unit (typical: 0.25..0.5)."""
JointNames = Annotated[tuple[str, ...], MaxLen(MAX_JOINTS)]


# ---------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------
class BundleError(ConfigError):
    """A policy bundle is refused. Carries `source` (file), `key`, `expected`, `found`."""


class BundleFileError(BundleError):
    """A bundle file is missing, unreadable or not a valid ONNX model."""


class ManifestError(BundleError):
    """The manifest does not follow the schema, or a value is out of range."""


class JointNamesError(BundleError):
    """Joint names are not on the robot, duplicated, of the wrong count or wrong partition."""


class ContractMismatchError(BundleError):
    """The manifest and an ONNX file's metadata_props disagree (e.g. two joints swapped)."""


class OnnxSignatureError(BundleError):
    """An ONNX graph's inputs, outputs or opset do not match the contract."""


class ObservationSizeError(OnnxSignatureError):
    """The observation size or layout differs from SHS-143."""


class DtypeError(OnnxSignatureError):
    """An ONNX input or output is not float32."""


class NormalizerError(BundleError):
    """An observation normaliser has the wrong size or non-finite / non-positive values."""


class PolicyOutputError(ShsError):
    """A policy produced an action of the wrong shape or a non-finite value."""


# ---------------------------------------------------------------------------------------
# manifest schema
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class NormalizerSpec:
    """Observation normaliser of one actor: ``o_n = clip((o - mean) / std, -clip, clip)``."""

    kind: Literal["mean_std", "baked", "identity"] = "mean_std"
    """``mean_std``: the runtime normalises with `mean` and `std`; ``baked``: the ONNX graph
    normalises (the runtime feeds raw o_t); ``identity``: trained without normalisation."""
    mean: Annotated[tuple[Annotated[float, Range(-1e4, 1e4)], ...], MaxLen(1024)] = ()
    """Per-element mean (143) in observation units (rad, rad/s, m, N...); only for ``mean_std``."""
    std: Annotated[tuple[Annotated[float, Range(0.0, 1e4, lo_open=True)], ...], MaxLen(1024)] = ()
    """Per-element standard deviation (143), > 0; only for ``mean_std``."""
    clip: Annotated[float, Range(0.0, 1000.0, lo_open=True)] | None = None
    """Clip of the normalised observation [standard deviations] (None: no clip)."""


@dataclass(frozen=True, kw_only=True)
class ActorSpec:
    """One actor's ONNX file, tensor names, action joints and normaliser."""

    file: str
    """ONNX file, relative to the bundle directory."""
    input_name: str = "obs"
    output_name: str = "actions"
    joint_names: JointNames
    """Joints of the actor's output, in output order."""
    normalizer: NormalizerSpec = field(default_factory=NormalizerSpec)


@dataclass(frozen=True, kw_only=True)
class ActorsSpec:
    body: ActorSpec
    """pi_b: legs, waist and supporting arm (22)."""
    arm: ActorSpec
    """pi_w: the working arm (7)."""


@dataclass(frozen=True, kw_only=True)
class SliceSpec:
    name: str
    size: Annotated[int, Range(0, 10_000)]


@dataclass(frozen=True, kw_only=True)
class ObservationSpec:
    """What the actors observe."""

    layout: str = LAYOUT_NAME
    size: Annotated[int, Range(1, 10_000)] = OBS_SIZE
    """Observation size (must be the layout's: 143)."""
    slices: Annotated[tuple[SliceSpec, ...], MaxLen(256)] = ()
    """Optional explicit (name, size) list; if given it must equal the runtime's table."""
    joint_names: JointNames
    """Joint order of the q - q0 and dq slices (29 names)."""
    wbkr_frames: KeypointFrames = field(default_factory=KeypointFrames)


@dataclass(frozen=True, kw_only=True)
class ActionSpec:
    """Mapping of the combined action a_t to joint-position targets: q* = q0 + scale * a_t."""

    q0: Annotated[dict[str, JointAngle], MaxLen(MAX_JOINTS)]
    """Default posture per joint name [rad] (all 29)."""
    scale: ActionScale | Annotated[dict[str, ActionScale], MaxLen(MAX_JOINTS)]
    """Action scale [rad per action unit]: one value, or per joint name (all 29)."""
    kp: Annotated[dict[str, Stiffness], MaxLen(MAX_JOINTS)]
    """PD stiffness per joint name [Nm/rad] (all 29; at most `MAX_KP`)."""
    kd: Annotated[dict[str, Damping], MaxLen(MAX_JOINTS)]
    """PD damping per joint name [Nm s/rad] (all 29; at most `MAX_KD`)."""
    clip: Annotated[float, Range(0.0, 100.0, lo_open=True)] | None = None
    """|a| is clipped to this before mapping and feedback (None: no clip)."""


@dataclass(frozen=True, kw_only=True)
class RatesSpec:
    policy_hz: Annotated[float, Range(0.0, 1000.0, lo_open=True)] = 50.0
    """Rate the actors were trained at [Hz]."""
    pd_hz: Annotated[float, Range(0.0, 10_000.0, lo_open=True)] = 200.0
    """PD (command) rate [Hz]."""


@dataclass(frozen=True, kw_only=True)
class Manifest:
    """The bundle contract (``manifest.yaml``)."""

    format: str = BUNDLE_FORMAT
    version: Annotated[int, Range(1, 1000)] = 1
    """Bundle format version (`FORMAT_VERSIONS` are read)."""
    name: str = ""
    robot: str
    """Robot description name the policies were trained for."""
    working_side: Side = "right"
    rates: RatesSpec = field(default_factory=RatesSpec)
    observation: ObservationSpec
    actors: ActorsSpec
    action: ActionSpec
    provenance: dict[str, Any] = field(default_factory=dict)
    """How the bundle was made (trainer, commit, date, notes...): free-form, reported only."""


# ---------------------------------------------------------------------------------------
# the loaded bundle
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class OnnxInfo:
    """What the loader read from one ONNX file."""

    path: Path
    sha256: str
    opset: int
    ir_version: int
    producer: str
    input_name: str
    input_shape: tuple[int | str, ...]
    output_name: str
    output_shape: tuple[int | str, ...]
    metadata: dict[str, str]


@dataclass(frozen=True, kw_only=True)
class PolicyBundle:
    """A validated bundle, with every per-joint quantity resolved to motor order."""

    path: Path
    manifest: Manifest
    contract_source: str
    """Where the contract was read: the manifest file, or an ONNX file's metadata_props."""
    onnx: dict[str, OnnxInfo]
    """Per actor ("arm", "body")."""
    action_joint_idx: NDArray[np.intp]
    """Motor index of each element of a_t = [a_w, a_b] (29,)."""
    obs_joint_idx: NDArray[np.intp]
    """Motor index of each joint in the observation order (29,)."""
    q0: FloatArray
    """Default posture [rad], motor order."""
    action_scale: FloatArray
    """Action scale [rad], motor order."""
    kp: FloatArray
    """[Nm/rad], motor order."""
    kd: FloatArray
    """[Nm s/rad], motor order."""
    notes: tuple[str, ...] = ()
    """Non-fatal observations of the loader (e.g. an ONNX file without a contract)."""

    @property
    def working_side(self) -> Side:
        return self.manifest.working_side

    @property
    def policy_dt(self) -> float:
        """Policy period [s]."""
        return 1.0 / self.manifest.rates.policy_hz

    def actor_path(self, actor: str) -> Path:
        return self.onnx[actor].path

    def normalizer(self, actor: str) -> tuple[FloatArray, FloatArray, float | None] | None:
        """(mean, std, clip) for a ``mean_std`` actor, else None (the graph sees raw o_t)."""
        n = getattr(self.manifest.actors, actor).normalizer
        if n.kind != "mean_std":
            return None
        return np.array(n.mean), np.array(n.std), n.clip


# ---------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------
SHIPPED_BUNDLE = Path(__file__).resolve().parent / "data" / "shs_t1_dual"
"""The trained SHS dual policy that ships with the runtime (`shs-train` writes it; docs/training.md):
what `--controller policy` runs when no policy is named."""


def shipped_bundle() -> Path | None:
    """`SHIPPED_BUNDLE` if it is installed (a bundle directory), else None."""
    return SHIPPED_BUNDLE if is_bundle_dir(SHIPPED_BUNDLE) else None


def is_bundle_dir(path: str | Path) -> bool:
    """A directory laid out as an SHS bundle: a manifest, or a `body.onnx` carrying the contract."""
    p = Path(path)
    return p.is_dir() and (os.path.lexists(p / MANIFEST_FILE) or (p / "body.onnx").is_file())


def load_bundle(path: str | Path, desc: RobotDescription | None = None) -> PolicyBundle:
    """Load and validate a bundle directory.

    Args:
        path: the bundle directory (``manifest.yaml``, ``body.onnx``, ``arm.onnx``).
        desc: robot description to check names against (default: the bundled G1).

    Raises:
        BundleError: a subclass naming the file, the key, and expected vs found.
    """
    desc = desc or default_description()
    root = Path(path)
    if not root.is_dir():
        raise BundleFileError(
            "bundle directory not found", source=str(root), expected="a directory", found=str(root)
        )
    mpath = root / MANIFEST_FILE
    notes: list[str] = []
    if os.path.lexists(mpath):  # a manifest that can't be read is an error, never a fallback to the metadata
        manifest = parse_manifest(load_yaml(mpath, what="bundle manifest"), str(mpath))
        contract_source = str(mpath)
    else:
        body_file = root / "body.onnx"
        if not body_file.is_file():
            raise BundleFileError(
                f"no {MANIFEST_FILE} and no body.onnx to read the contract from",
                source=str(root),
                key=MANIFEST_FILE,
                expected="manifest.yaml, or body.onnx with shs.manifest metadata",
                found=sorted(p.name for p in root.iterdir()),
            )
        meta = onnx_metadata(load_onnx_model(body_file, "body.onnx"))
        contract_source = f"{body_file} metadata_props['{METADATA_MANIFEST}']"
        if METADATA_MANIFEST not in meta:
            raise BundleFileError(
                f"no {MANIFEST_FILE} and body.onnx carries no contract",
                source=str(body_file),
                key=f"metadata_props.{METADATA_MANIFEST}",
                expected="the manifest as JSON",
                found=sorted(meta),
            )
        manifest = parse_manifest(_json(meta[METADATA_MANIFEST], contract_source), contract_source)
        notes.append(f"contract read from {contract_source} (no {MANIFEST_FILE})")
    src = contract_source
    _check_manifest(manifest, desc, src)

    infos: dict[str, OnnxInfo] = {}
    for actor in ("body", "arm"):
        spec: ActorSpec = getattr(manifest.actors, actor)
        infos[actor] = _check_onnx(root, actor, spec, manifest, src=src, notes=notes)

    names = desc.joint_names
    action_names = manifest.actors.arm.joint_names + manifest.actors.body.joint_names
    a = manifest.action
    return PolicyBundle(
        path=root,
        manifest=manifest,
        contract_source=contract_source,
        onnx=infos,
        action_joint_idx=desc.joint_indices(action_names),
        obs_joint_idx=desc.joint_indices(manifest.observation.joint_names),
        q0=np.array([a.q0[n] for n in names]),
        action_scale=np.array(
            [a.scale if isinstance(a.scale, float) else a.scale[n] for n in names]
        ),
        kp=np.array([a.kp[n] for n in names]),
        kd=np.array([a.kd[n] for n in names]),
        notes=tuple(notes),
    )


def parse_manifest(data: Any, source: str) -> Manifest:
    """Schema check: build the `Manifest` dataclass; errors name the key (`ManifestError`)."""
    if isinstance(data, dict):
        fmt = data.get("format")
        if fmt != BUNDLE_FORMAT:
            raise ManifestError("not an SHS policy bundle manifest", source=source, key="format",
                                expected=BUNDLE_FORMAT, found=fmt)
        ver = data.get("version")
        if ver not in FORMAT_VERSIONS:
            raise ManifestError(
                "unsupported bundle format version", source=source, key="version",
                expected=f"one of {list(FORMAT_VERSIONS)}", found=ver,
            )
    try:
        return from_dict(Manifest, data, source=source)
    except BundleError:
        raise
    except ConfigError as exc:
        element = re.fullmatch(r"actors\.\w+\.normalizer\.(?:mean|std)\[(\d+)\]", exc.key or "")
        if element is not None:  # name the observation element a bad normaliser value belongs to
            i = int(element.group(1))
            raise NormalizerError(f"{_bare(exc)} (observation element {i}: {_element_name(i)})", source=source,
                                  key=exc.key, expected=exc.expected, found=exc.found) from exc
        raise ManifestError(_bare(exc), source=source, key=exc.key, expected=exc.expected,
                            found=exc.found) from exc


def manifest_to_dict(manifest: Manifest) -> dict[str, Any]:
    """Plain-data form of a manifest (the YAML / ``shs.manifest`` JSON document)."""
    out: dict[str, Any] = to_dict(manifest)
    return out


def _bare(exc: ConfigError) -> str:
    # ConfigError's text starts with "source: key 'k': message (expected...)"; keep the message.
    text = str(exc)
    for part in (f"{exc.source}: " if exc.source else "", f"key '{exc.key}': " if exc.key else ""):
        text = text.removeprefix(part)
    return text.split(" (expected")[0].split(" (found")[0]


def _json(text: str, source: str) -> Any:
    try:
        return parse_json(text, source)
    except ConfigError as exc:
        raise ManifestError(_bare(exc), source=source, key=exc.key, found=exc.found) from exc


def _check_names(
    names: tuple[str, ...],
    desc: RobotDescription,
    source: str,
    key: str,
    *,
    count: int,
    allowed: tuple[str, ...] | None = None,
    what: str = "",
) -> None:
    valid = set(desc.joint_names)
    for i, n in enumerate(names):
        if n not in valid:
            raise JointNamesError(
                f"joint '{n}' is not on the robot {desc.name}. Available joints: "
                + ", ".join(desc.joint_names),
                source=source, key=f"{key}[{i}]", expected="a robot joint name", found=n,
            )
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            raise JointNamesError(
                f"duplicate joint name (also at [{seen[n]}])",
                source=source, key=f"{key}[{i}]", expected="each joint once", found=n,
            )
        seen[n] = i
    if len(names) != count:
        missing = [n for n in (allowed or desc.joint_names) if n not in seen]
        raise JointNamesError(
            f"wrong number of joints (missing: {', '.join(missing) or 'none'})",
            source=source, key=key, expected=f"{count} names{what}", found=len(names),
        )
    if allowed is not None:
        for i, n in enumerate(names):
            if n not in allowed:
                raise JointNamesError(
                    f"joint does not belong to this actor{what}",
                    source=source, key=f"{key}[{i}]", expected=f"one of {list(allowed)}", found=n,
                )


def _per_joint(
    value: dict[str, float], desc: RobotDescription, source: str, key: str
) -> None:
    """Every key a robot joint and every joint given (the values are range-checked by the schema)."""
    names = set(desc.joint_names)
    for n in value:
        if n not in names:
            raise JointNamesError(
                f"joint '{n}' is not on the robot {desc.name}. Available joints: "
                + ", ".join(desc.joint_names),
                source=source, key=f"{key}.{n}", expected="a robot joint name", found=n,
            )
    missing = [n for n in desc.joint_names if n not in value]
    if missing:
        raise JointNamesError(
            f"missing joint(s): {', '.join(missing)}",
            source=source, key=key, expected=f"all {NUM_JOINTS} joints", found=f"{len(value)} joints",
        )


def _check_manifest(m: Manifest, desc: RobotDescription, src: str) -> None:
    """Semantic checks of a parsed manifest against the runtime and the robot."""
    if m.robot != desc.name:
        raise ManifestError("bundle is for another robot", source=src, key="robot",
                            expected=desc.name, found=m.robot)
    r = m.rates
    ratio = r.pd_hz / r.policy_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise ManifestError("pd_hz must be a whole multiple of policy_hz", source=src,
                            key="rates.pd_hz", expected=f"k x {r.policy_hz}", found=r.pd_hz)
    o = m.observation
    if o.layout != LAYOUT_NAME:
        raise ObservationSizeError("unknown observation layout", source=src,
                                   key="observation.layout", expected=LAYOUT_NAME, found=o.layout)
    if o.size != OBS_SIZE:
        raise ObservationSizeError("wrong observation size", source=src, key="observation.size",
                                   expected=OBS_SIZE, found=o.size)
    if o.slices:
        sig = layout_signature(SHS143)
        got = [(s.name, s.size) for s in o.slices]
        for i in range(max(len(sig), len(got))):
            e = sig[i] if i < len(sig) else None
            f = got[i] if i < len(got) else None
            if e != f:
                raise ObservationSizeError(
                    "observation slices differ from the runtime's SHS-143 table",
                    source=src, key=f"observation.slices[{i}]", expected=e, found=f,
                )
    _check_names(o.joint_names, desc, src, "observation.joint_names", count=NUM_JOINTS)
    w = m.working_side
    arm_set = desc.arm_joints(w)
    body_set = tuple(n for n in desc.joint_names if n not in arm_set)
    _check_names(m.actors.arm.joint_names, desc, src, "actors.arm.joint_names",
                 count=ACTOR_DIMS["arm"], allowed=arm_set, what=f" (the {w} arm: working_side {w})")
    _check_names(m.actors.body.joint_names, desc, src, "actors.body.joint_names",
                 count=ACTOR_DIMS["body"], allowed=body_set,
                 what=f" (legs, waist and the supporting arm: working_side {w})")
    for actor in ("body", "arm"):
        _check_normalizer(getattr(m.actors, actor).normalizer, src, f"actors.{actor}.normalizer")
    a = m.action
    _per_joint(a.q0, desc, src, "action.q0")
    for i, n in enumerate(desc.joint_names):
        lo, hi = desc.q_lower[i], desc.q_upper[i]
        if not lo <= a.q0[n] <= hi:
            raise ManifestError("default posture outside the joint limits", source=src,
                                key=f"action.q0.{n}", expected=f"within [{lo:.3f}, {hi:.3f}] rad",
                                found=a.q0[n])
    # Values (finite, in range: gains, scale, clip, rates) are the schema's; here the joints.
    if isinstance(a.scale, dict):
        _per_joint(a.scale, desc, src, "action.scale")
    for gain in ("kp", "kd"):
        _per_joint(getattr(a, gain), desc, src, f"action.{gain}")


def _check_normalizer(n: NormalizerSpec, src: str, key: str) -> None:
    if n.kind == "mean_std":
        for name in ("mean", "std"):
            arr = np.asarray(getattr(n, name), dtype=float)
            if arr.shape != (OBS_SIZE,):
                raise NormalizerError("wrong normaliser size", source=src, key=f"{key}.{name}",
                                      expected=f"{OBS_SIZE} values", found=f"{arr.size} values")
            # Finite, std > 0: the schema's ranges (`parse_manifest` names the element).
    elif n.mean or n.std:
        raise NormalizerError(f"mean/std given for a '{n.kind}' normaliser", source=src,
                              key=f"{key}.kind", expected="mean_std (or drop mean/std)", found=n.kind)


def _element_name(i: int) -> str:
    for s in SHS143:
        if s.offset <= i < s.stop:
            return f"{s.name}[{i - s.offset}]"
    return "?"


# ---------------------------------------------------------------------------------------
# ONNX checks
# ---------------------------------------------------------------------------------------
_DTYPE = {v: k for k, v in onnx.TensorProto.DataType.items()}
# What onnx.load raises on a corrupt file (protobuf ships no type stubs).
_DecodeError: type[Exception] = importlib.import_module("google.protobuf.message").DecodeError


def load_onnx_model(path: Path, key: str) -> onnx.ModelProto:
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise BundleFileError(f"cannot read ONNX model: {exc.strerror}", source=str(path), key=key,
                              expected="a readable ONNX file", found=path.name) from exc
    if not path.is_file() or size == 0 or size > MAX_ONNX_BYTES:
        raise BundleFileError("not an ONNX model file", source=str(path), key=key,
                              expected=f"a regular file of 1..{MAX_ONNX_BYTES} bytes", found=f"{size} bytes")
    try:
        return onnx.load(str(path))
    except OSError as exc:
        raise BundleFileError(f"cannot read ONNX model: {exc.strerror}", source=str(path), key=key,
                              expected="a readable ONNX file", found=path.name) from exc
    except (_DecodeError, ValueError) as exc:
        raise BundleFileError(f"not a valid ONNX model: {exc}", source=str(path), key=key,
                              expected="an ONNX model file", found=path.name) from exc


def onnx_metadata(model: onnx.ModelProto) -> dict[str, str]:
    return {p.key: p.value for p in model.metadata_props}


def _shape(vi: onnx.ValueInfoProto) -> tuple[int | str, ...]:
    dims: list[int | str] = []
    for d in vi.type.tensor_type.shape.dim:
        if d.HasField("dim_value"):
            dims.append(int(d.dim_value))
        else:
            dims.append(d.dim_param or "?")
    return tuple(dims)


def check_tensor(
    vi: onnx.ValueInfoProto, size: int, file: str, key: str, *, kind: str, size_error: type[BundleError]
) -> tuple[int | str, ...]:
    elem = vi.type.tensor_type.elem_type
    if elem != onnx.TensorProto.FLOAT:
        raise DtypeError(f"{kind} '{vi.name}' has the wrong element type", source=file, key=key,
                         expected="tensor(float) [float32]",
                         found=f"tensor({_DTYPE.get(elem, elem)})".lower())
    shape = _shape(vi)
    batch_ok = len(shape) == 2 and (shape[0] == 1 or isinstance(shape[0], str) or shape[0] == 0)
    if len(shape) != 2 or not batch_ok or shape[1] != size:
        err = size_error if len(shape) == 2 and batch_ok else OnnxSignatureError
        raise err(f"{kind} '{vi.name}' has the wrong shape", source=file, key=key,
                  expected=f"[1, {size}] or [batch, {size}]", found=list(shape))
    return shape


def _check_onnx(
    root: Path, actor: str, spec: ActorSpec, manifest: Manifest, *, src: str, notes: list[str]
) -> OnnxInfo:
    path = root / spec.file
    if not path.is_file():
        raise BundleFileError(f"{actor} policy file not found", source=src,
                              key=f"actors.{actor}.file", expected="an existing ONNX file",
                              found=str(path))
    file = str(path)
    model = load_onnx_model(path, f"actors.{actor}.file")
    try:
        onnx.checker.check_model(model)
    except onnx.checker.ValidationError as exc:
        raise OnnxSignatureError(f"invalid ONNX graph: {str(exc).splitlines()[0]}", source=file,
                                 key="graph") from exc
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), None)
    if opset is None or not MIN_OPSET <= opset <= MAX_OPSET:
        raise OnnxSignatureError("unsupported opset", source=file, key="opset_import[ai.onnx]",
                                 expected=f"{MIN_OPSET}..{MAX_OPSET}", found=opset)
    init = {i.name for i in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in init]
    if [i.name for i in inputs] != [spec.input_name]:
        raise OnnxSignatureError("graph inputs differ from the contract", source=file,
                                 key=f"graph.input (manifest actors.{actor}.input_name)",
                                 expected=[spec.input_name], found=[i.name for i in inputs])
    outputs = list(model.graph.output)
    if [o.name for o in outputs] != [spec.output_name]:
        raise OnnxSignatureError("graph outputs differ from the contract", source=file,
                                 key=f"graph.output (manifest actors.{actor}.output_name)",
                                 expected=[spec.output_name], found=[o.name for o in outputs])
    in_shape = check_tensor(inputs[0], manifest.observation.size, file,
                             f"graph.input[{spec.input_name}]", kind="input", size_error=ObservationSizeError)
    out_shape = check_tensor(outputs[0], ACTOR_DIMS[actor], file,
                              f"graph.output[{spec.output_name}]", kind="output", size_error=OnnxSignatureError)
    meta = onnx_metadata(model)
    _cross_check(meta, actor, manifest, file, src=src, notes=notes)
    return OnnxInfo(
        path=path,
        sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        opset=int(opset),
        ir_version=int(model.ir_version),
        producer=f"{model.producer_name} {model.producer_version}".strip(),
        input_name=spec.input_name,
        input_shape=in_shape,
        output_name=spec.output_name,
        output_shape=out_shape,
        metadata=meta,
    )


def _compare_lists(
    expected: tuple[str, ...] | list[str], found: tuple[str, ...] | list[str],
    file: str, key: str, src: str,
) -> None:
    """Refuse unless the manifest's names (`expected`) equal the ONNX file's (`found`)."""
    expected, found = list(expected), list(found)
    if expected == found:
        return
    if sorted(expected) == sorted(found):
        diff = [i for i, (e, f) in enumerate(zip(expected, found, strict=True)) if e != f]
        swap = (
            f"swapped: {expected[diff[0]]} <-> {expected[diff[1]]}"
            if len(diff) == 2 and expected[diff[0]] == found[diff[1]]
            else f"{len(diff)} positions differ"
        )
        raise ContractMismatchError(
            f"same joints in a different order ({swap}): the manifest {src} disagrees with the "
            "joint order the network was exported with",
            source=file, key=key,
            expected="manifest order " + ", ".join(f"[{i}] {expected[i]}" for i in diff[:6]),
            found="ONNX order " + ", ".join(f"[{i}] {found[i]}" for i in diff[:6]),
        )
    i = next(i for i in range(max(len(expected), len(found)))
             if i >= len(expected) or i >= len(found) or expected[i] != found[i])
    raise ContractMismatchError(
        f"joint lists differ from the manifest {src} ({len(expected)} vs {len(found)} names, "
        f"first difference at [{i}])",
        source=file, key=key,
        expected=expected[i] if i < len(expected) else "<end of list>",
        found=found[i] if i < len(found) else "<end of list>",
    )


def _cross_check(
    meta: dict[str, str], actor: str, manifest: Manifest, file: str, *, src: str, notes: list[str]
) -> None:
    """Compare the contract an ONNX file carries with the manifest."""
    spec: ActorSpec = getattr(manifest.actors, actor)
    checked = False
    if METADATA_ACTOR in meta and meta[METADATA_ACTOR] != actor:
        raise ContractMismatchError(
            "ONNX file was exported for the other actor", source=file,
            key=f"metadata_props.{METADATA_ACTOR}", expected=actor, found=meta[METADATA_ACTOR],
        )
    if METADATA_JOINTS in meta:
        _compare_lists(spec.joint_names, _csv(meta[METADATA_JOINTS]), file,
                       f"metadata_props.{METADATA_JOINTS} (manifest actors.{actor}.joint_names)", src)
        checked = True
    if METADATA_OBS_JOINTS in meta:
        _compare_lists(manifest.observation.joint_names, _csv(meta[METADATA_OBS_JOINTS]), file,
                       f"metadata_props.{METADATA_OBS_JOINTS} (manifest observation.joint_names)",
                       src)
        checked = True
    if METADATA_LAYOUT in meta and meta[METADATA_LAYOUT] != manifest.observation.layout:
        raise ContractMismatchError("observation layout differs from the manifest", source=file,
                                    key=f"metadata_props.{METADATA_LAYOUT}",
                                    expected=manifest.observation.layout,
                                    found=meta[METADATA_LAYOUT])
    if METADATA_WORKING_SIDE in meta and meta[METADATA_WORKING_SIDE] != manifest.working_side:
        raise ContractMismatchError("working side differs from the manifest", source=file,
                                    key=f"metadata_props.{METADATA_WORKING_SIDE}",
                                    expected=manifest.working_side,
                                    found=meta[METADATA_WORKING_SIDE])
    if METADATA_MANIFEST in meta:
        msrc = f"{file} metadata_props['{METADATA_MANIFEST}']"
        other = parse_manifest(_json(meta[METADATA_MANIFEST], msrc), msrc)
        _compare_contracts(manifest, other, actor, file, src)
        checked = True
    if not checked:
        notes.append(f"{Path(file).name} carries no SHS contract in metadata_props: "
                     "its joint order could not be cross-checked")


def _compare_contracts(m: Manifest, other: Manifest, actor: str, file: str, src: str) -> None:
    """Fields that change what the network sees or means must agree; gains, clip and rates
    are deployment choices the manifest may override."""
    mine: ActorSpec = getattr(m.actors, actor)
    theirs: ActorSpec = getattr(other.actors, actor)
    key = f"metadata_props.{METADATA_MANIFEST}"
    _compare_lists(mine.joint_names, theirs.joint_names, file,
                   f"{key}: actors.{actor}.joint_names", src)
    _compare_lists(m.observation.joint_names, other.observation.joint_names, file,
                   f"{key}: observation.joint_names", src)
    checks: list[tuple[str, Any, Any]] = [
        ("working_side", m.working_side, other.working_side),
        ("robot", m.robot, other.robot),
        ("observation.layout", m.observation.layout, other.observation.layout),
        ("observation.size", m.observation.size, other.observation.size),
        ("observation.wbkr_frames", to_dict(m.observation.wbkr_frames),
         to_dict(other.observation.wbkr_frames)),
        (f"actors.{actor}.normalizer", to_dict(mine.normalizer), to_dict(theirs.normalizer)),
        ("action.q0", m.action.q0, other.action.q0),
        ("action.scale", m.action.scale, other.action.scale),
    ]
    for name, e, f in checks:
        if not _same(e, f):
            raise ContractMismatchError(f"differs from the manifest {src}", source=file,
                                        key=f"{key}: {name}", expected=_short(e), found=_short(f))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return bool(np.isclose(a, b, rtol=1e-6, atol=1e-9) or (math.isnan(a) and math.isnan(b)))
    return bool(a == b)


def _short(v: Any) -> Any:
    text = json.dumps(v, default=str)
    return v if len(text) <= 200 else text[:200] + "..."


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]
