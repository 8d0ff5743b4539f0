"""The base-velocity command over Zenoh: loopback only, validated samples, zero when stale, and a
locomotion policy in the sim following what a publisher on this machine sends."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hal.errors import ConfigError
from hal.schema import from_dict
from hal.zenoh_config import session_config
from shs_runtime.cli.run import main
from shs_runtime.velocity_zenoh import ZenohVelocity, ZenohVelocityConfig

POLICY = Path(__file__).resolve().parents[1] / "data" / "policies" / "unitree_rl_lab_g1_velocity"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_samples_are_validated_and_a_stale_command_is_zero():
    clock = _Clock()
    zv = ZenohVelocity(ZenohVelocityConfig(enabled=True, timeout_s=0.5, max=(1.0, 0.5, 1.0)), clock=clock)
    np.testing.assert_array_equal(zv.velocity(), 0.0)  # nothing received: stand
    assert zv.accept(b'{"vx": 0.4, "wz": -0.2}')
    np.testing.assert_allclose(zv.task(1.0).base_velocity, [0.4, 0.0, -0.2])
    for bad in (b"walk", b'{"vx": 2.0}', b'{"speed": 1}', b"[1, 2]", b'[0.1, "x", 0]', b'{"vx": NaN}', b"x" * 300):
        assert not zv.accept(bad), bad
    np.testing.assert_allclose(zv.velocity(), [0.4, 0.0, -0.2])  # refused samples change nothing
    assert zv.stats()["rejected"] == 7 and zv.stats()["received"] == 8
    assert zv.accept(b"[0.1, 0.2, 0.3]")
    clock.t = 0.49
    np.testing.assert_allclose(zv.velocity(), [0.1, 0.2, 0.3])
    clock.t = 0.51
    np.testing.assert_array_equal(zv.velocity(), 0.0)  # the link went quiet: stand


@pytest.mark.parametrize(
    ("data", "key", "says"),
    [
        ({"enabled": True, "listen": ["tcp/0.0.0.0:7449"]}, "velocity_zenoh.listen[0]", "this machine only"),
        ({"enabled": True, "listen": ["tcp/192.168.1.5:7449"]}, "velocity_zenoh.listen[0]", "this machine only"),
        ({"enabled": True, "listen": []}, "velocity_zenoh.listen", "needs an endpoint"),
        ({"enabled": True, "key": "shs/**"}, "velocity_zenoh.key", "one key"),
    ],
)
def test_only_loopback_is_accepted(data, key, says):
    from shs_runtime.cli.run import RunConfig

    with pytest.raises(ConfigError) as exc:
        from_dict(RunConfig, {"velocity_zenoh": data})
    assert exc.value.key == key and says in str(exc.value)


def test_a_policy_follows_a_zenoh_publisher_on_this_machine(tmp_path, capsys):
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = tmp_path / "run.yaml"
    cfg.write_text(yaml.safe_dump({"velocity_zenoh": {"enabled": True, "listen": [endpoint], "timeout_s": 2.0}}))
    import zenoh

    stop = threading.Event()

    def publish() -> None:  # a joystick node: it connects to the runtime's endpoint, 20 Hz
        s = None
        while s is None and not stop.is_set():
            try:
                s = zenoh.open(zenoh.Config.from_json5(json.dumps(session_config(mode="peer", connect=[endpoint]))))
            except zenoh.ZError:
                time.sleep(0.05)
        while not stop.is_set():
            s.put("shs/control/velocity", json.dumps({"vx": 0.4, "vy": 0.0, "wz": 0.0}))
            time.sleep(0.05)
        s.close()

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    out = tmp_path / "s.json"
    try:
        # In real time, as a joystick is used: the command's timeout is wall time.
        rc = main(
            [
                "--backend",
                "sim",
                "--realtime",
                "--policy",
                str(POLICY),
                "--config",
                str(cfg),
                "--duration",
                "9",
                "--summary-json",
                str(out),
                "--quiet",
                "--no-keyboard",
            ]
        )
    finally:
        stop.set()
        th.join(5)
    assert rc == 0, capsys.readouterr().err
    s = json.loads(out.read_text())
    assert s["sinks"]["velocity_zenoh"]["received"] > 0 and s["sinks"]["velocity_zenoh"]["rejected"] == 0
    assert not s["fell"] and s["truth"]["base_velocity"]["vx"] > 0.2, s["truth"]["base_velocity"]


def test_a_port_in_use_exits_2_before_anything_moves(tmp_path, capsys):
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen()
        port = blocker.getsockname()[1]
        cfg = tmp_path / "run.yaml"
        cfg.write_text(yaml.safe_dump({"velocity_zenoh": {"enabled": True, "listen": [f"tcp/127.0.0.1:{port}"]}}))
        assert (
            main(
                ["--backend", "sim", "--policy", str(POLICY), "--config", str(cfg), "--duration", "5", "--no-keyboard"]
            )
            == 2
        )
    err = capsys.readouterr().err
    assert "listen[0]" in err and "Traceback" not in err
