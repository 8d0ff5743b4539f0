"""Wire a source, `DashboardLogger` and the Rerun sinks: offline (a recording) or live (Zenoh).

Sinks (any combination): the native viewer (`rerun` spawned; needs a display), the web viewer
(`rerun --serve-web` started as a child process bound to `bind`, loopback by default: the page
and its gRPC data server), and an `.rrd` file. Live, one thread takes messages off the
subscription's queue and logs them; when nothing has arrived for `stale_after_s` it shows the
STREAM STOPPED banner, and clears it when data returns.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Annotated

import rerun as rr

from hal.errors import ConfigError, NotAvailableError
from hal.replay.recording import RecordingHeader
from hal.robot.description import Side, default_description
from hal.schema import Range, check_declared, from_dict
from hal.sim.scene import SceneConfig
from shs_runtime.dashboard.blueprint import build_blueprint
from shs_runtime.dashboard.logger import DashboardLogger, LoggerConfig
from shs_runtime.dashboard.model import DisplayModel
from shs_runtime.dashboard.sources import McapRecording, ZenohSubscription

APP_ID = "shs_dashboard"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where `shs-run --telemetry` listens by default."""

Port = Annotated[int, Range(1, 65535)]


@dataclass(frozen=True, kw_only=True)
class DashboardConfig:
    """Everything `shs-dashboard` needs (the CLI's flags)."""

    recording: str | None = None
    """Offline: an MCAP recording of the record. None: live from Zenoh."""
    connect: str = DEFAULT_ENDPOINT
    """Live: the Zenoh endpoint the runtime's telemetry listens on."""
    robot_id: str = "*"
    """Live: the robot whose `shs/<robot_id>/**` to subscribe ("*": the first one heard)."""
    save: str | None = None
    """Write the Rerun recording to this `.rrd` file."""
    web: bool = False
    """Serve Rerun's web viewer (and its data) on `bind`."""
    web_port: Port = 9090
    """HTTP port of the web viewer."""
    grpc_port: Port = 9876
    """Port of the Rerun data server the viewers connect to."""
    bind: str = "127.0.0.1"
    """Address the web viewer and its data server listen on (loopback: this machine only)."""
    spawn: bool = True
    """Spawn the native viewer when neither `save` nor `web` is given (needs a display)."""
    meshes: str | None = None
    """Directory of visual meshes named `<body>.stl|.obj` (else the collision primitives)."""
    working_side: Side | None = None
    """The working hand (None: from the recording's metadata, else right)."""
    render_hz: Annotated[float, Range(1.0, 200.0)] = 30.0
    """3D scene and top view frame rate [Hz of run time]."""
    batch_s: Annotated[float, Range(0.05, 5.0)] = 0.5
    """Send to the viewers in batches this long [s]: the live latency it adds. A viewer ingests a
    few large chunks far faster than many small ones: a web viewer without a GPU on two cores fell
    ever further behind the 200 Hz stream at 0.1-0.25 s, and kept up at 1 s."""
    stale_after_s: Annotated[float, Range(0.05, 60.0)] = 0.5
    """Live: show STREAM STOPPED after this long without a message [s]."""
    niceness: Annotated[int, Range(0, 19)] = 10
    """Run at this lower CPU priority (POSIX `nice`), so that a runtime on the same machine (the
    real-time sim) keeps its CPU: the dashboard can fall behind, the loop must not."""
    duration_s: Annotated[float, Range(0.0, 1e7)] | None = None
    """Live: stop after this long [s] (None: until interrupted). Offline web: serve this long."""

    def validate(self, source: str = "argument") -> None:
        check_declared(self, source)


@dataclass
class Outputs:
    """The sinks of a dashboard run, and how to stop what they started."""

    sinks: list[rr.GrpcSink | rr.FileSink] = field(default_factory=list)
    viewer_url: str | None = None
    child: subprocess.Popen[bytes] | None = None
    recordings: list[rr.RecordingStream] = field(default_factory=list)
    """The streams logging to `sinks` (flushed and disconnected before the viewer stops)."""

    def close(self) -> None:
        for rec in self.recordings:
            rec.flush(timeout_sec=10.0)
            rec.disconnect()
        self.recordings.clear()
        if self.child is not None and self.child.poll() is None:
            self.child.terminate()
            try:
                self.child.wait(5.0)
            except subprocess.TimeoutExpired:
                self.child.kill()
                self.child.wait(5.0)
        self.child = None


def has_display() -> bool:
    """Whether a native window can open here (macOS and Windows always; elsewhere X11 or Wayland)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> str:
    """The `rerun` CLI that came with rerun-sdk (its viewer and server)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        path = Path(spec.origin).parent / "rerun"
        if path.is_file():
            return str(path)
    found = shutil.which("rerun")
    if found is None:
        raise NotAvailableError("the rerun viewer executable is missing (reinstall rerun-sdk)")
    return found


def _wait_port(host: str, port: int, timeout: float, child: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if child.poll() is not None:
            raise NotAvailableError(
                f"the Rerun web viewer exited at start (code {child.returncode}); is port {port} in use?"
            )
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise NotAvailableError(f"the Rerun web viewer did not start listening on {host}:{port}")


def _die_with_parent() -> None:
    """In the viewer's child process (Linux): SIGTERM it when the dashboard dies, even by SIGKILL."""
    import ctypes
    import signal

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the viewer binds: TIME_WAIT is no conflict
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def lower_priority(niceness: int) -> None:
    """Lower this process's CPU priority by `niceness` (POSIX; elsewhere nothing)."""
    if niceness and hasattr(os, "nice"):
        os.nice(niceness)


def open_outputs(cfg: DashboardConfig) -> Outputs:
    """Start the viewers the config asks for and return the sinks to log to.

    Raises:
        NotAvailableError: no display for the native viewer, or a viewer could not start.
        ConfigError: a port is taken (named).
    """
    out = Outputs()
    if cfg.web:
        for port, key in ((cfg.web_port, "--web-port"), (cfg.grpc_port, "--grpc-port")):
            if not _port_free(cfg.bind, port):
                raise ConfigError("port in use", source="argument", key=key, expected="a free port", found=port)
        cmd = [
            rerun_executable(),
            "--serve-web",
            "--bind",
            cfg.bind,
            "--port",
            str(cfg.grpc_port),
            "--web-viewer-port",
            str(cfg.web_port),
            "--server-memory-limit",
            "25%",
        ]
        out.child = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,  # noqa: PLW1509 - one prctl, no lock
        )
        _wait_port(cfg.bind, cfg.grpc_port, 15.0, out.child)
        host = "localhost" if cfg.bind in ("127.0.0.1", "::1") else cfg.bind
        grpc = f"rerun+http://{host}:{cfg.grpc_port}/proxy"
        out.sinks.append(rr.GrpcSink(grpc))
        out.viewer_url = (
            f"http://{host}:{cfg.web_port}/?url={grpc.replace(':', '%3A').replace('/', '%2F').replace('+', '%2B')}"
        )
    if cfg.save is not None:
        out.sinks.append(rr.FileSink(Path(cfg.save)))
    if not out.sinks and cfg.spawn:
        if not has_display():
            raise NotAvailableError("no display for the native viewer: use --save FILE.rrd or --web")
        if not _port_free("127.0.0.1", cfg.grpc_port):
            out.sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.grpc_port}/proxy"))  # a viewer is running
        else:
            rr.spawn(port=cfg.grpc_port, connect=False, executable_path=rerun_executable())
            out.sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.grpc_port}/proxy"))
    return out


@dataclass(frozen=True)
class RunFacts:
    """What the dashboard takes from a recording's header (live: nothing, the defaults)."""

    working_side: Side = "right"
    scene: SceneConfig | None = None
    """The run's sim scene (None: not a sim run, or not known)."""
    foot_xy: tuple[float, float] | None = None
    """Where the sim placed the robot's feet midpoint [m]."""
    backend: str = ""

    @classmethod
    def from_header(cls, header: RecordingHeader) -> RunFacts:
        """From `shs.run` and the run configuration; a sim scene that does not read is left out."""
        side: Side = "left" if header.working_side == "left" else "right"
        sim = header.run_config.get("sim") if header.backend == "sim" else None
        scene = foot = None
        if isinstance(sim, dict):
            try:
                scene = from_dict(SceneConfig, sim.get("scene", {}), f"{header.path}: run config", "sim.scene.")
            except ConfigError:
                scene = None
            xy = sim.get("initial_base_xy")
            if isinstance(xy, list) and len(xy) == 2 and all(isinstance(v, int | float) for v in xy):
                foot = (float(xy[0]), float(xy[1]))
        return cls(working_side=side, scene=scene, foot_xy=foot, backend=header.backend)


def make_logger(
    cfg: DashboardConfig, rec: rr.RecordingStream, facts: RunFacts, source: str, live: bool
) -> DashboardLogger:
    if facts.scene is not None:
        scene, label = facts.scene, "the run's sim scene"
    else:
        scene, label = SceneConfig(), "default sim scene, not measured"
    model = DisplayModel(default_description(), mesh_dir=None if cfg.meshes is None else Path(cfg.meshes))
    lcfg = LoggerConfig(
        working_side=cfg.working_side or facts.working_side,
        render_hz=cfg.render_hz,
        flush_s=cfg.batch_s,
        wall_timeline=live,
        source=source,
        offset=None if facts.foot_xy is None else (*facts.foot_xy, 0.0),
        scene=scene,
        scene_label=label,
    )
    return DashboardLogger(rec, model, lcfg)


def _recording_stream(cfg: DashboardConfig, outputs: Outputs, live: bool) -> rr.RecordingStream:
    rec = rr.RecordingStream(APP_ID, batcher_config=rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=cfg.batch_s)))
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.set_sinks(*outputs.sinks, default_blueprint=build_blueprint(live=live))
    outputs.recordings.append(rec)
    return rec


@dataclass
class RunStats:
    """What a dashboard run processed."""

    messages: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    """CPU time of the whole process meanwhile (every thread: Zenoh, Rerun's encoders) [s]."""
    malformed: int = 0
    skipped: int = 0
    dropped: int = 0
    frames: int = 0
    truncated: str | None = None
    stopped_banners: int = 0

    @property
    def rate(self) -> float:
        """Messages per second of wall time."""
        return self.messages / self.wall_s if self.wall_s > 0 else 0.0


def run_offline(cfg: DashboardConfig, outputs: Outputs, *, progress: Callable[[int], None] | None = None) -> RunStats:
    """Log a whole recording (as fast as it can be read), then flush."""
    assert cfg.recording is not None
    path = Path(cfg.recording)
    source = McapRecording(path)
    rec = _recording_stream(cfg, outputs, live=False)
    logger = make_logger(cfg, rec, RunFacts.from_header(source.header), f"recording {path.name}", live=False)
    logger.log_static()
    stats = RunStats()
    t0, c0 = time.perf_counter(), time.process_time()
    for channel, msg in source.messages():
        logger.handle(channel, msg, wall=0.0)
        stats.messages += 1
        if progress is not None and stats.messages % 5000 == 0:
            progress(stats.messages)
    logger.close()
    if source.truncated:
        logger.rec.log("events", rr.TextLog(f"recording ends early: {source.truncated}", level="WARN"))
    rec.flush()
    stats.wall_s = time.perf_counter() - t0
    stats.cpu_s = time.process_time() - c0
    stats.malformed = logger.malformed + source.malformed
    stats.skipped = logger.unknown
    stats.frames = logger.frames
    stats.truncated = source.truncated
    return stats


class LiveDashboard:
    """A Zenoh subscription feeding a `DashboardLogger` on its own thread.

    Args:
        cfg: the dashboard config (endpoint, robot id, staleness).
        outputs: the Rerun sinks.
    """

    def __init__(self, cfg: DashboardConfig, outputs: Outputs) -> None:
        self.cfg = cfg
        self.sub = ZenohSubscription(cfg.connect, cfg.robot_id)
        self.rec = _recording_stream(cfg, outputs, live=True)
        self.logger = make_logger(cfg, self.rec, RunFacts(), f"live {cfg.connect}", live=True)
        self.stats = RunStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dashboard", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self.logger.log_static()
        self.sub.open()
        self._t0, self._c0 = time.perf_counter(), time.process_time()
        self._thread.start()

    def _loop(self) -> None:
        lg, sub, stale = self.logger, self.sub, self.cfg.stale_after_s
        last = time.monotonic()
        try:
            while not self._stop.is_set():
                got = sub.get(timeout=min(0.05, stale / 4))
                now = time.monotonic()
                if got is None:
                    if now - last > stale and not lg.stopped and self.stats.messages > 0:
                        lg.stream_stopped(now - last)
                        self.stats.stopped_banners += 1
                    lg.flush()
                    continue
                (channel, msg), wall = got
                last = now
                lg.handle(channel, msg, wall=wall)
                self.stats.messages += 1
        except BaseException as exc:  # reported by stop(); the robot is unaffected either way
            self.error = exc
            raise

    def stop(self) -> RunStats:
        self._stop.set()
        self._thread.join(5.0)
        self.logger.close()
        self.sub.close()
        self.rec.flush()
        s = self.stats
        s.wall_s = time.perf_counter() - self._t0
        s.cpu_s = time.process_time() - self._c0
        s.malformed = self.logger.malformed + self.sub.malformed
        s.skipped = self.sub.ignored + self.logger.unknown
        s.dropped = self.sub.dropped
        s.frames = self.logger.frames
        return s

    def wait(self, duration_s: float | None) -> None:
        """Block until `duration_s` [s] passed (None: until interrupted) or the thread died."""
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while self._thread.is_alive() and (deadline is None or time.monotonic() < deadline):
            time.sleep(0.1)
