"""`PacedAsyncSink`: a sink behind a wall-clock loop works only in the loop's idle time."""

from __future__ import annotations

import time
from typing import Any

from shs_runtime.sinks import PacedAsyncSink

PERIOD = 0.005


class Timed:
    """Records what it got and when [perf_counter_ns]."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.got: list[tuple[Any, int]] = []
        self.fail_after = fail_after
        self.closed = False

    def publish(self, record: Any) -> None:
        if self.fail_after is not None and len(self.got) >= self.fail_after:
            raise ConnectionResetError("gone")
        self.got.append((record, time.perf_counter_ns()))

    def close(self) -> None:
        self.closed = True


def produce(sink: PacedAsyncSink, n: int) -> list[int]:
    """A 200 Hz producer on absolute deadlines; returns the publish times."""
    t0 = time.perf_counter_ns()
    times = []
    for k in range(n):
        deadline = t0 + k * round(PERIOD * 1e9)
        while time.perf_counter_ns() < deadline:
            time.sleep(0.0002)
        sink.publish(k)  # type: ignore[arg-type]
        times.append(time.perf_counter_ns())
    return times


def test_every_record_in_order_in_the_quiet_part_of_the_period():
    target = Timed()
    sink = PacedAsyncSink(target, period_s=PERIOD)  # type: ignore[arg-type]
    published = produce(sink, 200)
    sink.close()
    assert [r for r, _ in target.got] == list(range(200)) and target.closed
    assert sink.delivered == 200 and sink.dropped == 0
    # No delivery within 0.3 ms after a publish: the loop is still in its tick then.
    too_early = 0
    for _, t in target.got:
        last = max((p for p in published if p <= t), default=None)
        if last is not None and t - last < 300_000:
            too_early += 1
    assert too_early <= 4  # scheduling noise on a loaded machine, never systematic


def test_publish_never_blocks_and_a_failing_sink_is_reported():
    sink = PacedAsyncSink(Timed(fail_after=5), period_s=PERIOD)  # type: ignore[arg-type]
    produce(sink, 40)
    sink.close()
    assert isinstance(sink.error, ConnectionResetError) and sink.delivered == 5
    assert sink.stats()["dropped"] > 0


def test_a_stopped_producer_is_drained_and_a_backlog_delivered_without_waiting():
    target = Timed()
    sink = PacedAsyncSink(target, period_s=PERIOD, backlog=10)  # type: ignore[arg-type]
    for k in range(50):  # a burst: far more than the backlog
        sink.publish(k)  # type: ignore[arg-type]
    deadline = time.monotonic() + 2.0
    while sink.delivered < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sink.delivered == 50
    sink.close()
