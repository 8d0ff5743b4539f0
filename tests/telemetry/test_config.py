"""The telemetry's configuration and its secure defaults; `shs-run` refusing bad endpoints
before anything moves; no Zenoh at all unless telemetry (or the Zenoh e-stop) is asked for."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from hal.errors import ConfigError
from hal.schema import from_dict
from hal.zenoh_config import TcpEndpoint, parse_endpoint, session_config
from shs_runtime.cli import run as run_cli
from shs_runtime.cli.run import RunConfig, build_parser, resolve_config
from shs_runtime.telemetry.config import TelemetryConfig

from ._zenoh import free_port

BASE = ["--backend", "sim", "--controller", "hold", "--duration", "0.2", "--no-keyboard"]


def test_off_by_default_and_when_on_listens_on_loopback_7447_only():
    cfg = TelemetryConfig()
    assert cfg.enabled is False and RunConfig().telemetry == cfg
    doc = TelemetryConfig(enabled=True).session_config()
    assert doc["mode"] == "peer"
    assert doc["listen"] == {"endpoints": ["tcp/127.0.0.1:7447"]}
    assert doc["connect"] == {"endpoints": []}
    assert doc["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    assert doc["adminspace"] == {"enabled": False, "permissions": {"read": False, "write": False}}
    assert doc["plugins_loading"] == {"enabled": False}
    assert doc["transport"]["unicast"]["max_sessions"] == 8


def test_the_locked_down_config_is_what_zenoh_reads():
    """The JSON given to Zenoh parses into a config with exactly these values (not ignored keys)."""
    import json

    import zenoh

    c = zenoh.Config.from_json5(json.dumps(TelemetryConfig(enabled=True).session_config()))
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(c.get_json("connect/endpoints")) == []
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("scouting/gossip/enabled")) is False
    assert json.loads(c.get_json("adminspace/enabled")) is False
    assert json.loads(c.get_json("mode")) == "peer"


def test_an_operator_named_endpoint_replaces_the_default():
    args = build_parser().parse_args(
        [
            *BASE,
            "--telemetry",
            "--telemetry-endpoint",
            "tcp/192.168.123.164:7447",
            "--telemetry-endpoint",
            "tcp/127.0.0.1:7450",
            "--robot-id",
            "g1-lab",
        ]
    )
    cfg = resolve_config(args)
    assert cfg.telemetry.enabled and cfg.telemetry.robot_id == "g1-lab"
    assert cfg.telemetry.endpoints == ("tcp/192.168.123.164:7447", "tcp/127.0.0.1:7450")
    assert cfg.telemetry.session_config()["listen"]["endpoints"] == list(cfg.telemetry.endpoints)
    assert cfg.sim.realtime, "--telemetry paces the sim in real time"
    assert not resolve_config(build_parser().parse_args(BASE)).sim.realtime


@pytest.mark.parametrize(
    ("text", "parsed"),
    [
        ("tcp/127.0.0.1:7447", TcpEndpoint("127.0.0.1", 7447)),
        ("tcp/[::1]:7447", TcpEndpoint("::1", 7447)),
        ("tcp/localhost:1", TcpEndpoint("localhost", 1)),
        ("tcp/robot-1.lab:65535", TcpEndpoint("robot-1.lab", 65535)),
        ("tcp/0.0.0.0:7447", TcpEndpoint("0.0.0.0", 7447)),
    ],
)
def test_endpoints_that_parse(text, parsed):
    ep = parse_endpoint(text)
    assert ep == parsed and str(ep) == text
    assert ep.is_loopback == (text.startswith(("tcp/127.", "tcp/[::1]", "tcp/localhost")))


@pytest.mark.parametrize(
    "text",
    [
        "udp/127.0.0.1:7447",
        "tls/127.0.0.1:7447",
        "127.0.0.1:7447",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:0",
        "tcp/127.0.0.1:70000",
        "tcp/127.0.0.1:7447#iface=eth0",
        "tcp/127.0.0.1:7447?x=1",
        "tcp/1.2.3.999:7447",
        "tcp/[zz::1]:7447",
        "tcp/a b:7447",
        "tcp/-robot:7447",
        "tcp/:7447",
        " tcp/127.0.0.1:7447",
        "",
    ],
)
def test_endpoints_refused(text):
    with pytest.raises(ConfigError) as exc:
        parse_endpoint(text, source="run.yaml", key="telemetry.endpoints[0]")
    assert exc.value.key == "telemetry.endpoints[0]" and exc.value.source == "run.yaml"


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"telemetry": {"robot_id": "g1/left"}}, "telemetry.robot_id"),
        ({"telemetry": {"robot_id": "*"}}, "telemetry.robot_id"),
        ({"telemetry": {"robot_id": ""}}, "telemetry.robot_id"),
        ({"telemetry": {"robot_id": "g1 lab"}}, "telemetry.robot_id"),
        ({"telemetry": {"robot_id": "x" * 65}}, "telemetry.robot_id"),
        ({"telemetry": {"endpoints": ["udp/127.0.0.1:7447"]}}, "telemetry.endpoints[0]"),
        ({"telemetry": {"endpoints": ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"]}}, "telemetry.endpoints[1]"),
        ({"telemetry": {"endpoints": [f"tcp/127.0.0.1:{7000 + i}" for i in range(17)]}}, "telemetry.endpoints"),
        ({"telemetry": {"endpoints": []}}, "telemetry.endpoints"),
        ({"telemetry": {"connect": ["tcp/10.0.0.1"]}}, "telemetry.connect[0]"),
        ({"telemetry": {"state_every_ticks": 0}}, "telemetry.state_every_ticks"),
        ({"telemetry": {"command_every_ticks": 2.5}}, "telemetry.command_every_ticks"),
        ({"telemetry": {"max_sessions": 1000}}, "telemetry.max_sessions"),
        ({"telemetry": {"queue_records": 10**9}}, "telemetry.queue_records"),
        ({"telemetry": {"subscribe": True}}, "telemetry.subscribe"),
    ],
)
def test_run_config_telemetry_section_refusals_name_the_key(data, key):
    with pytest.raises(ConfigError) as exc:
        from_dict(RunConfig, data, source="run.yaml")
    assert exc.value.key == key and exc.value.source == "run.yaml"


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> str:
    """Run shs-run in-process; it must exit 2 with one error line and never start the run."""

    def never(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise AssertionError("the run started")

    monkeypatch.setattr(run_cli.Runner, "run", never)
    assert run_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(
    ("endpoint", "why"),
    [("udp/127.0.0.1:7447", "not a Zenoh TCP endpoint"), ("tcp/203.0.113.7:7447", "not an address of this machine")],
)
def test_shs_run_refuses_a_bad_endpoint_naming_the_flag(endpoint, why, capsys, monkeypatch):
    err = _refused([*BASE, "--telemetry", "--telemetry-endpoint", endpoint], capsys, monkeypatch)
    assert "--telemetry-endpoint" in err and why in err and endpoint in err


def test_shs_run_refuses_a_port_in_use_naming_the_flag_before_the_robot_moves(capsys, monkeypatch):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        err = _refused([*BASE, "--telemetry", "--telemetry-endpoint", endpoint], capsys, monkeypatch)
    assert "--telemetry-endpoint[0]" in err and "port already in use" in err and endpoint in err


def test_a_port_in_use_from_the_run_yaml_names_the_file_and_key(tmp_path, capsys, monkeypatch):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        cfg = tmp_path / "run.yaml"
        cfg.write_text(f"telemetry:\n  enabled: true\n  endpoints: [tcp/127.0.0.1:{busy.getsockname()[1]}]\n")
        err = _refused([*BASE, "--config", str(cfg)], capsys, monkeypatch)
    assert str(cfg) in err and "telemetry.endpoints[0]" in err and "in use" in err


def test_shs_run_refuses_an_estop_port_in_use_naming_the_flag(capsys, monkeypatch):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        err = _refused([*BASE, "--estop-zenoh", "--zenoh-listen", endpoint], capsys, monkeypatch)
    assert "--zenoh-listen[0]" in err and "in use" in err


def test_without_telemetry_shs_run_does_not_import_zenoh():
    code = (
        "import sys\n"
        "from shs_runtime.cli.run import main\n"
        "rc = main(['--backend', 'sim', '--controller', 'hold', '--duration', '0.2', '--no-keyboard', '--quiet'])\n"
        "print(rc, 'zenoh' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["0", "False"], out.stdout + out.stderr


def test_a_run_with_telemetry_and_no_subscriber_encodes_nothing(capsys):
    """A run nobody watches: every record is counted as unwatched; nothing is encoded or dropped."""
    port = free_port()
    argv = [*BASE, "--telemetry", "--telemetry-endpoint", f"tcp/127.0.0.1:{port}", "--duration", "0.5"]
    assert run_cli.main(argv) in (0, 1)  # 1: the real-time sim starved on a busy machine (not the subject)
    out = capsys.readouterr().out
    assert f"shs-run: telemetry on tcp/127.0.0.1:{port}: subscribe to shs/g1/**" in out
    assert "nothing (no subscriber); dropped 0 (queue), 0 publish errors, 100 records unwatched" in out


def test_the_shared_session_config_refuses_a_listening_client():
    with pytest.raises(ValueError, match="does not listen"):
        session_config(mode="client", listen=["tcp/127.0.0.1:7447"])
