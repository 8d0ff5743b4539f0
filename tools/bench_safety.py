"""Benchmark: the safety supervisor's cost per 200 Hz tick (target: p99 <= 50 us).

Records the states and commands of a lockstep run (ramp, hold, and an ACTIVE phase with a
controller whose targets change every control tick, so command caching does not flatter the
numbers), then replays them through a fresh supervisor: frame gate + state phase + command
phase, timed per tick with `perf_counter_ns`. Reports p50 / p99 / max per tick and the p50 /
p99 of each watchdog, plus the cost measured inside the live loop of the recording run.

The process is pinned to one core and the garbage collector is paused while timing (the
runner's loop does not allocate enough to trigger it in steady state; a collection in the middle
of a timed tick measures Python, not the supervisor).

On a shared machine the raw p99 measures the neighbours: a tick that is preempted costs 100-300
us whichever watchdog it lands in. Every replay does exactly the same work tick by tick, so the
"intrinsic" line takes, per tick, the best of the replays (sporadic preemption removed) and
reports the percentiles of that; the raw figures are printed beside it, with a calibration
(a fixed ~10 us workload timed the same way) that shows the machine's own noise.

    python tools/bench_safety.py --duration 20 --repeat 5
    python tools/bench_safety.py --json
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
from typing import Any

import numpy as np

from hal.sim.backend import SimBackend, SimConfig
from hal.types import JointCommand, JointTargets, RobotState
from policies.controller import ControllerContext, TaskCommand
from policies.hold import HoldController
from safety.frames import FrameGate
from safety.watchdogs import build_supervisor
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import ListSink, TickRecord


class Sway:
    """Holds the stand and sways the working arm a little: new targets every control tick."""

    name = "sway"

    def __init__(self) -> None:
        self.hold = HoldController()
        self.k = 0

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self.k = 0

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        t = self.hold.step(state, None)
        q = np.array(t.q)
        q[22] += 0.2 * np.sin(0.05 * self.k)
        self.k += 1
        return JointTargets(q=q, kp=t.kp, kd=t.kd, tau_ff=t.tau_ff)


def record(duration: float) -> tuple[list[TickRecord], dict[str, float]]:
    sink = ListSink()
    runner = Runner(
        SimBackend(SimConfig()),
        controller=Sway(),
        config=RunnerConfig(ramp_duration=2.0, hold_duration=1.0),
        inline_sinks=[sink],
    )
    summary = runner.run(duration, handle_signals=False)
    if summary.faults:
        raise SystemExit(f"the recording run tripped: {summary.faults}")
    return sink.records, summary.safety["compute"]


def time_supervisor(records: list[TickRecord]) -> dict[str, Any]:
    sup = build_supervisor()
    gate = FrameGate()
    states: list[RobotState] = [r.state for r in records]
    commands: list[JointCommand | None] = [r.command for r in records]
    total = np.empty(len(states))
    per = {w.name: np.empty(len(states)) for w in sup.watchdogs}
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i, (s, c) in enumerate(zip(states, commands, strict=True)):
            t0 = clock()
            st, _ = gate.accept(s)
            sup.check_state(st, i)
            sup.check_command(st, c, i)
            total[i] = clock() - t0
        for w in sup.watchdogs:  # each watchdog alone, on a fresh instance
            w2 = next(x for x in build_supervisor().watchdogs if x.name == w.name)
            arr = per[w.name]
            for i, (s, c) in enumerate(zip(states, commands, strict=True)):
                t0 = clock()
                w2.check(s, c, i)
                arr[i] = clock() - t0
    finally:
        gc.enable()
    if sup.trips:
        raise SystemExit(f"the replay tripped: {sup.summary()['events']}")
    us = total * 1e-3
    return {
        "per_tick_us": us,
        "ticks": len(states),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
        "watchdogs": {
            k: {"p50_us": float(np.percentile(v * 1e-3, 50)), "p99_us": float(np.percentile(v * 1e-3, 99))}
            for k, v in per.items()
        },
    }


def calibration(n: int = 6000) -> dict[str, float]:
    """A fixed ~10 us numpy workload timed like a tick: the machine's own jitter."""
    a = np.random.default_rng(0).random(29)
    ts = np.empty(n)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(n):
            t0 = clock()
            for _ in range(20):
                np.abs(a)
            ts[i] = clock() - t0
    finally:
        gc.enable()
    us = ts * 1e-3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds recorded")
    ap.add_argument("--repeat", type=int, default=5, help="replays of the recording")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    records, live = record(args.duration)
    runs = [time_supervisor(records) for _ in range(args.repeat)]
    per_tick = np.min(np.stack([r.pop("per_tick_us") for r in runs]), axis=0)
    intrinsic = {
        "p50_us": float(np.percentile(per_tick, 50)),
        "p99_us": float(np.percentile(per_tick, 99)),
        "max_us": float(per_tick.max()),
    }
    keys = ("p50_us", "p99_us", "max_us", "mean_us")
    median = {k: float(np.median([r[k] for r in runs])) for k in keys}
    noise = calibration()
    out = {
        "intrinsic": intrinsic,
        "raw_median": median,
        "calibration": noise,
        "live_loop": live,
        "watchdogs": runs[0]["watchdogs"],
        "runs": runs,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        f"safety supervisor per 200 Hz tick: {len(records)} recorded ticks x {args.repeat} replays, one core, gc paused"
    )
    print(
        f"  intrinsic  p50 {intrinsic['p50_us']:.1f} us   p99 {intrinsic['p99_us']:.1f} us"
        f"   max {intrinsic['max_us']:.0f} us   (per tick best of the replays)   target p99 <= 50 us"
    )
    print(
        f"  raw        p50 {median['p50_us']:.1f} us   p99 {median['p99_us']:.1f} us   max {median['max_us']:.0f} us"
        f"   (median of the replays; calibration: fixed work p50 {noise['p50_us']:.1f} p99 {noise['p99_us']:.1f} us)"
    )
    print(
        f"  live loop  p50 {live['p50_us']:.1f} us   p99 {live['p99_us']:.1f} us   max {live['max_us']:.0f} us (gc on)"
    )
    for name, v in runs[0]["watchdogs"].items():
        print(f"    {name:14s} p50 {v['p50_us']:5.1f} us   p99 {v['p99_us']:5.1f} us")


if __name__ == "__main__":
    main()
