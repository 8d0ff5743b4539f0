"""`shs-eval`: the paper's experiments in the lockstep sim.

    shs-eval exp1 --controller bracing --out results/          # Exp. 1, 5 positions x 3 trials
    shs-eval exp2 --controller generic --out results/          # Exp. 2, 5 forces x 3 trials
    shs-eval transfer --controller bracing --out results/      # T2/T3 at 10-55 N
    shs-eval report --out results/                             # re-render report.md + plots
    shs-eval exp2 --task-friction 0.45 --out results/          # a friction sweep point (its own table)
    shs-eval report --out results/ --baseline docs/results/before_issue13   # an earlier run beside
    shs-eval exp2 --executor ray --address ray://127.0.0.1:10001 --out results/   # trials on a Ray cluster

Executors (`shs_runtime.eval.executors`): `--executor local` (the default) runs `--jobs` sim
processes on this machine; `--executor ray --address ADDR` runs one Ray task per trial on the
cluster whose head is at ADDR (`ray://HOST:PORT`, its client server, or `HOST:PORT`, its GCS;
the `[cluster]` extra), as many at once as the cluster has CPUs. The results are the same
for the same seeds wherever the trials run. Ray's ports are open to anyone who can reach
them and hold the cluster's token: bind the head to loopback or keep it on a trusted network
(docs/experiments.md, "Running the experiments on a Ray cluster").

Each run writes ``<exp>_<controller>.json/.csv`` (``<exp>_<controller>_mu<MU>`` with
``--task-friction``: the report's friction sweep) and re-renders ``report.md`` and the PNG plots
from every table in the output directory (so running several controllers into one directory
builds up the comparison, with the Generic-vs-SHS statistics once both are there).
`--baseline DIR` shows another results directory's tables beside, its controllers labelled
``<controller> (<label>)``.

Calibration: every trial measures the surfaces its controller uses first (the surface probe in
a sim episode of its own, with the trial's randomised placement; `TrialSpec.calibrate`), so
the controller is told what the robot measured at that trial's stance; a failed calibration is
a failed trial, recorded in the tables. `--no-calibrate` tells every controller the nominal
geometry instead (the placement error is then its calibration residual). There is no
`--calibration FILE`: a calibration holds only at the stance it was measured at, and each
trial stands elsewhere (+-5 mm, +-0.01 rad); a stored file is for a single run at its own
stance (`shs-run --calibration FILE`).

Exit codes (the rule of every SHS command): 0 the experiment ran and the report is written
(falls and failed trials are results, recorded in the tables, not a failure of the command);
2 bad input or an unavailable backend: a bad argument (argparse, or a value out of its range:
one `shs-eval: error: argument: key '--KEY': ...` line), an unreadable or malformed file (a
result table, ``wall_times.json``, a policy bundle; the line names the file and the key), an
output directory that can not be written, a backend that fails, `--executor ray` without
Ray installed (the line says `pip install -e '.[cluster]'`), or an `--address` that is
malformed, where no Ray head answers or that Ray refuses (a missing or wrong token; within
seconds, bounded by the address checks and Ray's own timeouts; the line names `--address`,
what was expected and what was found). Never a traceback for those. (shs-eval has no exit 1.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from hal.errors import ConfigError, ShsError
from hal.schema import MaxLen, Range, from_dict, parse_json, read_text, require
from shs_runtime.eval.executors import EXECUTORS, ExecutorName, make_executor, parse_address
from shs_runtime.eval.experiments import CONTROLLERS, exp_specs, run_many
from shs_runtime.eval.report import plot_traces, write_report, write_tables

EXIT_OK, EXIT_INPUT = 0, 2


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """What one `shs-eval` invocation runs (built from the arguments by `hal.schema.from_dict`)."""

    experiment: Literal["exp1", "exp2", "transfer", "report"]
    controller: Literal["bracing", "generic", "modular", "policy"] = "bracing"
    out: str = "shs_eval_results"
    """Output directory."""
    bundle: str | None = None
    """Policy bundle directory (`controller` "policy" only)."""
    trials: Annotated[int, Range(1, 100)] = 3
    """Trials per condition (sets the work: each trial is a sim run of up to a minute)."""
    jobs: Annotated[int, Range(1, 64)] = 2
    """Parallel sim processes (`executor` "local"; on Ray the cluster's CPUs decide)."""
    executor: ExecutorName = "local"
    """Where the trials run: "local" processes or tasks on a Ray cluster ("ray", needs `address`)."""
    address: str | None = None
    """The Ray head (`executor` "ray" only): ``ray://HOST:PORT`` (client server) or ``HOST:PORT`` (GCS)."""
    quick: bool = False
    """Shorter version (C only / two forces, one trial) for smoke tests."""
    calibrate: bool = True
    """Measure the surfaces before every trial (False: the controllers are told the nominal geometry)."""
    task_friction: Annotated[float, Range(0.0, 3.0, lo_open=True)] | None = None
    """Task-surface friction coefficient before the per-trial randomisation (None: the scene's
    0.3); the controllers keep their nominal friction model (a friction sweep)."""
    baseline: str | None = None
    """Another results directory shown beside these results in the report (e.g. the committed
    `docs/results/before_issue13`)."""
    baseline_label: Annotated[str, MaxLen(64)] | None = None
    """The baseline's name in the report's tables (default: its directory's name)."""

    def validate(self, source: str) -> None:
        out = Path(self.out)
        require(
            not out.exists() or out.is_dir(),
            "not a directory",
            source=source,
            key="out",
            expected="an output directory",
            found=self.out,
        )
        if self.baseline is not None:
            base = Path(self.baseline)
            require(
                base.is_dir() and (any(base.glob("exp*_*.json")) or any(base.glob("transfer_*.json"))),
                "no result tables in the baseline directory",
                source=source,
                key="baseline",
                expected="a directory with shs-eval result tables (<experiment>_<controller>.json)",
                found=self.baseline,
            )
        require(
            self.baseline_label is None or self.baseline is not None,
            "--baseline-label names a --baseline",
            source=source,
            key="baseline_label",
            expected="--baseline DIR with it",
            found=self.baseline_label,
        )
        if self.executor == "ray":
            require(
                self.address is not None,
                "--executor ray needs the address of a Ray head",
                source=source,
                key="address",
                expected="ray://HOST:PORT or HOST:PORT",
            )
            parse_address(self.address or "")
        else:
            require(
                self.address is None,
                "--address is for --executor ray",
                source=source,
                key="address",
                expected="no --address with --executor local",
                found=self.address,
            )
        if self.controller == "policy":
            from policies.bundle import SHIPPED_BUNDLE, shipped_bundle

            require(
                self.bundle is not None or shipped_bundle() is not None,
                "--controller policy needs a bundle (the shipped one is not installed)",
                source=source,
                key="bundle",
                expected="a policy bundle directory",
                found=str(SHIPPED_BUNDLE),
            )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shs-eval", description="Run the paper's experiments in the lockstep sim.")
    p.add_argument("experiment", choices=("exp1", "exp2", "transfer", "report"))
    p.add_argument("--controller", choices=CONTROLLERS, default="bracing")
    p.add_argument("--bundle", help="policy bundle directory (--controller policy; default: the shipped one)")
    p.add_argument("--out", type=Path, default=Path("shs_eval_results"), help="output directory")
    p.add_argument("--trials", type=int, default=3, help="trials per condition (default 3)")
    p.add_argument("--jobs", type=int, default=2, help="parallel sim processes (default 2; --executor local)")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the trials run: local processes (default) or a Ray cluster (the [cluster] extra)")
    p.add_argument("--address", help="the Ray head, ray://HOST:PORT or HOST:PORT (--executor ray)")
    p.add_argument("--quick", action="store_true", help="short smoke-test version")
    p.add_argument("--no-calibrate", dest="calibrate", action="store_false",
                   help="tell the controllers the nominal surface geometry instead of measuring it before each trial")
    p.add_argument("--task-friction", type=float, metavar="MU",
                   help="task-surface friction before randomisation (default: the scene's 0.3)")
    p.add_argument("--baseline", type=Path, metavar="DIR",
                   help="another results directory to show beside these in the report")
    p.add_argument("--baseline-label", metavar="NAME", help="the baseline's name in the tables (default: DIR's name)")
    p.add_argument("--no-progress", action="store_true")
    return p


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """The `EvalConfig` of parsed arguments; a refused value names its option (`--trials`)."""
    data: dict[str, Any] = {
        "experiment": args.experiment,
        "controller": args.controller,
        "out": str(args.out),
        "bundle": args.bundle,
        "trials": args.trials,
        "jobs": args.jobs,
        "executor": args.executor,
        "address": args.address,
        "quick": args.quick,
        "calibrate": args.calibrate,
        "task_friction": args.task_friction,
        "baseline": None if args.baseline is None else str(args.baseline),
        "baseline_label": args.baseline_label,
    }
    try:
        return from_dict(EvalConfig, data, source="argument")
    except ConfigError as exc:
        named = exc.key and exc.key != "experiment" and not exc.key.startswith("--")
        key = f"--{exc.key.replace('_', '-')}" if named and exc.key else exc.key
        raise ConfigError(exc.message, source="argument", key=key, expected=exc.expected, found=exc.found) from exc


def load_wall_times(path: Path) -> dict[str, float]:
    """``wall_times.json`` (experiment name -> wall time [s]); {} when there is none."""
    if not path.exists():
        return {}
    data = parse_json(read_text(path, what="wall-time table"), str(path))
    require(isinstance(data, dict), "expected a JSON object", source=str(path), key="(top level)", found=data)
    out: dict[str, float] = {}
    for k, v in data.items():
        require(
            isinstance(v, int | float) and not isinstance(v, bool) and v >= 0,
            "expected a wall time [s]",
            source=str(path),
            key=k,
            expected="a number >= 0",
            found=v,
        )
        out[k] = float(v)
    return out


def run(cfg: EvalConfig, progress: bool = True) -> Path:
    """Run one experiment for one controller; returns the report path."""
    out = Path(cfg.out)
    if cfg.experiment == "report":
        require(
            out.is_dir(),
            "no results directory",
            source="argument",
            key="--out",
            found=cfg.out,
            expected="a directory written by shs-eval",
        )
        return write_report(out, load_wall_times(out / "wall_times.json"), **_baseline(cfg))
    walls_path = out / "wall_times.json"
    walls = load_wall_times(walls_path)  # refused before the runs, not after them
    bundle = cfg.bundle
    if cfg.controller == "policy":
        from policies.bundle import SHIPPED_BUNDLE, load_bundle

        bundle = bundle or str(SHIPPED_BUNDLE)  # the shipped one (validated as installed)
        load_bundle(bundle)  # a bad bundle is refused here, not in every trial
    kw: dict[str, object] = {}
    if cfg.quick:
        kw = {"positions": ("C",)} if cfg.experiment == "exp1" else {"forces": (25.0,)}
    # A Ray worker's working directory is not ours: it is told the bundle's absolute path.
    if bundle is not None and cfg.executor == "ray":
        bundle = str(Path(bundle).resolve())
    specs = exp_specs(
        cfg.experiment, cfg.controller, trials=cfg.trials, bundle=bundle, calibrate=cfg.calibrate,
        task_friction=cfg.task_friction, **kw  # type: ignore[arg-type]
    )
    # Connected (a bad --address refused) before the first trial and before anything is written.
    with closing(make_executor(cfg.executor, jobs=cfg.jobs, address=cfg.address)) as executor:
        t0 = time.perf_counter()
        results = run_many(specs, progress=progress, executor=executor)
        wall = time.perf_counter() - t0
    name = table_name(cfg)
    write_tables(results, out, name)
    walls[name] = wall
    walls_path.write_text(json.dumps(walls, indent=1) + "\n")
    if cfg.experiment == "exp2":
        plot_traces(results, out / f"fig6_traces_55N_{cfg.controller}.png")
    return write_report(out, walls, **_baseline(cfg))


def table_name(cfg: EvalConfig) -> str:
    """``<experiment>_<controller>``, and ``_mu<MU>`` for a friction sweep point: its own
    table, so it does not replace the run at the scene's friction."""
    mu = "" if cfg.task_friction is None else f"_mu{cfg.task_friction:g}"
    return f"{cfg.experiment}_{cfg.controller}{mu}"


def _baseline(cfg: EvalConfig) -> dict[str, Any]:
    return {"baseline": None if cfg.baseline is None else Path(cfg.baseline), "baseline_label": cfg.baseline_label}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        path = run(cfg, progress=not args.no_progress)
    except ShsError as exc:
        print(f"shs-eval: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:  # e.g. the output directory can not be written
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"shs-eval: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    print(f"shs-eval: report written to {path}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
