"""SAFETY.md row: a telemetry sink that blocks or dies -> publish is lossy and non-blocking;
loop timing unaffected. Real runner + sim in lockstep."""

from __future__ import annotations

import threading
import time

import numpy as np

from shs_runtime.sinks import AsyncSink, TickRecord

from ._harness import run


class Blocking:
    """A subscriber that never returns (a stuck socket)."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.closed = False

    def publish(self, record: TickRecord) -> None:
        self.gate.wait()

    def close(self) -> None:
        self.gate.wait()  # even its close blocks
        self.closed = True


class Dying:
    """A subscriber whose router goes away after 50 records."""

    def __init__(self) -> None:
        self.n = 0

    def publish(self, record: TickRecord) -> None:
        self.n += 1
        if self.n > 50:
            raise ConnectionResetError("router killed")

    def close(self) -> None:
        pass


def test_a_blocking_sink_changes_nothing_in_the_loop_and_reports_its_drops():
    stuck = Blocking()
    try:
        t0 = time.monotonic()
        r = run(2.0, sinks=[stuck])
        closing = time.monotonic() - t0
        clean = run(2.0)
    finally:
        stuck.gate.set()
    assert r.summary.ticks == 400 and r.summary.error is None
    # Lockstep: identical commands tick by tick with and without the stuck sink.
    for a, b in zip(r.records, clean.records, strict=True):
        np.testing.assert_array_equal(a.command.q, b.command.q)
    stats = r.summary.sinks["Blocking"]
    assert stats["delivered"] == 0 and stats["dropped"] >= 399
    assert "no progress" in stats["error"]
    assert closing < 30.0  # the shutdown gave up on the stuck sink instead of hanging forever


def test_a_dying_sink_is_reported_and_the_run_goes_on():
    r = run(1.0, sinks=[Dying()])
    stats = r.summary.sinks["Dying"]
    assert r.summary.ticks == 200 and not r.summary.faults
    assert "router killed" in stats["error"] and stats["delivered"] == 50
    assert stats["dropped"] > 0  # everything after the death counts as dropped


def test_publish_never_waits_for_the_worker():
    stuck = Blocking()
    sink = AsyncSink(stuck, maxlen=10)
    rec = run(0.05).records[0]
    try:
        for _ in range(1000):
            sink.publish(rec)
        assert sink.dropped >= 989
    finally:
        stuck.gate.set()
        sink.close()
