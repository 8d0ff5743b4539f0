"""`shs-eval report`: a baseline's tables beside the new ones, and the friction sweep."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from shs_runtime.cli.eval import EXIT_INPUT, EvalConfig, main, table_name
from shs_runtime.eval.report import DEFAULT_TASK_FRICTION, exp1_summary, exp2_summary, load_rows

BEFORE_ISSUE13 = Path(__file__).resolve().parents[2] / "docs" / "results" / "before_issue13"


def _exp2_row(force: float, e_f: float, mu: float | None, trial: int = 0) -> dict[str, Any]:
    row: dict[str, Any] = {
        "experiment": "exp2",
        "controller": "bracing",
        "region": "T1",
        "force": force,
        "trial": trial,
        "fell": False,
        "success": True,
        "e_f": e_f,
        "e_tan": 0.01,
        "wobble": 0.001,
        "shoulder_rms_speed": 0.03,
        "hold_ratio": 0.9,
        "contact_fraction": 0.95,
        "mean_force": force,
    }
    if mu is not None:
        row["task_friction"] = mu
    return row


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("shs-eval: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_the_committed_baseline_is_the_state_issue_13_was_filed_with():
    rows = load_rows(BEFORE_ISSUE13)
    e2 = exp2_summary(rows)["bracing"]["T1"]
    assert [round(e2[f]["e_f"]["mean"], 1) for f in ("10", "25", "40", "55")] == [6.3, 9.8, 20.3, 33.3]
    assert e2["70"]["falls"] == 3
    e1 = exp1_summary(rows)["bracing"]
    assert [e1[p]["contiguous_usable_n"] for p in ("C", "UL", "UR", "LL", "LR")] == [80, 70, 70, 80, 50]


def test_a_baseline_is_shown_beside_with_its_label(tmp_path: Path):
    (tmp_path / "exp2_bracing.json").write_text(json.dumps([_exp2_row(25.0, 3.5, DEFAULT_TASK_FRICTION)]))
    argv = ["report", "--out", str(tmp_path), "--baseline", str(BEFORE_ISSUE13), "--baseline-label", "before"]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["exp2"]) == {"bracing", "bracing (before)"}
    assert summary["exp2"]["bracing"]["T1"]["25"]["e_f"]["mean"] == 3.5
    assert round(summary["exp2"]["bracing (before)"]["T1"]["25"]["e_f"]["mean"], 1) == 9.8
    assert set(summary["exp1"]) == {"bracing (before)"}
    report = (tmp_path / "report.md").read_text()
    assert "bracing (before) e_f" in report
    # The baseline's own directory is only read.
    assert not (BEFORE_ISSUE13 / "report.md").exists()


def test_the_friction_sweep_groups_by_task_friction_and_the_table_keeps_the_default(tmp_path: Path):
    rows = [_exp2_row(25.0, 3.0, DEFAULT_TASK_FRICTION, t) for t in range(2)]
    rows += [_exp2_row(25.0, 7.0, 0.6, t) for t in range(2)] + [_exp2_row(55.0, 12.0, 0.6)]
    (tmp_path / "exp2_bracing.json").write_text(json.dumps(rows))
    assert main(["report", "--out", str(tmp_path), "--baseline", str(BEFORE_ISSUE13)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    # The Exp. 2 table: the scene's friction only (and the baseline, which predates the sweep).
    assert summary["exp2"]["bracing"]["T1"]["25"]["e_f"]["values"] == [3.0, 3.0]
    assert "55" not in summary["exp2"]["bracing"]["T1"]
    sweep = summary["friction_sweep"]
    mu0 = f"bracing mu {DEFAULT_TASK_FRICTION:g}"
    assert set(sweep) == {mu0, "bracing mu 0.6"}  # no baseline rows: their friction is not recorded
    assert sweep["bracing mu 0.6"]["25"]["e_f"]["mean"] == 7.0 and sweep["bracing mu 0.6"]["55"]["n"] == 1
    assert sweep[mu0]["25"]["n"] == 2
    assert "## Friction sweep" in (tmp_path / "report.md").read_text()


def test_one_friction_is_no_sweep(tmp_path: Path):
    (tmp_path / "exp2_bracing.json").write_text(json.dumps([_exp2_row(25.0, 3.0, DEFAULT_TASK_FRICTION)]))
    assert main(["report", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["friction_sweep"] == {}
    assert "Friction sweep" not in (tmp_path / "report.md").read_text()


def test_a_sweep_point_gets_its_own_table_name():
    assert table_name(EvalConfig(experiment="exp2")) == "exp2_bracing"
    assert table_name(EvalConfig(experiment="exp2", controller="generic", task_friction=0.45)) == "exp2_generic_mu0.45"


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--baseline", "{tmp}/none"], "key '--baseline': no result tables"),
        (["--baseline", "{tmp}/empty"], "key '--baseline': no result tables"),
        (["--baseline-label", "x"], "key '--baseline-label'"),
    ],
)
def test_a_bad_baseline_exits_2_naming_the_option(tmp_path: Path, capsys, extra: list[str], says: str):
    (tmp_path / "empty").mkdir()
    out = tmp_path / "out"
    out.mkdir()
    argv = ["report", "--out", str(out), *(a.format(tmp=tmp_path) for a in extra)]
    assert main(argv) == EXIT_INPUT
    assert says in _error_line(capsys.readouterr().err)
    assert not (out / "report.md").exists()
