"""A real `shs-run --backend sim --telemetry` run (a subprocess, the console script) watched by
real Zenoh sessions on loopback: counts, rates, one message per tick, every message against the
schema of its channel, and the drop counts of the run summary.

Wall-clock assertions are kept loose (the CI machine has 2 shared cores): at least 90 % of the
state messages a 200 Hz run publishes over the time we watched, and no more than 110 % (the
run is paced in real time, not lockstep). Whether the run itself ends in a fault is not the
subject here (the real-time sim can starve on a busy machine); its telemetry must be complete.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from hal.record.schema import CHANNELS

from ._zenoh import Collector, free_port, schema_errors, session, wait_until

SHS_RUN = Path(sys.executable).parent / "shs-run"
DURATION_S = 3.0
PD_HZ = 200.0
SLOW_EVERY = 20
"""The 10 Hz channels (timing, truth) go out on ticks that are multiples of this."""


def _start(endpoint: str, summary: Path, *extra: str) -> tuple[subprocess.Popen[str], list[str], threading.Event]:
    """Start shs-run; its stdout lines are collected; the event is set once telemetry is up."""
    argv = [
        str(SHS_RUN),
        "--backend",
        "sim",
        "--controller",
        "hold",
        "--duration",
        str(DURATION_S),
        "--telemetry",
        "--telemetry-endpoint",
        endpoint,
        "--no-keyboard",
        "--summary-json",
        str(summary),
        *extra,
    ]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "shs-run: telemetry on" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    return proc, lines, ready


@pytest.mark.slow
def test_a_subscriber_on_the_endpoint_receives_every_channel_of_a_live_sim_run(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    summary_path = tmp_path / "summary.json"
    proc, lines, ready = _start(endpoint, summary_path)
    sessions, collectors = [], []
    try:
        assert ready.wait(60), "".join(lines)
        # One subscriber of each kind: a client and a peer, both connecting to the endpoint.
        for mode in ("client", "peer"):
            s = session(mode=mode, connect=(endpoint,))
            sessions.append(s)
            collectors.append(Collector(s, "shs/g1/**"))
        # 1: the run ended in a fault. The real-time sim's physics thread can starve on a loaded
        # 2-core machine (stale state -> damping); the telemetry must still be complete.
        assert proc.wait(60) in (0, 1), "".join(lines)
        wait_until(lambda: False, 0.2)  # the last messages in flight
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in collectors:
            c.close()
        for s in sessions:
            s.close()
    summary = json.loads(summary_path.read_text())
    tel = summary["sinks"]["telemetry"]
    assert tel["error"] is None and tel["key_prefix"] == "shs/g1" and tel["endpoints"] == [endpoint]
    dropped = tel["dropped"]
    text = "".join(lines)
    assert "  telemetry    shs/g1/* on " + endpoint in text and f"dropped {dropped + tel['truth_dropped']}" in text
    n_ticks = summary["ticks"]
    assert n_ticks == round(DURATION_S * PD_HZ)

    for col in collectors:
        assert not col.bad
        by = col.by_channel()
        assert {"state", "command", "safety", "timing", "truth"} <= set(by), sorted(by)
        assert set(by) <= set(CHANNELS)
        # Every message of every channel matches its channel's schema.
        for channel, items in by.items():
            for _, msg in items:
                assert schema_errors(CHANNELS[channel].schema, msg) == [], (channel, msg.get("tick"))

        # state: one message per PD tick from the first one received to the run's last tick.
        states = by["state"]
        ticks = [m["tick"] for _, m in states]
        first = ticks[0]
        assert ticks == sorted(set(ticks)), "duplicated or reordered ticks"
        missing = (n_ticks - first) - len(ticks)
        assert ticks[-1] == n_ticks - 1 and missing <= dropped, (first, ticks[-1], len(ticks), dropped)
        assert first < 0.5 * n_ticks, "the subscriber saw less than half of the run"
        assert all(m["t"] == pytest.approx(m["tick"] / PD_HZ) for _, m in states)
        # command: the same ticks.
        assert [m["tick"] for _, m in by["command"]] == ticks

        # The rate over the time we watched: ~200 Hz of wall time (real time, not lockstep).
        t_first, t_last = states[0][0], states[-1][0]
        expected = (t_last - t_first) * PD_HZ + 1
        assert 0.9 * expected <= len(states) <= 1.1 * expected + 2, (len(states), expected)

        # The 10 Hz channels: on the multiples of 20 ticks; safety at least as often.
        for channel in ("timing", "truth"):
            slow = [m["tick"] for _, m in by[channel]]
            assert slow and all(t % SLOW_EVERY == 0 for t in slow)
            assert slow == list(range(slow[0], slow[-1] + 1, SLOW_EVERY)), channel
        safety = [m["tick"] for _, m in by["safety"]]
        assert {t for t in ticks if t % SLOW_EVERY == 0} <= set(safety)
        modes = ("passive", "ramp", "hold", "active", "soft_stop", "damping")
        assert all(m["mode"] in modes for _, m in by["safety"])
        assert all(m["mode"] in modes for _, m in by["command"])
        # What the subscriber got is what the runtime says it published (per channel, at most).
        for channel, items in by.items():
            assert len(items) <= tel["published"][channel]
    assert tel["published"]["state"] + tel["unwatched_records"] >= n_ticks - dropped


@pytest.mark.slow
def test_decimated_state_and_command(tmp_path):
    """`telemetry.state_every_ticks: 4` (50 Hz), command every 2nd tick, from the run YAML."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = tmp_path / "run.yaml"
    cfg.write_text("telemetry:\n  state_every_ticks: 4\n  command_every_ticks: 2\n  robot_id: sim-2\n")
    proc, lines, ready = _start(endpoint, tmp_path / "summary.json", "--config", str(cfg))
    s = None
    try:
        assert ready.wait(60), "".join(lines)
        assert "subscribe to shs/sim-2/**" in "".join(lines)
        s = session(connect=(endpoint,))
        col = Collector(s, "shs/sim-2/**")
        assert proc.wait(60) in (0, 1), "".join(lines)  # 1: see above
        wait_until(lambda: False, 0.2)
        col.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        if s is not None:
            s.close()
    by = col.by_channel()
    states = [m["tick"] for _, m in by["state"]]
    commands = [m["tick"] for _, m in by["command"]]
    assert states and all(t % 4 == 0 for t in states) and states == list(range(states[0], states[-1] + 1, 4))
    assert commands and all(t % 2 == 0 for t in commands)
    assert by["timing"], "the other channels keep their own rates"
