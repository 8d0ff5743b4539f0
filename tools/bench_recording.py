"""Benchmark: what an MCAP recording costs the 200 Hz loop, and how big it is.

1. Loop cost, in one real-time run (the sim in wall-clock time, as on the robot): the recorder
   is switched on and off in alternating windows (`--window` seconds each), so both conditions
   see the same machine load. Reported per 200 Hz tick: the loop's compute time (read ->
   write -> publish, what `RunSummary.tick_compute` measures) with recording on and off, the
   difference (the added cost), clock overruns per condition, and records dropped by the
   recorder's queue. Off, the gate costs one attribute check per tick.
2. Size: a lockstep run of `--size-duration` simulated seconds recorded whole: MB per minute of
   200 Hz recording, the real-time factor with and without recording, and drops in lockstep
   (where the loop produces records ~10x faster than real time).

The load average (os.getloadavg) is printed before and after: on a shared machine, compare
figures only at similar load.

    python tools/bench_recording.py --duration 60 --window 2
    python tools/bench_recording.py --controller policy --bundle path/to/bundle
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hal.schema import to_dict
from hal.sim.backend import SimBackend, SimConfig
from policies.controller import Controller
from shs_runtime.cli.recording import description_bytes
from shs_runtime.runner import Runner, RunnerConfig, TaskFn
from shs_runtime.sinks import PacedAsyncSink, TickRecord
from shs_runtime.telemetry.recorder import McapRecorder, RunInfo


class GatedSink(PacedAsyncSink):
    """The recorder's queue (as `shs-run` makes it on a wall clock) with an on/off gate checked
    first in `publish` (loop thread only)."""

    on = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.publish_s: list[float] = []
        """Time of each `publish` with the gate on [s] (the loop's direct cost)."""

    def publish(self, record: TickRecord) -> None:
        if self.on:
            t0 = time.perf_counter_ns()
            super().publish(record)
            self.publish_s.append((time.perf_counter_ns() - t0) * 1e-9)


class Windows:
    """Inline sink: switches the gate every `window_ticks` and files each tick's compute time
    under the condition it ran in."""

    def __init__(self, gate: GatedSink, window_ticks: int, settle_ticks: int, runner: Runner | None = None) -> None:
        self.gate = gate
        self.window = window_ticks
        self.settle = settle_ticks
        """Ticks not counted at the start (the ramp and the hold before ACTIVE cost differently)."""
        self.runner = runner
        self.compute: dict[bool, list[float]] = {True: [], False: []}
        self.overruns = {True: 0, False: 0}
        self._prev_on = gate.on
        self._overruns = 0

    def publish(self, record: TickRecord) -> None:
        # record.compute_s is the previous tick's, which ran with the previous tick's gate.
        counted = record.tick > self.settle
        if counted:
            self.compute[self._prev_on].append(record.compute_s)
        if self.runner is not None:
            o = self.runner.clock.overruns
            if counted:
                self.overruns[self._prev_on] += o - self._overruns
            self._overruns = o
        self._prev_on = self.gate.on
        if record.tick >= self.settle and (record.tick - self.settle) % self.window == self.window - 1:
            self.gate.on = not self.gate.on

    def close(self) -> None:
        pass


def run_info(controller: Controller | None, realtime: bool) -> RunInfo:
    return RunInfo(robot="unitree_g1_29dof_rev_1_0", robot_description=description_bytes(), working_side="right",
                   backend="sim", controller=controller.name if controller else "hold",
                   clock="wall" if realtime else "lockstep", pd_period_s=0.005, has_wrench=True,
                   run_config={"runner": to_dict(RunnerConfig())})


def make_controller(name: str, bundle: str | None) -> tuple[Controller | None, TaskFn | None]:
    if name == "hold":
        return None, None
    from policies.task import SceneSurfaces, policy_for_scene

    assert bundle is not None, "--controller policy needs --bundle"
    sc = SimConfig().scene
    surfaces = SceneSurfaces.from_scene(sc, who="the policy benchmark")
    return policy_for_scene(bundle, surfaces, working_side="right", control_dt=0.02, pd_period=0.005)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q) * 1e6) if values else float("nan")


def loop_cost(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    controller, task = make_controller(args.controller, args.bundle)
    backend = SimBackend(SimConfig(realtime=True))
    rec = McapRecorder(tmp / "realtime.mcap", run_info(controller, True))
    gate = GatedSink(rec, maxlen=rec.config.queue_ticks, name="recorder")
    windows = Windows(gate, round(args.window / 0.005), round(args.settle / 0.005))
    runner = Runner(backend, controller=controller, task=task, sinks=[gate], inline_sinks=[windows])
    windows.runner = runner
    summary = runner.run(args.duration, handle_signals=False)
    on, off = windows.compute[True], windows.compute[False]
    out: dict[str, Any] = {"ticks": summary.ticks, "fell": summary.fell}
    for name, q in (("p50", 50), ("p99", 99), ("max", 100)):
        out[f"compute_{name}_us_on"] = pct(on, q)
        out[f"compute_{name}_us_off"] = pct(off, q)
        out[f"added_{name}_us"] = pct(on, q) - pct(off, q)
    out["added_mean_us"] = (float(np.mean(on)) - float(np.mean(off))) * 1e6
    out["overruns_on"], out["overruns_off"] = windows.overruns[True], windows.overruns[False]
    out["publish_p50_us"], out["publish_p99_us"] = pct(gate.publish_s, 50), pct(gate.publish_s, 99)
    out["dropped"] = gate.dropped
    out["recorder_error"] = repr(gate.error) if gate.error else None
    return out


def size(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    controller, task = make_controller(args.controller, args.bundle)
    rec = McapRecorder(tmp / "lockstep.mcap", run_info(controller, False))
    sink = rec.async_sink()
    t0 = time.perf_counter()
    s = Runner(SimBackend(), controller=controller, task=task, sinks=[sink]).run(args.size_duration,
                                                                                 handle_signals=False)
    wall_rec = time.perf_counter() - t0
    controller, task = make_controller(args.controller, args.bundle)
    t0 = time.perf_counter()
    Runner(SimBackend(), controller=controller, task=task).run(args.size_duration, handle_signals=False)
    wall_plain = time.perf_counter() - t0
    st = rec.stats()
    return {
        "sim_s": s.duration_s,
        "bytes": st["bytes"],
        "mb_per_min": st["mb_per_min"],
        "real_time_factor_recording": s.duration_s / wall_rec,
        "real_time_factor_plain": s.duration_s / wall_plain,
        "dropped_lockstep": sink.dropped,
        "fell": s.fell,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="real-time run [s] (alternating windows)")
    ap.add_argument("--window", type=float, default=2.0, help="recording on / off window [s]")
    ap.add_argument("--settle", type=float, default=4.0,
                    help="not counted at the start [s] (ramp 2 s, hold 1 s: their ticks cost differently)")
    ap.add_argument("--size-duration", type=float, default=60.0, help="lockstep recorded run [s] for the size")
    ap.add_argument("--controller", choices=("hold", "policy"), default="hold")
    ap.add_argument("--bundle", help="policy bundle (with --controller policy)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        cost = loop_cost(args, Path(d))
        sz = size(args, Path(d))
    result = {"controller": args.controller, "load_before": load0, "load_after": os.getloadavg(),
              "loop": cost, "size": sz}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    c = cost
    print(f"load average {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f} before, "
          f"{result['load_after'][0]:.2f} after ({os.cpu_count()} CPUs); controller {args.controller}")
    print(f"200 Hz real time, {c['ticks']} ticks, recording on/off every {args.window:g} s:")
    for name in ("p50", "p99", "max"):
        on, off, added = c[f"compute_{name}_us_on"], c[f"compute_{name}_us_off"], c[f"added_{name}_us"]
        print(f"  tick compute {name:<4} on {on:8.1f} us   off {off:8.1f} us   added {added:+8.1f} us")
    print(f"  added mean {c['added_mean_us']:+.1f} us; the queue's publish p50 {c['publish_p50_us']:.1f} us, "
          f"p99 {c['publish_p99_us']:.1f} us; overruns on {c['overruns_on']}, off {c['overruns_off']}; "
          f"records dropped {c['dropped']}")
    print(f"size: {sz['mb_per_min']:.2f} MB per minute ({sz['bytes'] / 1e6:.2f} MB for {sz['sim_s']:.0f} s, "
          f"lockstep); real-time factor {sz['real_time_factor_recording']:.1f}x recording, "
          f"{sz['real_time_factor_plain']:.1f}x not; dropped in lockstep {sz['dropped_lockstep']}")


if __name__ == "__main__":
    main()
