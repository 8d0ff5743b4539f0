"""Policy bundles: `shs-policy inspect|check DIR` and `shs-run --controller policy --bundle DIR`.

Every case copies the valid session bundle and breaks one thing: a manifest key, the manifest
file itself (not a regular file must not silently fall back to the ONNX metadata), an ONNX file,
or the contract JSON in an ONNX file's metadata_props (a bundle without manifest.yaml).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import onnx
import pytest
from onnx import helper

from shs_runtime.cli import policy as policy_cli
from shs_runtime.cli import run as run_cli

from ._harness import (
    Delete,
    Edit,
    Set,
    Special,
    Text,
    Whole,
    alias_bomb,
    deep_block,
    insert_after,
    latin1,
    replace_line,
    write_bad,
)

NAN, INF = float("nan"), float("inf")
J = "left_hip_pitch_joint"


def _swap_arm_and_body(d: dict) -> None:
    arm, body = d["actors"]["arm"]["joint_names"], d["actors"]["body"]["joint_names"]
    arm[0], body[0] = body[0], arm[0]


def _duplicate_obs_joint(d: dict) -> None:
    names = d["observation"]["joint_names"]
    names[1] = names[0]


def _drop_q0_joint(d: dict) -> None:
    del d["action"]["q0"][J]


# (id, manifest mutation, key the message must name)
MANIFEST_CASES: list[tuple[str, object, str | None]] = [
    ("unknown-top-key", Set("trainer", "ppo"), "trainer"),
    ("unknown-nested-key", Set("actors.arm.normaliser", {"kind": "identity"}), "actors.arm.normaliser"),
    ("unknown-rates-key", Set("rates.control_hz", 50.0), "rates.control_hz"),
    ("kp-1e12", Set(f"action.kp.{J}", 1e12), f"action.kp.{J}"),
    ("kd-1e12", Set(f"action.kd.{J}", 1e12), f"action.kd.{J}"),
    ("kp-nan", Set(f"action.kp.{J}", NAN), f"action.kp.{J}"),
    ("kp-inf", Set(f"action.kp.{J}", INF), f"action.kp.{J}"),
    ("kp-string", Set(f"action.kp.{J}", "80"), f"action.kp.{J}"),
    ("kp-unknown-joint", Set("action.kp.tail_joint", 10.0), "action.kp"),
    ("scale-inf", Set("action.scale", INF), "action.scale"),
    ("scale-nan", Set("action.scale", NAN), "action.scale"),
    ("scale-1e12", Set("action.scale", 1e12), "action.scale"),
    ("clip-nan", Set("action.clip", NAN), "action.clip"),
    ("q0-outside-limits", Set(f"action.q0.{J}", 10.0), f"action.q0.{J}"),
    ("q0-missing-joint", Edit(_drop_q0_joint), "action.q0"),
    ("policy-rate-inf", Set("rates.policy_hz", INF), "rates.policy_hz"),
    ("policy-rate-nan", Set("rates.policy_hz", NAN), "rates.policy_hz"),
    ("policy-rate-zero", Set("rates.policy_hz", 0.0), "rates.policy_hz"),
    ("pd-rate-negative", Set("rates.pd_hz", -200.0), "rates.pd_hz"),
    ("obs-size-float", Set("observation.size", 143.0), "observation.size"),
    ("obs-size-inf", Set("observation.size", INF), "observation.size"),
    ("obs-slice-size-string", Set("observation.slices[0].size", "3"), "observation.slices[0].size"),
    ("std-nan", Set("actors.body.normalizer.std[5]", NAN), "actors.body.normalizer.std[5]"),
    ("std-zero", Set("actors.body.normalizer.std[5]", 0.0), "actors.body.normalizer.std[5]"),
    ("mean-strings", Edit(lambda d: d["actors"]["body"]["normalizer"].__setitem__("mean", ["0.0"] * 143)),
     "actors.body.normalizer.mean"),
    ("mean-142-values", Edit(lambda d: d["actors"]["body"]["normalizer"]["mean"].pop()), "actors.body.normalizer.mean"),
    ("norm-clip-inf", Set("actors.arm.normalizer.clip", INF), "actors.arm.normalizer.clip"),
    ("arm-body-joint-swapped", Edit(_swap_arm_and_body), "joint_names"),
    ("obs-joint-duplicate", Edit(_duplicate_obs_joint), "observation.joint_names"),
    ("other-working-side", Set("working_side", "left"), "working_side"),
    ("working-side-unknown", Set("working_side", "both"), "working_side"),
    ("format-wrong", Set("format", "onnx-bundle"), "format"),
    ("version-2", Set("version", 2), "version"),
    ("version-float", Set("version", 1.0), "version"),
    ("robot-missing", Delete("robot"), "robot"),
    ("provenance-nan", Set("provenance.loss", NAN), "provenance.loss"),
    ("provenance-huge-string", Set("provenance.notes", "n" * 10_000), "provenance.notes"),
    ("provenance-20000-items", Set("provenance.curve", [0.5] * 20_000), "provenance.curve"),
    ("duplicate-key", Text(lambda t: insert_after(t, r"^robot:", "robot: unitree_h1")), "robot"),
    # printed by inspect: an expanded bomb would be 10**8 values on the terminal
    ("alias-bomb-in-provenance", Text(lambda t: t.replace("provenance:", alias_bomb().replace("\n", "\n  ")
                                                             .join(["provenance:\n  ", "\n  curve: *b7\n  old:"]), 1)),
     None),
    ("alias-bomb-typed-key", Text(lambda t: alias_bomb() + "\n" + replace_line(t, r"^  clip:", "clip: *b7")), None),
    ("deep-nesting-provenance", Text(lambda t: t.replace("provenance:", "provenance:\n  x:" + deep_block(40)
                                                         .replace("\n", "\n  ") + "\n  old:", 1)), None),
    ("tag-bool-maybe", Text(lambda t: t.replace("provenance:", "provenance:\n  trained: !!bool maybe\n  old:", 1)),
     None),
    ("tag-float-empty", Text(lambda t: replace_line(t, r"^  clip:", "clip: !!float")), None),
    ("non-utf8", Text(latin1), None),
    ("empty", Whole(""), None),
    ("top-level-list", Whole("- format\n- version\n"), None),
]


@pytest.fixture
def bundle(corpus) -> Path:
    return Path(shutil.copytree(corpus.shared.bundle, corpus.tmp / "bundle"))


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in MANIFEST_CASES])
def test_manifest_refused_by_inspect(corpus, bundle, mutation, key):
    manifest = bundle / "manifest.yaml"
    write_bad(manifest, manifest.read_text(), mutation)
    corpus.refuse(policy_cli.main, ["inspect", bundle], file=manifest, key=key)


# ------------------------------------------------------------------ manifest.yaml not a file
@pytest.mark.parametrize("kind", ["directory", "symlink-loop", "dangling-symlink", "fifo"])
def test_manifest_not_a_regular_file_does_not_fall_back(corpus, bundle, kind):
    """The ONNX files carry the contract too: the loader must refuse, not read it from them."""
    manifest = bundle / "manifest.yaml"
    write_bad(manifest, manifest.read_text(), Special(kind))
    corpus.refuse(policy_cli.main, ["inspect", bundle], file="manifest.yaml", key=None)


# ------------------------------------------------------------------------------ ONNX files
def _corrupt(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] + b"\xff" * 64)


def _set_meta(path: Path, key: str, value: str | None) -> None:
    model = onnx.load(str(path))
    props = {p.key: p.value for p in model.metadata_props}
    if value is None:
        props.pop(key, None)
    else:
        props[key] = value
    del model.metadata_props[:]
    helper.set_model_props(model, props)
    onnx.save(model, str(path))


ONNX_CASES: list[tuple[str, Callable[[Path], None], str, str | None]] = [
    ("body-onnx-corrupt", lambda b: _corrupt(b / "body.onnx"), "body.onnx", "actors.body.file"),
    ("body-onnx-empty", lambda b: (b / "body.onnx").write_bytes(b""), "body.onnx", "actors.body.file"),
    ("arm-onnx-missing", lambda b: (b / "arm.onnx").unlink(), "manifest.yaml", "actors.arm.file"),
    ("arm-onnx-directory", lambda b: ((b / "arm.onnx").unlink(), (b / "arm.onnx").mkdir()), "manifest.yaml",
     "actors.arm.file"),
    ("arm-onnx-fifo", lambda b: ((b / "arm.onnx").unlink(), __import__("os").mkfifo(b / "arm.onnx")), "manifest.yaml",
     "actors.arm.file"),
    ("metadata-other-actor", lambda b: _set_meta(b / "arm.onnx", "shs.actor", "body"), "arm.onnx",
     "metadata_props.shs.actor"),
    ("metadata-other-working-side", lambda b: _set_meta(b / "arm.onnx", "shs.working_side", "left"), "arm.onnx",
     "working_side"),
]


@pytest.mark.parametrize(("op", "file", "key"), [pytest.param(o, f, k, id=i) for i, o, f, k in ONNX_CASES])
def test_onnx_file_refused_by_inspect(corpus, bundle, op, file, key):
    op(bundle)
    corpus.refuse(policy_cli.main, ["inspect", bundle], file=file, key=key)


# ------------------------------------------------------ contract only in the ONNX metadata
def _manifest_json(b: Path) -> dict:
    model = onnx.load(str(b / "body.onnx"))
    return json.loads(next(p.value for p in model.metadata_props if p.key == "shs.manifest"))


def _with_json(fn: Callable[[Path], str]) -> Callable[[Path], None]:
    def op(b: Path) -> None:
        _set_meta(b / "body.onnx", "shs.manifest", fn(b))

    return op


def _json_rate(value: str) -> Callable[[Path], str]:
    def text(b: Path) -> str:
        d = _manifest_json(b)
        d["rates"]["policy_hz"] = "__RATE__"
        return json.dumps(d).replace('"__RATE__"', value)

    return text


def _json_duplicate_key(b: Path) -> str:
    text = json.dumps(_manifest_json(b))
    return text[:-1] + ', "robot": "unitree_h1"}'


def _json_deep(b: Path) -> str:
    d = _manifest_json(b)
    d["provenance"] = {"x": "__DEEP__"}
    return json.dumps(d).replace('"__DEEP__"', "[" * 100_000 + "]" * 100_000)


METADATA_CASES: list[tuple[str, Callable[[Path], None], str | None]] = [
    ("json-nan-rate", _with_json(_json_rate("NaN")), "rates.policy_hz"),
    ("json-infinity-rate", _with_json(_json_rate("Infinity")), "rates.policy_hz"),
    ("json-duplicate-key", _with_json(_json_duplicate_key), "robot"),
    ("json-deep-nesting", _with_json(_json_deep), None),
    ("json-invalid", _with_json(lambda b: '{"format": "shs-policy-bundle", '), None),
    ("json-unknown-key", _with_json(lambda b: json.dumps({**_manifest_json(b), "trainer": "ppo"})), "trainer"),
]


@pytest.mark.parametrize(("op", "key"), [pytest.param(o, k, id=i) for i, o, k in METADATA_CASES])
def test_metadata_contract_refused_by_inspect(corpus, op, key):
    bundle = Path(shutil.copytree(corpus.shared.bundle_no_manifest, corpus.tmp / "bundle"))
    op(bundle)
    corpus.refuse(policy_cli.main, ["inspect", bundle], file="body.onnx", key=key)


# -------------------------------------------------------------- the same faults, other CLIs
RUN_CASES: list[tuple[str, object, str | None]] = [
    ("kp-1e12", Set(f"action.kp.{J}", 1e12), f"action.kp.{J}"),
    ("policy-rate-nan", Set("rates.policy_hz", NAN), "rates.policy_hz"),
    ("other-working-side", Set("working_side", "left"), "working_side"),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in RUN_CASES])
def test_manifest_refused_by_shs_run(corpus, bundle, mutation, key):
    manifest = bundle / "manifest.yaml"
    write_bad(manifest, manifest.read_text(), mutation)
    out = corpus.tmp / "summary.json"
    argv = ["--controller", "policy", "--bundle", bundle, "--duration", "0.2", "--no-keyboard", "--quiet",
            "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=manifest, key=key, outs=(out,))


def test_manifest_directory_refused_by_shs_run(corpus, bundle):
    manifest = bundle / "manifest.yaml"
    write_bad(manifest, manifest.read_text(), Special("directory"))
    out = corpus.tmp / "summary.json"
    argv = ["--controller", "policy", "--bundle", bundle, "--duration", "0.2", "--no-keyboard", "--quiet",
            "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file="manifest.yaml", key=None, outs=(out,))


def test_left_handed_bundle_refused_by_shs_run_in_a_right_handed_scene(corpus):
    """A whole, consistent bundle for the other working side."""
    from policies.export import make_synthetic_bundle

    bundle = make_synthetic_bundle(corpus.tmp / "left", seed=3, hidden=(16,), working_side="left")
    out = corpus.tmp / "summary.json"
    argv = ["--controller", "policy", "--bundle", bundle, "--duration", "0.2", "--no-keyboard", "--quiet",
            "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file="manifest.yaml", key="working_side", outs=(out,))


CHECK_CASES: list[tuple[str, object, str | None]] = [
    ("policy-rate-nan", Set("rates.policy_hz", NAN), "rates.policy_hz"),
    ("kd-1e12", Set(f"action.kd.{J}", 1e12), f"action.kd.{J}"),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CHECK_CASES])
def test_manifest_refused_by_check(corpus, bundle, mutation, key):
    manifest = bundle / "manifest.yaml"
    write_bad(manifest, manifest.read_text(), mutation)
    corpus.refuse(policy_cli.main, ["check", bundle, "--seconds", "0.2"], file=manifest, key=key)


def test_inspect_missing_directory(corpus):
    missing = corpus.tmp / "no_such_bundle"
    corpus.refuse(policy_cli.main, ["inspect", missing], file=missing, key=None)


def test_inspect_a_file_not_a_directory(corpus):
    f = corpus.tmp / "bundle.yaml"
    f.write_text((corpus.shared.bundle / "manifest.yaml").read_text())
    corpus.refuse(policy_cli.main, ["inspect", f], file=f, key=None)
