"""Benchmark: one 50 Hz dual-policy tick = observation build + both actors (+ action mapping).

Actors are the paper's size: 256-256-128 ELU MLPs, 143 -> 7 and 143 -> 22, single-threaded
ONNX Runtime sessions with IO binding (a synthetic bundle is generated in a temp directory).

Two measurements:
- ``hot``: `DualPolicyController.step` in a tight loop over a recorded sequence of real sim
  states (caches warm: the best case, what the controller itself costs); also its thread CPU
  time, which excludes time the process was preempted on a shared machine;
- ``runner``: the same controller inside the real runner against the MuJoCo sim in lockstep,
  where physics runs between ticks and evicts the actors' ~1.1 MB of weights from the caches
  (closer to a loaded deployment).

Per stage (observation, arm, body) and for the whole step the p50 / p99 / max are reported
[us]. Target: whole step p99 <= 300 us.

    python tools/bench_policy.py                  # both, 5000 hot ticks, 20 s in the runner
    python tools/bench_policy.py --ticks 20000 --repeat 3 --json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hal.sim.backend import SimBackend, SimConfig
from hal.types import RobotState
from policies.bundle import load_bundle
from policies.controller import ControllerContext
from policies.dual_policy import DualPolicyController
from policies.export import make_synthetic_bundle
from policies.task import SceneSurfaces, policy_for_scene
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import ListSink

TARGET_P99_US = 300.0


def _stats(samples_s: np.ndarray) -> dict[str, float]:
    us = samples_s * 1e6
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "p99.9_us": float(np.percentile(us, 99.9)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


def _surfaces(sim: SimConfig) -> SceneSurfaces:
    sc = sim.scene
    return SceneSurfaces(
        task_center=sc.task_surface.center, task_normal=sc.task_surface.normal,
        support_center=sc.support_surface.center, support_normal=sc.support_surface.normal,
    )


def record_states(bundle: Path, seconds: float = 4.0) -> list[RobotState]:
    """States of a short run of the bundle in the sim (varied, realistic inputs)."""
    sim = SimConfig()
    controller, task = policy_for_scene(bundle, _surfaces(sim), working_side="right", control_dt=0.02, pd_period=0.005)
    sink = ListSink()
    Runner(SimBackend(sim), controller=controller, task=task, inline_sinks=[sink]).run(seconds, handle_signals=False)
    return [r.state for r in sink.records if r.control_tick]


def bench_hot(bundle: Path, states: list[RobotState], ticks: int) -> dict[str, Any]:
    """Controller step in a tight loop (warm caches)."""
    c = DualPolicyController(load_bundle(bundle))
    _, task = policy_for_scene(bundle, _surfaces(SimConfig()), working_side="right", control_dt=0.02, pd_period=0.005)
    c.reset(states[0], ControllerContext())
    cmd = task(0.0)
    for s in states[:200]:
        c.step(s, cmd)  # warm-up
    c = DualPolicyController(load_bundle(bundle))
    c.reset(states[0], ControllerContext())
    total = np.empty(ticks)
    cpu = np.empty(ticks)
    n = len(states)
    for i in range(ticks):
        s = states[i % n]
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        c.step(s, cmd)
        total[i] = (time.perf_counter_ns() - t0) * 1e-9
        cpu[i] = (time.thread_time_ns() - c0) * 1e-9
    out = {k: _stats(v.values()) for k, v in c.timing.items()}
    out["step_incl_targets"] = _stats(total)
    out["step_cpu_time"] = _stats(cpu)  # excludes time preempted by other processes
    return out


def bench_runner(bundle: Path, seconds: float) -> dict[str, Any]:
    """The controller inside the runner against the sim in lockstep."""
    sim = SimConfig()
    controller, task = policy_for_scene(bundle, _surfaces(sim), working_side="right", control_dt=0.02, pd_period=0.005)
    cfg = RunnerConfig()
    runner = Runner(SimBackend(sim), controller=controller, task=task, config=cfg)
    summary = runner.run(cfg.ramp_duration + cfg.hold_duration + seconds, handle_signals=False)
    out: dict[str, Any] = {k: _stats(v.values()) for k, v in controller.timing.items()}
    out["policy_ticks"] = controller.ticks
    out["fell"] = summary.fell
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=5000, help="hot-loop ticks per repeat")
    ap.add_argument("--runner-seconds", type=float, default=20.0, help="ACTIVE time in the runner run [s] (0: skip)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = make_synthetic_bundle(Path(tmp) / "bench", seed=0)
        states = record_states(bundle)
        runs = []
        for _ in range(args.repeat):
            r: dict[str, Any] = {"hot": bench_hot(bundle, states, args.ticks)}
            if args.runner_seconds > 0:
                r["runner"] = bench_runner(bundle, args.runner_seconds)
            runs.append(r)
    result = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "loadavg": os.getloadavg()},
        "actors": "256-256-128 ELU MLPs, 143 -> 7 and 143 -> 22, onnxruntime 1 thread, IO binding",
        "target_p99_us": TARGET_P99_US,
        "runs": runs,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"dual-policy tick ({result['actors']}); load average {result['machine']['loadavg']}")
    for i, r in enumerate(runs):
        for mode, stages in r.items():
            for stage, s in stages.items():
                if isinstance(s, dict):
                    print(f"  run {i} {mode:<6} {stage:<18} p50 {s['p50_us']:7.1f} us  p99 {s['p99_us']:7.1f} us  "
                          f"p99.9 {s['p99.9_us']:7.1f} us  max {s['max_us']:7.1f} us")
    p99s = sorted(r["hot"]["step"]["p99_us"] for r in runs)
    median = p99s[len(p99s) // 2]
    verdict = "OK" if median <= TARGET_P99_US else "MISSED"
    print(f"  hot step p99 over {len(runs)} run(s): best {p99s[0]:.1f} us, median {median:.1f} us, "
          f"worst {p99s[-1]:.1f} us; target {TARGET_P99_US:.0f} us (median): {verdict}")
    print("  (a shared machine inflates p99: compare the load average; rerun when it is < 1)")


if __name__ == "__main__":
    main()
