"""`shs-train`: train the SHS-143 dual policy by DAgger from the bracing controller, export a bundle.

    shs-train --out policies/data/shs_t1_dual [--jobs 2] [--rounds N] [--seed S] [--work DIR]
    shs-train --out /tmp/b --quick          # the pipeline test: tiny data, one round, export, 2 s check

Exit codes: 0 a bundle was written and `shs-policy check` passed; 1 it was written but the
check failed; 2 bad arguments (before anything runs).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # the sim workers: one thread each (they inherit this)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from hal.errors import ShsError  # noqa: E402
from shs_runtime.cli import bounded_int  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="shs-train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="bundle directory to write (replaced)")
    ap.add_argument("--work", type=Path, default=None,
                    help="data, checkpoints, per-round bundles (default out/train/<name of --out>)")
    ap.add_argument("--quick", action="store_true", help="pipeline test: tiny data, one round, no quality")
    ap.add_argument("--jobs", type=bounded_int(1, 64), default=2, help="parallel sim processes (default 2)")
    ap.add_argument("--rounds", type=bounded_int(1, 50), default=None, help="DAgger rounds (default 7; --quick 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=bounded_int(1, 100_000), nargs="+", default=None,
                    help="episodes of round 0, then of each later round (default 140 80)")
    ap.add_argument("--regions", type=bounded_int(0, 200), default=None,
                    help="generated task regions (default 40; 0: T1 only)")
    ap.add_argument("--epochs", type=bounded_int(1, 10_000), nargs="+", default=None,
                    help="fit epochs after round 0, then after each later round (default 60 20)")
    ap.add_argument("--fit-minutes", type=float, default=None, help="longest fit per round [min] (default 4)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the training in --work (its data and last checkpoint) up to --rounds")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from shs_runtime.train.dagger import TrainConfig, train

    work = args.work or Path("out") / "train" / args.out.name
    if args.quick:
        cfg = TrainConfig.quick_config(args.out, work, jobs=args.jobs, seed=args.seed)
    else:
        cfg = TrainConfig(out=args.out, work=work, jobs=args.jobs, seed=args.seed)
    changes: dict[str, object] = {"progress": not args.no_progress, "resume": args.resume}
    if args.rounds is not None:
        changes["rounds"] = args.rounds
    if args.episodes is not None:
        changes["episodes"] = tuple(args.episodes)
    if args.epochs is not None:
        changes["epochs"] = tuple(args.epochs)
    if args.fit_minutes is not None:
        changes["fit_minutes"] = args.fit_minutes
    if args.regions is not None:
        changes["regions"] = args.regions
    cfg = dataclasses.replace(cfg, **changes)  # type: ignore[arg-type]
    try:
        log = train(cfg)
    except ShsError as exc:
        print(f"shs-train: error: {exc}", file=sys.stderr)
        return 2
    chk = log["check"]
    print(f"shs-train: bundle {cfg.out} ({log['bundle_bytes'] / 1e6:.2f} MB), round {log['chosen_round']} of "
          f"{cfg.rounds}, {log['wall_s'] / 60:.1f} min; shs-policy check {'ok' if chk['ok'] else 'FAILED'}"
          + ("" if chk["ok"] else f": {'; '.join(chk['problems'])}"))
    return 0 if chk["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
