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
[us]. A shared 2-core machine changes these by 2x from one minute to the next, so each repeat
also times two fixed baselines in the same process, right after its hot loop, and reports
the step as a multiple of them: ``fk`` (one `pinocchio.forwardKinematics` of the robot model:
C++ work) and ``numpy`` (one (6, 7) x (7, 6) `ndarray.dot`: per-call overhead, which the
observation build is made of). Target (issue 13): hot step p99 <= 150 us.

    python tools/bench_policy.py                  # both, 5000 hot ticks, 20 s in the runner
    python tools/bench_policy.py --ticks 20000 --repeat 3 --json
    python tools/bench_policy.py --bundle policies/data/shs_t1_dual   # the shipped, trained bundle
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
import pinocchio as pin

from hal.robot.pinocchio_model import RobotKinematics
from hal.sim.backend import SimBackend, SimConfig
from hal.types import RobotState
from policies.bundle import load_bundle
from policies.controller import ControllerContext
from policies.dual_policy import DualPolicyController
from policies.export import make_synthetic_bundle
from policies.task import SceneSurfaces, policy_for_scene
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import ListSink

TARGET_P99_US = 150.0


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
    return SceneSurfaces.from_scene(sim.scene, who="the policy benchmark")


def record_states(bundle: Path, seconds: float = 4.0) -> list[RobotState]:
    """States of a short run of the bundle in the sim (varied, realistic inputs)."""
    sim = SimConfig()
    controller, task = policy_for_scene(bundle, _surfaces(sim), working_side="right", control_dt=0.02, pd_period=0.005)
    sink = ListSink()
    Runner(SimBackend(sim), controller=controller, task=task, inline_sinks=[sink]).run(seconds, handle_signals=False)
    return [r.state for r in sink.records if r.control_tick]


def bench_hot(bundle: Path, states: list[RobotState], ticks: int, baselines: Baselines | None = None) -> dict[str, Any]:
    """Controller step in a tight loop (warm caches); every 100 ticks a block of `baselines`."""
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
        if baselines is not None and i % 100 == 99:
            baselines.sample()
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


class Baselines:
    """Two fixed pieces of work, timed one call at a time in short blocks between the blocks of
    a hot loop, so that both see the same load (see the module docstring).

    Args:
        states: states whose joint configurations the FK baseline cycles through.
    """

    def __init__(self, states: list[RobotState]) -> None:
        kin = RobotKinematics.build()
        self._model, self._data = kin.model, kin.model.createData()
        self._qs = [kin.pin_q(np.asarray(s.q)) for s in states[:: max(1, len(states) // 100)]]
        self._a, b = np.random.default_rng(0).standard_normal((2, 6, 7))
        self._bt = b.T.copy()
        self._fk: list[float] = []
        self._numpy: list[float] = []

    def sample(self, calls: int = 50) -> None:
        """Time `calls` calls of each baseline."""
        model, data, a, bt = self._model, self._data, self._a, self._bt
        for i in range(calls):
            q = self._qs[(len(self._fk) + i) % len(self._qs)]
            t0 = time.perf_counter_ns()
            pin.forwardKinematics(model, data, q)
            t1 = time.perf_counter_ns()
            a.dot(bt)
            t2 = time.perf_counter_ns()
            self._fk.append((t1 - t0) * 1e-9)
            self._numpy.append((t2 - t1) * 1e-9)

    def stats(self) -> dict[str, dict[str, float]]:
        return {"fk": _stats(np.array(self._fk)), "numpy": _stats(np.array(self._numpy))}


def ratios(step: dict[str, float], baselines: dict[str, dict[str, float]]) -> dict[str, float]:
    """The step's p50 and p99 as multiples of each baseline's p50."""
    return {f"{q}_over_{k}": step[f"{q}_us"] / v["p50_us"] for k, v in baselines.items() for q in ("p50", "p99")}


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
    ap.add_argument("--bundle", type=Path, default=None,
                    help="measure this bundle directory (default: a synthetic one of the paper's size)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = args.bundle or make_synthetic_bundle(Path(tmp) / "bench", seed=0)
        states = record_states(bundle)
        runs = []
        for _ in range(args.repeat):
            base = Baselines(states)
            r: dict[str, Any] = {"hot": bench_hot(bundle, states, args.ticks, base)}
            r["baseline"] = base.stats()
            r["ratio"] = ratios(r["hot"]["step"], r["baseline"])
            if args.runner_seconds > 0:
                r["runner"] = bench_runner(bundle, args.runner_seconds)
            runs.append(r)
    result: dict[str, Any] = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "loadavg": os.getloadavg()},
        "actors": "256-256-128 ELU MLPs, 143 -> 7 and 143 -> 22, onnxruntime 1 thread, IO binding",
        "bundle": str(args.bundle) if args.bundle else "synthetic",
        "target_p99_us": TARGET_P99_US,
        "runs": runs,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"dual-policy tick ({result['actors']}; bundle {result['bundle']}); "
          f"load average {result['machine']['loadavg']}")
    for i, r in enumerate(runs):
        for mode, stages in r.items():
            if mode == "ratio":
                continue
            for stage, s in stages.items():
                if isinstance(s, dict):
                    print(f"  run {i} {mode:<8} {stage:<18} p50 {s['p50_us']:7.1f} us  p99 {s['p99_us']:7.1f} us  "
                          f"p99.9 {s['p99.9_us']:7.1f} us  max {s['max_us']:7.1f} us")
        q = r["ratio"]
        print(f"  run {i} hot step p50 = {q['p50_over_fk']:.1f} x fk = {q['p50_over_numpy']:.1f} x numpy; "
              f"p99 = {q['p99_over_fk']:.1f} x fk = {q['p99_over_numpy']:.1f} x numpy")
    p99s = sorted(r["hot"]["step"]["p99_us"] for r in runs)
    median = p99s[len(p99s) // 2]
    verdict = "OK" if median <= TARGET_P99_US else "MISSED"
    print(f"  hot step p99 over {len(runs)} run(s): best {p99s[0]:.1f} us, median {median:.1f} us, "
          f"worst {p99s[-1]:.1f} us; target {TARGET_P99_US:.0f} us (median): {verdict}")
    print("  (a shared machine inflates p99: compare the ratios to the baselines and the load average)")


if __name__ == "__main__":
    main()
