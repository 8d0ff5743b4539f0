"""SAFETY.md row: bad configs are refused before any motion, the error naming the file and the
key. Safety thresholds are configuration (YAML, validated), defaults from SAFETY.md."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from hal.errors import ConfigError
from hal.schema import to_dict
from safety.config import DEFAULT_YAML, SafetyConfig, load_safety_config
from shs_runtime.cli.run import main


def test_the_shipped_yaml_lists_every_default():
    assert load_safety_config(DEFAULT_YAML) == SafetyConfig()
    assert yaml.safe_load(DEFAULT_YAML.read_text()) == to_dict(SafetyConfig())


def test_defaults_are_the_safety_md_numbers():
    c = SafetyConfig()
    assert c.state.stale_ticks == 4
    assert (c.motion.max_tilt, c.motion.max_joint_velocity, c.motion.max_gyro) == (1.0, 10.0, 6.0)
    assert (c.thermal.winding_passive, c.thermal.casing_passive) == (120.0, 85.0)
    assert c.power.battery_stop == 0.20
    assert c.timing.controller_budget_s == 0.020


@pytest.mark.parametrize(
    ("text", "key", "message"),
    [
        ("motion:\n  max_tilt: 4.0\n", "motion.max_tilt", "(0, 3.14159)"),
        ("motion:\n  max_tlt: 1.0\n", "motion.max_tlt", "unknown key"),
        ("thermal:\n  winding_warn: 130\n", "thermal.winding_warn", "increase"),
        ("timing:\n  overrun_limit: 0\n", "timing.overrun_limit", "[1, 1000000]"),
        ("torque:\n  joint_stop: high\n", "torque.joint_stop", "number"),
        ("thermal:\n  model:\n    '5020': {time_constant_s: -1, rise_at_peak_c: 700}\n", "time_constant_s", "(0, 3600"),
        ("state: 4\n", "state", "mapping"),
    ],
)
def test_bad_safety_files_name_the_file_and_the_key(tmp_path, text, key, message):
    f = tmp_path / "safety.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_safety_config(f)
    assert str(f) in str(exc.value) and key in str(exc.value) and message in str(exc.value)


def test_a_heat_model_without_a_motor_class_is_refused_before_motion():
    from hal.robot.description import default_description
    from safety.thermal import WindingPredictor

    cfg = dataclasses.replace(SafetyConfig().thermal, model={})
    with pytest.raises(ConfigError, match="5020"):
        WindingPredictor(default_description(), cfg, 0.005)


def test_shs_run_refuses_a_bad_safety_config_before_any_motion(tmp_path, capsys, monkeypatch):
    opened = []
    import hal.sim.backend as sim

    original = sim.SimBackend.open
    monkeypatch.setattr(sim.SimBackend, "open", lambda self: (opened.append(1), original(self))[1])
    f = tmp_path / "bad.yaml"
    f.write_text("power:\n  battery_stop: 0.9\n")
    assert main(["--backend", "sim", "--controller", "hold", "--safety-config", str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "battery" in err
    run_cfg = tmp_path / "run.yaml"
    run_cfg.write_text("runner:\n  safety:\n    motion:\n      max_gyro: -1\n")
    assert main(["--backend", "sim", "--controller", "hold", "--config", str(run_cfg)]) == 2
    assert "runner.safety.motion.max_gyro" in capsys.readouterr().err
    assert opened == []  # nothing was even opened


def test_a_safety_file_is_used_by_shs_run(tmp_path):
    import json

    f = tmp_path / "safety.yaml"
    f.write_text("power:\n  battery_warn: 0.3\n")
    out = tmp_path / "s.json"
    assert (
        main(
            [
                "--backend",
                "sim",
                "--controller",
                "hold",
                "--duration",
                "1",
                "--safety-config",
                str(f),
                "--summary-json",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert json.loads(out.read_text())["safety"]["config"]["power"]["battery_warn"] == 0.3
