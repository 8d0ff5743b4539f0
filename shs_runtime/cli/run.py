"""`shs-run`: run the SHS runtime on a backend.

    shs-run --backend sim --duration 10 --summary-json out.json
    shs-run --backend sim --realtime --viewer          # watch it (needs a display)
    shs-run --backend sim --config my_run.yaml         # sim/runner settings from YAML
    shs-run --backend sim --safety-config safety.yaml  # safety thresholds from YAML
    shs-run --backend sim --estop-zenoh                # e-stop: any message on shs/control/estop via tcp/127.0.0.1:7448
    shs-run --backend sim --telemetry                  # live telemetry: shs/g1/** on tcp/127.0.0.1:7447
    shs-run --backend g1 --network-interface eth0      # the robot (debug mode, domain 0); see docs/g1_backend.md
    shs-run --backend sim --record run.mcap            # record every tick (or --record DIR/: a timestamped file)
    shs-run --backend replay --recording run.mcap      # replay it through the runner; compare the commands

The CLI is thin: it parses arguments into a `RunConfig`, builds the backend, controller and
runner, runs, prints the summary and exits non-zero on a fault or an error.

While it runs, every safety verdict change is printed as it happens; on a terminal, Enter (or
space / 'e' + Enter) is an e-stop, 'r' + Enter an operator reset, 'q' + Enter a stop.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from hal.backend import Backend, LockstepBackend
from hal.errors import ConfigError, NotAvailableError, ShsError
from hal.g1.config import G1Config
from hal.replay.backend import ReplayBackend
from hal.robot.description import Side
from hal.schema import Range, arg_type, from_dict, load_yaml
from hal.sim.backend import SimBackend, SimConfig
from hal.sim.viewer import SimViewer
from policies.controller import Controller
from policies.dual_policy import SupportReference
from safety.config import load_safety_config
from safety.estop import EStopConfig, KeyboardEStop, ZenohEStop
from shs_runtime.cli.recording import controller_notes, format_replay, plan_replay, repeat_operator, run_info
from shs_runtime.eval.replay import ReplayCheck
from shs_runtime.eval.truth import TruthConfig, TruthSink
from shs_runtime.runner import Runner, RunnerConfig, RunSummary, TaskFn
from shs_runtime.sinks import Sink, TickRecord
from shs_runtime.telemetry.config import TelemetryConfig
from shs_runtime.telemetry.recorder import McapRecorder, format_recording, recording_path

if TYPE_CHECKING:
    from shs_runtime.eval.experiments import MainJob
    from shs_runtime.telemetry.zenoh_sink import ZenohTelemetry

BACKENDS = ("sim", "g1", "replay")
CONTROLLERS = ("bracing", "hold", "policy")


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything `shs-run` needs; the YAML file given with --config has these keys."""

    backend: Literal["sim", "g1", "replay"] = "sim"
    controller: Literal["bracing", "hold", "policy"] = "bracing"
    """bracing (default): the main job, a braced figure-eight at 25 N on T1 (`shs_runtime.eval`)."""
    bundle: str | None = None
    """Policy bundle directory (required with controller policy)."""
    support: str | None = None
    """TRSO support-configuration file giving the policy's k* (default: bundled T1)."""
    duration: Annotated[float, Range(0.0, 86_400.0, lo_open=True)] = 10.0
    """Run time after start [s] (ramp and hold included; at most a day)."""
    sim: SimConfig = field(default_factory=SimConfig)
    g1: G1Config = field(default_factory=G1Config)
    """The G1 over DDS (backend g1): domain, interface, expected robot type, timeouts."""
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    viewer: bool = False
    """Open the interactive MuJoCo viewer (sim only, needs a display; implies real time)."""
    estop: EStopConfig = field(default_factory=EStopConfig)
    """E-stop inputs: the terminal (on by default, only on a tty) and Zenoh (off by default)."""
    truth: TruthConfig = field(default_factory=TruthConfig)
    """Sim ground-truth evaluation (sim only): sampling and the truth-based fall threshold."""
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    """Live telemetry on Zenoh (off by default; on, the sim runs in real time)."""
    record: str | None = None
    """Record the run to this MCAP file, or to a timestamped file in this directory (docs/recording.md)."""
    recording: str | None = None
    """Backend replay: the recording to play (its run configuration is the replay's default)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="shs-run",
        description="Run the SHS runtime: ramp to the standing pose, hold, run the controller.",
    )
    p.add_argument("--backend", choices=BACKENDS, help="robot backend (default: sim)")
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        help="controller in ACTIVE (default: bracing, the braced figure-eight at 25 N on T1)",
    )
    p.add_argument("--bundle", type=Path, help="policy bundle directory (with --controller policy)")
    p.add_argument("--support", type=Path, help="TRSO support configuration for the policy's k* (default: T1)")
    p.add_argument("--duration", type=arg_type(RunConfig, "duration"), help="run time [s] (default: 10)")
    p.add_argument("--config", type=Path, help="YAML file with RunConfig keys (backend, sim, runner...)")
    p.add_argument("--summary-json", type=Path, help="write the run summary as JSON to this file")
    p.add_argument("--realtime", action="store_true", help="sim: advance physics in wall-clock time")
    p.add_argument("--viewer", action="store_true", help="sim: open the MuJoCo viewer (needs a display)")
    p.add_argument("--seed", type=arg_type(SimConfig, "seed"), help="sim: noise seed")
    p.add_argument("--quiet", action="store_true", help="print only errors")
    g = p.add_argument_group("g1")
    g.add_argument("--network-interface", metavar="IF", help="g1: interface facing the robot (eth0; lo for a bridge)")
    g.add_argument("--domain-id", type=arg_type(G1Config, "domain_id"), metavar="N",
                   help="g1: DDS domain (default 0, the robot's)")
    s = p.add_argument_group("safety")
    s.add_argument("--safety-config", type=Path, help="YAML file of safety thresholds (safety/default_safety.yaml)")
    s.add_argument("--no-keyboard", action="store_true", help="do not read e-stop / reset keys from the terminal")
    s.add_argument(
        "--estop-zenoh", action="store_true", help="e-stop on any Zenoh message on --estop-key (off by default)"
    )
    s.add_argument("--estop-key", help="Zenoh key expression of the e-stop (default: shs/control/estop)")
    s.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    s.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="e-stop: Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:7448)")
    t = p.add_argument_group("telemetry")
    t.add_argument("--telemetry", action="store_true",
                   help="publish live telemetry on Zenoh under shs/<robot-id>/<channel> (off by default; "
                        "the sim then runs in real time)")
    t.add_argument("--telemetry-endpoint", action="append", metavar="ENDPOINT",
                   help="listen for telemetry subscribers here (repeatable; default tcp/127.0.0.1:7447)")
    t.add_argument("--robot-id", help="the <robot-id> of the telemetry key expressions (default g1)")
    r = p.add_argument_group("recording and replay")
    r.add_argument("--record", type=Path, metavar="PATH",
                   help="record every tick to this MCAP file, or to a timestamped file in this directory")
    r.add_argument("--recording", type=Path, metavar="FILE",
                   help="replay: the recording to play (its configuration, unless --config/flags override keys)")
    return p


def resolve_config(args: argparse.Namespace) -> RunConfig:
    """Merge the YAML file (if any) and the command-line flags; flags win."""
    cfg = RunConfig()
    if args.config is not None:
        cfg = from_dict(RunConfig, load_yaml(args.config) or {}, source=str(args.config))
    if args.backend is not None:
        cfg = replace(cfg, backend=args.backend)
    if args.controller is not None:
        cfg = replace(cfg, controller=args.controller)
    if args.bundle is not None:
        cfg = replace(cfg, bundle=str(args.bundle))
    if args.support is not None:
        cfg = replace(cfg, support=str(args.support))
    if args.record is not None:
        cfg = replace(cfg, record=str(args.record))
    if args.recording is not None:
        cfg = replace(cfg, recording=str(args.recording))
    if cfg.controller == "policy" and not cfg.bundle:
        from_file = args.controller is None and args.config is not None
        raise ConfigError("--controller policy needs --bundle DIR",
                          source=str(args.config) if from_file else "argument",
                          key="bundle" if from_file else "--bundle", expected="a policy bundle directory")
    if args.duration is not None:
        cfg = replace(cfg, duration=args.duration)
    sim = cfg.sim
    if args.realtime or args.viewer:
        sim = replace(sim, realtime=True)
    if args.seed is not None:
        sim = replace(sim, seed=args.seed)
    g1 = cfg.g1
    if args.network_interface is not None:
        g1 = replace(g1, network_interface=args.network_interface)
    if args.domain_id is not None:
        g1 = replace(g1, domain_id=args.domain_id)
    _validate_flags(g1, {"network_interface": "--network-interface", "domain_id": "--domain-id"}, args.config)
    return _safety_args(replace(cfg, sim=sim, g1=g1, viewer=cfg.viewer or args.viewer), args)


def _validate_flags(section: Any, flags: dict[str, str], config: Path | None) -> None:
    """Validate a config section after the flags were merged; an error names the flag (or the file)."""
    try:
        section.validate("argument")
    except ConfigError as exc:
        field_name = (exc.key or "").split(".")[0].split("[")[0]
        if field_name not in flags:
            raise ConfigError(exc.message, source=str(config) if config else "argument", key=exc.key,
                              expected=exc.expected, found=exc.found) from exc
        raise ConfigError(exc.message, source="argument", key=f"{flags[field_name]} (or {exc.key} in the config)",
                          expected=exc.expected, found=exc.found) from exc


def _safety_args(cfg: RunConfig, args: argparse.Namespace) -> RunConfig:
    """--safety-config and the e-stop flags on top of the config file."""
    runner = cfg.runner
    if args.safety_config is not None:
        runner = replace(runner, safety=load_safety_config(args.safety_config))
    estop = cfg.estop
    if args.no_keyboard:
        estop = replace(estop, keyboard=False)
    z = estop.zenoh
    if args.estop_zenoh:
        z = replace(z, enabled=True)
    if args.estop_key is not None:
        z = replace(z, key=args.estop_key)
    if args.zenoh_connect:
        z = replace(z, connect=tuple(args.zenoh_connect))
    if args.zenoh_listen:
        z = replace(z, listen=tuple(args.zenoh_listen))
    _validate_flags(z, ESTOP_FLAGS, args.config)
    return _telemetry_args(replace(cfg, runner=runner, estop=replace(estop, zenoh=z)), args)


ESTOP_FLAGS = {"key": "--estop-key", "connect": "--zenoh-connect", "listen": "--zenoh-listen"}
TELEMETRY_FLAGS = {"endpoints": "--telemetry-endpoint", "robot_id": "--robot-id"}


def _telemetry_args(cfg: RunConfig, args: argparse.Namespace) -> RunConfig:
    """--telemetry, --telemetry-endpoint and --robot-id on top of the config file."""
    tel = cfg.telemetry
    if args.telemetry:
        tel = replace(tel, enabled=True)
    if args.telemetry_endpoint:
        tel = replace(tel, endpoints=tuple(args.telemetry_endpoint))
    if args.robot_id is not None:
        tel = replace(tel, robot_id=args.robot_id)
    _validate_flags(tel, TELEMETRY_FLAGS, args.config)
    sim = cfg.sim
    if tel.enabled and cfg.backend == "sim":
        sim = replace(sim, realtime=True)  # live telemetry is watched at the robot's pace
    return replace(cfg, telemetry=tel, sim=sim)


def error_keys(flags: dict[str, str], section: str, args: argparse.Namespace) -> tuple[str, dict[str, str]]:
    """(source, keys) naming the fields of `section` in an error found when a session opens: the
    flag when it was given, else the flag and the key of the config file."""
    given = [getattr(args, flag.lstrip("-").replace("-", "_"), None) for flag in flags.values()]
    if args.config is None or any(given):
        keys = {name: flag if value or args.config is None else f"{flag} (or {section}.{name} in the config)"
                for (name, flag), value in zip(flags.items(), given, strict=True)}
        return "argument", keys
    return str(args.config), {name: f"{section}.{name}" for name in flags}


def open_telemetry(
    cfg: RunConfig, backend: Backend, inline: list[Sink], args: argparse.Namespace
) -> ZenohTelemetry | None:
    """The run's Zenoh telemetry when enabled (Zenoh is imported only then), fed the sim truth
    by the run's `TruthSink` if there is one. A bad endpoint is a `ConfigError` naming the flag."""
    if not cfg.telemetry.enabled:
        return None
    from shs_runtime.telemetry.zenoh_sink import ZenohTelemetry

    source, keys = error_keys(TELEMETRY_FLAGS, "telemetry", args)
    truth = next((s for s in inline if isinstance(s, TruthSink)), None)
    lockstep = isinstance(backend, LockstepBackend) and backend.capabilities.supports_lockstep  # the runner's rule
    return ZenohTelemetry(cfg.telemetry, truth=truth, source=source, keys=keys, wall_clock=not lockstep)


def make_backend(cfg: RunConfig) -> Backend:
    if cfg.backend == "sim":
        return SimBackend(cfg.sim)
    if cfg.backend == "g1":
        if cfg.viewer:
            raise ConfigError("the viewer needs --backend sim", source="argument", key="--viewer")
        from hal.g1.backend import G1Backend  # DDS is loaded only when asked for

        return G1Backend(cfg.g1)
    if cfg.backend == "replay":
        if cfg.recording is None:
            raise ConfigError("--backend replay needs --recording FILE", source="argument", key="--recording")
        return ReplayBackend(cfg.recording)
    raise NotAvailableError(f"backend '{cfg.backend}' is not available; available: {', '.join(BACKENDS)}")


def make_controller(cfg: RunConfig) -> tuple[Controller | None, TaskFn | None]:
    """The ACTIVE controller and its task (None, None: the runner's hold).

    Called before the backend is built: a refusal (bundle, geometry) comes before anything opens.

    Raises:
        ConfigError: the task needs surface geometry that this backend does not have (on any
            backend but the sim the scene's geometry is not the robot's surroundings), or the
            bundle does not match the runtime.
        BundleError: the bundle is refused.
    """
    if cfg.controller != "policy":
        return None, None
    if cfg.backend != "sim":
        raise ConfigError(
            "the policy task needs the task and support surface geometry from a calibration file, "
            f"which this build can not load yet; on backend {cfg.backend} the sim scene's geometry is not used",
            source="argument",
            key="--controller",
            expected="--backend sim, or --controller hold",
            found="policy",
        )
    from policies.task import SceneSurfaces, policy_for_scene

    sc, r = cfg.sim.scene, cfg.runner
    surfaces = SceneSurfaces(
        task_center=sc.task_surface.center, task_normal=sc.task_surface.normal,
        support_center=sc.support_surface.center, support_normal=sc.support_surface.normal,
        start_xy=cfg.sim.initial_base_xy, start_yaw=cfg.sim.initial_yaw,
    )
    assert cfg.bundle is not None
    return policy_for_scene(cfg.bundle, surfaces, working_side=sc.working_side,
                            control_dt=r.pd_period * r.control_decimation, pd_period=r.pd_period,
                            support=support_reference(cfg.support, sc.working_side))


def evaluation_sinks(backend: Backend, cfg: RunConfig, job: MainJob | None) -> list[Sink]:
    """Inline evaluation sinks: in the sim, the truth statistics and the main job's results."""
    if not isinstance(backend, SimBackend):
        return []
    sinks: list[Sink] = [TruthSink(backend, cfg.truth)]
    if job is not None:
        sinks.append(job.sink(backend))  # after the truth: its episode criteria use the truth's fall
    return sinks


def support_reference(path: str | None, working_side: Side) -> SupportReference:
    """k* for the policy from a TRSO support configuration (the bundled T1 by default).

    An invalid (failed) configuration, or one solved for the other working side, is refused by
    the loader, naming the file and key.
    """
    from shs_runtime.trso.support import SupportConfiguration, load_bundled_configuration

    config = (
        load_bundled_configuration("T1", working_side=working_side)
        if path is None
        else SupportConfiguration.load(path, working_side=working_side)
    )
    return SupportReference(k_star=tuple(float(v) for v in config.k_star))


def format_summary(s: RunSummary) -> str:
    tc, cc = s.tick_compute, s.controller_compute
    lines = [
        f"shs-run: {s.backend} / {s.controller}: {s.duration_s:.2f} s, {s.ticks} PD ticks "
        f"({s.control_ticks} control ticks), final mode {s.final_mode}",
        "  modes        " + ", ".join(f"{k} {v / 200:.2f} s" for k, v in s.modes.items() if v),
        f"  tick compute p50 {tc['p50_us']:.0f} us  p99 {tc['p99_us']:.0f} us  max {tc['max_us']:.0f} us"
        f"   (controller p50 {cc['p50_us']:.0f} us, p99 {cc['p99_us']:.0f} us)",
        f"  overruns     {s.overruns}   wall time {s.wall_time_s:.2f} s "
        f"({s.duration_s / max(s.wall_time_s, 1e-9):.1f}x real time)",
        f"  pelvis height (encoders + IMU) min {s.pelvis_height_est['min_m']:.3f} m  "
        f"max {s.pelvis_height_est['max_m']:.3f} m",
    ]
    if s.truth:
        lines.append(
            f"  sim truth    pelvis height {s.truth['pelvis_height_min_m']:.3f}.."
            f"{s.truth['pelvis_height_max_m']:.3f} m, "
            f"max foot slip {s.truth['max_foot_slip_m'] * 1000:.1f} mm"
        )
    lines += format_safety(s.safety)
    if s.faults:
        lines.append(f"  faults       {len(s.faults)}:")
        lines += [f"    tick {f['tick']}: {f['watchdog']} -> {f['level']}: {f['reason']}" for f in s.faults]
    else:
        lines.append("  faults       none")
    lines.append(f"  fell         {'YES' if s.fell else 'no'}")
    if s.error:
        lines.append(f"  error        {s.error}")
    return "\n".join(lines)


def format_safety(safety: dict[str, Any], max_events: int = 40) -> list[str]:
    """The supervisor's state: latched level and why, counts, its cost, and every event."""
    latched = safety["latched"] + (f" ({safety['reason']})" if safety["reason"] else "")
    fr, sc = safety.get("frames", {}), safety.get("compute", {})
    lines = [
        f"  safety       {latched}",
        f"  supervisor   reaction {safety.get('reaction', '-')}, trips {safety.get('trips', 0)}, "
        f"resets {safety.get('resets', 0)}, derate min {safety.get('derate_applied_min', 1.0):.2f}, "
        f"frames dropped {fr.get('dropped', 0)} (repeated tick {fr.get('repeated_tick', 0)}, "
        f"backwards {fr.get('backwards', 0)}, no new frame {fr.get('no_new_frame', 0)})",
    ]
    if sc:
        lines.append(f"  safety cost  p50 {sc['p50_us']:.0f} us  p99 {sc['p99_us']:.0f} us per tick")
    events = safety.get("events", [])
    lines.append(f"  events       {len(events) + safety.get('events_dropped', 0)}" + (":" if events else ""))
    lines += [f"    {format_event(e)}" for e in events[:max_events]]
    if len(events) > max_events:
        lines.append(f"    ... {len(events) - max_events} more in --summary-json")
    return lines


def format_event(e: dict[str, Any]) -> str:
    """One verdict change: tick, watchdog, previous -> new level, why, and the reaction."""
    return (
        f"tick {e['tick']}: {e['watchdog']} {e['previous']} -> {e['level']} "
        f"({e['reason'] or 'cleared'}) -> {e['reaction']}"
    )


class EventPrinter:
    """Prints every safety event as it happens (behind an `AsyncSink`: it never blocks the loop)."""

    def __init__(self, stream: Any = None) -> None:
        self.stream = stream if stream is not None else sys.stdout

    def publish(self, record: TickRecord) -> None:
        for e in record.events:
            print(f"shs-run: {format_event(e.as_dict())}", file=self.stream, flush=True)

    def close(self) -> None:
        pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    telemetry = recorder = None
    try:
        if args.summary_json is not None:
            check_output_path(args.summary_json, "--summary-json")
        cfg = resolve_config(args)
        plan = None
        if cfg.backend == "replay":
            plan = plan_replay(cfg, args)
            cfg = plan.config  # backend: the recorded run's, so the controller is built as it was
        elif cfg.recording is not None:
            raise ConfigError("--recording is read by the replay backend only", source="argument",
                              key="--recording", expected="--backend replay")
        record_path = recording_path(cfg.record) if cfg.record is not None else None
        job = None
        if cfg.controller == "bracing" and cfg.backend != "sim":
            if args.controller is not None:
                raise ConfigError("the bracing main job runs in the sim only", source="argument",
                                  key="--controller", expected="hold or policy with --backend " + cfg.backend)
            cfg = replace(cfg, controller="hold")  # on hardware the default is: ramp, then hold
        if cfg.controller == "bracing":
            from shs_runtime.eval.experiments import MainJob

            job = MainJob()
            keep = args.duration or plan is not None  # a replay lasts as long as its recording
            cfg = replace(cfg, sim=job.sim_config(cfg.sim), duration=cfg.duration if keep else job.duration)
        controller, task = (job.controller, job.task) if job is not None else make_controller(cfg)
        backend = plan.backend if plan is not None else make_backend(cfg)
        sinks: list[Sink] = [] if args.quiet else [EventPrinter()]
        inline = evaluation_sinks(backend, cfg, job)
        if record_path is not None:
            info = run_info(cfg, backend, controller, region=job.region if job is not None else None)
            recorder = McapRecorder(record_path, info)
            sinks.append(recorder.async_sink(wall_clock=info.clock == "wall"))
            for truth_sink in (s for s in inline if isinstance(s, TruthSink)):
                truth_sink.listeners.append(recorder.add_truth)  # the truth channel, measured once
        if plan is not None:
            inline.append(ReplayCheck(plan.backend, plan.notes + controller_notes(plan, controller)))
        telemetry = open_telemetry(cfg, backend, inline, args)  # before anything moves: a bad endpoint exits 2
        if telemetry is not None:
            sinks.append(telemetry.sink)
            inline.append(telemetry.report)
            if not args.quiet:
                print(f"shs-run: telemetry on {', '.join(cfg.telemetry.endpoints or cfg.telemetry.connect)}: "
                      f"subscribe to {cfg.telemetry.key_prefix}/**", flush=True)
        runner = Runner(backend, controller=controller, task=task, config=cfg.runner,
                        working_side=cfg.sim.scene.working_side, sinks=sinks, inline_sinks=inline)
        if plan is not None:
            plan.backend.on_end = runner.request_stop  # the end of the recording ends the run
            plan.backend.on_operator = repeat_operator(runner)  # e-stops, resets: at their ticks
        viewer = None
        if cfg.viewer:
            assert isinstance(backend, SimBackend)
            backend.open()
            viewer = SimViewer(backend)
        summary = _run_with_estops(runner, cfg, quiet=args.quiet, keys=error_keys(ESTOP_FLAGS, "estop.zenoh", args))
        if viewer is not None:
            viewer.close()
    except ShsError as exc:
        if telemetry is not None:
            telemetry.close()  # the run never started (the runner closes it after a run)
        if recorder is not None:
            recorder.discard_if_empty()
        print(f"shs-run: error: {exc}", file=sys.stderr)
        return 2
    if recorder is not None:
        summary.sinks["recorder"] = {**summary.sinks.get("recorder", {}), **recorder.stats()}
    g1_frames = getattr(backend, "frames", None)  # the G1 backend's CRC / tick drop counts
    if g1_frames is not None:
        summary.safety.setdefault("frames", {})["backend"] = g1_frames.as_dict()
    if args.summary_json is not None:
        try:
            args.summary_json.parent.mkdir(parents=True, exist_ok=True)
            args.summary_json.write_text(json.dumps(summary.as_dict(), indent=2, default=str) + "\n")
        except OSError as exc:
            print(f"shs-run: error: cannot write {args.summary_json}: {exc.strerror}", file=sys.stderr)
            return 2
    if not args.quiet:
        print(format_summary(summary))
        if g1_frames is not None:
            print("  g1 frames    " + ", ".join(f"{k} {v}" for k, v in g1_frames.as_dict().items()))
        if job is not None and summary.task:
            print(job.format(summary.task))
        if telemetry is not None:
            from shs_runtime.telemetry.zenoh_sink import format_stats

            print(format_stats(summary.sinks.get("telemetry", {})))
        if recorder is not None:
            print(format_recording(summary.sinks["recorder"]))
        if summary.replay:
            print("\n".join(format_replay(summary.replay)))
    failed = summary.fell or bool(summary.faults) or summary.error is not None
    return 1 if failed else 0


def check_output_path(path: Path, key: str) -> None:
    """Refuse an output path that can not become a file, before anything runs."""
    if path.is_dir():
        raise ConfigError("is a directory", source="argument", key=key, expected="a file path", found=str(path))
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError("a parent is not a directory", source="argument", key=key,
                                  expected="a path under a directory", found=str(parent))
            break


def _run_with_estops(
    runner: Runner, cfg: RunConfig, *, quiet: bool, keys: tuple[str, dict[str, str]] = ("argument", {})
) -> RunSummary:
    """Run with the keyboard (on a terminal) and the Zenoh e-stop (when enabled) attached; `keys`
    (source, field -> name) names a bad e-stop endpoint in the error."""
    keyboard = zenoh_estop = None
    if cfg.estop.keyboard:
        keyboard = KeyboardEStop(runner.estop, on_reset=runner.request_reset, on_quit=runner.request_stop)
        if keyboard.start() and not quiet:
            print("shs-run: Enter = e-stop, r + Enter = operator reset, q + Enter = stop", flush=True)
    try:
        if cfg.estop.zenoh.enabled:
            zenoh_estop = ZenohEStop(runner.estop, cfg.estop.zenoh)
            zenoh_estop.start(source=keys[0], keys=keys[1])
        attach = getattr(runner.backend, "attach_estop", None)  # the G1 remote's e-stop buttons
        if attach is not None:
            attach(runner.estop.trigger)
        return runner.run(cfg.duration)
    finally:
        if keyboard is not None:
            keyboard.stop()
        if zenoh_estop is not None:
            zenoh_estop.close()


if __name__ == "__main__":
    sys.exit(main())
