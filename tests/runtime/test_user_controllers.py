"""User controllers: by `package.module:Class` and by an installed entry point, with options;
every refusal is exit 2 naming the key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from shs_runtime.cli.run import main
from shs_runtime.controllers import ENTRY_POINT_GROUP, load_user_controller

HERE = Path(__file__).resolve().parent


@pytest.fixture
def on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


def _error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("shs-run: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_user_controller_by_module_and_class_runs_with_its_options(on_path, tmp_path, capsys):
    cfg = tmp_path / "run.yaml"
    cfg.write_text(
        yaml.safe_dump({"controller": "user_controller_example:CrouchHold", "controller_options": {"crouch": 0.05}})
    )
    out = tmp_path / "s.json"
    rc = main(
        [
            "--backend",
            "sim",
            "--config",
            str(cfg),
            "--velocity",
            "0.2",
            "0",
            "0",
            "--duration",
            "5",
            "--summary-json",
            str(out),
            "--no-keyboard",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    s = json.loads(out.read_text())
    assert s["controller"] == "crouch-hold" and not s["fell"] and s["final_mode"] == "active"
    assert s["modes"]["active"] > 300  # PD ticks: 1.5 s
    import user_controller_example as ex

    c = ex.CrouchHold.last
    assert c is not None and c.steps > 70
    assert c.pose[c.hold.desc.joint_index("left_knee_joint")] > c.hold.desc.keyframe_q()[3] + 0.09  # its option
    assert [list(v) for v in c.commands] == [[0.2, 0.0, 0.0]] * 3  # --velocity reaches it


def test_a_user_controller_by_entry_point(on_path, tmp_path, monkeypatch):
    dist = tmp_path / "site" / "my_controllers-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-controllers\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\ncrouch = user_controller_example:CrouchHold\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    c = load_user_controller("crouch", {"crouch": 0.02})
    assert c.name == "crouch-hold"
    assert main(["--backend", "sim", "--controller", "crouch", "--duration", "4", "--quiet", "--no-keyboard"]) == 0


@pytest.mark.parametrize(
    ("name", "says"),
    [
        ("nonesuch", "unknown controller"),
        ("no_such_module_xyz:Thing", "cannot import the controller's module"),
        ("user_controller_example:Missing", "no such attribute"),
        ("user_controller_example:not_a_controller", "not a controller"),
    ],
)
def test_a_bad_user_controller_exits_2_before_anything_moves(on_path, capsys, name, says):
    assert main(["--backend", "sim", "--controller", name, "--duration", "1", "--no-keyboard"]) == 2
    line = _error(capsys.readouterr().err)
    assert "key '--controller'" in line and says in line


def test_options_the_class_does_not_take_are_refused(on_path, tmp_path, capsys):
    cfg = tmp_path / "run.yaml"
    cfg.write_text(
        yaml.safe_dump({"controller": "user_controller_example:CrouchHold", "controller_options": {"speed": 1.0}})
    )
    assert main(["--backend", "sim", "--config", str(cfg), "--duration", "1", "--no-keyboard"]) == 2
    line = _error(capsys.readouterr().err)
    assert "key 'controller_options'" in line and "speed" in line
