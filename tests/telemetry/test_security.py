"""Nothing received over Zenoh acts on the robot, except the e-stop on its own endpoint.

The real runner and the sim in lockstep (deterministic: the same run gives the same commands
bit for bit), with the telemetry publishing on one loopback port and the Zenoh e-stop listening
on another. A peer connected to the telemetry endpoint subscribes to everything and floods
`shs/<robot_id>/command` with a valid-looking stiff command, the e-stop key, and more; the run's
commands must equal those of a run without it, and no e-stop may engage. Then the same e-stop
message sent to the e-stop's endpoint damps the robot at the next tick.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import zenoh

from hal.record.schema import dumps, encode_command
from hal.sim.backend import SimBackend, SimConfig
from hal.types import JointCommand
from safety.estop import ZenohEStop, ZenohEStopConfig
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import ListSink, TickRecord
from shs_runtime.telemetry.config import TelemetryConfig
from shs_runtime.telemetry.zenoh_sink import ZenohTelemetry

from ._zenoh import Collector, free_port, session, wait_until

FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25)
FLOOD_AT = (60, 140, 220)
"""Ticks after which the attacker floods (ramp, hold, hold)."""
ESTOP_AT = 300


class At:
    """An inline sink that calls `fn(runner)` after the record of tick `tick`."""

    def __init__(self, tick: int, fn: Callable[[Runner], None]) -> None:
        self.tick, self.fn = tick, fn
        self.runner: Runner | None = None

    def publish(self, record: TickRecord) -> None:
        if record.tick == self.tick:
            assert self.runner is not None
            self.fn(self.runner)

    def close(self) -> None:
        pass


def _run(seconds: float, hooks: list[At], telemetry: ZenohTelemetry | None = None) -> tuple[Runner, list[TickRecord]]:
    backend = SimBackend(SimConfig())
    records = ListSink()
    sinks = [] if telemetry is None else [telemetry.sink]
    inline: list[Any] = [records, *hooks] + ([] if telemetry is None else [telemetry.report])
    runner = Runner(backend, config=FAST, sinks=sinks, inline_sinks=inline)
    for h in hooks:
        h.runner = runner
    runner.summary = runner.run(seconds, handle_signals=False)  # type: ignore[attr-defined]
    return runner, records.records


def _stiff_command_message(tick: int) -> bytes:
    n = 29
    cmd = JointCommand(
        q=np.full(n, 1.5),
        dq=np.zeros(n),
        kp=np.full(n, 1000.0),
        kd=np.zeros(n),
        tau_ff=np.full(n, 50.0),
        enable=np.ones(n, dtype=bool),
    )
    return dumps(encode_command(tick, tick * 0.005, "active", cmd))


@pytest.mark.slow
def test_what_is_published_to_the_telemetry_endpoint_changes_nothing_and_only_the_estop_endpoint_stops():
    t_port, e_port = free_port(), free_port()
    t_ep, e_ep = f"tcp/127.0.0.1:{t_port}", f"tcp/127.0.0.1:{e_port}"
    estop_cfg = ZenohEStopConfig(enabled=True, listen=(e_ep,))
    telemetry = ZenohTelemetry(TelemetryConfig(enabled=True, endpoints=(t_ep,)), wall_clock=False)  # lockstep
    attacker = session(mode="peer", connect=(t_ep,))
    watcher = Collector(attacker, "shs/g1/**")  # also makes the telemetry publish (it is watched)
    listener: dict[str, ZenohEStop] = {}
    replies: dict[str, int] = {}
    button: list[Any] = []

    def start_estop(runner: Runner) -> None:
        z = ZenohEStop(runner.estop, estop_cfg)
        z.start()
        listener["z"] = z

    def flood(runner: Runner) -> None:
        assert wait_until(lambda: bool(watcher.samples), 5.0), "the attacker never got connected"
        for i in range(200):
            attacker.put("shs/g1/command", _stiff_command_message(runner.tick + i))
            attacker.put(estop_cfg.key, "estop via the telemetry endpoint")
            attacker.put("shs/g1/estop", "estop")
            attacker.put("shs/g1/control", b"{}")
            attacker.put("shs/control/reset", "reset")
        time.sleep(0.1)  # time for all of it to arrive (the lockstep sim waits)
        own = f"@/{attacker.zid()}/"  # every session answers about itself, locally
        for selector in ("shs/**", "@/**", "**"):
            replies[selector] = sum(
                1 for r in attacker.get(selector, timeout=0.3) if r.ok is None or not str(r.ok.key_expr).startswith(own)
            )

    def press_estop(runner: Runner) -> None:
        button.append(session(mode="peer", connect=(e_ep,)))
        z = listener["z"]
        for _ in range(300):
            button[0].put(estop_cfg.key, "estop")
            if wait_until(lambda: z.received > 0, 0.01, 0.002):
                return

    hooks = [At(10, start_estop), *(At(t, flood) for t in FLOOD_AT), At(ESTOP_AT, press_estop)]
    try:
        runner, records = _run(2.0, hooks, telemetry)
    finally:
        watcher.close()
        attacker.close()
        for b in button:
            b.close()
        if "z" in listener:
            listener["z"].close()
        telemetry.close()
    _, baseline = _run(2.0, [])

    # Until the real e-stop, the flooded run wrote exactly what the quiet run wrote.
    assert listener["z"].received >= 1
    flooded = [r for r in records if r.tick <= ESTOP_AT]
    assert len(flooded) == ESTOP_AT + 1 and all(r.mode != "damping" for r in flooded)
    for a, b in zip(flooded, baseline, strict=False):
        assert a.command is not None and b.command is not None
        for field in ("q", "dq", "kp", "kd", "tau_ff", "enable"):
            np.testing.assert_array_equal(getattr(a.command, field), getattr(b.command, field))
    # Nothing on the telemetry session answers a query (no queryable, no admin space).
    assert replies == {"shs/**": 0, "@/**": 0, "**": 0}
    # The e-stop sent to the e-stop endpoint damps at the next tick.
    damp = next(r.tick for r in records if r.mode == "damping")
    assert damp == ESTOP_AT + 1
    events = [e for r in records for e in r.events if e.watchdog == "estop"]
    assert len(events) == 1 and events[0].values["source"] == "zenoh shs/control/estop: estop"
    summary = runner.summary  # type: ignore[attr-defined]
    assert summary.sinks["telemetry"]["published"]["state"] > 0 and summary.sinks["telemetry"]["error"] is None


def test_the_queue_follows_the_clock():
    """On a wall clock the loop's hand-over wakes nothing (`PacedAsyncSink`); in lockstep, where
    the loop never sleeps, the worker is woken by each record."""
    from shs_runtime.sinks import AsyncSink, PacedAsyncSink

    for wall_clock, kind in ((True, PacedAsyncSink), (False, AsyncSink)):
        tel = ZenohTelemetry(
            TelemetryConfig(enabled=True, endpoints=(f"tcp/127.0.0.1:{free_port()}",)), wall_clock=wall_clock
        )
        try:
            assert type(tel.sink) is kind and tel.sink.name == "telemetry"
        finally:
            tel.close()


def test_the_telemetry_session_declares_only_publishers():
    """Checked on the object: the sink holds publishers only and its session config has no
    scouting, gossip or admin space."""
    port = free_port()
    tel = ZenohTelemetry(TelemetryConfig(enabled=True, endpoints=(f"tcp/127.0.0.1:{port}",)))
    try:
        pubs = tel.publisher._pubs
        assert pubs and all(isinstance(p, zenoh.Publisher) for p in pubs.values())
        assert {str(p.key_expr) for p in pubs.values()} == {f"shs/g1/{c}" for c in pubs}
        assert "truth" not in pubs  # no TruthSink given: no sim truth channel
    finally:
        tel.close()
