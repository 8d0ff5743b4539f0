"""Write an untrained SHS dual-policy bundle (random 256-256-128 ELU MLPs) for tests and demos.

    python tools/make_synthetic_bundle.py /tmp/synthetic            # manifest + metadata
    python tools/make_synthetic_bundle.py /tmp/s --baked             # normaliser in the graph
    python tools/make_synthetic_bundle.py /tmp/s --no-manifest       # contract only in metadata
    shs-run --backend sim --controller policy --bundle /tmp/synthetic

The actions are small (last layer scaled by --out-gain), so q* stays near the knees-bent q0
held with stiff gains: it stands for a while but it is not a trained policy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from policies.export import HIDDEN, make_synthetic_bundle


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("directory", type=Path, help="bundle directory to write (created)")
    ap.add_argument("--seed", type=int, default=0, help="weight seed")
    ap.add_argument("--hidden", type=int, nargs="+", default=list(HIDDEN), help="hidden layer sizes")
    ap.add_argument("--out-gain", type=float, default=0.01, help="scale of the output layer (0: zero actions)")
    ap.add_argument("--working-side", choices=("left", "right"), default="right")
    ap.add_argument("--baked", action="store_true", help="normaliser inside the ONNX graphs")
    ap.add_argument("--no-metadata", action="store_true", help="do not stamp the contract into metadata_props")
    ap.add_argument("--no-manifest", action="store_true", help="write only the ONNX files (contract in metadata)")
    args = ap.parse_args(argv)
    if args.no_manifest and args.no_metadata:
        print("make_synthetic_bundle: --no-manifest needs the metadata contract", file=sys.stderr)
        return 2
    path = make_synthetic_bundle(
        args.directory,
        seed=args.seed,
        hidden=args.hidden,
        out_gain=args.out_gain,
        working_side=args.working_side,
        baked=args.baked,
        embed_contract=not args.no_metadata,
        write_manifest=not args.no_manifest,
    )
    print(f"wrote {path}: " + ", ".join(sorted(p.name for p in path.iterdir())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
