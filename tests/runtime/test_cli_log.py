"""`shs-log info|export`: what a recording holds, CSV/Parquet export, truncated files, bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from hal.record.schema import loads
from hal.replay.recording import MessageStream
from shs_runtime.cli.log import main as log
from shs_runtime.cli.run import main as run


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    assert run(["--controller", "hold", "--duration", "2.5", "--record", str(path), "--no-keyboard", "--quiet"]) == 0
    return path


@pytest.fixture(scope="module")
def truncated(recording: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cut = tmp_path_factory.mktemp("cut") / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    return cut


def test_info(recording, capsys):
    assert log(["info", str(recording)]) == 0
    out = capsys.readouterr().out
    assert f"{recording}:" in out and "complete" in out and "TRUNCATED" not in out
    assert "duration     2.500 s (ticks 0..499, 200 Hz)" in out
    assert "/state" in out and "robot_description.json" in out and "sha256 ok" in out
    assert "closed: 500 ticks written, 0 dropped" in out


def test_info_json(recording, capsys):
    assert log(["info", str(recording), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["complete"] is True and d["duration_s"] == 2.5 and d["run"]["controller"] == "hold"
    assert d["channels"]["state"]["messages"] == d["channels"]["command"]["messages"] == 500
    assert d["channels"]["state"]["rate_hz"] == pytest.approx(200.0)


def test_info_says_a_file_is_truncated_and_how_much_is_readable(truncated, capsys):
    assert log(["info", str(truncated), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["truncated"] is True and 0 < d["readable_bytes"] <= d["bytes"] and d["end"] is None
    assert 0 < d["duration_s"] < 2.5
    assert log(["info", str(truncated)]) == 0
    out = capsys.readouterr().out
    assert "TRUNCATED: readable up to byte" in out and f"{d['duration_s']:.3f} s of run" in out
    assert "no end record" in out


def test_export_csv_is_exact(recording, tmp_path, capsys):
    assert log(["export", str(recording), "--channels", "state,command", "--out", str(tmp_path)]) == 0
    assert "state.csv: 500 rows" in capsys.readouterr().out
    with (tmp_path / "state.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 500 and [f"q_{i}" for i in range(29)] == [k for k in rows[0] if k.startswith("q_")]
    recorded = [loads(d) for _c, _t, _l, d in MessageStream(recording, channels=["state"])]
    for row, msg in zip(rows, recorded, strict=True):
        assert [float(row[f"tau_est_{i}"]) for i in range(29)] == msg["tau_est"]  # bit for bit
        assert float(row["temperature_3_1"]) == msg["temperature"][3][1]
        assert float(row["wrench_force_2"]) == msg["wrench"]["force"][2]
    with (tmp_path / "command.csv").open() as f:
        command = next(csv.DictReader(f))
    assert command["mode"] == "ramp" and command["enable_0"] == "True"


def test_export_parquet(recording, tmp_path):
    assert log(["export", str(recording), "--channels", "state,control,safety", "--out", str(tmp_path),
                "--format", "parquet"]) == 0
    state = pq.read_table(tmp_path / "state.parquet")
    assert state.num_rows == 500 and str(state.schema.field("q_28").type) == "double"
    control = pq.read_table(tmp_path / "control.parquet")
    assert control.num_rows == 25 and control.column("controller").to_pylist()[0] == "hold"  # 0.5 s of HOLD
    assert str(pq.read_table(tmp_path / "safety.parquet").schema.field("level").type) == "string"


def test_export_of_a_truncated_file_exports_the_readable_part(truncated, tmp_path, capsys):
    assert log(["export", str(truncated), "--channels", "state", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "is truncated: exported the readable part" in out
    with (tmp_path / "state.csv").open() as f:
        assert 0 < sum(1 for _ in csv.DictReader(f)) < 500


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["info", "{bad}"], ["{bad}", "not an MCAP file"]),
        (["info", "{missing}"], ["{missing}", "cannot read recording"]),
        (["export", "{rec}", "--channels", "state,volts", "--out", "{tmp}"], ["--channels", "'volts'"]),
        (["export", "{rec}", "--channels", "state", "--out", "{bad}"], ["--out", "not a directory"]),
        (["export", "{bad}", "--channels", "state", "--out", "{tmp}/x"], ["{bad}", "not an MCAP file"]),
    ],
    ids=["not-mcap", "missing", "unknown-channel", "out-is-a-file", "export-not-mcap"],
)
def test_bad_input_is_one_error_line_and_exit_2(recording, tmp_path, capsys, argv, names):
    bad = tmp_path / "bad.mcap"
    bad.write_text("not an mcap file\n")
    subs = {"bad": str(bad), "missing": str(tmp_path / "missing.mcap"), "rec": str(recording), "tmp": str(tmp_path)}
    assert log([a.format(**subs) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-log: error:") == 1 and err.count("\n") == 1
    for name in names:
        assert name.format(**subs) in err
    assert not (tmp_path / "x").exists()


def test_the_console_script(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x00" * 64)
    p = subprocess.run([str(Path(sys.executable).parent / "shs-log"), "info", str(bad)], capture_output=True,
                       text=True, timeout=60, check=False)
    assert p.returncode == 2 and p.stderr.startswith("shs-log: error:") and str(bad) in p.stderr
    assert "Traceback" not in p.stderr
