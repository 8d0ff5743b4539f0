"""Controls: every valid input the corpus mutates is accepted, by its loader and by its CLI with
the same arguments the cases use (so a refusal in a case is the mutation's, not the harness's)."""

from __future__ import annotations

import json
import shutil

from hal.schema import load_config
from safety.config import load_safety_config
from shs_runtime.cli import eval as eval_cli
from shs_runtime.cli import policy as policy_cli
from shs_runtime.cli import run as run_cli
from shs_runtime.cli import trso as trso_cli
from shs_runtime.trso.problem import TrsoSettings
from shs_runtime.trso.regions import load_region
from shs_runtime.trso.support import SupportConfiguration

from ._harness import DEFAULT_SAFETY, T1_REGION, T1_SUPPORT, T2_SUPPORT, run_forked
from .test_eval import exp2_row, valid_table
from .test_region import valid_settings_yaml
from .test_run_config import valid_run_yaml


def _ok(r) -> None:
    assert r.code == 0, f"exit {r.code} in {r.elapsed:.1f} s\n{r.stderr[-1500:]}"
    assert "Traceback" not in r.stderr


def test_valid_files_load(tmp_path):
    run_yaml = tmp_path / "run.yaml"
    run_yaml.write_text(valid_run_yaml())
    run_cli.resolve_config(run_cli.build_parser().parse_args(["--config", str(run_yaml)]))
    load_safety_config(DEFAULT_SAFETY)
    load_region(T1_REGION)
    settings = tmp_path / "settings.yaml"
    settings.write_text(valid_settings_yaml())
    load_config(TrsoSettings, settings)
    SupportConfiguration.load(T1_SUPPORT)
    SupportConfiguration.load(T2_SUPPORT)


def test_valid_run_config_and_safety_config_run(corpus):
    run_yaml = corpus.tmp / "run.yaml"
    run_yaml.write_text(valid_run_yaml())
    safety = corpus.tmp / "safety.yaml"
    shutil.copy(DEFAULT_SAFETY, safety)
    out = corpus.tmp / "summary.json"
    argv = ["--config", run_yaml, "--safety-config", safety, "--controller", "hold", "--duration", "0.2",
            "--no-keyboard", "--quiet", "--summary-json", out]
    _ok(run_forked(run_cli.main, argv, cwd=corpus.tmp))
    assert json.loads(out.read_text())["controller"] == "hold"


def test_valid_bundle_and_support_run(corpus):
    out = corpus.tmp / "summary.json"
    argv = ["--controller", "policy", "--bundle", corpus.shared.bundle, "--support", corpus.shared.support,
            "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    _ok(run_forked(run_cli.main, argv, cwd=corpus.tmp))
    assert out.exists()


def test_valid_bundle_inspect(corpus):
    _ok(run_forked(policy_cli.main, ["inspect", corpus.shared.bundle], cwd=corpus.tmp))
    _ok(run_forked(policy_cli.main, ["inspect", corpus.shared.bundle_no_manifest], cwd=corpus.tmp))


def test_valid_support_show(corpus):
    png = corpus.tmp / "support.png"
    _ok(run_forked(trso_cli.main, ["show", corpus.shared.support, "--png", png], cwd=corpus.tmp))
    assert png.exists()


def test_valid_generic(corpus):
    d = corpus.tmp / "configs"
    d.mkdir()
    shutil.copy(T1_SUPPORT, d / "t1_support.yaml")
    shutil.copy(T2_SUPPORT, d / "t2_support.yaml")
    out = corpus.tmp / "out" / "generic.yaml"
    _ok(run_forked(trso_cli.main, ["generic", d, "--out", out], cwd=corpus.tmp))
    assert out.exists()


def test_valid_report(corpus):
    out = corpus.tmp / "results"
    out.mkdir()
    (out / "exp2_bracing.json").write_text(valid_table())
    (out / "exp2_generic.json").write_text(json.dumps([exp2_row(k, "generic") for k in range(3)]))
    _ok(run_forked(eval_cli.main, ["report", "--out", out, "--no-progress"], cwd=corpus.tmp))
    assert (out / "report.md").exists()
