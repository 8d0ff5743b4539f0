"""`shs-trso`: solve task regions, build the Generic reference, show a configuration.

    shs-trso optimise REGION.yaml --out CONFIG.yaml [--json] [--settings SETTINGS.yaml]
    shs-trso generic DIR --out GENERIC.yaml [--json]
    shs-trso show CONFIG.yaml [--png OUT.png]

Exit codes (the rule of every SHS command):

- 0: success;
- 1: the command ran and its result is a failure: `optimise` solved and the solution violates
  a requirement (the configuration is still written, marked failed, so the violations can be
  inspected; `SupportConfiguration.load` refuses it), or `show` shows such a configuration. A
  failed optimisation is a result, not bad input;
- 2: bad input, nothing was solved: an unreadable or malformed file (region, settings,
  configuration), a refused value, a bad argument (argparse), an output path that can not be
  written, or fewer than two valid configurations for `generic`. One line on stderr,
  `shs-trso: error: FILE: key 'KEY': ...`, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hal.errors import ConfigError, ShsError
from hal.schema import load_config

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2


@dataclass(frozen=True, kw_only=True)
class OptimiseArgs:
    region: Path
    out: Path
    settings: Path | None = None
    json: bool = False
    gradients: Literal["analytic", "finite-difference"] = "analytic"


def _summary(cfg: Any, out: Path) -> dict[str, Any]:
    dg = [s.diagnostics for s in cfg.samples]
    return {
        "status": cfg.status,
        "valid": cfg.valid,
        "violations": [{"term": v.term, "samples": list(v.samples), "message": v.message} for v in cfg.violations],
        "region": cfg.region_name,
        "region_file": cfg.region_file,
        "region_sha256": cfg.region_sha256,
        "out": str(out),
        "solver": {
            "message": cfg.solver.message,
            "exit_mode": cfg.solver.exit_mode,
            "iterations": cfg.solver.iterations,
            "warm_start_iterations": cfg.solver.warm_start_iterations,
            "evaluations": cfg.solver.evaluations,
            "time_s": cfg.solver.time_s,
            "objective": cfg.solver.objective,
        },
        "x_s": [float(v) for v in cfg.x_s],
        "k_star": [float(v) for v in cfg.k_star],
        "max_hand_position_error_m": max(d.hand_position_error for d in dg),
        "max_hand_angle_error_deg": max(d.hand_angle_error_deg for d in dg),
        "min_zmp_margin_m": min(d.zmp_margin for d in dg),
        "max_friction_ground": max(d.friction_ground for d in dg),
        "max_torque_utilisation": max(d.torque_utilisation for d in dg),
        "support_point": [float(v) for v in cfg.support.contact_point],
    }


def cmd_optimise(a: OptimiseArgs) -> int:
    from shs_runtime.trso.optimiser import optimise
    from shs_runtime.trso.plot import diagnostics_table
    from shs_runtime.trso.problem import TrsoSettings
    from shs_runtime.trso.regions import load_region

    region = load_region(a.region)
    settings = load_config(TrsoSettings, a.settings) if a.settings else TrsoSettings()
    _check_out(a.out)  # before a solve that may take minutes
    if not a.json:
        print(f"shs-trso: solving {region.name} ({region.n_samples} samples) from {a.region} ...", flush=True)
    result = optimise(region, settings, gradients=a.gradients)
    cfg = result.configuration
    _make_parent(a.out)
    cfg.save(a.out)
    if a.json:
        print(json.dumps(_summary(cfg, a.out), indent=2))
    else:
        print(diagnostics_table(cfg))
        verdict = "wrote" if cfg.valid else "FAILED; wrote the failed result (marked failed) to"
        print(f"shs-trso: {verdict} {a.out}")
    if not cfg.valid:
        if not a.json:
            print(
                "shs-trso: solve failed: "
                + "; ".join(f"{v.term} (samples {list(v.samples)}): {v.message}" for v in cfg.violations),
                file=sys.stderr,
            )
        return EXIT_FAILED
    return EXIT_OK


def cmd_generic(directory: Path, out: Path, as_json: bool) -> int:
    from shs_runtime.trso.generic import compute_generic, load_configurations

    _check_out(out)
    configs, names, skipped = load_configurations(directory)
    for s in skipped:
        print(f"shs-trso: skipped {s}", file=sys.stderr)
    if len(configs) < 2:
        print(
            f"shs-trso: error: {directory}: need at least 2 valid support configurations, found {len(configs)}",
            file=sys.stderr,
        )
        return EXIT_INPUT
    gen = compute_generic(configs, names)
    _make_parent(out)
    gen.save(out)
    summary = {
        "out": str(out),
        "size": gen.size,
        "medoid": gen.medoid,
        "k_star": [float(v) for v in gen.k_star],
        "d_med_min": float(gen.distances.min()),
        "d_med_median": float(np.median(gen.distances)),
        "d_med_max": float(gen.distances.max()),
        "skipped": skipped,
    }
    if as_json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"shs-trso: Generic reference of {gen.size} configurations: medoid {gen.medoid}; d_med "
            f"min/median/max {summary['d_med_min']:.3f}/{summary['d_med_median']:.3f}/{summary['d_med_max']:.3f} m; "
            f"wrote {out}"
        )
    return EXIT_OK


def cmd_show(config: Path, png: Path | None, region: Path | None) -> int:
    from shs_runtime.trso.plot import diagnostics_table, plot_configuration
    from shs_runtime.trso.regions import load_region
    from shs_runtime.trso.support import SupportConfiguration

    cfg = SupportConfiguration.load(config, allow_invalid=True)
    out = png if png is not None else config.with_suffix(".png")
    _check_out(out, "--png")
    if region is not None:
        load_region(region)  # refused before anything is printed or written
    print(diagnostics_table(cfg))
    _make_parent(out)
    plot_configuration(cfg, out, region)
    print(f"shs-trso: wrote {out}")
    return EXIT_OK if cfg.valid else EXIT_FAILED


def _check_out(out: Path, option: str = "--out") -> None:
    """Refuse an output path that can not be written (before any work; nothing is created)."""
    if out.is_dir():
        raise ConfigError("is a directory", source="argument", key=option, expected="a file path", found=str(out))
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(
            f"cannot create a file under {parent}: not a directory", source="argument", key=option, found=str(out)
        )
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"cannot write into {parent}", source="argument", key=option, found=str(out))


def _make_parent(out: Path) -> None:
    """Create the output's directory (after the inputs were accepted and the work is done)."""
    out.parent.mkdir(parents=True, exist_ok=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shs-trso", description="Task-region support optimiser (TRSO).")
    sub = p.add_subparsers(dest="command", required=True)
    o = sub.add_parser("optimise", help="solve a region file into a support configuration")
    o.add_argument("region", type=Path, help="region YAML (format shs-trso-region/1)")
    o.add_argument("--out", type=Path, required=True, help="support-configuration YAML to write")
    o.add_argument("--settings", type=Path, help="optimiser settings YAML (TrsoSettings; default: built-in)")
    o.add_argument("--json", action="store_true", help="print a JSON summary instead of the table")
    o.add_argument(
        "--gradients",
        choices=("analytic", "finite-difference"),
        default="analytic",
        help="derivatives (finite-difference: the slow baseline)",
    )
    g = sub.add_parser("generic", help="Generic medoid reference of a directory of configurations")
    g.add_argument("directory", type=Path)
    g.add_argument("--out", type=Path, required=True)
    g.add_argument("--json", action="store_true")
    s = sub.add_parser("show", help="diagnostics table and PNG of a configuration")
    s.add_argument("config", type=Path)
    s.add_argument("--png", type=Path, help="PNG to write (default: CONFIG with .png)")
    s.add_argument("--region", type=Path, help="region file (default: the one recorded in CONFIG)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "optimise":
            return cmd_optimise(
                OptimiseArgs(
                    region=args.region, out=args.out, settings=args.settings, json=args.json, gradients=args.gradients
                )
            )
        if args.command == "generic":
            return cmd_generic(args.directory, args.out, args.json)
        return cmd_show(args.config, args.png, args.region)
    except ShsError as exc:
        print(f"shs-trso: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:  # e.g. the output can not be written
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"shs-trso: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":
    sys.exit(main())
