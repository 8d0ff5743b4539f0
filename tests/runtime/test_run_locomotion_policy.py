"""A third-party locomotion policy through `shs-run --policy`: unitree_rl_lab's G1 velocity
policy, imported from its own deploy.yaml, stands and follows the velocity command in the sim."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from shs_runtime.cli.run import main

POLICY = Path(__file__).resolve().parents[1] / "data" / "policies" / "unitree_rl_lab_g1_velocity"
pytestmark = pytest.mark.slow


def _run(tmp_path: Path, *argv: str) -> dict:
    out = tmp_path / "s.json"
    rc = main(["--backend", "sim", "--policy", str(POLICY), "--summary-json", str(out), "--quiet", "--no-keyboard",
               *argv])
    s = json.loads(out.read_text())
    assert rc == 0, s.get("faults")
    return s


def test_it_walks_at_the_commanded_velocity(tmp_path):
    s = _run(tmp_path, "--velocity", "0.5", "0", "0", "--duration", "10")
    assert not s["fell"] and s["final_mode"] == "active"
    bv = s["truth"]["base_velocity"]
    # From the activation (after ramp, hold and hand-over: 6 s of walking, the first steps
    # accelerating) the mean forward speed is near the command; no sideways drift or turning.
    assert 0.35 < bv["vx"] < 0.6, bv
    assert abs(bv["vy"]) < 0.1 and abs(bv["wz"]) < 0.1, bv
    assert s["controller"].startswith("unitree_rl_lab")


def test_it_stands_for_30_s_at_zero_command(tmp_path):
    s = _run(tmp_path, "--velocity", "0", "0", "0", "--duration", "34")
    assert not s["fell"] and s["final_mode"] == "active"
    bv = s["truth"]["base_velocity"]
    window = bv["window_s"][1] - bv["window_s"][0]
    assert window > 29.5
    assert abs(bv["vx"]) * window < 0.05 and abs(bv["vy"]) * window < 0.05, bv  # < 5 cm in 30 s
    assert s["truth"]["max_foot_slip_m"] < 0.01  # the feet stay put


def test_it_turns_and_side_steps(tmp_path):
    s = _run(tmp_path, "--velocity", "0", "0.25", "0.2", "--duration", "10")
    bv = s["truth"]["base_velocity"]
    assert not s["fell"] and bv["vy"] > 0.1 and bv["wz"] > 0.1, bv
