"""SAFETY.md row: e-stop (keyboard, Zenoh control message, G1 remote) -> damping from any state
within one tick. Real runner + sim in lockstep; the inputs are synthesized."""

from __future__ import annotations

import io
import json
import socket
import threading
import time

import pytest

from safety.estop import KeyboardEStop, ZenohEStop, ZenohEStopConfig
from safety.supervisor import EStop

from ._harness import ACTIVE_FROM, At, StubController, is_damping, run


@pytest.mark.parametrize(
    ("tick", "mode"),
    [(40, "ramp"), (120, "hold"), (ACTIVE_FROM + 37, "active")],
)
def test_estop_damps_at_the_next_tick_from_any_mode(tick, mode):
    r = run(1.2, controller=StubController(), inline=[At(tick, lambda runner: runner.emergency_stop("test"))])
    assert next(rec.mode for rec in r.records if rec.tick == tick) == mode
    assert r.first_mode("damping") == tick + 1
    e = r.first_event("estop", "damp")
    assert e.tick == tick + 1 and "test" in e.reason and e.reaction == "damp"
    assert all(is_damping(rec.command) for rec in r.records if rec.tick > tick)


def test_estop_during_a_soft_stop_damps_too():
    from hal.sim import faults as fx

    onset = ACTIVE_FROM + 20
    r = run(
        2.0,
        controller=StubController(),
        faults=[fx.MotorError(start=onset, duration=None, joint=25, bits=0x1)],
        inline=[At(onset + 50, lambda runner: runner.emergency_stop("test"))],
    )
    assert r.first_mode("soft_stop") == onset and r.first_mode("damping") == onset + 51


def test_estop_from_another_thread_is_latched_and_released_only_by_a_reset():
    def from_thread(runner):  # type: ignore[no-untyped-def]
        t = threading.Thread(target=runner.emergency_stop, args=("thread",))
        t.start()
        t.join()

    r = run(
        2.0,
        inline=[At(120, from_thread), At(140, lambda runner: runner.request_reset())],
    )
    assert r.first_mode("damping") == 121
    # Latched until the reset after tick 140; then the robot re-engages through a ramp.
    assert all(rec.mode == "damping" for rec in r.records if 121 <= rec.tick <= 140)
    assert r.modes() == ["ramp", "hold", "damping", "ramp", "hold"]
    assert r.summary.safety["resets"] == 1 and r.summary.safety["latched"] == "ok"


def test_a_reset_after_the_robot_collapsed_is_refused_and_says_why():
    r = run(
        2.0, inline=[At(120, lambda runner: runner.emergency_stop("x")), At(200, lambda runner: runner.request_reset())]
    )
    assert r.records[-1].mode == "damping"
    refused = r.first_event("operator", "damp")
    assert refused.tick == 201 and "reset refused" in refused.reason


# -- keyboard ---------------------------------------------------------------------------------
class _Tty(io.StringIO):
    """A line source that claims to be a terminal; lines arrive when the test feeds them."""

    def __init__(self) -> None:
        super().__init__()
        self._lines: list[str] = []
        self._cv = threading.Condition()
        self.closed_by_test = False

    def isatty(self) -> bool:
        return True

    def feed(self, line: str) -> None:
        with self._cv:
            self._lines.append(line)
            self._cv.notify()

    def readline(self, size: int = -1) -> str:  # type: ignore[override]
        with self._cv:
            while not self._lines and not self.closed_by_test:
                self._cv.wait(0.05)
            return self._lines.pop(0) if self._lines else ""

    def eof(self) -> None:
        with self._cv:
            self.closed_by_test = True
            self._cv.notify()


@pytest.mark.parametrize("line", [" \n", "e\n", "\n", "stop\n"])
def test_keyboard_line_engages_the_estop(line):
    tty = _Tty()
    estop = EStop()
    kb = KeyboardEStop(estop, stream=tty)
    assert kb.start()
    tty.feed(line)
    for _ in range(100):
        if estop.engaged:
            break
        time.sleep(0.01)
    tty.eof()
    assert estop.engaged and estop.sources == ["keyboard"]


def test_keyboard_r_resets_and_q_quits_without_an_estop():
    tty = _Tty()
    estop = EStop()
    calls: list[str] = []
    kb = KeyboardEStop(estop, stream=tty, on_reset=lambda: calls.append("r"), on_quit=lambda: calls.append("q"))
    kb.start()
    tty.feed("r\n")
    tty.feed("q\n")
    for _ in range(100):
        if len(calls) == 2:
            break
        time.sleep(0.01)
    tty.eof()
    assert calls == ["r", "q"] and not estop.engaged


def test_keyboard_is_ignored_when_stdin_is_not_a_terminal():
    assert not KeyboardEStop(EStop(), stream=io.StringIO("e\n")).start()


def test_keyboard_estop_in_the_loop_damps_at_the_next_tick():
    tty = _Tty()
    holder: dict[str, KeyboardEStop] = {}

    def press(runner):  # type: ignore[no-untyped-def]
        kb = KeyboardEStop(runner.estop, stream=tty)
        holder["kb"] = kb
        kb.start()
        tty.feed("e\n")
        for _ in range(200):  # a key press reaches the loop well within 5 ms of real time
            if runner.estop.engaged:
                break
            time.sleep(0.005)

    try:
        r = run(1.0, inline=[At(120, press)])
    finally:
        tty.eof()
    assert r.first_mode("damping") == 121 and "keyboard" in r.first_event("estop").reason


# -- Zenoh -------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _session(*, connect: tuple[str, ...] = (), listen: tuple[str, ...] = (), multicast: bool = False):  # type: ignore[no-untyped-def]
    """A Zenoh peer of the test (an e-stop button, or someone who should not reach the robot)."""
    import zenoh

    doc = {
        "mode": "peer",
        "connect": {"endpoints": list(connect)},
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": multicast}, "gossip": {"enabled": multicast}},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))


def _publisher(port: int):  # type: ignore[no-untyped-def]
    return _session(connect=(f"tcp/127.0.0.1:{port}",))


def test_zenoh_control_message_damps_within_one_tick():
    port = _free_port()
    cfg = ZenohEStopConfig(enabled=True, listen=(f"tcp/127.0.0.1:{port}",))
    pub = None
    listener: dict[str, ZenohEStop] = {}
    sent_at: list[int] = []

    def start(runner):  # type: ignore[no-untyped-def]
        z = ZenohEStop(runner.estop, cfg)
        z.start()
        listener["z"] = z

    def publish(runner):  # type: ignore[no-untyped-def]
        nonlocal pub
        pub = _publisher(port)
        z = listener["z"]
        for _ in range(100):  # the first puts may precede the session's connection
            pub.put(cfg.key, "estop from test")
            for _ in range(10):
                if z.received:
                    sent_at.append(runner.tick)
                    return
                time.sleep(0.002)

    try:
        r = run(1.0, inline=[At(10, start), At(120, publish)])
    finally:
        if pub is not None:
            pub.close()
        if "z" in listener:
            listener["z"].close()
    assert sent_at == [120]
    assert r.first_mode("damping") == 121
    e = r.first_event("estop", "damp")
    assert e.tick == 121 and "zenoh shs/control/estop: estop from test" in e.reason


def test_zenoh_estop_is_off_by_default_and_listens_on_loopback_only_when_on():
    assert ZenohEStopConfig().enabled is False
    doc = ZenohEStopConfig(enabled=True).session_config()
    assert doc["listen"] == {"endpoints": ["tcp/127.0.0.1:7448"]} and doc["connect"] == {"endpoints": []}
    assert doc["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    assert doc["adminspace"]["enabled"] is False and doc["mode"] == "peer"


def _flood(session, key: str, seconds: float) -> None:  # type: ignore[no-untyped-def]
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        session.put(key, "estop from the wrong place")
        time.sleep(0.01)


def test_zenoh_estop_is_reached_only_through_its_configured_endpoint():
    """A peer listening or connecting elsewhere, and a peer that discovers by multicast, do not
    reach it; a peer connected to its endpoint does (the same messages, the same key)."""
    port, other = _free_port(), _free_port()
    estop = EStop()
    z = ZenohEStop(estop, ZenohEStopConfig(enabled=True, listen=(f"tcp/127.0.0.1:{port}",)))
    z.start()
    peers = [
        _session(listen=(f"tcp/127.0.0.1:{other}",)),  # on another port
        _session(connect=(f"tcp/127.0.0.1:{other}",)),  # connected to that other port
        _session(listen=("tcp/127.0.0.1:0",), multicast=True),  # looks for peers by multicast
    ]
    try:
        for p in peers:
            _flood(p, z.config.key, 0.4)
        assert z.received == 0 and not estop.engaged
        right = _publisher(port)
        peers.append(right)
        for _ in range(200):
            right.put(z.config.key, "estop")
            if estop.engaged:
                break
            time.sleep(0.01)
        assert estop.engaged and z.received >= 1 and estop.sources == ["zenoh shs/control/estop: estop"]
    finally:
        for p in peers:
            p.close()
        z.close()


def test_multicast_discovery_works_here_so_the_test_above_means_something():
    """Control: two multicast-scouting peers on this machine do find each other."""
    a = _session(listen=("tcp/127.0.0.1:0",), multicast=True)
    b = _session(listen=("tcp/127.0.0.1:0",), multicast=True)
    got: list[int] = []
    sub = a.declare_subscriber("shs/test/multicast", lambda sample: got.append(1))
    try:
        for _ in range(100):
            b.put("shs/test/multicast", "x")
            if got:
                break
            time.sleep(0.05)
        if not got:
            pytest.skip("multicast scouting does not work on this machine: the multicast case is vacuous here")
    finally:
        sub.undeclare()
        a.close()
        b.close()


def test_a_flood_of_estops_keeps_one_source_entry():
    port = _free_port()
    estop = EStop()
    z = ZenohEStop(estop, ZenohEStopConfig(enabled=True, listen=(f"tcp/127.0.0.1:{port}",)))
    z.start()
    pub = _publisher(port)
    try:
        for _ in range(300):
            pub.put(z.config.key, b"\xff\xfe")  # binary: still an e-stop
            time.sleep(0.001)
        for _ in range(200):
            if z.received >= 50:
                break
            time.sleep(0.01)
    finally:
        pub.close()
        z.close()
    assert estop.engaged and z.received >= 50 and len(estop.sources) == 1


@pytest.mark.parametrize(
    ("fields", "key"),
    [
        ({"key": "shs/**"}, "key"),
        ({"key": "shs/*/estop"}, "key"),
        ({"key": "shs//estop"}, "key"),
        ({"key": "/"}, "key"),
        ({"listen": ("udp/127.0.0.1:7448",)}, "listen[0]"),
        ({"listen": ("tcp/127.0.0.1",)}, "listen[0]"),
        ({"listen": ("tcp/127.0.0.1:7448", "tcp/127.0.0.1:7448")}, "listen[1]"),
        ({"connect": ("tcp/300.1.1.1:7447",)}, "connect[0]"),
        ({"listen": ()}, "listen"),
        ({"mode": "client", "connect": ("tcp/127.0.0.1:7447",)}, "listen"),  # a client does not listen
    ],
)
def test_zenoh_estop_config_refusals_name_the_key(fields, key):
    from hal.errors import ConfigError

    with pytest.raises(ConfigError) as exc:
        ZenohEStopConfig(enabled=True, **fields).validate("estop.yaml")
    assert exc.value.key == key


def test_zenoh_estop_on_a_port_in_use_is_a_config_error_naming_the_key():
    from hal.errors import ConfigError

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        z = ZenohEStop(EStop(), ZenohEStopConfig(enabled=True, listen=(endpoint,)))
        with pytest.raises(ConfigError) as exc:
            z.start(keys={"listen": "--zenoh-listen"})
    assert exc.value.key == "--zenoh-listen[0]" and "in use" in exc.value.message and z._session is None


@pytest.mark.slow
def test_g1_remote_estop_damps_within_one_tick_of_receipt():
    """The G1 remote: the bridge presses `select` in LowState.wireless_remote; the G1 backend's
    receive thread triggers the e-stop at receipt; the runner damps at the next tick."""
    from ._g1 import bridge, run_g1

    received: list[int] = []

    class Attach:
        """Binds the remote e-stop to the runner, recording the runner tick at receipt."""

        def bind(self, runner):
            def trigger(source: str) -> None:
                received.append(runner.tick)
                runner.estop.trigger(source)

            runner.backend.attach_estop(trigger)

        def publish(self, record):
            pass

        def close(self):
            pass

    with bridge() as b:
        r = run_g1(2.5, inline=[Attach(), At(300, lambda runner: b.send("remote select"))])
    assert len(received) == 1 and received[0] >= 300
    damp = r.first_mode("damping")
    assert damp is not None and 0 <= damp - received[0] <= 1
    ev = r.summary.faults[0]
    assert ev["watchdog"] == "estop" and "g1 remote: select" in ev["reason"], r.summary.faults
    assert all(is_damping(rec.command) for rec in r.records if rec.tick >= damp)
