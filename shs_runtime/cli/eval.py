"""`shs-eval`: the paper's experiments in the lockstep sim.

    shs-eval exp1 --controller bracing --out results/          # Exp. 1, 5 positions x 3 trials
    shs-eval exp2 --controller generic --out results/          # Exp. 2, 5 forces x 3 trials
    shs-eval transfer --controller bracing --out results/      # T2/T3 at 10-55 N
    shs-eval report --out results/                             # re-render report.md + plots

Each run writes ``<exp>_<controller>.json/.csv`` and re-renders ``report.md`` and the PNG plots
from every table in the output directory (so running several controllers into one directory
builds up the comparison, with the Generic-vs-SHS statistics once both are there).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hal.errors import ShsError
from shs_runtime.eval.experiments import CONTROLLERS, exp_specs, run_many
from shs_runtime.eval.report import plot_traces, write_report, write_tables


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """What one `shs-eval` invocation runs."""

    experiment: str
    controller: str = "bracing"
    out: Path = Path("shs_eval_results")
    bundle: str | None = None
    trials: int = 3
    jobs: int = 2
    quick: bool = False
    """Shorter version (C only / two forces, one trial) for smoke tests."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shs-eval", description="Run the paper's experiments in the lockstep sim.")
    p.add_argument("experiment", choices=("exp1", "exp2", "transfer", "report"))
    p.add_argument("--controller", choices=CONTROLLERS, default="bracing")
    p.add_argument("--bundle", help="policy bundle directory (--controller policy)")
    p.add_argument("--out", type=Path, default=Path("shs_eval_results"), help="output directory")
    p.add_argument("--trials", type=int, default=3, help="trials per condition (default 3)")
    p.add_argument("--jobs", type=int, default=2, help="parallel sim processes (default 2)")
    p.add_argument("--quick", action="store_true", help="short smoke-test version")
    p.add_argument("--no-progress", action="store_true")
    return p


def run(cfg: EvalConfig, progress: bool = True) -> Path:
    """Run one experiment for one controller; returns the report path."""
    if cfg.experiment == "report":
        return write_report(cfg.out)
    kw: dict[str, object] = {}
    if cfg.quick:
        kw = {"positions": ("C",)} if cfg.experiment == "exp1" else {"forces": (25.0,)}
    specs = exp_specs(cfg.experiment, cfg.controller, trials=cfg.trials, bundle=cfg.bundle, **kw)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    results = run_many(specs, jobs=cfg.jobs, progress=progress)
    wall = time.perf_counter() - t0
    name = f"{cfg.experiment}_{cfg.controller}"
    write_tables(results, cfg.out, name)
    walls_path = cfg.out / "wall_times.json"
    walls = json.loads(walls_path.read_text()) if walls_path.exists() else {}
    walls[name] = wall
    walls_path.write_text(json.dumps(walls, indent=1) + "\n")
    if cfg.experiment == "exp2":
        plot_traces(results, cfg.out / f"fig6_traces_55N_{cfg.controller}.png")
    return write_report(cfg.out, walls)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = EvalConfig(
        experiment=args.experiment,
        controller=args.controller,
        out=args.out,
        bundle=args.bundle,
        trials=args.trials,
        jobs=args.jobs,
        quick=args.quick,
    )
    try:
        path = run(cfg, progress=not args.no_progress)
    except ShsError as exc:
        print(f"shs-eval: error: {exc}", file=sys.stderr)
        return 2
    print(f"shs-eval: report written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
