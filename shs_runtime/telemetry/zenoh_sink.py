"""Live telemetry on Zenoh: every record channel under `shs/<robot_id>/<channel>`.

    telemetry = ZenohTelemetry(TelemetryConfig(enabled=True), truth=truth_sink)   # opens the session
    runner = Runner(backend, sinks=[telemetry.sink], inline_sinks=[truth_sink, telemetry.report])

- One Zenoh session per run (`hal.zenoh_config.session_config`): a peer that listens on the
  configured endpoints only (default `tcp/127.0.0.1:7447`), connects to nothing unless told,
  never scouts or gossips, has no admin space. Subscribers connect to it, in peer or client mode.
- It only publishes: one publisher per channel, no subscriber, no queryable. Nothing received
  on it reaches the runtime (the e-stop is a separate session, `safety.estop.ZenohEStop`).
- The loop never waits for it: `sink` is a bounded queue with a worker thread (a full queue
  drops the oldest record and counts it): on a wall clock a `PacedAsyncSink` (the hand-over
  wakes nothing; the worker publishes in the loop's idle time), in lockstep an `AsyncSink`
  (`telemetry_queue`). On the worker, each record becomes its channel
  messages through `RecordEncoder` (the same messages the recording writes), each published as
  the compact JSON of `hal.record.schema.dumps`. Publishers drop rather than block when a
  subscriber can not keep up (Zenoh congestion control DROP: that subscriber misses messages
  and sees the gap in `tick`; the others are not held up).
- While no subscriber matches any channel, records are counted (`unwatched_records`) but not
  encoded: telemetry nobody watches costs the robot's computer nothing but the queue.
- The sim truth (`truth`, 10 Hz) only when a `TruthSink` is given: it hands over the samples it
  takes in the loop anyway, so the truth is measured once.
"""

from __future__ import annotations

import collections
import contextlib
import json
from collections.abc import Mapping
from typing import Any

import zenoh

from hal.errors import ConfigError
from hal.record.schema import CHANNELS, dumps
from hal.sim.truth import SimTruth
from hal.zenoh_config import check_endpoints, probe_listen
from shs_runtime.eval.truth import TruthSink
from shs_runtime.runner import RunSummary
from shs_runtime.sinks import AsyncSink, PacedAsyncSink, TickRecord
from shs_runtime.telemetry.config import TelemetryConfig
from shs_runtime.telemetry.encode import RecordEncoder, encode_truth

SINK_NAME = "telemetry"
"""The telemetry's entry in the run summary's `sinks`."""
TRUTH_QUEUE = 16
"""Truth samples held for the publisher thread (1.6 s at 10 Hz) before the oldest is dropped."""


def open_session(config: TelemetryConfig, *, source: str = "argument", keys: Mapping[str, str] | None = None) -> Any:
    """The telemetry's Zenoh session, or a `ConfigError` naming the key of a bad endpoint.

    Args:
        config: the telemetry settings.
        source: where they came from (a file, or "argument").
        keys: how to name the fields `endpoints` / `connect` in an error (e.g. the flag).
    """
    config.validate(source)
    names = {"endpoints": "endpoints", "connect": "connect", **(keys or {})}
    listen = check_endpoints(config.endpoints, source=source, key=names["endpoints"])
    for i, ep in enumerate(listen):
        probe_listen(ep, source=source, key=f"{names['endpoints']}[{i}]")
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(config.session_config())))
    except zenoh.ZError as exc:
        raise ConfigError(
            f"cannot open the telemetry session: {str(exc).split(' at ')[0]}",
            source=source,
            key=names["endpoints"] if config.endpoints else names["connect"],
        ) from None


class ZenohTelemetrySink:
    """A `Sink` (run it behind an `AsyncSink`) publishing each record's channel messages.

    Args:
        config: endpoints, robot id, decimation.
        session: an open session (`open_session`); closed by `close`.
        truth: publish the `truth` channel (samples come through `offer_truth`).
    """

    name = SINK_NAME

    def __init__(self, config: TelemetryConfig, session: Any, *, truth: bool = False) -> None:
        self.config = config
        self._session = session
        self._encoder = RecordEncoder()
        congestion = zenoh.CongestionControl.DROP
        self._pubs: dict[str, Any] = {
            name: session.declare_publisher(
                spec.key(config.robot_id),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=congestion,
                express=config.express,
            )
            for name, spec in CHANNELS.items()
            if truth or name != "truth"
        }
        self._every = {"state": config.state_every_ticks, "command": config.command_every_ticks}
        self._truth: collections.deque[tuple[int, float, SimTruth]] = collections.deque(maxlen=TRUTH_QUEUE)
        """Lock-free (deque append / popleft are atomic): the loop never waits for the worker."""
        self.published = dict.fromkeys(self._pubs, 0)
        """Messages handed to Zenoh per channel."""
        self.bytes = 0
        self.unwatched_records = 0
        """Records not encoded because no subscriber matched any channel."""
        self.publish_errors = 0
        self.truth_dropped = 0
        """Truth samples dropped because the publisher thread fell `TRUTH_QUEUE` behind."""
        self.unknown_channels = 0
        """Messages of a channel without a publisher (not in `hal.record.schema.CHANNELS`)."""

    # -- the loop's side -------------------------------------------------------------------
    def offer_truth(self, tick: int, t: float, truth: SimTruth) -> None:
        """A `TruthSink` listener: queue a sample for the publisher thread (never blocks)."""
        if "truth" not in self._pubs:
            return
        if len(self._truth) == TRUTH_QUEUE:
            self.truth_dropped += 1  # the append below pushes the oldest out
        self._truth.append((tick, t, truth))

    # -- the worker's side -----------------------------------------------------------------
    def watched(self) -> bool:
        """Some subscriber matches some channel."""
        for pub in self._pubs.values():
            status = pub.matching_status  # a MatchingStatus (typed as a bool in the 1.x stubs)
            if status if isinstance(status, bool) else status.matching:
                return True
        return False

    def publish(self, record: TickRecord) -> None:
        if not self.watched():
            self.unwatched_records += 1
            self._take_truth()
            return
        every = self._every
        for channel, message in self._encoder.encode(record):
            n = every.get(channel, 1)
            if n == 1 or record.tick % n == 0:
                self._put(channel, message)
        for tick, t, truth in self._take_truth():
            self._put("truth", encode_truth(tick, t, truth))

    def _take_truth(self) -> list[tuple[int, float, SimTruth]]:
        samples = []
        while True:
            try:
                samples.append(self._truth.popleft())
            except IndexError:
                return samples

    def _put(self, channel: str, message: dict[str, Any]) -> None:
        pub = self._pubs.get(channel)
        if pub is None:
            self.unknown_channels += 1
            return
        data = dumps(message)
        try:
            pub.put(data)
        except zenoh.ZError:  # a closed session: counted, never raised into the worker
            self.publish_errors += 1
            return
        self.published[channel] += 1
        self.bytes += len(data)

    def close(self) -> None:
        """Undeclare the publishers and close the session (idempotent)."""
        if self._session is None:
            return
        pending = self._take_truth()  # offered after the last record
        if pending and self.watched():
            for tick, t, truth in pending:
                self._put("truth", encode_truth(tick, t, truth))
        session, self._session = self._session, None
        for pub in self._pubs.values():
            with contextlib.suppress(zenoh.ZError):  # the session is going anyway
                pub.undeclare()
        session.close()

    def stats(self) -> dict[str, Any]:
        c = self.config
        return {
            "key_prefix": c.key_prefix,
            "endpoints": list(c.endpoints),
            "connect": list(c.connect),
            "published": dict(self.published),
            "bytes": self.bytes,
            "unwatched_records": self.unwatched_records,
            "publish_errors": self.publish_errors,
            "truth_dropped": self.truth_dropped,
            "unknown_channels": self.unknown_channels,
        }


class TelemetryReport:
    """An inline `Evaluator` that only adds the publisher's counts to `summary.sinks["telemetry"]`
    (next to the `AsyncSink`'s delivered / dropped / error) when the run ends."""

    name = "telemetry-report"

    def __init__(self, publisher: ZenohTelemetrySink) -> None:
        self.publisher = publisher

    def publish(self, record: TickRecord) -> None:
        pass

    def close(self) -> None:
        pass

    def contribute(self, summary: RunSummary) -> None:
        summary.sinks.setdefault(SINK_NAME, {}).update(self.publisher.stats())


def telemetry_queue(publisher: ZenohTelemetrySink, config: TelemetryConfig, *, wall_clock: bool) -> AsyncSink:
    """The publisher behind its queue, named "telemetry": on a wall clock a `PacedAsyncSink` (the
    loop's hand-over wakes nothing; the worker publishes in the loop's idle time), in lockstep an
    `AsyncSink` woken by each record (there is no idle time to wait for)."""
    if wall_clock:
        return PacedAsyncSink(publisher, maxlen=config.queue_records, name=SINK_NAME)
    return AsyncSink(publisher, maxlen=config.queue_records, name=SINK_NAME)


class ZenohTelemetry:
    """The telemetry of one run: its session (opened here: a bad endpoint fails before anything
    moves), the publisher behind its `AsyncSink` (`sink`, for `Runner(sinks=...)`), and the
    summary report (`report`, for `Runner(inline_sinks=...)`).

    Args:
        config: the telemetry settings.
        truth: the run's `TruthSink` (sim only), to publish the `truth` channel.
        source: where `config` came from (for errors).
        keys: how to name `endpoints` / `connect` in an error (e.g. "--telemetry-endpoint").
        wall_clock: the loop runs on a wall clock (`telemetry_queue`); False in lockstep.

    Raises:
        ConfigError: an endpoint can not be listened on or the session does not open.
    """

    def __init__(
        self,
        config: TelemetryConfig,
        *,
        truth: TruthSink | None = None,
        source: str = "argument",
        keys: Mapping[str, str] | None = None,
        wall_clock: bool = True,
    ) -> None:
        self.config = config
        self.publisher = ZenohTelemetrySink(
            config, open_session(config, source=source, keys=keys), truth=truth is not None
        )
        if truth is not None:
            truth.listeners.append(self.publisher.offer_truth)
        self.sink = telemetry_queue(self.publisher, config, wall_clock=wall_clock)
        self.report = TelemetryReport(self.publisher)

    def close(self) -> None:
        """Close the session (the runner closes `sink` at the end of a run; this is for a run
        that never started)."""
        self.sink.close()


def format_stats(stats: Mapping[str, Any]) -> str:
    """The `shs-run` summary line of the telemetry (`summary.sinks["telemetry"]`)."""
    published = stats.get("published", {})
    counts = ", ".join(f"{ch} {n}" for ch, n in published.items() if n) or "nothing (no subscriber)"
    where = ", ".join(stats.get("endpoints", []) + stats.get("connect", []))
    dropped = stats.get("dropped", 0) + stats.get("truth_dropped", 0)
    line = (
        f"  telemetry    {stats.get('key_prefix', '?')}/* on {where}: {counts}; "
        f"dropped {dropped} (queue), {stats.get('publish_errors', 0)} publish errors, "
        f"{stats.get('unwatched_records', 0)} records unwatched"
    )
    if stats.get("error"):
        line += f"; failed: {stats['error']}"
    return line
