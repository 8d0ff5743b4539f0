"""Benchmark: what Zenoh telemetry costs the 200 Hz loop, its drops, and its latency.

The real runner and the MuJoCo sim with the hold controller, paced to 200 Hz wall-clock
deadlines (physics in lockstep inside the clock's wait, so no physics thread competes with the
loop: what changes between the rounds is the telemetry alone). Rounds alternate telemetry off /
on, so machine noise hits both. With telemetry on, the session is the one `shs-run --telemetry`
opens (loopback endpoint, every channel, the sim truth from the `TruthSink`), and a subscriber in
a second process (this script with `--subscriber`) receives everything, so every record is
encoded and published.

Reported:
- the loop's compute per tick (read -> write -> sink publish, the runner's own `tick_compute`),
  p50 / p99 off and on, and the added p99 (target <= 30 us); the loop-side telemetry call alone
  (the queue's `publish`: a `PacedAsyncSink` on this wall clock, an `AsyncSink` woken by every
  record with `--woken`); the wake-up lateness after each deadline (a publisher
  thread holding the GIL shows here, not in the compute);
- drops at 200 Hz (target 0): records dropped by the queue, truth samples dropped, and state
  ticks the subscriber never got;
- the publisher thread per record (encode + JSON + put of every channel of one tick) p50 / p99:
  it has 5 ms;
- latency of the `state` messages to the loopback subscriber, p50 / p99 / max (target p99 <=
  2 ms): from `put` on the publisher thread to the subscriber's callback, and from the loop's
  hand-over to the callback. Both processes stamp CLOCK_MONOTONIC.

    python tools/bench_telemetry.py --seconds 10 --rounds 3
    python tools/bench_telemetry.py --seconds 10 --rounds 3 --express   # one batch per message
    python tools/bench_telemetry.py --seconds 10 --rounds 3 --woken     # the worker woken per record
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hal.sim.backend import SimBackend, SimConfig
from shs_runtime.clock import SimClock, WallClock
from shs_runtime.eval.truth import TruthSink
from shs_runtime.runner import Runner
from shs_runtime.sinks import Sink, TickRecord
from shs_runtime.telemetry.config import TelemetryConfig

ROBOT_ID = "bench"


class PacedSimClock:
    """Lockstep physics, paced to absolute 200 Hz wall-clock deadlines (`WallClock`)."""

    def __init__(self, backend: SimBackend, period: float = 0.005) -> None:
        self.period = period
        self.sim = SimClock(backend, period)
        self.wall = WallClock(period)

    def start(self) -> None:
        self.sim.start()
        self.wall.start()

    def now(self) -> float:
        return self.sim.now()

    def wait_next(self) -> None:
        self.sim.wait_next()
        self.wall.wait_next()

    @property
    def overruns(self) -> int:
        return self.wall.overruns


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(values: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def one_round(
    seconds: float, telemetry: TelemetryConfig | None, subscriber_ready: Any = None, *, wall_clock: bool = True
) -> dict[str, Any]:
    """One paced run; with `telemetry`, its publisher's timings and stamps are returned too."""
    from shs_runtime.telemetry.zenoh_sink import TelemetryReport, ZenohTelemetrySink, open_session, telemetry_queue

    backend = SimBackend(SimConfig())
    truth = TruthSink(backend)
    sinks: list[Sink] = []
    inline: list[Sink] = [truth]
    out: dict[str, Any] = {}
    handover_ns: dict[int, int] = {}
    put_ns: dict[int, int] = {}
    record_s: list[float] = []
    loop_call_s: list[float] = []
    if telemetry is not None:

        class TimedPublisher(ZenohTelemetrySink):
            def publish(self, record: TickRecord) -> None:
                t0 = time.perf_counter_ns()
                super().publish(record)
                record_s.append((time.perf_counter_ns() - t0) * 1e-9)

            def _put(self, channel: str, message: dict[str, Any]) -> None:
                super()._put(channel, message)
                if channel == "state":
                    put_ns[message["tick"]] = time.monotonic_ns()

        publisher = TimedPublisher(telemetry, open_session(telemetry), truth=True)
        truth.listeners.append(publisher.offer_truth)
        queue = telemetry_queue(publisher, telemetry, wall_clock=wall_clock)
        enqueue = queue.publish

        def timed_publish(record: TickRecord) -> None:
            t0 = time.perf_counter_ns()
            handover_ns[record.tick] = time.monotonic_ns()
            enqueue(record)
            loop_call_s.append((time.perf_counter_ns() - t0) * 1e-9)

        queue.publish = timed_publish  # type: ignore[method-assign]
        sinks.append(queue)
        inline.append(TelemetryReport(publisher))
        if subscriber_ready is not None:
            subscriber_ready(publisher)
    clock = PacedSimClock(backend)
    runner = Runner(backend, clock=clock, sinks=sinks, inline_sinks=inline)
    summary = runner.run(seconds, handle_signals=False)
    ticks = runner.tick_stats.values()
    out.update(
        ticks=summary.ticks,
        compute_p50_us=pct(ticks, 50) * 1e6,
        compute_p99_us=pct(ticks, 99) * 1e6,
        wake_p99_us=pct(clock.wall.jitter.values(), 99) * 1e6,
        overruns=summary.overruns,
        fell=summary.fell,
    )
    if telemetry is not None:
        tel = summary.sinks["telemetry"]
        out.update(
            dropped=tel["dropped"],
            truth_dropped=tel["truth_dropped"],
            publish_errors=tel["publish_errors"],
            unwatched=tel["unwatched_records"],
            published=tel["published"],
            loop_call_p50_us=pct(loop_call_s, 50) * 1e6,
            loop_call_p99_us=pct(loop_call_s, 99) * 1e6,
            record_p50_us=pct(record_s, 50) * 1e6,
            record_p99_us=pct(record_s, 99) * 1e6,
            record_max_us=max(record_s, default=float("nan")) * 1e6,
            handover_ns=handover_ns,
            put_ns=put_ns,
        )
    return out


def run_subscriber(endpoint: str, robot_id: str, stop_file: Path, out_file: Path) -> int:
    """The second process: receive everything, stamp every state message, stop when told."""
    import threading

    import zenoh

    from hal.zenoh_config import session_config

    recv: dict[int, int] = {}
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        channel = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            counts[channel] = counts.get(channel, 0) + 1
            if channel == "state":
                tick = json.loads(bytes(sample.payload.to_bytes()))["tick"]
                recv[tick] = t

    doc = session_config(mode="client", connect=[endpoint])
    deadline = time.monotonic() + 30
    while True:
        try:
            session = zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    sub = session.declare_subscriber(f"shs/{robot_id}/**", on_sample)
    while not stop_file.exists():
        time.sleep(0.05)
    time.sleep(0.3)  # the last messages in flight
    sub.undeclare()
    session.close()
    with lock:
        out_file.write_text(json.dumps({"recv": recv, "counts": counts}))
    return 0


def measure(args: argparse.Namespace) -> dict[str, Any]:
    load0 = os.getloadavg()
    rounds: list[dict[str, Any]] = []
    latency_put: list[float] = []
    latency_handover: list[float] = []
    missing_total = 0
    tmp = Path(tempfile.mkdtemp(prefix="bench_telemetry_"))
    for i in range(args.rounds):
        rounds.append({"telemetry": False, **one_round(args.seconds, None)})
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = TelemetryConfig(enabled=True, robot_id=ROBOT_ID, endpoints=(endpoint,), express=args.express)
        stop, result = tmp / f"stop{i}", tmp / f"result{i}.json"
        proc: subprocess.Popen[bytes] | None = None

        def start_subscriber(publisher: Any, ep: str = endpoint, stop: Path = stop, result: Path = result) -> None:
            nonlocal proc
            argv = [sys.executable, __file__, "--subscriber", ep, "--stop-file", str(stop), "--out", str(result)]
            proc = subprocess.Popen(argv)
            t_end = time.monotonic() + 30
            while not publisher.watched():  # every record of the round is published
                if time.monotonic() > t_end:
                    raise RuntimeError("the subscriber did not connect")
                time.sleep(0.02)

        r = one_round(args.seconds, cfg, start_subscriber, wall_clock=not args.woken)
        stop.touch()
        assert proc is not None
        proc.wait(30)
        sub = json.loads(result.read_text())
        recv = {int(k): v for k, v in sub["recv"].items()}
        put_ns, handover_ns = r.pop("put_ns"), r.pop("handover_ns")
        missing = [t for t in put_ns if t not in recv]
        missing_total += len(missing)
        latency_put += [(recv[t] - put_ns[t]) * 1e-3 for t in put_ns if t in recv]
        latency_handover += [(recv[t] - handover_ns[t]) * 1e-3 for t in put_ns if t in recv]
        r["subscriber_missing_state"] = len(missing)
        r["subscriber_counts"] = sub["counts"]
        rounds.append({"telemetry": True, **r})
    load1 = os.getloadavg()
    off = [r for r in rounds if not r["telemetry"]]
    on = [r for r in rounds if r["telemetry"]]

    def med(rs: list[dict[str, Any]], k: str) -> float:
        return float(np.median([r[k] for r in rs]))

    return {
        "seconds_per_round": args.seconds,
        "rounds": rounds,
        "express": args.express,
        "load_average_before": load0,
        "load_average_after": load1,
        "off": {k: med(off, k) for k in ("compute_p50_us", "compute_p99_us", "wake_p99_us", "overruns")},
        "on": {
            k: med(on, k)
            for k in (
                "compute_p50_us",
                "compute_p99_us",
                "wake_p99_us",
                "overruns",
                "loop_call_p50_us",
                "loop_call_p99_us",
                "record_p50_us",
                "record_p99_us",
                "record_max_us",
            )
        },
        "added_compute_p99_us": med(on, "compute_p99_us") - med(off, "compute_p99_us"),
        "added_compute_p50_us": med(on, "compute_p50_us") - med(off, "compute_p50_us"),
        "drops": {
            "queue": sum(r["dropped"] for r in on),
            "truth": sum(r["truth_dropped"] for r in on),
            "publish_errors": sum(r["publish_errors"] for r in on),
            "subscriber_missing_state": missing_total,
            "unwatched": sum(r["unwatched"] for r in on),
        },
        "latency_put_to_subscriber_us": {
            "p50": pct(latency_put, 50),
            "p99": pct(latency_put, 99),
            "max": max(latency_put, default=float("nan")),
            "n": len(latency_put),
        },
        "latency_handover_to_subscriber_us": {
            "p50": pct(latency_handover, 50),
            "p99": pct(latency_handover, 99),
            "max": max(latency_handover, default=float("nan")),
        },
    }


def report(res: dict[str, Any]) -> str:
    off, on, d = res["off"], res["on"], res["drops"]
    lp, lh = res["latency_put_to_subscriber_us"], res["latency_handover_to_subscriber_us"]
    la0, la1 = res["load_average_before"], res["load_average_after"]
    n = len(res["rounds"]) // 2
    return "\n".join(
        [
            f"telemetry on 200 Hz (paced sim, hold), {n} x {res['seconds_per_round']:.0f} s per side, alternating; "
            f"express={res['express']}",
            "  load average   before {:.2f} {:.2f} {:.2f}   after {:.2f} {:.2f} {:.2f}".format(*la0, *la1),
            f"  loop compute   off p50 {off['compute_p50_us']:.0f} us  p99 {off['compute_p99_us']:.0f} us   "
            f"on p50 {on['compute_p50_us']:.0f} us  p99 {on['compute_p99_us']:.0f} us   "
            f"added p50 {res['added_compute_p50_us']:+.1f} us  "
            f"p99 {res['added_compute_p99_us']:+.1f} us (target <= 30)",
            f"  loop hand-over queue.publish p50 {on['loop_call_p50_us']:.1f} us  "
            f"p99 {on['loop_call_p99_us']:.1f} us",
            f"  wake lateness  p99 off {off['wake_p99_us']:.0f} us  on {on['wake_p99_us']:.0f} us; "
            f"overruns off {off['overruns']:.0f}  on {on['overruns']:.0f} (median per round)",
            f"  drops          queue {d['queue']}, truth {d['truth']}, publish errors {d['publish_errors']}, "
            f"state ticks the subscriber missed {d['subscriber_missing_state']} (target 0); "
            f"unwatched before the subscriber matched {d['unwatched']}",
            f"  publisher      per record (every channel of a tick) p50 {on['record_p50_us']:.0f} us  "
            f"p99 {on['record_p99_us']:.0f} us  max {on['record_max_us']:.0f} us (budget 5000 us)",
            f"  latency state  put -> subscriber p50 {lp['p50']:.0f} us  p99 {lp['p99']:.0f} us  "
            f"max {lp['max']:.0f} us "
            f"(target p99 <= 2000, n={lp['n']}); loop hand-over -> subscriber p50 {lh['p50']:.0f} us  "
            f"p99 {lh['p99']:.0f} us  max {lh['max']:.0f} us",
        ]
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="run time per round [s]")
    ap.add_argument("--rounds", type=int, default=3, help="rounds per side (off, on, off, on...)")
    ap.add_argument("--express", action="store_true", help="send every message in a batch of its own")
    ap.add_argument("--woken", action="store_true", help="an AsyncSink woken by every record (the lockstep queue)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--subscriber", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--stop-file", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.subscriber:
        return run_subscriber(args.subscriber, ROBOT_ID, args.stop_file, args.out)
    res = measure(args)
    if args.json:
        print(json.dumps({k: v for k, v in res.items()}, indent=2, default=str))
    else:
        print(report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
