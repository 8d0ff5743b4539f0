"""Crash tolerance: a recording run killed with SIGKILL leaves a file that the mcap library's
stream reader reads up to at most 1 s of run time before the kill.

How the run time reached at the kill is known:
- real time (`--realtime`, the robot's timing): the sim stamps each state with the host's
  CLOCK_MONOTONIC, which this process shares, and one tick is 5 ms of wall time; so the run time
  lost is the kill time minus the last readable state's stamp.
- lockstep (sim time runs ~10x faster than wall time: the hard case for a bound in run time): the
  child kills itself from inside the loop at a known tick (an inline sink added to shs-run's
  own evaluation sinks), so the sim time reached is exactly that tick's.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

BIN = Path(sys.executable).parent
PERIOD = 0.005


def readable_states(path: Path) -> list[dict[str, Any]]:
    """The state messages the mcap library's stream reader gets from a killed file (it has no
    summary or footer: the reader raises at the cut, after everything before it)."""
    topics: dict[int, str] = {}
    states = []
    with path.open("rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message) and topics.get(r.channel_id) == "/state":
                    states.append(json.loads(r.data))
        except Exception as exc:  # the cut: whatever the reader raises there ends the readable part
            print(f"stream reader stopped: {type(exc).__name__}")
    return states


def test_sigkill_of_a_real_time_run_loses_at_most_a_second(tmp_path):
    path = tmp_path / "run.mcap"
    argv = [str(BIN / "shs-run"), "--backend", "sim", "--realtime", "--controller", "hold", "--duration", "60",
            "--record", str(path), "--no-keyboard", "--quiet"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60.0
        while not (path.exists() and path.stat().st_size > 300_000):  # header + a few chunks
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the recording did not grow"
            time.sleep(0.05)
        time.sleep(0.77)  # an arbitrary phase of the 0.5 s chunk period
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    states = readable_states(path)
    assert [s["tick"] for s in states] == list(range(len(states)))  # nothing lost before the cut
    lost = t_kill - states[-1]["stamp"]  # [s] of run time (real time: one tick per 5 ms)
    print(f"real time: {len(states)} ticks readable ({states[-1]['t']:.3f} s of run), lost {lost:.3f} s")
    assert 0.0 <= lost <= 1.0
    info = subprocess.run([str(BIN / "shs-log"), "info", str(path)], capture_output=True, text=True, timeout=60,
                          check=False)
    assert info.returncode == 0 and "TRUNCATED" in info.stdout and "no end record" in info.stdout


KILLER = """
import os, signal, sys
import shs_runtime.cli.run as run

KILL_TICK = int(sys.argv[1])


class Kill:
    def publish(self, record):
        if record.tick == KILL_TICK:
            os.kill(os.getpid(), signal.SIGKILL)

    def close(self):
        pass


evaluation_sinks = run.evaluation_sinks
run.evaluation_sinks = lambda *args: [*evaluation_sinks(*args), Kill()]
sys.exit(run.main(sys.argv[2:]))
"""


def test_sigkill_of_a_lockstep_run_loses_at_most_a_second_of_sim_time(tmp_path):
    path = tmp_path / "run.mcap"
    kill_tick = 2345
    argv = [sys.executable, "-c", KILLER, str(kill_tick), "--backend", "sim", "--controller", "hold",
            "--duration", "60", "--record", str(path), "--no-keyboard", "--quiet"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    states = readable_states(path)
    assert [s["tick"] for s in states] == list(range(len(states)))
    lost = (kill_tick - states[-1]["tick"]) * PERIOD  # sim time reached minus the last readable
    print(f"lockstep: killed at tick {kill_tick} ({kill_tick * PERIOD:.3f} s), {len(states)} ticks readable, "
          f"lost {lost:.3f} s of sim time")
    assert 0.0 <= lost <= 1.0
