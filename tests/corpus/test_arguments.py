"""Bad command-line values of `shs-run`, `shs-policy` and `shs-trso` (no file: the message names
the option). A wrongly accepted `--duration inf` or `--seconds inf` runs forever (killed: a hang)."""

from __future__ import annotations

import pytest

from shs_runtime.cli import policy as policy_cli
from shs_runtime.cli import run as run_cli
from shs_runtime.cli import trso as trso_cli

BASE = ["--controller", "hold", "--no-keyboard", "--quiet"]

RUN_CASES: list[tuple[str, list[str], str]] = [
    ("duration-nan", ["--duration", "nan"], "--duration"),
    ("duration-inf", ["--duration", "inf"], "--duration"),
    ("duration-zero", ["--duration", "0"], "--duration"),
    ("duration-1e300", ["--duration", "1e300"], "--duration"),
    ("duration-text", ["--duration", "long"], "--duration"),
    ("seed-negative", ["--duration", "0.2", "--seed", "-1"], "--seed"),
    ("seed-2**70", ["--duration", "0.2", "--seed", str(2**70)], "--seed"),
    ("domain-id-300", ["--backend", "g1", "--domain-id", "300"], "--domain-id"),
    ("domain-id-negative", ["--backend", "g1", "--domain-id", "-1"], "--domain-id"),
    ("network-interface-empty", ["--backend", "g1", "--network-interface", " "], "--network-interface"),
    ("estop-key-empty", ["--duration", "0.2", "--estop-key", "/"], "--estop-key"),
    ("estop-key-wildcard", ["--duration", "0.2", "--estop-key", "shs/**"], "--estop-key"),
    ("zenoh-listen-udp", ["--duration", "0.2", "--estop-zenoh", "--zenoh-listen", "udp/127.0.0.1:7448"],
     "--zenoh-listen"),
    ("telemetry-endpoint-no-port", ["--duration", "0.2", "--telemetry", "--telemetry-endpoint", "tcp/127.0.0.1"],
     "--telemetry-endpoint"),
    ("telemetry-endpoint-port-0", ["--duration", "0.2", "--telemetry", "--telemetry-endpoint", "tcp/127.0.0.1:0"],
     "--telemetry-endpoint"),
    ("robot-id-slash", ["--duration", "0.2", "--telemetry", "--robot-id", "g1/left"], "--robot-id"),
    ("backend-unknown", ["--backend", "moon"], "--backend"),
    ("bracing-on-g1", ["--backend", "g1", "--controller", "bracing"], "--controller"),
]


def test_shs_run_policy_without_a_policy_or_the_shipped_bundle(corpus, monkeypatch):
    import policies.bundle

    monkeypatch.setattr(policies.bundle, "SHIPPED_BUNDLE", corpus.tmp / "not_installed")
    out = corpus.tmp / "summary.json"
    argv = [*BASE, "--controller", "policy", "--duration", "0.2", "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=None, key="--policy", outs=(out,))


@pytest.mark.parametrize(("argv", "key"), [pytest.param(a, k, id=i) for i, a, k in RUN_CASES])
def test_shs_run_bad_argument(corpus, argv, key):
    out = corpus.tmp / "summary.json"
    # later flags win: a case's --controller replaces the base one
    corpus.refuse(run_cli.main, [*BASE, *argv, "--summary-json", out], file=None, key=key, outs=(out,))


def test_shs_run_summary_json_under_a_file(corpus):
    """--summary-json whose directory is a regular file: refused before the run, not after it."""
    blocker = corpus.tmp / "blocker"
    blocker.write_text("a file\n")
    out = blocker / "summary.json"
    corpus.refuse(run_cli.main, [*BASE, "--duration", "0.2", "--summary-json", out], file=None,
                  key="--summary-json")


def test_shs_run_summary_json_is_a_directory(corpus):
    out = corpus.tmp / "summary_dir"
    out.mkdir()
    corpus.refuse(run_cli.main, [*BASE, "--duration", "0.2", "--summary-json", out], file=None,
                  key="--summary-json")


CHECK_CASES: list[tuple[str, list[str], str]] = [
    ("seconds-nan", ["--seconds", "nan"], "--seconds"),
    ("seconds-inf", ["--seconds", "inf"], "--seconds"),
    ("seconds-negative", ["--seconds", "-1"], "--seconds"),
    ("seed-negative", ["--seconds", "0.2", "--seed", "-1"], "--seed"),
]


@pytest.mark.parametrize(("argv", "key"), [pytest.param(a, k, id=i) for i, a, k in CHECK_CASES])
def test_shs_policy_check_bad_argument(corpus, argv, key):
    corpus.refuse(policy_cli.main, ["check", corpus.shared.bundle, *argv], file=None, key=key)


def test_shs_trso_unknown_gradients(corpus):
    out = corpus.tmp / "out.yaml"
    argv = ["optimise", corpus.shared.region, "--out", out, "--gradients", "symbolic"]
    corpus.refuse(trso_cli.main, argv, file=None, key="--gradients", outs=(out,))


def test_shs_trso_show_png_is_a_directory(corpus):
    png = corpus.tmp / "plots"
    png.mkdir()
    corpus.refuse(trso_cli.main, ["show", corpus.shared.support, "--png", png], file=None, key="--png")
