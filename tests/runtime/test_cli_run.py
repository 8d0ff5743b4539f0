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
    assert summary["safety"]["latched"] == "ok" and summary["safety"]["kind"] == "none"
    # Sim truth comes from the evaluation sink, not from the loop.
    truth = summary["truth"]
    assert truth["fell"] is False and truth["fall_height_m"] == 0.5
    assert 0.6 < truth["pelvis_height_min_m"] <= truth["pelvis_height_max_m"] < 0.9
    assert summary["task"] == {}  # no evaluated task with the hold
    text = capsys.readouterr().out
    assert "tick compute p50" in text and "faults       none" in text and "sim truth    pelvis height" in text


def test_the_main_job_writes_its_task_results_to_the_summary_json(tmp_path, capsys):
    from shs_runtime.eval.experiments import MainJob

    window = MainJob().task.windows()[0]
    out = tmp_path / "main.json"
    # Briefly: up to 2 s into the steady-state window (the full job is ~45 s of sim time).
    assert main(["--backend", "sim", "--duration", f"{window.t0 + 2.0:.2f}", "--summary-json", str(out)]) == 0
    summary = json.loads(out.read_text())
    task = summary["task"]
    assert {"e_f_n", "e_tan_m", "contact_ratio", "mean_force_n", "target_force_n"} <= set(task)
    assert task["target_force_n"] == 25.0 and task["controller"] == "bracing" and task["region"] == "T1"
    assert 0.0 <= task["e_f_n"] < 15.0, task  # [N]
    assert 0.0 <= task["e_tan_m"] < 0.10, task  # [m] (the paper reports 3.1 cm)
    assert 0.5 < task["contact_ratio"] <= 1.0, task
    assert 10.0 < task["mean_force_n"] < 40.0, task  # [N]
    assert summary["fell"] is False and summary["truth"]["fell"] is False and summary["faults"] == []
    text = capsys.readouterr().out
    assert f"e_tan        {100 * task['e_tan_m']:.2f} cm" in text and f"e_f          {task['e_f_n']:.2f} N" in text


def test_the_policy_task_on_a_robot_refuses_before_the_backend_is_built(tmp_path, capsys, monkeypatch):
    import shs_runtime.cli.run as run_cli

    def no_backend(cfg):  # type: ignore[no-untyped-def]
        raise AssertionError("the backend was built before the geometry was refused")

    monkeypatch.setattr(run_cli, "make_backend", no_backend)
    argv = ["--backend", "g1", "--controller", "policy", "--bundle", str(tmp_path / "no_bundle_needed")]
    assert main([*argv, "--network-interface", "lo", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1
    assert "the policy task needs the task and support surface geometry from a calibration file" in err
    assert "on backend g1 the sim scene's geometry is not used" in err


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
    with pytest.raises(SystemExit) as exc:  # argparse refuses it, checked against G1Config's range
        main(["--backend", "g1", "--domain-id", "300"])
    assert exc.value.code == 2
    assert "--domain-id" in capsys.readouterr().err
    assert main(["--backend", "g1", "--controller", "bracing"]) == 2
    assert "--controller" in capsys.readouterr().err


def test_unknown_backend_lists_choices(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--backend", "moon"])
    assert exc.value.code == 2
    assert "choose from" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-1", "inf", "nan", "1e9", "ten"])
def test_bad_duration_names_the_argument(capsys, value):
    with pytest.raises(SystemExit) as exc:
        main(["--duration", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --duration" in err
    assert "(0, 86400]" in err or "expected a number" in err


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
