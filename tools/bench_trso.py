"""Benchmark TRSO: time per region and the speed-up of analytic over finite-difference gradients.

    OMP_NUM_THREADS=1 .venv/bin/python tools/bench_trso.py [--region REGION.yaml] [--repeats 5]
        [--skip-fd] [--paper] [--json]

Measures, on one core (BLAS/OpenMP threads are pinned to 1 before numpy loads):

1. one objective evaluation: value only, value + analytic gradient, and a forward
   finite-difference gradient (n + 1 values) - the per-gradient speed-up;
2. the full solve (LM warm start + SLSQP) with analytic derivatives, median of --repeats;
3. the same solve with finite-difference derivatives everywhere (LM Jacobians and SLSQP
   gradients) - the end-to-end speed-up;
4. with --paper: plain SLSQP from the nominal posture (no warm start), analytic gradients.

Wall and CPU (process) time are both reported; CPU time is the robust one on a shared host.
Targets (issue 4): a 30-sample region in <= 5 s, >= 10x faster than finite differences.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from shs_runtime.trso.model import SupportModel  # noqa: E402
from shs_runtime.trso.optimiser import FiniteDifferenceProblem, optimise  # noqa: E402
from shs_runtime.trso.problem import TrsoProblem, TrsoSettings  # noqa: E402
from shs_runtime.trso.regions import bundled_region_path, load_region  # noqa: E402


def _timed(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """Median wall and CPU time [s] of `fn` over `repeats` calls, and its last result."""
    walls, cpus = [], []
    out = None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--region", type=Path, default=bundled_region_path("T1"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--skip-fd", action="store_true", help="skip the (slow) finite-difference solve")
    ap.add_argument("--paper", action="store_true", help="also time plain SLSQP from the nominal posture")
    ap.add_argument(
        "--paper-fd", action="store_true", help="with --paper: also plain SLSQP with FD gradients (minutes)"
    )
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    region = load_region(a.region)
    model = SupportModel(working_side=region.working_side)
    settings = TrsoSettings()
    res: dict[str, Any] = {
        "region": region.name,
        "samples": region.n_samples,
        "threads": os.environ.get("OMP_NUM_THREADS"),
    }
    P = TrsoProblem(region, settings, model)
    F = FiniteDifferenceProblem(region, settings, model)
    x = optimise(region, settings, model=model).x
    res["variables"] = P.n

    # 1. one evaluation
    n_eval = 200
    t_val = _timed(lambda: [P.evaluate(x, jacobians=False) for _ in range(n_eval)], 3)[1] / n_eval
    t_grad = _timed(lambda: [P.evaluate(x).total_grad() for _ in range(n_eval)], 3)[1] / n_eval
    t_fd = _timed(lambda: F.evaluate(x).total_grad(), 3)[1]
    res["evaluation"] = {
        "value_ms": 1e3 * t_val,
        "value_and_analytic_gradient_ms": 1e3 * t_grad,
        "finite_difference_gradient_ms": 1e3 * t_fd,
        "gradient_speedup": t_fd / t_grad,
    }

    # 2. full solve, analytic
    wall, cpu, r = _timed(lambda: optimise(region, settings, model=model), a.repeats)
    c = r.configuration
    res["solve_analytic"] = {
        "wall_s": wall,
        "cpu_s": cpu,
        "status": c.status,
        "lm_iterations": c.solver.warm_start_iterations,
        "slsqp_iterations": c.solver.iterations,
        "evaluations": c.solver.evaluations,
        "objective": c.solver.objective,
    }
    dg = [s.diagnostics for s in c.samples]
    res["t1_diagnostics"] = {
        "max_hand_position_error_m": max(d.hand_position_error for d in dg),
        "max_palm_angle_deg": max(d.hand_angle_error_deg for d in dg),
        "min_zmp_margin_m": min(d.zmp_margin for d in dg),
        "support_plane_distance_m": c.support.plane_distance,
        "support_region_margin_m": c.support.region_margin,
        "support_palm_angle_deg": c.support.angle_error_deg,
        "max_torque_utilisation": max(d.torque_utilisation for d in dg),
    }

    # 3. full solve, finite differences
    if not a.skip_fd:
        wall_fd, cpu_fd, r_fd = _timed(
            lambda: optimise(region, settings, model=model, gradients="finite-difference"), 1
        )
        cf = r_fd.configuration
        res["solve_finite_difference"] = {
            "wall_s": wall_fd,
            "cpu_s": cpu_fd,
            "status": cf.status,
            "lm_iterations": cf.solver.warm_start_iterations,
            "slsqp_iterations": cf.solver.iterations,
            "evaluations": cf.solver.evaluations,
            "objective": cf.solver.objective,
            "speedup_cpu": cpu_fd / cpu,
            "speedup_wall": wall_fd / wall,
        }

    # 4. the paper's plain SLSQP from the nominal posture
    if a.paper:
        plain = dataclasses.replace(settings, warm_start="none", maxiter=3000)
        wall_p, cpu_p, r_p = _timed(lambda: optimise(region, plain, model=model), 1)
        cp = r_p.configuration
        res["solve_plain_slsqp"] = {
            "wall_s": wall_p,
            "cpu_s": cpu_p,
            "status": cp.status,
            "slsqp_iterations": cp.solver.iterations,
            "objective": cp.solver.objective,
        }
        if a.paper_fd:
            wall_q, cpu_q, r_q = _timed(lambda: optimise(region, plain, model=model, gradients="finite-difference"), 1)
            cq = r_q.configuration
            res["solve_plain_slsqp_finite_difference"] = {
                "wall_s": wall_q,
                "cpu_s": cpu_q,
                "status": cq.status,
                "slsqp_iterations": cq.solver.iterations,
                "objective": cq.solver.objective,
                "speedup_cpu": cpu_q / cpu_p,
            }

    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    e, s = res["evaluation"], res["solve_analytic"]
    print(
        f"TRSO benchmark: region {res['region']}, {res['samples']} samples, {res['variables']} variables, "
        f"{res['threads']} thread(s)"
    )
    print(
        f"  one evaluation: value {e['value_ms']:.2f} ms, value+analytic gradient "
        f"{e['value_and_analytic_gradient_ms']:.2f} ms, finite-difference gradient "
        f"{e['finite_difference_gradient_ms']:.1f} ms  -> {e['gradient_speedup']:.0f}x per gradient"
    )
    print(
        f"  solve (analytic):          {s['cpu_s']:.2f} s CPU ({s['wall_s']:.2f} s wall), {s['lm_iterations']} LM + "
        f"{s['slsqp_iterations']} SLSQP iterations, objective {s['objective']:.3f}, {s['status']}   "
        f"[target <= 5 s]"
    )
    if "solve_finite_difference" in res:
        f = res["solve_finite_difference"]
        print(
            f"  solve (finite-difference): {f['cpu_s']:.2f} s CPU ({f['wall_s']:.2f} s wall), "
            f"{f['lm_iterations']} LM + "
            f"{f['slsqp_iterations']} SLSQP iterations, objective {f['objective']:.3f}, {f['status']}  -> "
            f"{f['speedup_cpu']:.0f}x   [target >= 10x]"
        )
    if "solve_plain_slsqp" in res:
        p = res["solve_plain_slsqp"]
        print(
            f"  plain SLSQP from nominal:  {p['cpu_s']:.2f} s CPU, {p['slsqp_iterations']} iterations, "
            f"objective {p['objective']:.3f}, {p['status']}"
        )
    if "solve_plain_slsqp_finite_difference" in res:
        q = res["solve_plain_slsqp_finite_difference"]
        print(
            f"  plain SLSQP, FD gradients: {q['cpu_s']:.2f} s CPU, {q['slsqp_iterations']} iterations, "
            f"objective {q['objective']:.3f}, {q['status']}  -> {q['speedup_cpu']:.0f}x"
        )
    d = res["t1_diagnostics"]
    print(
        f"  diagnostics: max hand error {d['max_hand_position_error_m'] * 1e3:.2f} mm, max palm angle "
        f"{d['max_palm_angle_deg']:.2f} deg, min ZMP margin {d['min_zmp_margin_m'] * 1e3:.1f} mm, support "
        f"{d['support_plane_distance_m'] * 1e3:+.2f} mm off plane / "
        f"{d['support_region_margin_m'] * 1e3:.0f} mm inside, "
        f"max torque use {d['max_torque_utilisation']:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
