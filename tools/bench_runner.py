"""Benchmark: runner + MuJoCo sim in lockstep with the hold controller.

Reports simulated seconds per wall second (the real-time factor) and the runner's own cost
per 200 Hz tick, i.e. everything but physics: read, safety, controller, PD layer, write,
record. Physics time is measured around `SimBackend.advance` and subtracted.

    python tools/bench_runner.py --duration 20 --repeat 3
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from hal.sim.backend import SimBackend, SimConfig
from shs_runtime.runner import Runner


class TimedSim(SimBackend):
    """The sim backend with its physics time measured per tick."""

    def __init__(self, config: SimConfig) -> None:
        super().__init__(config)
        self.physics_s: list[float] = []

    def advance(self, dt: float) -> None:
        t0 = time.perf_counter_ns()
        super().advance(dt)
        self.physics_s.append((time.perf_counter_ns() - t0) * 1e-9)


def run_once(duration: float) -> dict[str, float]:
    backend = TimedSim(SimConfig(initial_pose="stand"))
    runner = Runner(backend)
    wall0 = time.perf_counter()
    summary = runner.run(duration, handle_signals=False)
    wall = time.perf_counter() - wall0
    physics = np.array(backend.physics_s)
    loop_ticks = runner.tick_stats.values()  # read -> write -> publish per tick, no physics
    return {
        "sim_s": summary.duration_s,
        "wall_s": wall,
        "real_time_factor": summary.duration_s / wall,
        "physics_us_per_tick_p50": float(np.percentile(physics, 50) * 1e6),
        "runner_us_per_tick_p50": float(np.percentile(loop_ticks, 50) * 1e6),
        "runner_us_per_tick_p99": float(np.percentile(loop_ticks, 99) * 1e6),
        "runner_us_per_tick_mean": float(loop_ticks.mean() * 1e6),
        "fell": float(summary.fell),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, as the target says
    runs = [run_once(args.duration) for _ in range(args.repeat)]
    best = max(runs, key=lambda r: r["real_time_factor"])
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    if args.json:
        print(json.dumps({"runs": runs, "median": median}, indent=2))
        return
    print(f"runner + sim (lockstep, hold controller), {args.repeat} x {args.duration:.0f} s on one core")
    print(f"  real-time factor        median {median['real_time_factor']:.1f}x   best {best['real_time_factor']:.1f}x")
    print(f"  physics per 200 Hz tick median {median['physics_us_per_tick_p50']:.0f} us (5 x 1 ms steps)")
    print(
        f"  runner per 200 Hz tick  p50 {median['runner_us_per_tick_p50']:.0f} us   "
        f"p99 {median['runner_us_per_tick_p99']:.0f} us   mean {median['runner_us_per_tick_mean']:.0f} us"
    )


if __name__ == "__main__":
    main()
