"""Run one of the tools/ benchmarks on an earlier revision and on this tree, alternately.

A regression check that survives a noisy machine: both trees are measured in the same minutes,
round after round, and the table gives each metric's median per tree and their ratio.

    python tools/bench_against.py 1055769 bench_safety --rounds 3 -- --duration 20 --repeat 5

The earlier revision is checked out into a temporary git worktree and imported ahead of this
tree's editable install (PYTHONPATH), so both run in the same venv with the same libraries.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]


def flatten(data: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves by dotted path; a list of runs becomes the median of each leaf."""
    if isinstance(data, dict):
        if "median" in data and isinstance(data["median"], dict):
            return flatten(data["median"], prefix)
        out: dict[str, float] = {}
        for k, v in data.items():
            if k in ("machine",):
                continue
            out.update(flatten(v, f"{prefix}{k}."))
        return out
    if isinstance(data, list) and data and all(isinstance(x, dict) for x in data):
        runs = [flatten(x, prefix) for x in data]
        return {k: statistics.median(r[k] for r in runs if k in r) for k in runs[0]}
    if isinstance(data, int | float) and not isinstance(data, bool):
        return {prefix.rstrip("."): float(data)}
    return {}


def run(tree: Path, bench: str, args: list[str], pythonpath: str | None) -> dict[str, float]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run(
        [sys.executable, str(tree / "tools" / f"{bench}.py"), *args, "--json"],
        cwd=tree, env=env, capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    return flatten(json.loads(out[out.index("{") :]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rev", help="the earlier revision (commit, tag, branch)")
    ap.add_argument("bench", help="benchmark script in tools/ without .py, e.g. bench_runner")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=[], help="metrics to show (substrings of their paths)")
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    a = ap.parse_args(argv[:cut])
    bench_args = argv[cut + 1 :]  # after "--": the benchmark's own arguments
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(base), a.rev], cwd=REPO, check=True)
        try:
            results: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
            loads: dict[str, list[float]] = {"base": [], "this": []}
            for i in range(a.rounds):
                for name, tree, path in (("base", base, str(base)), ("this", REPO, None)):
                    loads[name].append(os.getloadavg()[0])
                    results[name].append(run(tree, a.bench, bench_args, path))
                print(f"round {i + 1}/{a.rounds} done", file=sys.stderr)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO, check=False)
    print(f"{a.bench} {' '.join(bench_args)}: {a.rev} vs this tree, {a.rounds} alternating rounds")
    rounded = {k: [round(x, 2) for x in v] for k, v in loads.items()}
    print(f"load average (1 min) base {rounded['base']}, this {rounded['this']}")
    print(f"{'metric':48s} {'base':>10s} {'this':>10s} {'ratio':>7s}")
    for key in results["base"][0]:
        if a.only and not any(s in key for s in a.only):
            continue
        if not all(key in r for r in results["this"]):
            continue
        b = statistics.median(r[key] for r in results["base"])
        t = statistics.median(r[key] for r in results["this"])
        ratio = f"{t / b:7.3f}" if b else "      -"
        print(f"{key:48s} {b:10.3f} {t:10.3f} {ratio}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
