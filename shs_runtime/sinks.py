"""Per-tick records and the sinks that receive them (telemetry, recording, tests).

A sink can never block the loop: `publish` on an `AsyncSink` only appends to a bounded queue
(dropping the oldest record when full, and counting it); a worker thread delivers to the real
sink. A sink that raises is disabled and reported (later records count as dropped), never
allowed to stop the robot; at close, a sink that makes no progress is abandoned after a short
grace period instead of holding up the shutdown.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import Any, Protocol

from hal.types import JointCommand, RobotState
from safety.supervisor import Event


@dataclass(frozen=True, slots=True)
class TickRecord:
    """What happened in one PD tick."""

    tick: int
    """Runner tick index (0, 1, ...)."""
    t: float
    """Runner time [s] (sim time in lockstep)."""
    mode: str
    """Runner mode (passive, ramp, hold, active, damping)."""
    state: RobotState
    command: JointCommand | None
    """The command written this tick (None if nothing was written)."""
    control_tick: bool
    """True when the controller ran this tick (every 4th at 50 Hz)."""
    compute_s: float
    """Loop compute time of the previous tick [s]."""
    safety_level: str
    """The supervisor's latched level (ok, warn, derate, soft_stop, damp, passive)."""
    extras: dict[str, Any] | None = None
    """Controller-specific data (observation, actions...)."""
    events: tuple[Event, ...] = ()
    """Safety events (verdict changes) of this tick."""
    derate: float = 1.0
    """Applied derate scale of the working-hand force and working arm torque (1 = none)."""
    frame_ok: bool = True
    """False when the backend's frame was dropped (no new frame, repeated or backwards tick)
    and `state` is the last accepted one."""


class Sink(Protocol):
    """Receives records; may be slow (it runs on the worker thread of an `AsyncSink`)."""

    def publish(self, record: TickRecord) -> None: ...

    def close(self) -> None: ...


class AsyncSink:
    """Non-blocking wrapper around a (possibly slow or failing) sink."""

    def __init__(self, sink: Sink, maxlen: int = 2000, name: str | None = None) -> None:
        self.sink = sink
        self.name = name or type(sink).__name__
        self._queue: collections.deque[TickRecord] = collections.deque()
        self._maxlen = maxlen
        self._cv = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.delivered = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"sink-{self.name}", daemon=True)
        self._thread.start()

    def publish(self, record: TickRecord) -> None:
        """Enqueue without blocking (the lock is only held for an append)."""
        if self._closed or self.error is not None:
            self.dropped += 1
            return
        with self._cv:
            if len(self._queue) >= self._maxlen:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(record)
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closed:
                    self._cv.wait(timeout=0.1)
                if not self._queue and self._closed:
                    return
                record = self._queue.popleft()
            try:
                self.sink.publish(record)
                self.delivered += 1
            except Exception as exc:  # a broken sink is reported, it never stops the loop
                self.error = exc
                return

    def close(self, timeout: float = 5.0, stall: float = 0.5) -> None:
        """Deliver what is queued, then close the sink.

        Args:
            timeout: longest total wait for the queue to drain [s].
            stall: give up earlier when nothing was delivered for this long [s]; the stuck
                sink is then closed from a daemon thread, so its `close` can not hang us either.
        """
        with self._cv:
            self._closed = True
            self._cv.notify()
        t_end = time.monotonic() + timeout
        last, t_last = self.delivered, time.monotonic()
        while self._thread.is_alive():
            self._thread.join(0.02)
            now = time.monotonic()
            if self.delivered != last:
                last, t_last = self.delivered, now
            if now > t_end or now - t_last > stall:
                break
        if self._thread.is_alive():
            with self._cv:
                undelivered = len(self._queue)
                self._queue.clear()
            self.dropped += undelivered
            self.error = self.error or TimeoutError(f"sink made no progress; {undelivered} records not delivered")
            closer = threading.Thread(target=self._close_sink, name=f"sink-close-{self.name}", daemon=True)
            closer.start()
            closer.join(stall)
            return
        self._close_sink()

    def _close_sink(self) -> None:
        try:
            self.sink.close()
        except Exception as exc:  # reported in stats(), never raised into the loop's shutdown
            self.error = self.error or exc

    def stats(self) -> dict[str, Any]:
        return {
            "delivered": self.delivered,
            "dropped": self.dropped,
            "error": repr(self.error) if self.error else None,
        }


class ListSink:
    """Keeps every record in memory (tests, short evaluations)."""

    def __init__(self) -> None:
        self.records: list[TickRecord] = []

    def publish(self, record: TickRecord) -> None:
        self.records.append(record)

    def close(self) -> None:
        pass
