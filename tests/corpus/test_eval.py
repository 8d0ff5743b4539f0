"""`shs-eval`: bad arguments, bad result tables (`report`), a bad `wall_times.json`, a bad bundle.

A wrongly accepted experiment runs sim trials (tens of seconds each): every refusal must come
before the first trial, in < 5 s, with nothing written into --out.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from shs_runtime.cli import eval as eval_cli

from ._harness import Set, Special, Text, Whole, deep_flow, latin1, write_bad

NAN = float("nan")


def exp2_row(trial: int, controller: str = "bracing") -> dict:
    return {
        "experiment": "exp2", "controller": controller, "region": "T1", "position": "C", "force": 25.0,
        "trial": trial, "seed": 2500 + trial, "wall_time_s": 10.0, "sim_time_s": 20.0, "fell": False,
        "success": True, "e_f": 1.5 + trial, "e_tan": 0.01, "wobble": 0.002, "shoulder_rms_speed": 0.01,
        "hold_ratio": 0.9, "contact_fraction": 1.0, "mean_force": 24.0,
    }


def valid_table() -> str:
    return json.dumps([exp2_row(0), exp2_row(1), exp2_row(2)], indent=1) + "\n"


def _json_edit(fn):
    def apply(text: str) -> str:
        rows = json.loads(text)
        fn(rows)
        return json.dumps(rows)

    return Text(apply)


# (id, mutation of exp2_bracing.json, the key the message must name)
TABLE_CASES: list[tuple[str, object, str | None]] = [
    ("non-utf8", Text(latin1), None),
    ("infinity", Text(lambda t: t.replace('"e_f": 1.5', '"e_f": Infinity', 1)), None),
    ("row-missing-key", _json_edit(lambda rows: rows[0].pop("force")), "[0].force"),
    ("row-not-a-mapping", _json_edit(lambda rows: rows.__setitem__(1, [1, 2])), "[1]"),
    ("force-string", _json_edit(lambda rows: rows[0].__setitem__("force", "abc")), "[0].force"),
    ("e_f-string", _json_edit(lambda rows: rows[2].__setitem__("e_f", "bad")), "[2].e_f"),
    ("fell-string", _json_edit(lambda rows: rows[0].__setitem__("fell", "no")), "[0].fell"),
    ("experiment-unknown", _json_edit(lambda rows: rows[0].__setitem__("experiment", "exp9")), "[0].experiment"),
    ("duplicate-key", Text(lambda t: t.replace('"force": 25.0,', '"force": 25.0, "force": 55.0,', 1)), "force"),
    ("top-level-object", Whole('{"rows": []}\n'), None),
    ("deep-nesting", Whole(deep_flow(100_000) + "\n"), None),
    ("invalid-json", Text(lambda t: t[: len(t) // 2]), None),
    ("directory", Special("directory"), None),
    ("fifo", Special("fifo"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in TABLE_CASES])
def test_report_refuses_bad_table(corpus, mutation, key):
    out = corpus.tmp / "results"
    out.mkdir()
    (out / "exp2_generic.json").write_text(json.dumps([exp2_row(k, "generic") for k in range(3)]))
    bad = write_bad(out / "exp2_bracing.json", valid_table(), mutation)
    corpus.refuse(eval_cli.main, ["report", "--out", out, "--no-progress"], file=bad, key=key,
                  outs=(out / "report.md", out / "summary.json"))


WALL_CASES: list[tuple[str, object, str | None]] = [
    ("non-utf8", Text(latin1), None),
    ("nan", Whole('{"exp1_bracing": NaN}\n'), None),
    ("negative", Whole('{"exp1_bracing": -5.0}\n'), "exp1_bracing"),
    ("string", Whole('{"exp1_bracing": "slow"}\n'), "exp1_bracing"),
    ("list", Whole("[1, 2, 3]\n"), None),
    ("duplicate-key", Whole('{"exp1_bracing": 10.0, "exp1_bracing": 20.0}\n'), "exp1_bracing"),
    ("directory", Special("directory"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in WALL_CASES])
def test_experiment_refuses_bad_wall_times_before_running(corpus, mutation, key):
    out = corpus.tmp / "results"
    out.mkdir()
    bad = write_bad(out / "wall_times.json", '{"exp2_bracing": 12.5}\n', mutation)
    argv = ["exp1", "--quick", "--trials", "1", "--jobs", "1", "--out", out, "--no-progress"]
    corpus.refuse(eval_cli.main, argv, file=bad, key=key, outs=(out / "report.md", out / "exp1_bracing.json"))


ARG_CASES: list[tuple[str, list[str], str]] = [
    ("trials-zero", ["exp1", "--quick", "--trials", "0"], "--trials"),
    ("trials-negative", ["exp1", "--quick", "--trials", "-3"], "--trials"),
    ("trials-1e6", ["exp1", "--trials", "1000000"], "--trials"),
    ("jobs-zero", ["exp1", "--quick", "--trials", "1", "--jobs", "0"], "--jobs"),
    ("jobs-1000", ["exp1", "--quick", "--trials", "1", "--jobs", "1000"], "--jobs"),
    ("trials-not-a-number", ["exp1", "--trials", "many"], "--trials"),
    ("experiment-unknown", ["exp9"], "experiment"),
]


@pytest.mark.parametrize(("argv", "key"), [pytest.param(a, k, id=i) for i, a, k in ARG_CASES])
def test_eval_bad_argument(corpus, argv, key):
    out = corpus.tmp / "results"
    corpus.refuse(eval_cli.main, [*argv, "--out", out, "--no-progress"], file=None, key=key, outs=(out,))


def test_eval_policy_without_a_bundle_needs_the_shipped_one(corpus, monkeypatch):
    """No --bundle runs the shipped bundle; without it installed, the refusal names the key."""
    import policies.bundle

    monkeypatch.setattr(policies.bundle, "SHIPPED_BUNDLE", corpus.tmp / "not_installed")
    out = corpus.tmp / "results"
    argv = ["exp2", "--quick", "--trials", "1", "--controller", "policy", "--out", out, "--no-progress"]
    corpus.refuse(eval_cli.main, argv, file=None, key="bundle", outs=(out,))


def test_eval_policy_bundle_missing(corpus):
    out = corpus.tmp / "results"
    missing = corpus.tmp / "no_bundle"
    argv = ["exp2", "--quick", "--trials", "1", "--jobs", "1", "--controller", "policy", "--bundle", missing,
            "--out", out, "--no-progress"]
    corpus.refuse(eval_cli.main, argv, file=missing, key=None, outs=(out,))


def test_eval_policy_bundle_with_nan_rate(corpus):
    bundle = Path(shutil.copytree(corpus.shared.bundle, corpus.tmp / "bundle"))
    manifest = bundle / "manifest.yaml"
    write_bad(manifest, manifest.read_text(), Set("rates.policy_hz", NAN))
    out = corpus.tmp / "results"
    argv = ["exp2", "--quick", "--trials", "1", "--jobs", "1", "--controller", "policy", "--bundle", bundle,
            "--out", out, "--no-progress"]
    corpus.refuse(eval_cli.main, argv, file=manifest, key="rates.policy_hz", outs=(out,))


def test_eval_out_is_a_file(corpus):
    f = corpus.tmp / "results.txt"
    f.write_text("not a directory\n")
    argv = ["exp1", "--quick", "--trials", "1", "--jobs", "1", "--out", f, "--no-progress"]
    corpus.refuse(eval_cli.main, argv, file=None, key="--out")


def test_report_out_missing(corpus):
    out = corpus.tmp / "no_results"
    corpus.refuse(eval_cli.main, ["report", "--out", out], file=None, key="--out", outs=(out,))
