"""`shs-trso` end to end (in-process)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml

from shs_runtime.cli.trso import EXIT_FAILED, EXIT_INPUT, EXIT_OK, main
from shs_runtime.trso.regions import bundled_region_path
from shs_runtime.trso.support import SupportConfiguration, bundled_configuration_path, load_bundled_configuration


def test_exit_codes_follow_the_rule_of_every_cli():
    assert (EXIT_OK, EXIT_FAILED, EXIT_INPUT) == (0, 1, 2)  # 1: a failed result, 2: bad input


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("shs-trso: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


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


def test_bad_region_exits_2_naming_the_key(tmp_path: Path, capsys):
    d = yaml.safe_load(bundled_region_path("T1").read_text())
    d["friction"]["ground"] = -1.0
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["optimise", str(p), "--out", str(tmp_path / "x.yaml")]) == EXIT_INPUT
    line = _one_error_line(capsys.readouterr().err)
    assert "key 'friction.ground'" in line and str(p) in line
    assert not (tmp_path / "x.yaml").exists()


def _region(tmp_path: Path, name: str, edit=None) -> Path:
    d = yaml.safe_load(bundled_region_path("T1").read_text())
    if edit is not None:
        edit(d)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


def _bomb(tmp_path: Path) -> Path:
    p = tmp_path / "bomb.yaml"
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]
    p.write_text("\n".join(lines) + "\n")
    return p


def _latin1(tmp_path: Path) -> Path:
    p = tmp_path / "latin1.yaml"
    p.write_bytes(bundled_region_path("T1").read_bytes().replace(b"20 x 20 cm", b"20 \xd7 20 cm"))
    return p


def _huge(d: dict) -> None:
    d["samples"] = {"grid": [20, 20], "include_centre": True, "forces": {"min": 0.0, "max": 75.0, "count": 100}}


def _nan_point(d: dict) -> None:
    d["task_surface"]["point"][1] = float("nan")


BAD_OPTIMISE = [
    ("40100 samples", lambda t: _region(t, "huge.yaml", _huge), ["key 'samples'", "40100 task samples"]),
    ("NaN", lambda t: _region(t, "nan.yaml", _nan_point), ["key 'task_surface.point[1]'", "finite"]),
    ("non-UTF-8", _latin1, ["not UTF-8"]),
    ("alias bomb", _bomb, ["aliases"]),
    ("directory", lambda t: t, ["it is a directory"]),
    ("missing", lambda t: t / "missing.yaml", ["cannot read region file"]),
]


@pytest.mark.parametrize(("what", "make", "says"), BAD_OPTIMISE, ids=[b[0] for b in BAD_OPTIMISE])
def test_bad_region_files_exit_2_fast_with_one_line(tmp_path: Path, capsys, what, make, says):
    p = make(tmp_path)
    out = tmp_path / "out" / "x_support.yaml"
    t0 = time.perf_counter()
    assert main(["optimise", str(p), "--out", str(out)]) == EXIT_INPUT
    assert time.perf_counter() - t0 < 2.0
    line = _one_error_line(capsys.readouterr().err)
    assert str(p) in line
    for s in says:
        assert s in line
    assert not out.exists()


def test_bad_settings_and_output_exit_2_before_solving(tmp_path: Path, capsys):
    region = bundled_region_path("T1")
    s = tmp_path / "settings.yaml"
    for text, key in (
        ("maxiter: 1000000000\n", "maxiter"),
        ("weights: {zmp: .nan}\n", "weights.zmp"),
        ("colour: red\n", "colour"),
        ("tolerances: {work_position: [1]}\n", "tolerances.work_position"),
    ):
        s.write_text(text)
        assert main(["optimise", str(region), "--out", str(tmp_path / "x.yaml"), "--settings", str(s)]) == EXIT_INPUT
        line = _one_error_line(capsys.readouterr().err)
        assert f"key '{key}'" in line and str(s) in line
    t0 = time.perf_counter()
    assert main(["optimise", str(region), "--out", str(tmp_path)]) == EXIT_INPUT  # a directory
    assert time.perf_counter() - t0 < 2.0
    assert "key '--out'" in _one_error_line(capsys.readouterr().err)
    (tmp_path / "file").write_text("")
    assert main(["optimise", str(region), "--out", str(tmp_path / "file" / "x.yaml")]) == EXIT_INPUT
    assert "key '--out'" in _one_error_line(capsys.readouterr().err)


def test_show_and_generic_exit_2_on_bad_input(tmp_path: Path, capsys):
    d = yaml.safe_load(bundled_configuration_path("T1").read_text())
    d["k_star"][3] = "0.1"
    bad = tmp_path / "bad_support.yaml"
    bad.write_text(yaml.safe_dump(d))
    assert main(["show", str(bad), "--png", str(tmp_path / "x.png")]) == EXIT_INPUT
    line = _one_error_line(capsys.readouterr().err)
    assert "key 'k_star[3]'" in line and str(bad) in line
    assert main(["show", str(tmp_path / "missing.yaml")]) == EXIT_INPUT
    assert "missing.yaml" in _one_error_line(capsys.readouterr().err)
    assert main(["show", str(bundled_configuration_path("T1")), "--region", str(tmp_path)]) == EXIT_INPUT
    assert "it is a directory" in _one_error_line(capsys.readouterr().err)
    assert main(["generic", str(bad), "--out", str(tmp_path / "g.yaml")]) == EXIT_INPUT
    assert "not a directory" in _one_error_line(capsys.readouterr().err)
    assert main(["generic", str(tmp_path), "--out", str(tmp_path / "g.yaml")]) == EXIT_INPUT  # 0 valid
    captured = capsys.readouterr().err
    assert "skipped bad_support.yaml" in captured and "key 'k_star[3]'" in captured
    assert "need at least 2" in _one_error_line(captured)


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["optimise", "region.yaml"])  # no --out
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["optimise", "region.yaml", "--out", "x.yaml", "--gradients", "magic"])
    assert exc.value.code == 2


def test_failed_solve_exits_1_and_is_marked_failed(tmp_path: Path, capsys):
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
