"""`shs-policy inspect` and `shs-policy check`."""

from __future__ import annotations

import json

from policies.observation import OBS_SIZE
from shs_runtime.cli import policy as cli

from .conftest import edit_manifest


def test_inspect_json_shows_the_143_layout(synthetic_bundle, capsys):
    assert cli.main(["inspect", str(synthetic_bundle), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    obs = d["observation"]
    assert obs["layout"] == "shs-143" and obs["size"] == OBS_SIZE
    assert sum(s["size"] for s in obs["slices"]) == 143
    assert [s["name"] for s in obs["slices"]][:2] == ["base_ang_vel", "projected_gravity"]
    assert obs["slices"][-1] == {**obs["slices"][-1], "name": "working_shoulder_vel", "offset": 140, "size": 3}
    assert len(d["joints"]) == 29 and d["joints"][0]["actor"] == "arm"
    assert d["actors"]["arm"]["output"]["shape"] == ["batch", 7]
    assert d["actors"]["body"]["contract_in_metadata"] is True
    assert d["provenance"]["trained"] is False
    assert d["observation"]["wbkr"]["k_t_parts"][-1] == "r_w_hand"


def test_inspect_text(synthetic_bundle, capsys):
    assert cli.main(["inspect", str(synthetic_bundle)]) == 0
    out = capsys.readouterr().out
    for text in ("shs-143 (143)", "k_star", "right_shoulder_pitch_joint", "provenance", "sha256"):
        assert text in out


def test_inspect_refusal_exits_2_with_the_key(bundle_copy, capsys):
    edit_manifest(bundle_copy, lambda m: m["observation"].update(size=144))
    assert cli.main(["inspect", str(bundle_copy)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "observation.size" in err and "144" in err


def test_check_runs_in_sim_and_reports(synthetic_bundle, capsys):
    assert cli.main(["check", str(synthetic_bundle), "--seconds", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["ok"] and r["policy_ticks"] >= 45
    assert r["non_finite_actions"] is False
    assert len(r["action_range"]) == 29 and r["action_abs_max"] < 5.0
    assert r["latency_us"]["step"]["p99_us"] > 0


def test_check_flags_a_nan_policy(tmp_path, capsys):
    from policies.export import make_nan_on_upright_bundle

    bundle = make_nan_on_upright_bundle(tmp_path / "nan")
    assert cli.main(["check", str(bundle), "--seconds", "1"]) == 1
    out = capsys.readouterr().out
    assert "PROBLEMS" in out and "non-finite" in out
