"""`shs-run`: exit codes, summary JSON, argument and config errors."""

from __future__ import annotations

import json

import pytest

from shs_runtime.cli.run import main


def test_sim_run_writes_summary_json(tmp_path, capsys):
    out = tmp_path / "out.json"
    assert main(["--backend", "sim", "--controller", "hold", "--duration", "4", "--summary-json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["faults"] == [] and summary["fell"] is False
    assert summary["ticks"] == 800 and summary["backend"] == "sim"
    for key in ("p50_us", "p99_us", "max_us"):
        assert summary["tick_compute"][key] > 0
    assert summary["safety"]["latched"] == "ok"
    text = capsys.readouterr().out
    assert "tick compute p50" in text and "faults       none" in text


def test_g1_backend_without_a_robot_fails_clearly(tmp_path, capsys):
    from shs_runtime.bridge import loopback_test_domain

    domain = loopback_test_domain()  # the test run's DDS domain: nothing publishes rt/lowstate now
    cfg = tmp_path / "g1.yaml"
    cfg.write_text("g1:\n  connect_timeout_s: 1.0\n  discovery_wait_s: 0.0\n")
    argv = ["--backend", "g1", "--network-interface", "lo", "--domain-id", str(domain), "--config", str(cfg)]
    assert main([*argv, "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"no rt/lowstate received on domain {domain}, interface lo within 1 s" in err


def test_g1_backend_arguments_are_validated(capsys):
    assert main(["--backend", "g1", "--domain-id", "300"]) == 2
    assert "domain_id" in capsys.readouterr().err
    assert main(["--backend", "g1", "--controller", "bracing"]) == 2
    assert "--controller" in capsys.readouterr().err


def test_unknown_backend_lists_choices(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--backend", "moon"])
    assert exc.value.code == 2
    assert "choose from" in capsys.readouterr().err


def test_bad_duration_names_the_argument(capsys):
    assert main(["--duration", "0"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_config_file_errors_name_file_and_key(tmp_path, capsys):
    cfg = tmp_path / "run.yaml"
    cfg.write_text("runner:\n  ramp_duraton: 2.0\n")
    assert main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert str(cfg) in err and "runner.ramp_duraton" in err and "ramp_duration" in err


def test_missing_config_file(tmp_path, capsys):
    assert main(["--config", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err


def test_config_file_values_are_used(tmp_path):
    cfg = tmp_path / "run.yaml"
    out = tmp_path / "s.json"
    cfg.write_text("controller: hold\nduration: 3.0\nrunner:\n  ramp_duration: 1.0\nsim:\n  initial_pose: stand\n")
    assert main(["--config", str(cfg), "--summary-json", str(out), "--quiet"]) == 0
    s = json.loads(out.read_text())
    assert s["ticks"] == 600 and s["modes"]["ramp"] == 200
