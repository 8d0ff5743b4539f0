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
    shs-run --backend sim --calibration cal.yaml       # the main job on a stored surface calibration
    shs-run --backend g1 --controller policy --bundle B --calibration cal.yaml   # shs-calibrate --backend g1
    shs-run --backend g1 --arm-sdk --controller modular --calibration cal.yaml --ft 192.168.1.1
                                                       # Modular over rt/arm_sdk, the wrist F/T on the network
    shs-run --backend sim --controller modular --force 20   # the Modular baseline in the sim (static 20 N)

Controllers in ACTIVE: bracing (the sim's main job), hold, policy (an SHS bundle, one static
target), modular (the paper's Modular baseline: a static `--force` at the task-surface centre
for the rest of the run; its force loop reads the wrist F/T, so the backend must have one: the
sim's, or `--ft ADDRESS`; on the G1 with `--arm-sdk` the onboard controller keeps the legs).
In the sim the modular robot stands at the Modular stance (`MODULAR_FOOT_MIDPOINT`); without a
calibration file it is told the scene's nominal geometry from there. The summary's `task` is
the static-force result from the wrist F/T (`shs_runtime.eval.static_force`).

The wrist F/T over the network (`--ft ADDRESS`, `ft:` in the config: `hal.ft.NetFtConfig`, RDT
port `ft.port`, default 49152): any backend is wrapped (`hal.ft.WithWrench`) so its states carry
the sensor's samples; the sensor is opened first, and one that does not answer is exit 2.
`--arm-sdk` (g1 only; `g1.arm_sdk`): commands the waist and arms on rt/arm_sdk with the weight
ramped, the onboard locomotion controller keeping the legs (docs/g1_backend.md).

The CLI is thin: it parses arguments into a `RunConfig`, builds the backend, controller and
runner, runs, prints the summary and exits non-zero on a fault or an error.

Surface calibration (`--calibration FILE`, or `calibration:` in the config): loaded and checked
(`calibration.surfaces.check_calibration`: valid, plausible, fresh enough, measured on this
backend) before anything opens; a refusal is exit 2 naming the file and the key. In the sim
the main job (bracing) is told the file's surfaces; without a file it measures them first, in
a lockstep sim episode of its own with the run's placement (`shs_runtime.calibrate`), and a
failed measurement is exit 1. The policy is told the file's support surface and pushes on its
task plane; without a file, in the sim only, it gets the scene's nominal geometry (`method:
nominal`). On the robot, `--controller policy` needs a file (`shs-calibrate --backend g1`).
A measured calibration holds only at the stance it was measured at: right before ACTIVE, the
runner's activation gate compares the robot's stance with the file's (`check_stance`; in the
sim the configured placement too) and refuses a changed one: the robot stays in HOLD, the run
ends, exit 1. What was used (and whether it was measured now or loaded) is in the summary
JSON's `calibration` and in a recording (`calibration.yaml`, `shs.run` calibration_origin);
a replay is told the recorded calibration.

Exit codes: 0 the run completed; 1 it faulted, fell, was refused activation or its calibration
failed; 2 bad input (a file, an argument, a calibration) or a backend that refused to open
(before any motion: no state, wrong `mode_machine`, another commander or state publisher), with
one error line. A failure once the backend was active (an exception in the loop) is exit 1,
with the error line and the full summary (printed and `--summary-json`) like any fault; a G1
fault with no fresh state (robot gone, foreign writer, dead receive thread) ends the run after
`runner.fault_exit_s` of damping (default 2 s), exit 1, summary written.

While it runs, every safety verdict change is printed as it happens; on a terminal, Enter (or
space / 'e' + Enter) is an e-stop, 'r' + Enter an operator reset, 'q' + Enter a stop.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import itertools
import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from calibration.surfaces import SurfaceCalibration, check_calibration, check_stance, load_calibration
from hal.backend import Backend, LockstepBackend
from hal.errors import ConfigError, NotAvailableError, ShsError
from hal.ft.config import NetFtConfig
from hal.ft.wrapper import WithWrench
from hal.g1.config import G1Config
from hal.replay.backend import ReplayBackend
from hal.robot.description import Side
from hal.schema import MaxLen, Range, arg_type, check_field, from_dict, load_yaml
from hal.sim.backend import SimBackend, SimConfig
from hal.sim.viewer import SimViewer
from policies.bundle import is_bundle_dir
from policies.controller import Controller, LinearSpeed, YawRate
from policies.dual_policy import SupportReference
from safety.config import load_safety_config
from safety.estop import EStopConfig, KeyboardEStop, ZenohEStop
from shs_runtime.cli.recording import (
    ReplayPlan,
    controller_notes,
    format_replay,
    plan_replay,
    recorded_calibration,
    repeat_operator,
    run_info,
)
from shs_runtime.eval.replay import ReplayCheck
from shs_runtime.eval.truth import TruthConfig, TruthSink
from shs_runtime.runner import ActivationCheck, Evaluator, Runner, RunnerConfig, RunSummary, TaskFn
from shs_runtime.sinks import Sink, TickRecord
from shs_runtime.telemetry.config import TelemetryConfig
from shs_runtime.telemetry.recorder import McapRecorder, format_recording, recording_path
from shs_runtime.velocity_zenoh import ZenohVelocityConfig

if TYPE_CHECKING:
    from hal.types import RobotState
    from shs_runtime.calibrate import Calibration
    from shs_runtime.eval.experiments import MainJob
    from shs_runtime.eval.static_force import StaticForceJob
    from shs_runtime.telemetry.zenoh_sink import ZenohTelemetry



@dataclass(frozen=True, kw_only=True)
class VelocityPoint:
    """One point of a base-velocity schedule."""

    t: Annotated[float, Range(0.0, 86_400.0)]
    """Time since activation [s]."""
    v: tuple[LinearSpeed, LinearSpeed, YawRate]
    """[vx m/s, vy m/s, yaw rate rad/s]."""


Speed = Annotated[float, Range(0.0, 3.0)]


@dataclass(frozen=True, kw_only=True)
class RemoteVelocity:
    """The G1 remote's sticks as a base-velocity command: left stick forward/sideways, right
    stick x the yaw rate, each scaled to its maximum (Unitree's deploy convention)."""

    max: tuple[Speed, Speed, Speed] = (0.5, 0.3, 0.5)
    """|vx| [m/s], |vy| [m/s], |wz| [rad/s] at full deflection."""
    deadzone: Annotated[float, Range(0.0, 0.5)] = 0.05
    """Stick deflection read as zero."""


BACKENDS = ("sim", "g1", "replay")
CONTROLLERS = ("bracing", "hold", "policy", "modular")
ARM_SDK_CONTROLLERS = ("hold", "modular")
"""Controllers that run in arm_sdk mode (the others command the legs)."""


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything `shs-run` needs; the YAML file given with --config has these keys."""

    backend: Literal["sim", "g1", "replay"] = "sim"
    controller: Annotated[str, MaxLen(200)] = "bracing"
    """bracing (default): the main job, a braced figure-eight at 25 N on T1 (`shs_runtime.eval`);
    hold; policy (`policy` or `bundle`); modular: the Modular baseline holding `force` on the task
    surface (needs a wrist F/T); or a user controller: an entry point of the
    ``shs_runtime.controllers`` group, or ``package.module:Class`` (`shs_runtime.controllers`)."""
    controller_options: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of a user controller's class."""
    policy: str | None = None
    """The policy of controller policy: an SHS bundle directory, a policy spec YAML, an ONNX
    file (with its spec or mjlab metadata), or a unitree_rl_lab export (deploy.yaml, or a run
    directory) (`policies.importers.load_policy`)."""
    velocity: tuple[LinearSpeed, LinearSpeed, YawRate] | None = None
    """A constant base-velocity command [vx m/s, vy m/s, yaw rate rad/s] in ACTIVE (locomotion
    policies, user controllers); None: none (a locomotion policy stands)."""
    velocity_schedule: Annotated[tuple[VelocityPoint, ...], MaxLen(1000)] = ()
    """A base-velocity command over time in ACTIVE: linear between the points, the first
    before it and the last after it (instead of `velocity`)."""
    velocity_remote: RemoteVelocity | None = None
    """g1: the base-velocity command from the G1 remote's sticks (instead of `velocity`)."""
    velocity_zenoh: ZenohVelocityConfig = field(default_factory=ZenohVelocityConfig)
    """The base-velocity command from a Zenoh key, on loopback only (off by default;
    `shs_runtime.velocity_zenoh`)."""

    def validate(self, source: str) -> None:
        given = [k for k, v in (("velocity", self.velocity), ("velocity_schedule", self.velocity_schedule),
                                ("velocity_remote", self.velocity_remote),
                                ("velocity_zenoh", self.velocity_zenoh.enabled)) if v]
        if len(given) > 1:
            raise ConfigError("one base-velocity source at a time", source=source, key=given[1],
                              expected=f"only {given[0]}", found=", ".join(given))
        ts = [p.t for p in self.velocity_schedule]
        if any(b <= a for a, b in itertools.pairwise(ts)):
            raise ConfigError("schedule times must increase", source=source, key="velocity_schedule",
                              expected="increasing t", found=ts[:8])
    force: Annotated[float, Range(0.0, 100.0)] = 10.0
    """controller modular: the target normal force held at the task-surface centre [N]."""
    bundle: str | None = None
    """Policy bundle directory (required with controller policy)."""
    support: str | None = None
    """TRSO support-configuration file giving the policy's k* (default: bundled T1)."""
    duration: Annotated[float, Range(0.0, 86_400.0, lo_open=True)] = 10.0
    """Run time after start [s] (ramp and hold included; at most a day)."""
    sim: SimConfig = field(default_factory=SimConfig)
    g1: G1Config = field(default_factory=G1Config)
    """The G1 over DDS (backend g1): domain, interface, expected robot type, timeouts, arm_sdk mode."""
    ft: NetFtConfig = field(default_factory=NetFtConfig)
    """The wrist F/T sensor on the network (`address` set: any backend's states carry its samples).
    Not in `G1Config`: backends are independent of each other (the import contract), and the
    sensor is not the robot's (it has its own network)."""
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
    calibration: str | None = None
    """Surface calibration file (`shs-calibrate`), checked before anything opens. sim: the main job
    and the policy are told it (without it the main job measures the surfaces first and the policy
    gets the scene's nominal geometry); g1: required by controller policy. Refused at activation
    when the robot does not stand as it did when it was measured."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="shs-run",
        description="Run the SHS runtime: ramp to the standing pose, hold, run the controller.",
    )
    p.add_argument("--backend", choices=BACKENDS, help="robot backend (default: sim)")
    p.add_argument(
        "--controller",
        metavar="NAME",
        help="controller in ACTIVE: bracing (default, the braced figure-eight at 25 N on T1), hold, policy, "
        "modular, an installed shs_runtime.controllers entry point, or package.module:Class",
    )
    p.add_argument("--policy", type=Path, metavar="PATH",
                   help="run this policy (implies --controller policy): an SHS bundle directory, a policy spec "
                        "YAML, an ONNX file, or a unitree_rl_lab export (deploy.yaml or its directory)")
    p.add_argument("--velocity", type=float, nargs=3, metavar=("VX", "VY", "WZ"),
                   help="constant base-velocity command in ACTIVE [m/s, m/s, rad/s] (locomotion policies)")
    p.add_argument("--velocity-remote", action="store_true",
                   help="g1: the base-velocity command from the remote's sticks (maxima: velocity_remote in --config)")
    p.add_argument("--bundle", type=Path, help="policy bundle directory (with --controller policy)")
    p.add_argument("--support", type=Path, help="TRSO support configuration for the policy's k* (default: T1)")
    p.add_argument("--calibration", type=Path, metavar="FILE",
                   help="surface calibration from shs-calibrate (sim: instead of measuring first / the scene's "
                        "geometry; g1: required by --controller policy)")
    p.add_argument("--duration", type=arg_type(RunConfig, "duration"), help="run time [s] (default: 10)")
    p.add_argument("--force", type=arg_type(RunConfig, "force"), metavar="N",
                   help="--controller modular: normal force held on the task surface [N] (default: 10)")
    p.add_argument("--ft", metavar="ADDRESS",
                   help="the wrist F/T sensor (ATI Net F/T / Axia80) at this IP address (port: ft.port in "
                        "--config, default 49152); its samples become the states' wrench")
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
    g.add_argument("--arm-sdk", action="store_true",
                   help="g1: command the waist and arms on rt/arm_sdk (weight ramped), the onboard controller "
                        "keeping the legs (with --controller modular or hold)")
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
    if args.policy is not None:
        cfg = replace(cfg, policy=str(args.policy))
        if args.controller is None:
            cfg = replace(cfg, controller="policy")
    if args.velocity is not None:
        cfg = replace(cfg, velocity=tuple(check_field(RunConfig, "velocity", list(args.velocity), key="--velocity")))
    if args.velocity_remote and cfg.velocity_remote is None:
        cfg = replace(cfg, velocity_remote=RemoteVelocity())
    if cfg.velocity_remote is not None and cfg.backend != "g1":
        raise ConfigError("the remote's sticks are read from the G1's state", source="argument",
                          key="--velocity-remote", expected="--backend g1", found=f"--backend {cfg.backend}")
    given = [k for k, v in (("--velocity", cfg.velocity), ("velocity_schedule", cfg.velocity_schedule),
                            ("--velocity-remote", cfg.velocity_remote),
                            ("velocity_zenoh", cfg.velocity_zenoh.enabled)) if v]
    if len(given) > 1:
        raise ConfigError("one base-velocity source at a time", source="argument", key=given[1],
                          expected=f"only {given[0]}", found=", ".join(given))
    if cfg.policy is not None and cfg.bundle is None and is_bundle_dir(cfg.policy):
        cfg = replace(cfg, bundle=cfg.policy)  # an SHS bundle: its own loader and task
    if cfg.controller not in CONTROLLERS:
        from shs_runtime.controllers import is_user_controller, load_user_controller

        if not is_user_controller(cfg.controller):
            load_user_controller(cfg.controller, key="controller" if args.controller is None else "--controller")
    if args.support is not None:
        cfg = replace(cfg, support=str(args.support))
    if args.record is not None:
        cfg = replace(cfg, record=str(args.record))
    if args.recording is not None:
        cfg = replace(cfg, recording=str(args.recording))
    if args.calibration is not None:
        cfg = replace(cfg, calibration=str(args.calibration))
    if cfg.controller == "policy" and not cfg.bundle and not cfg.policy:
        from policies.bundle import SHIPPED_BUNDLE, shipped_bundle

        if shipped_bundle() is None:
            from_file = args.controller is None and args.config is not None
            raise ConfigError("--controller policy needs --policy PATH (or --bundle DIR): the shipped bundle is "
                              "not installed", source=str(args.config) if from_file else "argument",
                              key="policy" if from_file else "--policy",
                              expected="a policy: a bundle directory, a spec YAML, an ONNX file or a framework export",
                              found=str(SHIPPED_BUNDLE))
        if cfg.backend not in ("sim", "replay"):
            cfg = replace(cfg, bundle=str(SHIPPED_BUNDLE))  # on the robot: its static task on the calibration
    if args.duration is not None:
        cfg = replace(cfg, duration=args.duration)
    if args.force is not None:
        cfg = replace(cfg, force=args.force)
    cfg = replace(cfg, ft=ft_args(cfg.ft, args))
    sim = cfg.sim
    if args.realtime or args.viewer:
        sim = replace(sim, realtime=True)
    if args.seed is not None:
        sim = replace(sim, seed=args.seed)
    g1 = g1_args(cfg.g1, args)
    if args.arm_sdk:
        g1 = replace(g1, arm_sdk=replace(g1.arm_sdk, enabled=True))
    if cfg.policy is not None and cfg.bundle is None and cfg.backend == "sim":
        # A policy that is not an SHS bundle has no use for the bracing panels (the task panel
        # stands 0.5 m ahead of the robot): an empty floor, unless the configuration sets them.
        scene = sim.scene
        if not _yaml_sets(args.config, "task_surface"):
            scene = replace(scene, task_surface=None)
        if not _yaml_sets(args.config, "support_surface"):
            scene = replace(scene, support_surface=None)
        sim = replace(sim, scene=scene)
    return _safety_args(replace(cfg, sim=sim, g1=g1, viewer=cfg.viewer or args.viewer), args)


def _yaml_sets(config: Path | None, panel: str) -> bool:
    """The --config file names `sim.scene.<panel>` (a panel given, or removed with null)."""
    if config is None:
        return False
    data = load_yaml(config) or {}
    scene = ((data.get("sim") or {}) if isinstance(data, dict) else {}).get("scene") or {}
    return isinstance(scene, dict) and panel in scene


def g1_args(g1: G1Config, args: argparse.Namespace) -> G1Config:
    """--network-interface and --domain-id on top of the config file's `g1` section."""
    if args.network_interface is not None:
        g1 = replace(g1, network_interface=args.network_interface)
    if args.domain_id is not None:
        g1 = replace(g1, domain_id=args.domain_id)
    _validate_flags(g1, {"network_interface": "--network-interface", "domain_id": "--domain-id"}, args.config,
                    section="g1")
    return g1


def ft_args(ft: NetFtConfig, args: argparse.Namespace) -> NetFtConfig:
    """--ft ADDRESS on top of the config file's `ft` section."""
    if args.ft is not None:
        ft = replace(ft, address=args.ft)
    _validate_flags(ft, {"address": "--ft"}, args.config, section="ft")
    return ft


def check_modes(cfg: RunConfig, args: argparse.Namespace) -> None:
    """arm_sdk mode only on the G1 and with a controller that leaves the legs alone; the F/T not on a replay.

    Raises:
        ConfigError: naming the flag (or the config key).
    """
    def key(flag: str, name: str, given: bool) -> tuple[str, str]:
        return ("argument", flag) if given or args.config is None else (str(args.config), name)

    if cfg.g1.arm_sdk.enabled:
        source, k = key("--arm-sdk", "g1.arm_sdk.enabled", args.arm_sdk)
        if cfg.backend != "g1":
            raise ConfigError("arm_sdk mode is the G1's (rt/arm_sdk)", source=source, key=k,
                              expected="--backend g1", found=f"backend {cfg.backend}")
        if cfg.controller not in ARM_SDK_CONTROLLERS:
            raise ConfigError("in arm_sdk mode the onboard controller keeps the legs: this controller commands them",
                              source=source, key=k, expected="--controller " + " or ".join(ARM_SDK_CONTROLLERS),
                              found=f"controller {cfg.controller}")
    if cfg.ft.enabled and cfg.backend == "replay":
        source, k = key("--ft", "ft.address", args.ft is not None)
        raise ConfigError("a replay plays the recorded wrench; a live sensor is not added to it", source=source,
                          key=k, expected="no F/T address with --backend replay", found=cfg.ft.address)


def _validate_flags(obj: Any, flags: dict[str, str], config: Path | None, *, section: str = "") -> None:
    """Validate a config section after the flags were merged; an error names the flag (or the file
    and the key, prefixed with `section`)."""
    try:
        obj.validate("argument")
    except ConfigError as exc:
        field_name = (exc.key or "").split(".")[0].split("[")[0]
        k = f"{section}.{exc.key}" if section and exc.key else exc.key
        if field_name not in flags:
            raise ConfigError(exc.message, source=str(config) if config else "argument", key=k,
                              expected=exc.expected, found=exc.found) from exc
        raise ConfigError(exc.message, source="argument", key=f"{flags[field_name]} (or {k} in the config)",
                          expected=exc.expected, found=exc.found) from exc


def _safety_args(cfg: RunConfig, args: argparse.Namespace) -> RunConfig:
    """--safety-config and the e-stop flags on top of the config file."""
    runner, estop = safety_args(cfg.runner, cfg.estop, args)
    return _telemetry_args(replace(cfg, runner=runner, estop=estop), args)


def safety_args(
    runner: RunnerConfig, estop: EStopConfig, args: argparse.Namespace
) -> tuple[RunnerConfig, EStopConfig]:
    """--safety-config and the e-stop flags on top of the config file's sections."""
    if args.safety_config is not None:
        runner = replace(runner, safety=load_safety_config(args.safety_config))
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
    return runner, replace(estop, zenoh=z)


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
    """The run's backend: sim, the G1 (rt/lowcmd, or rt/arm_sdk with `g1.arm_sdk.enabled`) or a
    replay; with `ft.address` set, wrapped so that its states carry the network F/T's samples."""
    backend = _bare_backend(cfg)
    if cfg.ft.enabled:
        from hal.ft.sensor import NetFtSensor

        return WithWrench(backend, NetFtSensor(cfg.ft))
    return backend


def _bare_backend(cfg: RunConfig) -> Backend:
    if cfg.backend == "sim":
        return SimBackend(cfg.sim)
    if cfg.backend == "g1":
        if cfg.viewer:
            raise ConfigError("the viewer needs --backend sim", source="argument", key="--viewer")
        if cfg.g1.arm_sdk.enabled:
            from hal.g1.arm_sdk import G1ArmSdkBackend  # DDS is loaded only when asked for

            return G1ArmSdkBackend(cfg.g1)
        from hal.g1.backend import G1Backend

        return G1Backend(cfg.g1)
    if cfg.backend == "replay":
        if cfg.recording is None:
            raise ConfigError("--backend replay needs --recording FILE", source="argument", key="--recording")
        return ReplayBackend(cfg.recording)
    raise NotAvailableError(f"backend '{cfg.backend}' is not available; available: {', '.join(BACKENDS)}")


def sim_of(backend: Backend) -> SimBackend | None:
    """The sim behind `backend` (itself, or wrapped by `WithWrench`); None on another backend."""
    inner = backend.inner if isinstance(backend, WithWrench) else backend
    return inner if isinstance(inner, SimBackend) else None


def check_wrench(cfg: RunConfig, backend: Backend) -> None:
    """The Modular baseline's force loop reads the wrist F/T: refuse a backend without one.

    Raises:
        ConfigError: naming `--ft`.
    """
    if cfg.controller == "modular" and not backend.capabilities.has_wrench:
        raise ConfigError("the modular controller's force loop needs a wrist F/T sensor; this backend has none",
                          source="argument", key="--ft", expected="the sensor's address (or ft.address in the config)",
                          found=f"backend {cfg.backend} without a wrench")


Origin = Literal["measured", "file", "recording", "scene"]
CALIBRATION_EXPECTED = "a calibration file from shs-calibrate --backend g1"


@dataclass
class CalibrationUse:
    """The surface calibration a run's controller is told, and where it came from."""

    calibration: SurfaceCalibration
    origin: Origin
    """measured: by this run, before it (the main job); file: --calibration; recording: the
    replayed recording's; scene: the sim scene's nominal geometry (the policy without a file)."""
    file: str | None = None
    warnings: list[str] = field(default_factory=list)
    used: bool = True
    """False when the controller reads no surfaces (the hold: the file is only checked)."""
    measurement: dict[str, Any] = field(default_factory=dict)
    """origin measured: the calibration run (sim and wall time, touches)."""

    @property
    def source(self) -> str:
        """How an error names it."""
        if self.file is not None:
            return self.file
        return {"measured": "the calibration measured before this run", "recording": "the recorded calibration",
                "scene": "the sim scene's geometry"}.get(self.origin, self.origin)

    def summary(self) -> dict[str, Any]:
        """The summary JSON's `calibration` document (SI units)."""
        c = self.calibration
        out: dict[str, Any] = {
            "origin": self.origin,
            "file": self.file,
            "used": self.used,
            "method": c.method,
            "backend": c.backend,
            "robot_id": c.robot_id,
            "created_utc": c.created_utc,
            "working_side": c.working_side,
            "warnings": list(self.warnings),
        }
        for which in ("task", "support"):
            plane = c.task_surface if which == "task" else c.support_surface
            out[which] = None if plane is None else {
                "distance_m": plane.distance_m,
                "normal_H": list(plane.normal_H),
                "rms_m": plane.rms_m,
                "repeatability_m": plane.repeatability_m,
                "points": len(plane.points_H),
            }
        if self.measurement:
            out["measurement"] = dict(self.measurement)
        out["document"] = c.as_dict()
        return out


class CalibrationFailed(Exception):  # noqa: N818 - reads as the event
    """The main job's surface calibration did not produce a calibration (exit 1)."""

    def __init__(self, outcome: Calibration, wall_s: float) -> None:
        self.outcome = outcome
        self.wall_s = wall_s
        why = "; ".join(outcome.problems) or "the probe produced nothing to store"
        super().__init__(f"the main job's surface calibration failed: {why}")


def load_checked_calibration(cfg: RunConfig, *, now: dt.datetime | None = None) -> CalibrationUse | None:
    """`cfg.calibration` loaded and checked for this run (None: no file given).

    Args:
        now: the time its age is judged at (a replay: when the recording was made).

    Raises:
        ConfigError: unreadable, invalid, implausible, too old or not measured on this backend
            (`check_calibration`), or measured for the other working side; names the file and key.
    """
    if cfg.calibration is None:
        return None
    path = cfg.calibration
    cal = load_calibration(path)
    warnings = check_calibration(cal, source=path, needs_task=cfg.controller in ("bracing", "policy", "modular"),
                                 backend=cfg.backend, now=now)
    side = cfg.sim.scene.working_side
    if cal.working_side != side:
        raise ConfigError("the calibration was made for the other working side", source=path, key="working_side",
                          expected=side, found=cal.working_side)
    return CalibrationUse(cal, "file", file=path, warnings=warnings, used=cfg.controller != "hold")


def main_job_controller(cfg: RunConfig) -> str | None:
    """The controller of the sim's main job (the braced figure-eight at 25 N on T1): bracing, or
    policy when no policy is named (the shipped bundle) or the bundle takes over once braced (it
    needs the job's stance and approach); None: this run is not the main job."""
    if cfg.controller == "bracing":
        return "bracing"
    if cfg.controller != "policy" or cfg.policy or cfg.backend != "sim":
        return None
    return "policy" if not cfg.bundle or bundle_takes_over_braced(cfg.bundle) else None


def bundle_takes_over_braced(path: str) -> bool:
    """Whether the bundle at `path` was trained to take over once braced (`policies.braced_policy`)."""
    from policies.braced_policy import takes_over_braced
    from policies.bundle import is_bundle_dir, load_bundle

    return is_bundle_dir(path) and takes_over_braced(load_bundle(path).manifest.provenance)


def measure_main_job(job: MainJob, cfg: RunConfig, *, quiet: bool) -> CalibrationUse:
    """The main job's surfaces, measured by the surface probe in a lockstep sim episode of its
    own with the run's placement (the same {H} as the run will latch).

    Raises:
        CalibrationFailed: the probe aborted, a fit failed or the calibration run faulted.
    """
    from shs_runtime.calibrate import sim_calibration
    from shs_runtime.eval.experiments import probe_config

    if not quiet:
        print("shs-run: no --calibration: measuring the task and support surfaces first (sim)", flush=True)
    w0 = time.perf_counter()
    outcome = sim_calibration(job.sim_config(cfg.sim), probe_config=probe_config("bracing", job.region),
                              runner_config=replace(cfg.runner, auto_activate=True))
    wall = time.perf_counter() - w0
    if outcome.calibration is None:
        raise CalibrationFailed(outcome, wall)
    cal = outcome.calibration
    planes = [p for p in (cal.task_surface, cal.support_surface) if p is not None]
    rms = max(p.rms_m for p in planes)
    touches = sum(len(p.points_H) for p in planes)
    if not quiet:
        print(f"shs-run: calibrated task {cal.plane('task').distance_m:.3f} m, support "
              f"{cal.support.distance_m:.3f} m (rms {rms * 1000:.2f} mm, {touches} touches) in "
              f"{outcome.summary.duration_s:.1f} s sim ({wall:.1f} s wall)", flush=True)
    measurement = {"sim_time_s": outcome.summary.duration_s, "wall_time_s": wall, "touches": touches,
                   "peak_force_n": outcome.result.peak_force_n}
    return CalibrationUse(cal, "measured", measurement=measurement)


def stance_check(cfg: RunConfig, use: CalibrationUse | None) -> ActivationCheck | None:
    """The runner's activation gate for a measured calibration: the robot must stand as it did
    when the calibration was measured (heading, feet; in the sim the configured placement)."""
    if use is None or not use.used or use.calibration.stance is None:
        return None
    from hal.robot.pinocchio_model import RobotKinematics
    from policies.stance import stance_of

    cal, source = use.calibration, use.source
    kin = RobotKinematics.build()
    placement = (cfg.sim.initial_base_xy, cfg.sim.initial_yaw) if cfg.backend == "sim" else None

    def check(state: RobotState) -> str | None:
        try:
            check_stance(cal, stance_of(kin, state, sim_placement=placement), source=source)
        except ConfigError as exc:
            return str(exc)
        return None

    return check


def make_controller(
    cfg: RunConfig, calibration: CalibrationUse | None = None
) -> tuple[Controller | None, TaskFn | None, CalibrationUse | None]:
    """The ACTIVE controller, its task and the calibration it is told (None, None, _: the hold).

    Called before the backend is built: a refusal (bundle, geometry) comes before anything opens.
    The policy is told `calibration` when given (its support surface; the task on its task
    plane), else, in the sim only, the scene's nominal geometry (returned as origin "scene").

    Raises:
        ConfigError: the task needs surface geometry that this backend does not have (on any
            backend but the sim the scene's geometry is not the robot's surroundings: a
            calibration file is required), or the bundle does not match the runtime.
        BundleError: the bundle is refused.
    """
    if cfg.controller not in CONTROLLERS:
        from shs_runtime.controllers import load_user_controller

        return load_user_controller(cfg.controller, cfg.controller_options), velocity_task(cfg), calibration
    if cfg.controller != "policy":
        return None, None, calibration
    if cfg.bundle is None:
        return spec_controller(cfg), velocity_task(cfg), calibration
    if bundle_takes_over_braced(cfg.bundle):  # in the sim it is the main job (main_job_controller)
        raise ConfigError(
            "this bundle takes over once the bracing controller has braced the robot; that approach "
            f"runs in the sim's main job only, not on backend {cfg.backend} yet",
            source=cfg.bundle, key="provenance.takes_over", expected="a bundle that starts from the hold",
            found="braced")
    if calibration is None and cfg.backend != "sim":
        raise ConfigError(
            "the policy task needs the task and support surface geometry from a calibration file; "
            f"on backend {cfg.backend} the sim scene's geometry is not used",
            source="argument",
            key="--calibration",
            expected=CALIBRATION_EXPECTED,
            found="none",
        )
    sc, r = cfg.sim.scene, cfg.runner
    assert cfg.bundle is not None
    control_dt = r.pd_period * r.control_decimation
    support = support_reference(cfg.support, sc.working_side)
    if calibration is not None:
        from policies.task import policy_for_calibration

        controller, task = policy_for_calibration(cfg.bundle, calibration.calibration, working_side=sc.working_side,
                                                  control_dt=control_dt, pd_period=r.pd_period, support=support)
        return controller, task, calibration
    from policies.task import SceneSurfaces, policy_for_scene

    surfaces = SceneSurfaces.from_scene(sc, start_xy=cfg.sim.initial_base_xy, start_yaw=cfg.sim.initial_yaw,
                                        who="the policy task")
    controller, task = policy_for_scene(cfg.bundle, surfaces, working_side=sc.working_side, control_dt=control_dt,
                                        pd_period=r.pd_period, support=support)
    return controller, task, CalibrationUse(controller.config.calibration, "scene")


def spec_controller(cfg: RunConfig) -> Controller:
    """The controller of a policy that is not an SHS bundle (`cfg.policy`), checked against the runtime.

    Raises:
        SpecError: the policy is refused (its file, key, expected and found).
        ConfigError: it needs the SHS task geometry, or was trained at another control rate.
    """
    from policies.importers import load_policy
    from policies.spec_policy import SpecPolicyController

    assert cfg.policy is not None
    spec = load_policy(cfg.policy)
    if spec.needs_task:
        raise ConfigError("a policy with SHS task terms runs from an SHS bundle directory (its task and "
                          "surfaces are set up from the bundle)", source=str(spec.path), key="networks",
                          expected="a bundle directory (manifest.yaml) for SHS-143 policies",
                          found="terms " + ", ".join(sorted({s.spec.term for n in spec.networks for s in n.slots
                                                            if s.term.needs_task})))
    r = cfg.runner
    control_hz = 1.0 / (r.pd_period * r.control_decimation)
    if abs(spec.spec.control_hz - control_hz) > 1e-6 * control_hz:
        raise ConfigError("the policy was trained at another control rate than the runner's", source=str(spec.path),
                          key="control_hz", expected=f"{control_hz:g} Hz (runner.control_decimation)",
                          found=spec.spec.control_hz)
    return SpecPolicyController(spec)


def velocity_task(cfg: RunConfig) -> TaskFn | None:
    """The task of a locomotion controller: the base-velocity command (None: no task).

    A constant (`velocity`) or a schedule (`velocity_schedule`); the remote's sticks
    (`velocity_remote`) need the backend: `remote_velocity_task`."""
    import numpy as np

    from policies.controller import TaskCommand

    if cfg.velocity is not None:
        v = np.array(cfg.velocity, dtype=float)
        v.setflags(write=False)
        return lambda t: TaskCommand(t=t, base_velocity=v)
    if cfg.velocity_schedule:
        ts = np.array([p.t for p in cfg.velocity_schedule])
        vs = np.array([p.v for p in cfg.velocity_schedule], dtype=float)

        def scheduled(t: float) -> TaskCommand:
            v = np.array([np.interp(t, ts, vs[:, i]) for i in range(3)])
            v.setflags(write=False)
            return TaskCommand(t=t, base_velocity=v)

        return scheduled
    return None


def remote_velocity_task(backend: Backend, remote: RemoteVelocity) -> TaskFn:
    """The base-velocity command from the G1 remote's sticks (the latest sample the backend decoded).

    Raises:
        ConfigError: the backend has no remote (only the G1's state carries it).
    """
    import numpy as np

    from policies.controller import TaskCommand

    if not hasattr(backend, "remote"):
        raise ConfigError("the backend has no remote", source="argument", key="velocity_remote",
                          expected="--backend g1", found=type(backend).__name__)
    vmax = np.array(remote.max, dtype=float)
    dz = remote.deadzone

    def dead(x: float) -> float:
        return 0.0 if abs(x) < dz else max(-1.0, min(1.0, x))

    def from_sticks(t: float) -> TaskCommand:
        r = backend.remote
        v = vmax * np.array([dead(r.ly), -dead(r.lx), -dead(r.rx)])  # forward, left, counter-clockwise
        v.setflags(write=False)
        return TaskCommand(t=t, base_velocity=v)

    return from_sticks


def modular_placement(cfg: RunConfig) -> RunConfig:
    """The sim robot placed at the Modular stance (`MODULAR_FOOT_MIDPOINT`, as the experiments):
    the scene's nominal geometry is seen from there, and a calibration file is taken to be."""
    if cfg.backend != "sim":
        return cfg
    from shs_runtime.eval.experiments import MODULAR_FOOT_MIDPOINT

    return replace(cfg, sim=replace(cfg.sim, initial_base_xy=MODULAR_FOOT_MIDPOINT))


def make_modular(cfg: RunConfig, calibration: CalibrationUse | None) -> tuple[StaticForceJob, CalibrationUse]:
    """The Modular baseline holding `cfg.force` at the task-surface centre, and the calibration it is told.

    With a calibration file the task point is the file's task-surface centre (`calibrated_target`:
    its contact points' centre, or the default centre projected on its plane); without one, in
    the sim only, the scene's nominal geometry seen from the configured placement (origin "scene").
    `lower_body` is `onboard` in arm_sdk mode.

    Raises:
        ConfigError: no calibration file on a backend other than the sim; the run is too short.
    """
    from policies.task import calibrated_target, start_heading, surface_calibration, surface_target
    from shs_runtime.eval.static_force import StaticForceJob

    sc = cfg.sim.scene
    if calibration is None:
        if cfg.backend != "sim":
            raise ConfigError(
                "the modular task needs the task surface geometry from a calibration file; "
                f"on backend {cfg.backend} the sim scene's geometry is not used",
                source="argument", key="--calibration", expected=CALIBRATION_EXPECTED, found="none",
            )  # fmt: skip
        task_panel = sc.require("task_surface", "the modular task presses on it")
        support_panel = sc.require("support_surface", "the modular task's nominal calibration (d_hat) is taken from it")
        heading = start_heading(cfg.sim.initial_base_xy, cfg.sim.initial_yaw)
        cal = surface_calibration(support_panel.center, support_panel.normal, heading,
                                  task=(task_panel.center, task_panel.normal), working_side=sc.working_side)
        calibration = CalibrationUse(cal, "scene")
        point = surface_target(task_panel.center, task_panel.normal, heading, cfg.force).p_hand_H
    else:
        point = calibrated_target(calibration.calibration, force=cfg.force, working_side=sc.working_side).p_hand_H
    job = StaticForceJob(
        calibration.calibration, point, force=cfg.force, duration=cfg.duration, runner=cfg.runner,
        lower_body="onboard" if cfg.g1.arm_sdk.enabled else "own", working_side=sc.working_side,
    )  # fmt: skip
    return job, calibration


def replay_calibration(cfg: RunConfig, plan: ReplayPlan) -> CalibrationUse | None:
    """A replay's calibration: the one it is given (judged at the recording's time), else the
    recorded one (None: the recording has none, or the scene's, rebuilt as the run did)."""
    if cfg.calibration is not None:
        when = dt.datetime.fromtimestamp(plan.header.start_time_ns * 1e-9, dt.UTC)
        return load_checked_calibration(cfg, now=when)
    cal = recorded_calibration(plan.header)
    if cal is None:
        return None
    return CalibrationUse(cal, "recording", used=cfg.controller != "hold")


def evaluation_sinks(
    backend: Backend, cfg: RunConfig, job: MainJob | None, static: StaticForceJob | None = None
) -> list[Sink]:
    """Inline evaluation sinks: in the sim, the truth statistics and the main job's results; on
    any backend, the modular task's wrist-F/T results."""
    sim = sim_of(backend)
    sinks: list[Sink] = []
    if sim is not None:
        sinks.append(TruthSink(sim, cfg.truth))
        if job is not None:
            sinks.append(ActiveOnly(job.sink(sim)))  # after the truth: its episode criteria use the truth's fall
    if static is not None:
        sinks.append(ActiveOnly(static.sink()))
    return sinks


class ActiveOnly:
    """An `Evaluator` whose results are contributed only when the run reached ACTIVE: a run that
    ended before (shorter than ramp + hold, refused at activation) has no task to evaluate, and
    its `summary.task` stays empty."""

    def __init__(self, inner: Evaluator) -> None:
        self.inner = inner
        self.active = False

    def publish(self, record: TickRecord) -> None:
        self.active = self.active or record.mode == "active"
        self.inner.publish(record)

    def close(self) -> None:
        self.inner.close()

    def contribute(self, summary: RunSummary) -> None:
        if self.active:
            self.inner.contribute(summary)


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
            f"max foot slip {s.truth['max_foot_slip_m'] * 1000:.1f} mm (feet in stance)"
        )
        if bv := s.truth.get("base_velocity"):
            lines.append(f"  base velocity vx {bv['vx']:+.3f} m/s, vy {bv['vy']:+.3f} m/s, wz {bv['wz']:+.3f} rad/s "
                         f"(mean over ACTIVE {bv['window_s'][0]:.2f}..{bv['window_s'][1]:.2f} s, heading frame)")
    lines += format_calibration(s.calibration)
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


def format_calibration(cal: dict[str, Any]) -> list[str]:
    """The summary line of `summary.calibration` (none when no calibration was used)."""
    if not cal or "method" not in cal:
        return []
    planes = ", ".join(f"{w} {cal[w]['distance_m']:.3f} m" for w in ("task", "support") if cal.get(w))
    where = {"measured": "measured before the run", "file": f"from {cal['file']}", "recording": "the recording's",
             "scene": "the sim scene's nominal geometry"}.get(cal["origin"], cal["origin"])
    return [f"  calibration  {cal['method']}, {where}: {planes}" + ("" if cal.get("used", True) else " (not used)")]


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
    velocity_in: Any = None
    use: CalibrationUse | None = None
    failure: Exception | None = None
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
        static: StaticForceJob | None = None
        if cfg.controller == "bracing" and cfg.backend != "sim":
            if args.controller is not None:
                raise ConfigError(
                    "the bracing main job runs in the sim only (on the robot a task needs a surface "
                    "calibration: --controller policy --calibration FILE from shs-calibrate --backend g1)",
                    source="argument", key="--controller", expected="hold or policy with --backend " + cfg.backend)
            cfg = replace(cfg, controller="hold")  # on hardware the default is: ramp, then hold
        check_modes(cfg, args)
        if cfg.controller == "modular" and plan is None:
            cfg = modular_placement(cfg)
        # The calibration file: checked before anything opens (a refusal is exit 2, nothing moved).
        use = replay_calibration(cfg, plan) if plan is not None else load_checked_calibration(cfg)
        if use is not None and not args.quiet:
            for warning in use.warnings:
                print(f"shs-run: warning: {warning}", flush=True)
            if not use.used:
                print(f"shs-run: the {cfg.controller} reads no surfaces: {use.source} is only checked", flush=True)
        name = main_job_controller(cfg)  # once: it may read the bundle
        if name is not None:
            from shs_runtime.eval.experiments import MainJob

            keep = args.duration or plan is not None  # a replay lasts as long as its recording
            if use is None and plan is None:
                use = measure_main_job(MainJob(controller_name=name, bundle=cfg.bundle if name == "policy" else None),
                                       cfg, quiet=args.quiet)
            # a replay of an older run without its calibration: the nominal geometry
            job = MainJob(calibration=use.calibration if use is not None else None, controller_name=name,
                          bundle=cfg.bundle if name == "policy" else None)
            cfg = replace(cfg, sim=job.sim_config(cfg.sim), duration=cfg.duration if keep else job.duration)
            controller: Controller | None = job.controller
            task: TaskFn | None = job.task
        elif cfg.controller == "modular":
            static, use = make_modular(cfg, use)
            controller, task = static.controller, static.task
        else:
            controller, task, use = make_controller(cfg, use)
        activation_check = stance_check(cfg, use)
        backend = plan.backend if plan is not None else make_backend(cfg)
        if cfg.velocity_remote is not None:
            task = remote_velocity_task(backend, cfg.velocity_remote)
        if cfg.velocity_zenoh.enabled:  # before anything moves: a bad endpoint exits 2
            from shs_runtime.velocity_zenoh import ZenohVelocity

            velocity_in = ZenohVelocity(cfg.velocity_zenoh)
            velocity_in.start(source=str(args.config) if args.config else "velocity_zenoh")
            task = velocity_in.task
        check_wrench(cfg, backend)
        sinks: list[Sink] = [] if args.quiet else [EventPrinter()]
        inline = evaluation_sinks(backend, cfg, job, static)
        if record_path is not None:
            info = run_info(cfg, backend, controller, region=job.region if job is not None else None,
                            surfaces=use.calibration if use is not None else None,
                            calibration_origin=use.origin if use is not None else None)
            recorder = McapRecorder(record_path, info)
            sinks.append(recorder.async_sink(wall_clock=info.clock == "wall"))
            for truth_sink in (s for s in inline if isinstance(s, TruthSink)):
                truth_sink.listeners.append(recorder.add_truth)  # the truth channel, measured once
        if plan is not None:
            notes = controller_notes(plan, controller, use.calibration if use is not None else None)
            inline.append(ReplayCheck(plan.backend, plan.notes + notes))
        telemetry = open_telemetry(cfg, backend, inline, args)  # before anything moves: a bad endpoint exits 2
        if telemetry is not None:
            sinks.append(telemetry.sink)
            inline.append(telemetry.report)
            if not args.quiet:
                print(f"shs-run: telemetry on {', '.join(cfg.telemetry.endpoints or cfg.telemetry.connect)}: "
                      f"subscribe to {cfg.telemetry.key_prefix}/**", flush=True)
        runner = Runner(backend, controller=controller, task=task, config=cfg.runner,
                        working_side=cfg.sim.scene.working_side, sinks=sinks, inline_sinks=inline,
                        activation_check=activation_check)
        if plan is not None:
            plan.backend.on_end = runner.request_stop  # the end of the recording ends the run
            plan.backend.on_operator = repeat_operator(runner)  # e-stops, resets: at their ticks
        viewer = None
        if cfg.viewer:
            sim = sim_of(backend)
            assert sim is not None
            backend.open()  # the wrapper too: the F/T sensor opens with it
            viewer = SimViewer(sim)
        try:
            summary = _run_with_estops(runner, cfg, quiet=args.quiet,
                                       keys=error_keys(ESTOP_FLAGS, "estop.zenoh", args))
        except Exception as exc:
            if runner.failed is None:  # refused before any motion (open): exit 2 below
                raise
            summary, failure = runner.failed, exc  # it ran: exit 1 with the summary, below
        if viewer is not None:
            viewer.close()
        if velocity_in is not None:
            velocity_in.close()
            summary.sinks["velocity_zenoh"] = velocity_in.stats()
    except CalibrationFailed as exc:
        print(f"shs-run: error: {exc}", file=sys.stderr)
        return _calibration_failed(exc, args)
    except ShsError as exc:
        if velocity_in is not None:
            velocity_in.close()
        if telemetry is not None:
            telemetry.close()  # the run never started (the runner closes it after a run)
        if recorder is not None:
            recorder.discard_if_empty()
        print(f"shs-run: error: {exc}", file=sys.stderr)
        return 2
    if failure is not None:
        print(f"shs-run: error: {failure}", file=sys.stderr)
    if use is not None:
        summary.calibration = use.summary()
    if runner.activation_refused is not None:  # the robot never left HOLD: say why, even with --quiet
        print(f"shs-run: activation refused: {runner.activation_refused}", file=sys.stderr)
    if recorder is not None:
        summary.sinks["recorder"] = {**summary.sinks.get("recorder", {}), **recorder.stats()}
    g1_frames = getattr(backend, "frames", None)  # the G1 backend's CRC / tick / foreign drop counts
    if g1_frames is not None:
        frames = summary.safety.setdefault("frames", {})
        frames["backend"] = g1_frames.as_dict()
        writer = getattr(backend, "state_writer", None)
        frames["state_writer"] = writer.describe() if writer is not None else None
        latency = getattr(backend, "state_to_command", None)
        if latency is not None:
            frames["state_to_command_us"] = latency.summary_us()
    if isinstance(backend, WithWrench):  # the network F/T's counts (`hal.ft.FtStats`)
        summary.safety.setdefault("frames", {})["ft"] = {"sensor": backend.sensor.where,
                                                         **dataclasses.asdict(backend.sensor.stats)}
    arm_sdk = getattr(backend, "arm_sdk", None)
    if arm_sdk is not None and cfg.g1.arm_sdk.enabled:  # the weight as we sent it (the bridge sees the wire)
        summary.safety.setdefault("frames", {})["arm_sdk"] = {
            "weight_last": getattr(backend, "weight", None),
            "weight_max_step": getattr(backend, "weight_max_step", None),
            "release_error": getattr(backend, "release_error", None),
        }
    if args.summary_json is not None and not write_summary(summary, args.summary_json):
        return 2
    if not args.quiet:
        print(format_summary(summary))
        if g1_frames is not None:
            print("  g1 frames    " + ", ".join(f"{k} {v}" for k, v in g1_frames.as_dict().items()))
            fr = summary.safety["frames"]
            lat = fr.get("state_to_command_us")
            if lat:
                print(f"  g1 latency   state arrival -> command published p50 {lat['p50_us']:.0f} us, "
                      f"p99 {lat['p99_us']:.0f} us")
            print(f"  g1 state     from {fr.get('state_writer') or '-'}")
            sdk = fr.get("arm_sdk")
            if sdk:
                print(f"  g1 arm_sdk   weight at the end {sdk['weight_last']:.3f}, largest step per frame "
                      f"{sdk['weight_max_step']:.4f}" + (f", {sdk['release_error']}" if sdk["release_error"] else ""))
        ft = summary.safety.get("frames", {}).get("ft")
        if ft:
            print(f"  ft sensor    {ft['sensor']}: {ft['accepted']} samples of {ft['records']} records, lost "
                  f"{ft['gaps']}, out of order {ft['out_of_order']}, frozen {ft['frozen']}, "
                  f"bad status {ft['bad_status']}, saturated {ft['saturated']}")
        if job is not None and summary.task:
            print(job.format(summary.task))
        if static is not None and summary.task:
            print(static.format(summary.task))
        if telemetry is not None:
            from shs_runtime.telemetry.zenoh_sink import format_stats

            print(format_stats(summary.sinks.get("telemetry", {})))
        if recorder is not None:
            print(format_recording(summary.sinks["recorder"]))
        if summary.replay:
            print("\n".join(format_replay(summary.replay)))
    if failure is not None and not isinstance(failure, ShsError):
        raise failure  # a bug: its traceback, after the summary
    failed = summary.fell or bool(summary.faults) or summary.error is not None or failure is not None
    return 1 if failed else 0


def write_summary(summary: RunSummary, path: Path) -> bool:
    """Write the summary JSON; False (and the error printed) when it can not be written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary.as_dict(), indent=2, default=str) + "\n")
    except OSError as exc:
        print(f"shs-run: error: cannot write {path}: {exc.strerror}", file=sys.stderr)
        return False
    return True


def _calibration_failed(exc: CalibrationFailed, args: argparse.Namespace) -> int:
    """Exit 1 after a failed main-job calibration: the calibration run's summary, with why."""
    summary = exc.outcome.summary
    summary.error = str(exc)
    summary.calibration = {"origin": "measured", "ok": False, "problems": list(exc.outcome.problems),
                           "measurement": {"sim_time_s": summary.duration_s, "wall_time_s": exc.wall_s}}
    if args.summary_json is not None and not write_summary(summary, args.summary_json):
        return 2
    if not args.quiet:
        print(format_summary(summary))
    return 1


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
