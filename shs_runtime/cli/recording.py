"""`shs-run --record` and `shs-run --backend replay`: what the CLI adds around the runner.

- `run_info`: the metadata and files a recording carries (run configuration, robot description,
  bundle manifest and ONNX hashes, support configuration, calibration: the controller's
  `calibration.json`, and the run's surface calibration as `calibration.yaml`, in the format of
  a calibration file, with `calibration_origin` (measured / file / recording / scene) and
  `calibration_file` in the `shs.run` metadata).
- `recorded_calibration`: the surface calibration a recording was made with (a replay uses it,
  so the controller is built as it was, without measuring again).
- `plan_replay`: the configuration of a replay (the recorded run configuration, with the keys
  of `--config` and the flags on top), its refusals (another robot or working side; schema
  version and file problems are refused by `hal.replay`), and the notes that say in advance
  why the replay will not be bit-identical (another controller, configuration or bundle, a
  wall-clock recording).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from calibration.surfaces import SurfaceCalibration
from hal.backend import Backend, LockstepBackend
from hal.errors import ConfigError
from hal.record.schema import META_RUN, plain
from hal.replay.backend import ReplayBackend
from hal.replay.recording import RecordingHeader, read_header
from hal.robot.description import default_description
from hal.schema import decode_utf8, from_dict, load_yaml, parse_yaml, to_dict
from policies.bracing import BracingController
from policies.controller import Controller
from policies.dual_policy import DualPolicyController
from safety.config import load_safety_config
from shs_runtime.telemetry.recorder import Attachment, RunInfo

if TYPE_CHECKING:
    from shs_runtime.cli.run import RunConfig
    from shs_runtime.runner import Runner

IGNORED_IN_REPLAY = (
    "backend", "controller", "recording", "record", "duration", "viewer", "estop", "telemetry", "truth", "g1",
    "sim.realtime", "calibration",
)
"""Run-configuration keys left out of the replay's configuration differences: the backend is the
recording; e-stop inputs, telemetry, evaluation and transport are not inputs of the loop (e-stop
and telemetry come from the replay's command line, never from the recording); the controller and
the calibration are compared by `controller_notes`, by what was built (a replay is told the
recorded calibration, not the recorded file name, unless it is given one)."""

CALIBRATION_ATTACHMENT = "calibration.yaml"
"""The run's surface calibration in a recording, as a calibration file (`load_calibration`'s format)."""


def description_bytes() -> bytes:
    """The bundled robot description file (the one `default_description()` loads)."""
    return Path(str(resources.files("hal.robot").joinpath("data/g1_29dof.json"))).read_bytes()


def run_info(
    cfg: RunConfig,
    backend: Backend,
    controller: Controller | None,
    *,
    region: str | None = None,
    surfaces: SurfaceCalibration | None = None,
    calibration_origin: str | None = None,
) -> RunInfo:
    """What a recording of this run says about it.

    Args:
        cfg: the run configuration (recorded as JSON).
        backend: the run's backend (name, wrench, clock).
        controller: the ACTIVE controller (None: the hold).
        region: the bracing job's task region (its bundled support configuration is attached).
        surfaces: the run's surface calibration (attached as `calibration.yaml`).
        calibration_origin: where it came from (measured, file, recording, scene), in `shs.run`.
    """
    attachments: list[Attachment] = []
    extra: dict[str, str] = {}
    if cfg.support is not None:
        attachments.append(Attachment.from_file("support.yaml", cfg.support, "application/yaml"))
    elif cfg.controller == "policy" or region is not None:
        from shs_runtime.trso.support import bundled_configuration_path

        path = bundled_configuration_path(region or "T1")
        attachments.append(Attachment.from_file("support.yaml", path, "application/yaml"))
    if isinstance(controller, DualPolicyController):
        bundle = controller.bundle
        manifest = bundle.path / "manifest.yaml"
        if manifest.is_file():
            attachments.append(Attachment.from_file("bundle/manifest.yaml", manifest, "application/yaml"))
        extra["bundle_path"] = str(bundle.path)
        for actor, info in bundle.onnx.items():
            extra[f"bundle_{actor}_sha256"] = info.sha256
        calibration = to_dict(controller.config.calibration)
    elif isinstance(controller, BracingController):
        calibration = to_dict(controller.cal)
    else:
        calibration = None
    if calibration is not None:
        data = json.dumps(plain(calibration), sort_keys=True).encode()
        attachments.append(Attachment("calibration.json", "application/json", data))
    if surfaces is not None:
        attachments.append(Attachment(CALIBRATION_ATTACHMENT, "application/yaml", calibration_bytes(surfaces)))
        extra["calibration_origin"] = calibration_origin or "unknown"
        extra["calibration_method"] = surfaces.method
        if calibration_origin == "file" and cfg.calibration is not None:
            extra["calibration_file"] = str(cfg.calibration)
    lockstep = isinstance(backend, LockstepBackend) and backend.capabilities.supports_lockstep
    return RunInfo(
        robot=default_description().name,
        robot_description=description_bytes(),
        working_side=cfg.sim.scene.working_side,
        backend=backend.capabilities.name,
        controller=controller.name if controller is not None else "hold",
        clock="lockstep" if lockstep else "wall",
        pd_period_s=cfg.runner.pd_period,
        has_wrench=backend.capabilities.has_wrench,
        run_config=to_dict(cfg),
        attachments=attachments,
        extra=extra,
    )


def calibration_bytes(cal: SurfaceCalibration) -> bytes:
    """The text of a calibration file of `cal` (what `SurfaceCalibration.save` writes)."""
    head = "# SHS surface calibration (shs-calibrate); frame {H}, SI units\n"
    return (head + yaml.safe_dump(cal.as_dict(), sort_keys=False)).encode()


def recorded_calibration(header: RecordingHeader) -> SurfaceCalibration | None:
    """The surface calibration a run was recorded with (None: none, or the scene's nominal
    geometry, which a replay rebuilds from the recorded configuration as the run did).

    Raises:
        ConfigError: the attachment is not a valid calibration (names the recording and the key).
    """
    att = header.attachments.get(CALIBRATION_ATTACHMENT)
    if att is None or header.run.get("calibration_origin") == "scene":
        return None
    source = f"{header.path}: attachment {CALIBRATION_ATTACHMENT}"
    data = parse_yaml(decode_utf8(att.data, source), source)
    return from_dict(SurfaceCalibration, data, source=source)


@dataclass
class ReplayPlan:
    """A replay, ready to build: its configuration, backend and notes."""

    config: RunConfig
    """The run configuration to replay with; `backend` is the recorded run's (sim, g1), so the
    controller is built as it was for the recorded run."""
    recorded: RunConfig
    """The recorded run configuration."""
    backend: ReplayBackend
    header: RecordingHeader
    differences: dict[str, dict[str, Any]]
    """Run-configuration keys that differ from the recording: key -> {recorded, replayed}."""
    notes: list[str]


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The run-configuration keys a replay takes from the command line instead of the recording:
    the keys present in `--config`, then the flags."""
    data: dict[str, Any] = {}
    if args.config is not None:
        data = dict(load_yaml(args.config) or {})
    for flag, key in (("controller", "controller"), ("bundle", "bundle"), ("support", "support"),
                      ("duration", "duration"), ("record", "record"), ("calibration", "calibration")):
        value = getattr(args, flag)
        if value is not None:
            data[key] = str(value) if isinstance(value, Path) else value
    if args.safety_config is not None:
        data.setdefault("runner", {})
        data["runner"] = {**data["runner"], "safety": to_dict(load_safety_config(args.safety_config))}
    return data


def plan_replay(cfg: RunConfig, args: argparse.Namespace) -> ReplayPlan:
    """The replay of `cfg.recording`: its header checked, the recorded configuration merged.

    Raises:
        ConfigError: no --recording; not an MCAP recording of this schema version (named by
            `hal.replay`); another robot; another working side than asked for.
    """
    if cfg.recording is None:
        raise ConfigError("--backend replay needs --recording FILE", source="argument", key="--recording",
                          expected="an MCAP file written by shs-run --record")
    header = read_header(cfg.recording)
    path = cfg.recording
    ours = default_description().name
    if header.robot != ours:
        raise ConfigError("recording of another robot", source=path, key=f"metadata {META_RUN}.robot",
                          expected=ours, found=header.robot)
    extra = overrides(args)
    merged = _merge(header.run_config, extra)
    merged["record"] = extra.get("record")  # never the recorded run's own file
    merged["calibration"] = extra.get("calibration")  # the recorded calibration is in the recording
    recorded = from_dict(type(cfg), header.run_config, source=f"{path}: metadata shs.run_config")
    replayed = from_dict(type(cfg), merged, source=str(args.config) if args.config else f"{path}: run configuration")
    side = replayed.sim.scene.working_side
    if side != header.working_side:
        raise ConfigError("the recording was made with another working side", source=str(args.config or path),
                          key="sim.scene.working_side", expected=header.working_side, found=side)
    replayed = replace(
        replayed,
        backend="g1" if header.backend == "g1" else "sim" if header.backend == "sim" else recorded.backend,
        recording=path,
        viewer=False,
        sim=replace(replayed.sim, realtime=False),
        estop=cfg.estop,
        telemetry=cfg.telemetry,
    )
    differences = _differences(to_dict(recorded), to_dict(replayed))
    notes: list[str] = []
    if header.clock == "wall":
        notes.append(
            f"recorded on a wall clock (backend {header.backend}): the replay runs in lockstep, so loop overruns "
            "are not reproduced and a controller result that arrived late in the recording is used in its "
            "submitting tick here"
        )
    if replayed.runner.lockstep_overruns:
        notes.append(
            "runner.lockstep_overruns is on: a controller step slower than its budget is charged in sim time by "
            "its wall-clock duration, which differs between the recording and the replay"
        )
    if differences:
        notes.append("configuration differs from the recording: " + ", ".join(
            f"{k} ({v['recorded']!r} -> {v['replayed']!r})" for k, v in differences.items()))
    return ReplayPlan(config=replayed, recorded=recorded, backend=ReplayBackend(path, header), header=header,
                      differences=differences, notes=notes)


def repeat_operator(runner: Runner) -> Callable[[str, int], None]:
    """The replay backend's `on_operator`: repeat a recorded operator input on the runner, so the
    replayed loop sees it at the same tick (e-stop, reset, activation)."""

    def repeat(what: str, tick: int) -> None:
        del tick
        if what == "estop":
            runner.emergency_stop("replay of a recorded e-stop")
        elif what == "reset":
            runner.request_reset()
        elif what == "activate":
            runner.request_activate()

    return repeat


def controller_notes(
    plan: ReplayPlan, controller: Controller | None, surfaces: SurfaceCalibration | None = None
) -> list[str]:
    """Why the replayed controller may compute other targets than the recorded one (`surfaces`:
    the replay's surface calibration, compared with the recorded one)."""
    notes = []
    name = controller.name if controller is not None else "hold"
    if name != plan.header.controller:
        notes.append(f"controller differs: recorded {plan.header.controller}, replayed {name}")
    run = plan.header.run
    if isinstance(controller, DualPolicyController):
        for actor, info in controller.bundle.onnx.items():
            recorded = run.get(f"bundle_{actor}_sha256")
            if recorded is not None and recorded != info.sha256:
                notes.append(f"bundle differs: {actor} ONNX sha256 recorded {recorded[:12]}, now {info.sha256[:12]}")
        manifest = controller.bundle.path / "manifest.yaml"
        att = plan.header.attachments.get("bundle/manifest.yaml")
        if att is not None and manifest.is_file() and hashlib.sha256(manifest.read_bytes()).hexdigest() != att.sha256:
            notes.append("bundle differs: manifest.yaml is not the recorded one")
    att = plan.header.attachments.get(CALIBRATION_ATTACHMENT)
    if att is not None and surfaces is not None and calibration_bytes(surfaces) != att.data:
        notes.append("calibration differs from the recorded one: the controller is told other surfaces")
    desc_sha = hashlib.sha256(description_bytes()).hexdigest()
    if run.get("robot_description_sha256") != desc_sha:
        notes.append("robot description differs from the recorded one (sha256): limits, gains, kinematics may differ")
    return notes


def format_replay(replay: dict[str, Any]) -> list[str]:
    """The shs-run summary lines of `summary.replay`."""
    head = f"  replay       {replay['ticks']} ticks compared"
    if replay["identical"]:
        lines = [head + ": every command bit-identical to the recording"]
    else:
        first = replay["first_difference_tick"]
        where = f"first at tick {first} ({replay['first_difference_t']:.3f} s)" if first is not None else "modes only"
        lines = [head + f": {replay['differing_ticks']} differ, {where}, "
                        f"max |difference| {replay['max_abs_command_difference']:.6g}"]
        joints = list(replay["per_joint"].items())[:6]
        if joints:
            lines.append("               " + ", ".join(f"{n} {d['field']} {d['max_abs']:.3g}" for n, d in joints)
                         + (" ..." if len(replay["per_joint"]) > 6 else ""))
        if replay["mode_differences"]:
            m = replay["first_mode_difference"]
            lines.append(f"               modes differ on {replay['mode_differences']} ticks, first at tick "
                         f"{m['tick']} ({m['recorded']} recorded, {m['replayed']} replayed)")
    lines += [f"    note: {n}" for n in replay["notes"]]
    return lines


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _differences(recorded: Any, replayed: Any, prefix: str = "") -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    if isinstance(recorded, dict) and isinstance(replayed, dict):
        for k in sorted(set(recorded) | set(replayed)):
            key = f"{prefix}{k}"
            if key in IGNORED_IN_REPLAY:
                continue
            out |= _differences(recorded.get(k), replayed.get(k), f"{key}.")
        return out
    if recorded != replayed:
        out[prefix.rstrip(".")] = {"recorded": recorded, "replayed": replayed}
    return out
