"""`shs-run --controller policy` with no policy named: the shipped trained bundle on the main job."""

from __future__ import annotations

import json

import pytest

import policies.bundle
from policies.bundle import SHIPPED_BUNDLE, load_bundle, shipped_bundle
from shs_runtime.cli.run import main


def test_the_shipped_bundle_is_installed_and_trained() -> None:
    assert shipped_bundle() == SHIPPED_BUNDLE
    bundle = load_bundle(SHIPPED_BUNDLE)
    prov = bundle.manifest.provenance
    assert prov["tool"] == "shs-train (shs_runtime.train)" and prov["trained"] is True and prov["quick"] is False
    assert prov["teacher"]["config"]["schedule"] == "state" and prov["takes_over"] == "braced"
    size = sum(p.stat().st_size for p in SHIPPED_BUNDLE.iterdir() if p.is_file())
    assert size <= 5 * 1024 * 1024


def test_without_the_shipped_bundle_the_refusal_names_the_key(tmp_path, capsys, monkeypatch) -> None:
    missing = tmp_path / "not_installed"
    monkeypatch.setattr(policies.bundle, "SHIPPED_BUNDLE", missing)
    assert main(["--backend", "sim", "--controller", "policy", "--duration", "1", "--no-keyboard"]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and "key '--policy'" in err and "shipped bundle is not installed" in err


@pytest.mark.slow
def test_the_shipped_policy_braces_and_tracks_the_main_job(tmp_path, capsys) -> None:
    out = tmp_path / "s.json"
    assert main(["--backend", "sim", "--controller", "policy", "--summary-json", str(out), "--no-keyboard"]) == 0
    summary = json.loads(out.read_text())
    task = summary["task"]
    assert task["controller"] == "policy" and task["region"] == "T1" and task["target_force_n"] == 25.0
    assert summary["fell"] is False and summary["faults"] == []
    assert task["e_f_n"] is not None and task["e_f_n"] < 6.0, task  # the teacher on this run: ~3 N
    assert task["e_tan_m"] is not None and task["e_tan_m"] < 0.02, task
    assert task["contact_ratio"] > 0.9, task


def test_on_the_robot_the_shipped_bundle_is_refused_before_anything_opens(capsys, monkeypatch) -> None:
    """It takes over once braced; the approach that braces runs in the sim's main job only."""
    import shs_runtime.cli.run as run_cli

    def no_backend(cfg):  # type: ignore[no-untyped-def]
        raise AssertionError("the backend was built before the bundle was refused")

    monkeypatch.setattr(run_cli, "make_backend", no_backend)
    assert main(["--backend", "g1", "--controller", "policy", "--network-interface", "lo", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and "provenance.takes_over" in err
