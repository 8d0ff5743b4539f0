"""`shs-dashboard` refuses bad input with exit 2 and one `shs-dashboard: error:` line naming it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from shs_runtime.dashboard.cli import main


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("shs-dashboard: error: "), err
    for needle in needles:
        assert needle in err[0], err[0]
    return err[0]


def test_a_missing_or_unreadable_recording_is_named(tmp_path, capsys):
    missing = tmp_path / "nope.mcap"
    _refused(capsys, ["--recording", str(missing), "--save", str(tmp_path / "o.rrd")], str(missing), "does not exist")
    _refused(capsys, ["--recording", str(tmp_path), "--save", str(tmp_path / "o.rrd")], str(tmp_path), "regular file")
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    _refused(capsys, ["--recording", str(text), "--save", str(tmp_path / "o.rrd")], str(text), "not an MCAP file")
    assert not (tmp_path / "o.rrd").exists()  # refused before any output was opened


def test_an_mcap_file_that_is_not_an_shs_recording_is_named(tmp_path, capsys):
    from mcap.writer import Writer

    other = tmp_path / "other.mcap"
    with other.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/state", message_encoding="json", schema_id=sid)
        w.add_message(cid, log_time=0, data=b'{"tick": 0, "t": 0.0}', publish_time=0)
        w.finish()
    _refused(capsys, ["--recording", str(other), "--save", str(tmp_path / "o.rrd")], str(other), "shs.run")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--recording", "REC", "--connect", "tcp/127.0.0.1:7447"], "--connect"),
        (["--recording", "REC", "--robot-id", "g1"], "--robot-id"),
        (["--connect", "udp:/nowhere", "--save", "OUT"], "--connect"),
        (["--connect", "tcp/127.0.0.1:99999", "--save", "OUT"], "--connect"),
        (["--robot-id", "a/b", "--save", "OUT"], "--robot-id"),
        (["--robot-id", "g*", "--save", "OUT"], "--robot-id"),
        (["--recording", "REC", "--save", "MISSING_DIR/out.rrd"], "--save"),
        (["--recording", "REC", "--save", "TMP"], "--save"),
        (["--recording", "REC", "--save", "OUT", "--bind", "0.0.0.0"], "--bind"),
        (["--recording", "REC", "--web", "--web-port", "19999", "--grpc-port", "19999"], "--web-port"),
        (["--recording", "REC", "--save", "OUT", "--meshes", "MISSING_DIR"], "--meshes"),
    ],
)
def test_bad_flags_are_refused_naming_the_flag(tmp_path, capsys, argv, needle):
    rec = tmp_path / "run.mcap"
    rec.write_bytes(b"")  # never read: each case is refused first
    subst = {
        "REC": str(rec),
        "OUT": str(tmp_path / "out.rrd"),
        "TMP": str(tmp_path),
        "MISSING_DIR/out.rrd": str(tmp_path / "missing" / "out.rrd"),
        "MISSING_DIR": str(tmp_path / "missing"),
    }
    _refused(capsys, [subst.get(a, a) for a in argv], needle)


@pytest.mark.parametrize("flag", ["--render-hz", "--stale-after", "--batch", "--web-port", "--duration"])
def test_out_of_range_numbers_are_argparse_errors_naming_the_flag(capsys, flag):
    with pytest.raises(SystemExit) as exc:
        main([flag, "-1"])
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err


def test_no_display_and_no_save_or_web_is_refused_before_anything_starts(monkeypatch, capsys, recording):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    niceness = os.nice(0)
    _refused(capsys, [], "no display", "--save", "--web")  # live
    _refused(capsys, ["--recording", str(recording)], "no display")  # offline
    assert os.nice(0) == niceness  # a refused start does not even lower its own priority


def test_the_console_script_runs_and_refuses_like_main(tmp_path):
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "shs-dashboard"
    missing = tmp_path / "nope.mcap"
    r = subprocess.run([str(exe), "--recording", str(missing), "--save", str(tmp_path / "o.rrd")],
                       capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert r.returncode == 2 and r.stderr.startswith(f"shs-dashboard: error: {missing}")
