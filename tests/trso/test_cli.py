"""`shs-trso` end to end (in-process)."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from shs_runtime.cli.trso import EXIT_FAILED, EXIT_INPUT, EXIT_OK, main
from shs_runtime.trso.regions import bundled_region_path
from shs_runtime.trso.support import SupportConfiguration, load_bundled_configuration


def test_optimise_json_show_and_generic(tmp_path: Path, capsys):
    out = tmp_path / "t1.yaml"
    assert main(["optimise", str(bundled_region_path("T1")), "--out", str(out), "--json"]) == EXIT_OK
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "success" and summary["max_hand_position_error_m"] <= 0.01
    assert len(summary["k_star"]) == 18
    cfg = SupportConfiguration.load(out)
    assert cfg.valid
    png = tmp_path / "t1.png"
    assert main(["show", str(out), "--png", str(png)]) == EXIT_OK
    text = capsys.readouterr().out
    assert "ZMP margin" in text and "status SUCCESS" in text
    assert png.stat().st_size > 10_000
    load_bundled_configuration("T2").save(tmp_path / "t2.yaml")
    gen = tmp_path / "gen" / "generic.yaml"
    assert main(["generic", str(tmp_path), "--out", str(gen), "--json"]) == EXIT_OK
    assert json.loads(capsys.readouterr().out)["size"] == 2
    assert gen.is_file()


def test_bad_region_exits_1_naming_the_key(tmp_path: Path, capsys):
    d = yaml.safe_load(bundled_region_path("T1").read_text())
    d["friction"]["ground"] = -1.0
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["optimise", str(p), "--out", str(tmp_path / "x.yaml")]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "friction.ground" in err and str(p) in err
    assert not (tmp_path / "x.yaml").exists()


def test_failed_solve_exits_2_and_is_marked_failed(tmp_path: Path, capsys):
    d = yaml.safe_load(bundled_region_path("T1").read_text())
    d["task_region"]["centre"] = [0.5, -0.6, 1.6]
    d["task_surface"]["point"] = [0.5, -0.6, 1.6]
    p = tmp_path / "far.yaml"
    p.write_text(yaml.safe_dump(d))
    out = tmp_path / "far_support.yaml"
    assert main(["optimise", str(p), "--out", str(out)]) == EXIT_FAILED
    captured = capsys.readouterr()
    assert "work_position" in captured.err
    assert yaml.safe_load(out.read_text())["status"] == "failed"
