"""Support configurations: `shs-run --controller policy --support CFG.yaml` (where k* comes from)
and `shs-trso show CFG.yaml`; one fault per case, mutated from the bundled T1 configuration."""

from __future__ import annotations

import pytest

from shs_runtime.cli import run as run_cli
from shs_runtime.cli import trso as trso_cli

from ._harness import (
    T1_SUPPORT,
    Delete,
    Edit,
    Set,
    Special,
    Text,
    Whole,
    alias_bomb,
    deep_flow,
    insert_after,
    latin1,
    oversized,
    replace_line,
    write_bad,
)

NAN, INF = float("nan"), float("inf")


def _swap_joint_names(d: dict) -> None:
    names = d["joint_names"]
    names[0], names[1] = names[1], names[0]


def _replace_key(t: str, key: str, value: str) -> str:
    return replace_line(t, rf"^{key}:", f"{key}: {value}")


CASES: list[tuple[str, object, str | None]] = [
    # keys
    ("unknown-top-key", Set("trainer", "ppo"), "trainer"),
    ("unknown-solver-key", Set("solver.extra", 1), "solver.extra"),
    ("unknown-sample-key", Set("samples[0].extra", 1), "samples[0].extra"),
    ("unknown-x_s-name", Set("x_s.q_extra", 0.1), "x_s.q_extra"),
    ("missing-k_star", Delete("k_star"), "k_star"),
    ("missing-sample-diagnostic", Delete("samples[3].diagnostics.zmp_margin"), "samples[3].diagnostics.zmp_margin"),
    # x_s and k*
    ("x_s-nan", Set("x_s.b_x", NAN), "x_s.b_x"),
    ("x_s-inf", Set("x_s.q_ankle", INF), "x_s.q_ankle"),
    ("x_s-string", Set("x_s.q_ankle", "-0.82"), "x_s.q_ankle"),
    ("x_s-list", Set("x_s", [0.0] * 14), "x_s"),
    ("k_star-string-element", Set("k_star[3]", "0.006"), "k_star"),
    ("k_star-all-strings", Edit(lambda d: d.__setitem__("k_star", [str(v) for v in d["k_star"]])), "k_star"),
    ("k_star-nan", Set("k_star[0]", NAN), "k_star"),
    ("k_star-17-values", Edit(lambda d: d["k_star"].pop()), "k_star"),
    ("k_star-bool-element", Set("k_star[2]", True), "k_star"),
    ("posture-string-element", Set("samples[0].posture[4]", "0.1"), "samples[0].posture"),
    ("posture-nan", Set("samples[0].posture[4]", NAN), "samples[0].posture"),
    ("base-quat-strings", Set("base.quat_wxyz", ["1", "0", "0", "0"]), "base.quat_wxyz"),
    ("zmp-margin-inf", Set("samples[0].diagnostics.zmp_margin", INF), "samples[0].diagnostics.zmp_margin"),
    ("target-force-nan", Set("samples[0].target_force", NAN), "samples[0].target_force"),
    ("solver-time-nan", Set("solver.time_s", NAN), "solver.time_s"),
    ("solver-iterations-float", Set("solver.iterations", 1.5), "solver.iterations"),
    ("solver-term-string", Set("solver.terms.zmp", "abc"), "solver.terms.zmp"),
    ("sample-index-string", Set("samples[0].index", "0"), "samples[0].index"),
    # identity and validity
    ("other-working-side", Set("working_side", "left"), "working_side"),
    ("working-side-unknown", Set("working_side", "middle"), "working_side"),
    ("joint-names-28", Edit(lambda d: d["joint_names"].pop()), "joint_names"),
    ("joint-names-swapped", Edit(_swap_joint_names), "joint_names"),
    ("robot-other", Set("robot", "unitree_h1"), "robot"),
    ("format-wrong", Set("format", "shs-region"), "format"),
    ("version-string", Set("version", "1"), "version"),
    ("status-failed", Set("status", "failed"), "status"),
    ("valid-string", Set("valid", "yes"), "valid"),
    ("violation-not-a-mapping", Set("violations", ["zmp"]), "violations[0]"),
    ("samples-empty", Set("samples", []), "samples"),
    ("sample-not-a-mapping", Set("samples[1]", [1, 2, 3]), "samples[1]"),
    ("region-sha-int", Set("region.sha256", 123), "region.sha256"),
    # YAML level
    ("duplicate-key", Text(lambda t: insert_after(t, r"^robot:", "robot: unitree_h1")), "robot"),
    ("alias-bomb-typed-key", Text(lambda t: alias_bomb() + "\n" + _replace_key(t, "k_star", "*b7")), None),
    ("merge-key", Text(lambda t: t.replace("base:\n", "base:\n  <<: {position: [0.0, 0.0, 0.7]}\n", 1)), None),
    ("deep-nesting", Text(lambda t: t + "extra: " + deep_flow(10_000) + "\n"), None),
    ("huge-int", Text(lambda t: replace_line(t, r"^  iterations:", "iterations: " + "9" * 5000)), None),
    ("tag-float-empty", Text(lambda t: replace_line(t, r"^  time_s:", "time_s: !!float")), None),
    ("tag-timestamp-empty", Text(lambda t: replace_line(t, r"^robot:", "robot: !!timestamp")), None),
    ("non-utf8", Text(latin1), None),
    ("oversized-3MB", Text(oversized), None),
    ("top-level-list", Whole("- format\n- version\n"), None),
    ("empty", Whole(""), None),
    ("directory", Special("directory"), None),
    ("symlink-loop", Special("symlink-loop"), None),
    ("fifo", Special("fifo"), None),
    ("missing", Special("missing"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CASES])
def test_support_refused_by_shs_run(corpus, mutation, key):
    bad = write_bad(corpus.tmp / "support.yaml", T1_SUPPORT.read_text(), mutation)
    out = corpus.tmp / "summary.json"
    argv = ["--controller", "policy", "--bundle", corpus.shared.bundle, "--support", bad, "--duration", "0.2",
            "--no-keyboard", "--quiet", "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=bad, key=key, outs=(out,))


SHOW_CASES = [c for c in CASES if c[0] in {
    "unknown-top-key", "x_s-nan", "k_star-string-element", "solver-term-string", "violation-not-a-mapping",
    "duplicate-key", "alias-bomb-typed-key", "deep-nesting", "non-utf8", "directory", "fifo",
}]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in SHOW_CASES])
def test_support_refused_by_trso_show(corpus, mutation, key):
    bad = write_bad(corpus.tmp / "support.yaml", T1_SUPPORT.read_text(), mutation)
    png = corpus.tmp / "support.png"
    corpus.refuse(trso_cli.main, ["show", bad, "--png", png], file=bad, key=key, outs=(png,))
