"""`shs-dashboard`: watch a run in Rerun, live from the Zenoh telemetry or from a recording.

    shs-dashboard                                   # live from tcp/127.0.0.1:7447, native viewer
    shs-dashboard --web                             # live, Rerun's web viewer on http://localhost:9090
    shs-dashboard --connect tcp/192.168.123.10:7447 --robot-id g1 --save live.rrd
    shs-dashboard --recording run.mcap --save out.rrd  # offline: a recording into a Rerun file
    shs-dashboard --recording run.mcap --web           # offline, then serve it until Ctrl-C

The dashboard only subscribes (it declares no Zenoh publisher): it can not affect the robot.
Exit codes: 0 done; 2 bad input (a flag, the recording) or no viewer possible (no display and
neither --save nor --web), with one `shs-dashboard: error:` line.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path

from hal.errors import ConfigError, ShsError
from hal.schema import arg_type
from hal.zenoh_config import parse_endpoint
from shs_runtime.dashboard.app import (
    DEFAULT_ENDPOINT,
    DashboardConfig,
    LiveDashboard,
    RunStats,
    lower_priority,
    open_outputs,
    run_offline,
)
from shs_runtime.dashboard.sources import check_robot_id

PROG = "shs-dashboard"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Watch an SHS run in Rerun: live (Zenoh) or a recording.")
    src = p.add_argument_group("source (one of)")
    src.add_argument("--recording", type=Path, metavar="FILE", help="offline: an MCAP recording (shs-run --record)")
    src.add_argument(
        "--connect", metavar="ENDPOINT", help=f"live: the Zenoh endpoint of the telemetry (default: {DEFAULT_ENDPOINT})"
    )
    src.add_argument("--robot-id", metavar="ID", help="live: subscribe shs/<ID>/** (default: the first robot heard)")
    out = p.add_argument_group("output (default: spawn the native viewer)")
    out.add_argument("--save", type=Path, metavar="OUT.rrd", help="write the Rerun recording to this file")
    out.add_argument("--web", action="store_true", help="serve Rerun's web viewer (loopback unless --bind)")
    out.add_argument(
        "--web-port",
        type=arg_type(DashboardConfig, "web_port"),
        metavar="N",
        help="web viewer HTTP port (default: 9090)",
    )
    out.add_argument(
        "--grpc-port",
        type=arg_type(DashboardConfig, "grpc_port"),
        metavar="N",
        help="Rerun data server port the viewers connect to (default: 9876)",
    )
    out.add_argument("--bind", metavar="ADDR", help="address the web viewer listens on (default: 127.0.0.1)")
    v = p.add_argument_group("view")
    v.add_argument(
        "--meshes", type=Path, metavar="DIR", help="visual meshes <body>.stl|.obj (default: collision shapes)"
    )
    v.add_argument(
        "--working-side", choices=("left", "right"), help="the working hand (default: the run's, else right)"
    )
    v.add_argument(
        "--render-hz", type=arg_type(DashboardConfig, "render_hz"), metavar="HZ", help="3D frame rate (default: 30)"
    )
    v.add_argument(
        "--batch",
        type=arg_type(DashboardConfig, "batch_s"),
        metavar="S",
        help="send to the viewer in batches of this long [s] (default: 0.5; raise it if the viewer lags)",
    )
    v.add_argument(
        "--stale-after",
        type=arg_type(DashboardConfig, "stale_after_s"),
        metavar="S",
        help="live: STREAM STOPPED after this long without data [s] (default: 0.5)",
    )
    v.add_argument(
        "--nice",
        type=arg_type(DashboardConfig, "niceness"),
        metavar="N",
        help="lower the CPU priority by N (default: 10, so that a runtime on this machine keeps its CPU)",
    )
    v.add_argument(
        "--duration",
        type=arg_type(DashboardConfig, "duration_s"),
        metavar="S",
        help="live: stop after this long [s]; offline with --web: serve this long (default: until Ctrl-C)",
    )
    return p


def resolve_config(args: argparse.Namespace) -> DashboardConfig:
    """The flags as a `DashboardConfig`; refuses contradictions and bad paths (ConfigError)."""
    live_flags = [f for f, v in (("--connect", args.connect), ("--robot-id", args.robot_id)) if v is not None]
    if args.recording is not None and live_flags:
        raise ConfigError(
            "a recording is read offline",
            source="argument",
            key=live_flags[0],
            expected="--recording FILE or --connect ENDPOINT, not both",
        )
    cfg = DashboardConfig()
    if args.recording is not None:
        if not args.recording.is_file():
            what = "does not exist" if not args.recording.exists() else "is not a regular file"
            raise ConfigError(f"recording {what}", source=str(args.recording), key="--recording")
        cfg = replace(cfg, recording=str(args.recording))
    if args.connect is not None:
        cfg = replace(cfg, connect=str(parse_endpoint(args.connect, key="--connect")))
    if args.robot_id is not None:
        cfg = replace(cfg, robot_id=check_robot_id(args.robot_id))
    if args.save is not None:
        check_output_path(args.save, "--save")
        cfg = replace(cfg, save=str(args.save))
    if args.meshes is not None:
        if not args.meshes.is_dir():
            raise ConfigError("mesh directory does not exist", source=str(args.meshes), key="--meshes")
        cfg = replace(cfg, meshes=str(args.meshes))
    if args.bind is not None and not args.web:
        raise ConfigError("--bind is for the web viewer", source="argument", key="--bind", expected="with --web")
    given = {
        "web_port": args.web_port,
        "grpc_port": args.grpc_port,
        "bind": args.bind,
        "working_side": args.working_side,
        "render_hz": args.render_hz,
        "stale_after_s": args.stale_after,
        "batch_s": args.batch,
        "niceness": args.nice,
        "duration_s": args.duration,
    }
    cfg = replace(cfg, **{k: v for k, v in given.items() if v is not None})
    cfg = replace(cfg, web=args.web)
    if cfg.web and cfg.web_port == cfg.grpc_port:
        raise ConfigError(
            "the web viewer and its data server need two ports", source="argument", key="--web-port", found=cfg.web_port
        )
    cfg.validate()
    return cfg


def check_output_path(path: Path, key: str) -> None:
    """Refuse an output path that can not become a file, before anything runs."""
    if path.is_dir():
        raise ConfigError("is a directory", source="argument", key=key, expected="a file path", found=str(path))
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(
            "directory does not exist", source="argument", key=key, expected="an existing directory", found=str(parent)
        )


def _report(stats: RunStats, what: str) -> None:
    extra = "".join(
        f", {n} {label}"
        for n, label in (
            (stats.malformed, "malformed"),
            (stats.skipped, "skipped"),
            (stats.dropped, "dropped"),
            (stats.stopped_banners, "stream stops"),
        )
        if n
    )
    cpu = 100.0 * stats.cpu_s / stats.wall_s if stats.wall_s > 0 else 0.0
    print(
        f"{PROG}: {what}: {stats.messages} messages in {stats.wall_s:.1f} s ({stats.rate:.0f} msg/s, "
        f"CPU {cpu:.0f}% of a core), {stats.frames} 3D frames{extra}",
        file=sys.stderr,
    )
    if stats.truncated:
        print(f"{PROG}: warning: the recording ends early ({stats.truncated}); read up to there", file=sys.stderr)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM stops like Ctrl-C: flush, close the viewer child, exit 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    outputs = None
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        cfg = resolve_config(args)
        outputs = open_outputs(cfg)
        lower_priority(cfg.niceness)  # after every refusal: a refused start changes nothing
        if outputs.viewer_url:
            print(f"{PROG}: web viewer at {outputs.viewer_url}", file=sys.stderr, flush=True)
        if cfg.recording is not None:
            stats = run_offline(cfg, outputs)
            _report(stats, str(cfg.recording))
            if cfg.save is not None:
                print(f"{PROG}: wrote {cfg.save}", file=sys.stderr)
            if cfg.web:
                print(f"{PROG}: serving until Ctrl-C", file=sys.stderr, flush=True)
                _serve(cfg.duration_s)
            return 0
        live = LiveDashboard(cfg, outputs)
        live.start()
        print(f"{PROG}: subscribed to {live.sub.key} via {cfg.connect} (Ctrl-C stops)", file=sys.stderr, flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            live.wait(cfg.duration_s)
        stats = live.stop()
        _report(stats, f"live {cfg.connect}")
        if live.error is not None:
            print(f"{PROG}: error: the dashboard thread failed: {live.error!r}", file=sys.stderr)
            return 1
        return 0
    except ShsError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        if outputs is not None:
            outputs.close()


def _serve(duration_s: float | None) -> None:
    import time

    deadline = None if duration_s is None else time.monotonic() + duration_s
    with contextlib.suppress(KeyboardInterrupt):
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)


if __name__ == "__main__":
    sys.exit(main())
