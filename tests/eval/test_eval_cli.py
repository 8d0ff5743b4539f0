"""`shs-eval` refuses bad input with exit 2 and one line naming the file or option and the key."""

from __future__ import annotations

import json
from pathlib import Path
from typing import get_args, get_type_hints

import pytest

from shs_runtime.cli.eval import EXIT_INPUT, EvalConfig, main
from shs_runtime.eval.experiments import CONTROLLERS

_EXP1_ROW = {
    "experiment": "exp1",
    "controller": "bracing",
    "position": "C",
    "fell": False,
    "levels": [0.0, 10.0],
    "sustained": [True, False],
    "max_sustained_1s": 8.0,
}


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("shs-eval: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_the_config_choices_are_the_controllers():
    assert get_args(get_type_hints(EvalConfig)["controller"]) == CONTROLLERS


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["exp1", "--trials", "0"], "key '--trials': out of range"),
        (["exp1", "--trials", "100000"], "key '--trials': out of range"),
        (["exp2", "--jobs", "0"], "key '--jobs': out of range"),
        (["exp2", "--controller", "policy"], "key '--bundle'"),
    ],
)
def test_bad_arguments_exit_2_before_any_run(tmp_path: Path, capsys, monkeypatch, args: list[str], says: str):
    import policies.bundle

    monkeypatch.setattr(policies.bundle, "SHIPPED_BUNDLE", tmp_path / "not_installed")  # policy: no default
    assert main([*args, "--out", str(tmp_path / "out"), "--no-progress"]) == EXIT_INPUT
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("shs-eval: error: argument: ") and says in line
    assert not (tmp_path / "out").exists()


def test_an_output_path_that_is_a_file_exits_2(tmp_path: Path, capsys):
    f = tmp_path / "results"
    f.write_text("")
    assert main(["exp1", "--out", str(f), "--no-progress"]) == EXIT_INPUT
    assert "key '--out': not a directory" in _one_error_line(capsys.readouterr().err)
    assert main(["report", "--out", str(tmp_path / "none")]) == EXIT_INPUT
    assert "key '--out': no results directory" in _one_error_line(capsys.readouterr().err)


def test_argparse_errors_exit_2():
    with pytest.raises(SystemExit) as exc:
        main(["exp1", "--trials", "three"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["exp9"])
    assert exc.value.code == 2


def test_malformed_result_tables_exit_2_naming_the_file_and_key(tmp_path: Path, capsys):
    table = tmp_path / "exp1_bracing.json"
    for text, says in (
        ("[{", "invalid JSON"),
        ('{"rows": []}', "expected a list of trial rows"),
        ('[{"experiment": "exp1", "controller": "bracing"}]', "key '[0].position': missing key"),
        ('[{"experiment": "exp7"}]', "key '[0].experiment': unknown experiment"),
        (json.dumps([{**_EXP1_ROW, "max_sustained_1s": float("inf")}]), "key '[0].max_sustained_1s': wrong value"),
        ('[{"experiment": "exp1", "experiment": "exp2"}]', "key 'experiment': duplicate key"),
        ("[" * 1000 + "]" * 1000, "nested deeper"),
        (json.dumps([{**_EXP1_ROW, "max_sustained_1s": "abc"}]), "key '[0].max_sustained_1s': wrong value"),
        (json.dumps([{**_EXP1_ROW, "fell": "no"}]), "key '[0].fell': wrong value"),
        (json.dumps([{**_EXP1_ROW, "sustained": [True]}]), "key '[0].sustained': one verdict per level"),
    ):
        table.write_text(text)
        assert main(["report", "--out", str(tmp_path)]) == EXIT_INPUT
        line = _one_error_line(capsys.readouterr().err)
        assert str(table) in line and says in line
    table.write_bytes(b"[\xff]")
    assert main(["report", "--out", str(tmp_path)]) == EXIT_INPUT
    assert "not UTF-8" in _one_error_line(capsys.readouterr().err)
    table.unlink()
    table.mkdir()
    assert main(["report", "--out", str(tmp_path)]) == EXIT_INPUT
    assert "it is a directory" in _one_error_line(capsys.readouterr().err)


def test_a_valid_table_with_an_unmeasured_metric_gives_a_report(tmp_path: Path, capsys):
    rows = [_EXP1_ROW, {**_EXP1_ROW, "level_mean": [float("nan")] * 2}]
    (tmp_path / "exp1_bracing.json").write_text(json.dumps(rows))
    assert main(["report", "--out", str(tmp_path)]) == 0
    assert "bracing" in json.loads((tmp_path / "summary.json").read_text())["exp1"]


def test_a_bad_policy_bundle_exits_2_before_the_runs(tmp_path: Path, capsys):
    out = tmp_path / "out"
    argv = ["exp2", "--controller", "policy", "--bundle", str(tmp_path / "none"), "--out", str(out), "--no-progress"]
    assert main(argv) == EXIT_INPUT
    assert str(tmp_path / "none") in _one_error_line(capsys.readouterr().err)
    assert not out.exists()


def test_a_malformed_wall_time_table_exits_2_before_the_runs(tmp_path: Path, capsys):
    walls = tmp_path / "wall_times.json"
    for text, says in (("{", "invalid JSON"), ('{"exp1_bracing": "long"}', "key 'exp1_bracing'")):
        walls.write_text(text)
        assert main(["exp1", "--out", str(tmp_path), "--no-progress"]) == EXIT_INPUT
        line = _one_error_line(capsys.readouterr().err)
        assert str(walls) in line and says in line
    assert not list(tmp_path.glob("exp1_*.json"))


def test_an_empty_results_directory_still_gives_a_report(tmp_path: Path, capsys):
    assert main(["report", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "report.md").is_file()
    assert json.loads((tmp_path / "summary.json").read_text())["exp1"] == {}


def test_every_trial_spec_is_inside_its_declared_ranges():
    from hal.schema import check_declared
    from shs_runtime.eval.experiments import exp_specs

    for experiment in ("exp1", "exp2", "transfer"):
        for spec in exp_specs(experiment, "bracing"):  # type: ignore[arg-type]
            check_declared(spec, "spec")
