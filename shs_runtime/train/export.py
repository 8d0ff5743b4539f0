"""The student's bundle: the manifest from the teacher's gains, written by `policies.export`.

The student drives the joints the way the teacher does: the same kp/kd per joint (the bracing
controller's `BracingConfig.gains`, constant over its phases) and position targets only, so
a label ``a = (q*_T - q0) / scale`` reproduces the teacher's command exactly. q0 is the
runtime's hold stance (where the robot is at activation: a_{-1} = 0 is "stay"); one scale for
every joint; the normaliser is mean/std from the data, per actor, in the manifest.
"""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.robot.description import default_description
from hal.schema import to_dict
from policies.braced_policy import APPROACH_CONFIG
from policies.bracing import BracingConfig
from policies.bundle import ACTOR_DIMS
from policies.export import HIDDEN, Layer, default_manifest, mlp_to_onnx, random_mlp, write_bundle
from policies.observation import OBS_SIZE

FloatArray = NDArray[np.float64]

ACTION_SCALE = 0.25
"""Action scale of every joint [rad per action unit] (the synthetic bundles' and Isaac Lab's)."""
ACTION_CLIP = 12.0
"""|a| clip [action units] = 3 rad around q0: wider than any teacher target (the PD layer
clamps to the joint limits anyway); it only bounds a wild output."""
NORMALISER_CLIP = 10.0
"""Normalised observations clipped at +-this many standard deviations."""
ACTORS = ("arm", "body")
"""The order of the actions in a_t and in the labels (the runtime's: pi_w, then pi_b)."""


def git_commit(root: Path | None = None) -> str:
    """HEAD of the checkout this package runs from, "+dirty" when the tree has changes; "unknown"
    outside a git checkout."""
    cwd = root or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def teacher_provenance(cfg: BracingConfig | None = None) -> dict[str, Any]:
    """The teacher as provenance: its class and every setting."""
    cfg = cfg or APPROACH_CONFIG
    return {"controller": "policies.bracing.BracingController", "config": to_dict(cfg)}


def student_manifest(
    normalizers: dict[str, tuple[FloatArray, FloatArray]] | None = None,
    *,
    provenance: dict[str, Any] | None = None,
    name: str = "shs-t1-dual",
) -> dict[str, Any]:
    """The bundle manifest: SHS-143, the hold stance as q0, the teacher's gains (full precision).

    Args:
        normalizers: (mean, std) of o_t per actor; None: 0 / 1 (the untrained bundle of round 0).
    """
    desc = default_description()
    norms = normalizers or {a: (np.zeros(OBS_SIZE), np.ones(OBS_SIZE)) for a in ACTORS}
    m = default_manifest(desc, working_side="right", action_scale=ACTION_SCALE, action_clip=ACTION_CLIP,
                         normalizers=dict(norms), provenance=provenance or {}, name=name)
    kp, kd = BracingConfig().gains(desc, "right")
    m["action"]["kp"] = {n: float(v) for n, v in zip(desc.joint_names, kp, strict=True)}
    m["action"]["kd"] = {n: float(v) for n, v in zip(desc.joint_names, kd, strict=True)}
    for a in ACTORS:
        m["actors"][a]["normalizer"]["clip"] = NORMALISER_CLIP
    return m


def write_student_bundle(
    directory: Path,
    layers: dict[str, list[Layer]],
    normalizers: dict[str, tuple[FloatArray, FloatArray]] | None = None,
    provenance: dict[str, Any] | None = None,
) -> Path:
    """Both actors (dense layers per actor) as ONNX with the manifest, through `write_bundle`."""
    manifest = student_manifest(normalizers, provenance=provenance)
    models = {a: mlp_to_onnx(layers[a]) for a in ACTORS}
    return write_bundle(directory, manifest, models)


def untrained_bundle(directory: Path, seed: int = 0) -> Path:
    """A bundle whose actors output exactly 0 (q* = q0): the student of round 0, never executed."""
    rng = np.random.default_rng(seed)
    layers = {a: random_mlp(rng, OBS_SIZE, ACTOR_DIMS[a], HIDDEN, out_gain=0.0) for a in ACTORS}
    return write_student_bundle(directory, layers, provenance={"tool": "shs_runtime.train", "trained": False})
