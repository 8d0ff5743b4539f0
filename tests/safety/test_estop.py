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


def _publisher(port: int):  # type: ignore[no-untyped-def]
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("listen/endpoints", json.dumps([]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def test_zenoh_control_message_damps_within_one_tick():
    port = _free_port()
    cfg = ZenohEStopConfig(enabled=True, listen=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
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


def test_zenoh_estop_is_off_by_default():
    assert ZenohEStopConfig().enabled is False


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
