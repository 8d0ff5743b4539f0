"""The README's dashboard screenshot: a live sim run watched in Rerun's web viewer, headless.

Runs what the README shows, on loopback ports of its own:

    shs-run --backend sim --telemetry --telemetry-endpoint tcp/127.0.0.1:PORT --duration 24
    shs-dashboard --connect tcp/127.0.0.1:PORT --web

opens the web viewer in headless Chromium (`web_screenshot.py`) while the run goes on, captures
it during the braced push, and again after the run has ended (the STREAM STOPPED banner).

    python tools/dashboard_screenshot.py --out docs/dashboard.png --stopped-out docs/dashboard_stopped.png
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import web_screenshot as shot


def status_ink(png: bytes) -> float:
    """Dark pixels in the status panel (top left): the STREAM STOPPED banner is a large heading."""
    import io

    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("L")
    w, h = img.size
    crop = img.crop((0, int(0.055 * h), int(0.41 * w), int(0.11 * h)))
    return sum(1 for p in crop.getdata() if p < 110) / (crop.width * crop.height)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("docs/dashboard.png"))
    p.add_argument("--stopped-out", type=Path, help="also capture the STREAM STOPPED banner here")
    p.add_argument("--seconds", type=float, default=24.0, help="run time [s] (real time)")
    p.add_argument("--at", type=float, default=21.0, help="capture at about this run time [s] (the push starts ~11 s)")
    p.add_argument("--open-at", type=float, default=8.0, help="open the viewer at this run time [s]")
    p.add_argument("--batch", type=float, default=1.0, help="shs-dashboard --batch (a viewer without a GPU needs ~1 s)")
    p.add_argument("--catch-up", type=float, default=40.0, help="keep capturing this long after the run [s]")
    p.add_argument("--zenoh-port", type=int, default=17447)
    p.add_argument("--web-port", type=int, default=19090)
    p.add_argument("--grpc-port", type=int, default=19876)
    args = p.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{args.zenoh_port}"
    py = sys.executable
    dash = subprocess.Popen(
        [py, "-m", "shs_runtime.dashboard.cli", "--connect", endpoint, "--web", "--web-port", str(args.web_port),
         "--grpc-port", str(args.grpc_port), "--batch", str(args.batch)],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    run = browser = None
    try:
        assert dash.stderr is not None
        line = dash.stderr.readline()
        if "web viewer at" not in line:
            raise SystemExit(f"dashboard did not start: {line}")
        url = line.split("web viewer at", 1)[1].strip()
        run = subprocess.Popen(
            [py, "-m", "shs_runtime.cli.run", "--backend", "sim", "--telemetry", "--telemetry-endpoint", endpoint,
             "--duration", str(args.seconds), "--quiet", "--no-keyboard"],
            stdin=subprocess.DEVNULL,
        )  # fmt: skip
        t0 = time.monotonic() + 2.0  # about when the run's tick 0 is published (imports, model build)
        time.sleep(max(0.0, args.open_at - (time.monotonic() - t0)))
        browser = shot.Browser(nice=19)  # the real-time sim keeps its CPU
        browser.open(url)
        time.sleep(max(0.0, args.at - (time.monotonic() - t0)))
        shots = [browser.screenshot()]
        run.wait(timeout=args.seconds + 60)
        # A viewer without a GPU (and niced) lags the stream; it catches up after the run. Keep
        # capturing: the last capture shows the STREAM STOPPED banner, the one before the banner
        # appeared shows the end of the run still streaming.
        deadline = time.monotonic() + args.catch_up
        while time.monotonic() < deadline:
            time.sleep(2.0)
            shots.append(browser.screenshot())
        banner = status_ink(shots[-1])
        live = [png for png in shots if abs(status_ink(png) - banner) > 0.2 * banner]
        png = live[-1] if live else shots[0]
        args.out.write_bytes(png)
        print(f"wrote {args.out}: {shot.image_stats(png)}")
        if args.stopped_out is not None:
            args.stopped_out.write_bytes(shots[-1])
            print(f"wrote {args.stopped_out}: {shot.image_stats(shots[-1])}")
    finally:
        if browser is not None:
            browser.close()
        if run is not None and run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.wait(30)
        dash.send_signal(signal.SIGTERM)
        try:
            _, err = dash.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            dash.kill()
            _, err = dash.communicate()
        print(err, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
