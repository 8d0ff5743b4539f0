"""SAFETY.md row "telemetry sink blocks or dies": publishing is lossy and never holds up the loop.

A subscriber that stalls in its callback loses messages (Zenoh congestion control DROP) while
another subscriber on the same endpoint still gets every tick; a subscriber process killed in
the middle of a run leaves the run and the publisher unharmed. Real runner, real-time sim.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from typing import Any

import pytest

from hal.sim.backend import SimBackend, SimConfig
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import TickRecord
from shs_runtime.telemetry.config import TelemetryConfig
from shs_runtime.telemetry.zenoh_sink import ZenohTelemetry

from ._zenoh import Collector, free_port, session, wait_until

FAST = RunnerConfig(ramp_duration=0.5, hold_duration=0.25)


class At:
    def __init__(self, tick: int, fn: Any) -> None:
        self.tick, self.fn = tick, fn

    def publish(self, record: TickRecord) -> None:
        if record.tick == self.tick:
            self.fn()

    def close(self) -> None:
        pass


def _realtime_run(seconds: float, telemetry: ZenohTelemetry, *hooks: At) -> Any:
    backend = SimBackend(SimConfig(realtime=True))
    runner = Runner(backend, config=FAST, sinks=[telemetry.sink], inline_sinks=[*hooks, telemetry.report])
    return runner.run(seconds, handle_signals=False)


@pytest.mark.slow
def test_a_stalled_subscriber_loses_messages_without_holding_up_the_others():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tel = ZenohTelemetry(TelemetryConfig(enabled=True, endpoints=(endpoint,)))
    slow_s, fast_s = session(connect=(endpoint,)), session(connect=(endpoint,))
    stalled: list[int] = []

    def stall(sample: Any) -> None:
        stalled.append(1)
        time.sleep(0.05)  # 20 messages a second, of the ~1000 a second published

    slow_sub = slow_s.declare_subscriber("shs/g1/**", stall)
    fast = Collector(fast_s, "shs/g1/state")
    try:
        assert wait_until(tel.publisher.watched, 5.0)
        summary = _realtime_run(2.0, tel)
        wait_until(lambda: False, 0.2)
    finally:
        slow_sub.undeclare()
        fast.close()
        slow_s.close()
        fast_s.close()
    t = summary.sinks["telemetry"]
    assert summary.ticks == 400 and t["error"] is None and t["dropped"] == 0 and t["publish_errors"] == 0
    ticks = [m["tick"] for _, m in fast.by_channel()["state"]]
    first = ticks[0]
    assert ticks == list(range(first, 400)), "the subscriber that keeps up gets every tick"
    assert len(stalled) < 0.5 * sum(t["published"].values()), "the stalled one loses messages instead"


_SUBSCRIBER = """
import json, sys, time, zenoh
from hal.zenoh_config import session_config
s = zenoh.open(zenoh.Config.from_json5(json.dumps(session_config(mode="client", connect=[sys.argv[1]]))))
sub = s.declare_subscriber("shs/g1/**", lambda sample: None)
print("ready", flush=True)
time.sleep(60)
"""


@pytest.mark.slow
def test_a_subscriber_killed_mid_run_leaves_the_run_and_the_publisher_unharmed():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tel = ZenohTelemetry(TelemetryConfig(enabled=True, endpoints=(endpoint,)))
    proc = subprocess.Popen([sys.executable, "-c", _SUBSCRIBER, endpoint], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        assert wait_until(tel.publisher.watched, 10.0)
        summary = _realtime_run(2.0, tel, At(150, lambda: proc.send_signal(signal.SIGKILL)))
    finally:
        proc.kill()
        proc.wait(10)
    t = summary.sinks["telemetry"]
    assert summary.ticks == 400 and summary.error is None
    assert t["error"] is None and t["dropped"] == 0 and t["publish_errors"] == 0
    assert t["published"]["state"] >= 150 and t["unwatched_records"] > 0, t  # published, then nobody watched
