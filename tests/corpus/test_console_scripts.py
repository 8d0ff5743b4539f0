"""A few cases through the real console scripts (`.venv/bin/shs-*` as subprocesses): what a user
sees on stderr, with the interpreter's own traceback printing, and a hang killed by the timeout."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from ._harness import T1_REGION, T1_SUPPORT, Edit, Set, Special, Text, latin1, write_bad
from .test_eval import exp2_row
from .test_run_config import valid_run_yaml


def test_shs_run_non_utf8_config(corpus):
    bad = write_bad(corpus.tmp / "run.yaml", valid_run_yaml(), Text(latin1))
    out = corpus.tmp / "summary.json"
    corpus.refuse_script("shs-run", ["--config", bad, "--controller", "hold", "--duration", "0.2", "--no-keyboard",
                                     "--quiet", "--summary-json", out], file=bad, key=None, outs=(out,))


def test_shs_run_duration_nan(corpus):
    out = corpus.tmp / "summary.json"
    corpus.refuse_script("shs-run", ["--controller", "hold", "--duration", "nan", "--no-keyboard", "--quiet",
                                     "--summary-json", out], file=None, key="--duration", outs=(out,))


def test_shs_run_support_fifo(corpus):
    bad = write_bad(corpus.tmp / "support.yaml", T1_SUPPORT.read_text(), Special("fifo"))
    out = corpus.tmp / "summary.json"
    argv = ["--controller", "policy", "--bundle", corpus.shared.bundle, "--support", bad, "--duration", "0.2",
            "--no-keyboard", "--quiet", "--summary-json", out]
    corpus.refuse_script("shs-run", argv, file=bad, key=None, outs=(out,))


def test_shs_policy_inspect_manifest_directory(corpus):
    bundle = Path(shutil.copytree(corpus.shared.bundle, corpus.tmp / "bundle"))
    write_bad(bundle / "manifest.yaml", "", Special("directory"))
    corpus.refuse_script("shs-policy", ["inspect", bundle], file="manifest.yaml", key=None)


def test_shs_trso_optimise_40100_samples(corpus):
    def many(d: dict) -> None:
        d["samples"]["grid"] = [20, 20]
        d["samples"]["forces"]["count"] = 100

    bad = write_bad(corpus.tmp / "region.yaml", T1_REGION.read_text(), Edit(many))
    out = corpus.tmp / "support.yaml"
    corpus.refuse_script("shs-trso", ["optimise", bad, "--out", out], file=bad, key="samples", outs=(out,))


def test_shs_trso_show_nan_x_s(corpus):
    bad = write_bad(corpus.tmp / "support.yaml", T1_SUPPORT.read_text(), Set("x_s.b_x", float("nan")))
    png = corpus.tmp / "support.png"
    corpus.refuse_script("shs-trso", ["show", bad, "--png", png], file=bad, key="x_s.b_x", outs=(png,))


def test_shs_eval_report_string_force(corpus):
    out = corpus.tmp / "results"
    out.mkdir()
    rows = [exp2_row(k) for k in range(3)]
    rows[0]["force"] = "abc"
    bad = out / "exp2_bracing.json"
    bad.write_text(json.dumps(rows))
    corpus.refuse_script("shs-eval", ["report", "--out", out], file=bad, key="[0].force",
                         outs=(out / "report.md", out / "summary.json"))
