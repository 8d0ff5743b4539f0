"""How many record messages per second the dashboard sustains (offline: as fast as it can).

The live stream of a 200 Hz run is ~490 messages/s (state and command at 200 Hz, control at
50 Hz, safety, timing and truth at 10 Hz): the figure to compare with. Records a run with
`shs-run --record` (or takes one), then logs it with `shs-dashboard`'s logger into an .rrd file
(decoding, FK, the derived signals, Rerun encoding and the file write), `--repeat` times.

    python tools/bench_dashboard.py --seconds 20 --repeat 3
    python tools/bench_dashboard.py --recording run.mcap
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recording", type=Path, help="an MCAP recording (default: record the sim main job)")
    p.add_argument("--seconds", type=float, default=20.0, help="run time to record [s]")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    from shs_runtime.dashboard.app import DashboardConfig, open_outputs, run_offline

    with tempfile.TemporaryDirectory() as tmp:
        rec = args.recording
        if rec is None:
            from shs_runtime.cli.run import main as shs_run

            rec = Path(tmp) / "run.mcap"
            argv_run = ["--backend", "sim", "--duration", str(args.seconds), "--record", str(rec), "--quiet"]
            if shs_run([*argv_run, "--no-keyboard"]) != 0:
                print("the recorded run failed", file=sys.stderr)
        rates = []
        for i in range(args.repeat):
            cfg = DashboardConfig(recording=str(rec), save=os.path.join(tmp, f"out{i}.rrd"))
            outputs = open_outputs(cfg)
            stats = run_offline(cfg, outputs)
            outputs.close()
            rates.append(stats.rate)
            size = Path(cfg.save or "").stat().st_size / 1e6
            print(f"run {i}: {stats.messages} messages in {stats.wall_s:.2f} s = {stats.rate:.0f} msg/s, "
                  f"{stats.frames} 3D frames, {size:.1f} MB rrd")  # fmt: skip
    load = os.getloadavg()[0]
    print(f"median {statistics.median(rates):.0f} msg/s (live 200 Hz stream: ~490 msg/s); load average {load:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
