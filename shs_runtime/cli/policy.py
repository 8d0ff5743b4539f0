"""`shs-policy`: inspect, import and check policies (SHS dual-policy bundles and any spec).

    shs-policy inspect PATH [--json]       a bundle: contract, observation layout, joints,
                                           provenance; any other policy (spec YAML, ONNX, a
                                           unitree_rl_lab or mjlab export): its spec, each
                                           network's input term by term, the joint map
    shs-policy spec --from FILE [--out spec.yaml]   write a spec from a framework export, the
                                           parts it does not say marked FILL_IN
    shs-policy terms [--json]              the observation terms a spec can use
    shs-policy check BUNDLE [--seconds 3]  load, run in the sim (lockstep), report action
                                           ranges, NaN checks and inference latency

Exit codes: 0 ok; 1 the check found a problem (non-finite action, controller fault, or a fall
with --strict); 2 the bundle was refused or an argument is bad (the message names the file,
the key, and expected vs found).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from hal.errors import ConfigError, ShsError
from hal.schema import Range, arg_type
from policies.bundle import PolicyBundle, is_bundle_dir, load_bundle, manifest_to_dict
from policies.controller import LinearSpeed, YawRate
from policies.observation import LAYOUT_NAME, OBS_SIZE, SHS143, format_layout, layout_table
from policies.spec import LoadedSpec, compact_values
from policies.wbkr import K_STAR_PARTS, K_T_PARTS


# ---------------------------------------------------------------------------------------
# inspect
# ---------------------------------------------------------------------------------------
def describe(bundle: PolicyBundle) -> dict[str, Any]:
    """The bundle as plain data: what `inspect --json` prints."""
    m = bundle.manifest
    action_names = list(m.actors.arm.joint_names + m.actors.body.joint_names)
    joints = []
    for k, (name, motor) in enumerate(zip(action_names, bundle.action_joint_idx, strict=True)):
        joints.append({
            "action_index": k,
            "actor": "arm" if k < len(m.actors.arm.joint_names) else "body",
            "name": name,
            "motor_index": int(motor),
            "q0_rad": float(bundle.q0[motor]),
            "scale_rad": float(bundle.action_scale[motor]),
            "kp": float(bundle.kp[motor]),
            "kd": float(bundle.kd[motor]),
        })
    actors = {}
    for actor in ("arm", "body"):
        info = bundle.onnx[actor]
        spec = getattr(m.actors, actor)
        actors[actor] = {
            "file": str(info.path),
            "sha256": info.sha256,
            "opset": info.opset,
            "ir_version": info.ir_version,
            "producer": info.producer,
            "input": {"name": info.input_name, "shape": list(info.input_shape), "dtype": "float32"},
            "output": {"name": info.output_name, "shape": list(info.output_shape), "dtype": "float32"},
            "normalizer": spec.normalizer.kind
            + (f" (clip {spec.normalizer.clip})" if spec.normalizer.clip is not None else ""),
            "contract_in_metadata": any(k.startswith("shs.") for k in info.metadata),
            "joint_names": list(spec.joint_names),
        }
    return {
        "bundle": str(bundle.path),
        "contract_source": bundle.contract_source,
        "format": m.format,
        "version": m.version,
        "name": m.name,
        "robot": m.robot,
        "working_side": m.working_side,
        "rates": {"policy_hz": m.rates.policy_hz, "pd_hz": m.rates.pd_hz},
        "action": {"clip": m.action.clip, "mapping": "q* = q0 + scale * a_t, a_t = [a_w, a_b]"},
        "observation": {
            "layout": LAYOUT_NAME,
            "size": OBS_SIZE,
            "slices": layout_table(SHS143),
            "joint_names": list(m.observation.joint_names),
            "wbkr": {
                "frames": manifest_to_dict(m)["observation"]["wbkr_frames"],
                "k_star_parts": list(K_STAR_PARTS),
                "k_t_parts": list(K_T_PARTS),
            },
        },
        "actors": actors,
        "joints": joints,
        "provenance": m.provenance,
        "notes": list(bundle.notes),
    }


def format_description(d: dict[str, Any]) -> str:
    """`describe` as text."""
    lines = [
        f"bundle       {d['bundle']}  ({d['format']} v{d['version']}, name '{d['name']}')",
        f"contract     {d['contract_source']}",
        f"robot        {d['robot']}   working side {d['working_side']}   "
        f"rates {d['rates']['policy_hz']:g} Hz policy / {d['rates']['pd_hz']:g} Hz PD",
        f"action       {d['action']['mapping']}, clip {d['action']['clip']}",
        "actors",
    ]
    for actor, a in d["actors"].items():
        lines.append(
            f"  {actor:<5} {Path(a['file']).name:<10} sha256 {a['sha256'][:12]}  opset {a['opset']}  "
            f"{a['input']['name']}{a['input']['shape']} -> {a['output']['name']}{a['output']['shape']}  "
            f"normaliser {a['normalizer']}  contract in metadata: "
            f"{'yes' if a['contract_in_metadata'] else 'NO'}"
        )
    lines += ["", f"observation  {d['observation']['layout']} ({d['observation']['size']})",
              format_layout(SHS143), ""]
    lines.append("observation joint order (q - q0, dq): " + ", ".join(d["observation"]["joint_names"]))
    w = d["observation"]["wbkr"]
    lines.append("WBKR frames  " + ", ".join(f"{k}={v}" for k, v in w["frames"].items()))
    lines.append("  k* = [" + ", ".join(w["k_star_parts"]) + "]   k_t = [" + ", ".join(w["k_t_parts"]) + "]")
    lines += ["", f"{'a':>3}  {'actor':<5} {'joint':<28} {'motor':>5} {'q0 rad':>8} {'scale':>6} "
              f"{'kp':>8} {'kd':>7}"]
    lines += [
        f"{j['action_index']:>3}  {j['actor']:<5} {j['name']:<28} {j['motor_index']:>5} {j['q0_rad']:>8.3f} "
        f"{j['scale_rad']:>6.3f} {j['kp']:>8.2f} {j['kd']:>7.3f}"
        for j in d["joints"]
    ]
    lines += ["", "provenance   " + (json.dumps(d["provenance"], default=str) if d["provenance"] else "none")]
    lines += [f"note         {n}" for n in d["notes"]]
    return "\n".join(lines)


def describe_spec(spec: LoadedSpec) -> dict[str, Any]:
    """A spec: its networks (files, tensors, input term by term) and the joint map."""
    from hal.robot.description import default_description

    desc = default_description()
    s = spec.spec
    joints = []
    for net in spec.networks:
        for i, m in enumerate(net.action_idx):
            joints.append({"network": net.spec.name, "output_index": i, "name": desc.joint_names[m],
                           "motor_index": int(m), "default_rad": float(spec.default_pose[m]),
                           "offset_rad": float(net.action_offset[i]), "scale_rad": float(net.action_scale[i]),
                           "kp": float(spec.kp[m]), "kd": float(spec.kd[m])})
    held = [{"name": desc.joint_names[m], "motor_index": int(m), "default_rad": float(spec.default_pose[m]),
             "kp": float(spec.kp[m]), "kd": float(spec.kd[m])} for m in range(len(desc.joint_names))
            if not spec.driven[m]]
    nets = spec.layout()
    for d, net in zip(nets, spec.networks, strict=True):
        d.update(sha256=net.onnx.sha256, opset=net.onnx.opset, input_shape=list(net.onnx.input_shape),
                 output_shape=list(net.onnx.output_shape), normalizer=net.spec.normalizer.kind,
                 history_order=net.spec.history_order,
                 action_clip=None if net.action_clip is None else compact_values(net.action_clip))
    return {"spec": str(spec.path), "name": s.name, "robot": s.robot, "control_hz": s.control_hz,
            "needs_task": spec.needs_task, "networks": nets, "joints": joints, "held": held,
            "provenance": s.provenance, "notes": list(spec.notes)}


def format_spec(d: dict[str, Any]) -> str:
    """`describe_spec` as text."""
    lines = [f"policy       {d['spec']}  (name '{d['name']}')",
             f"robot        {d['robot']}   control {d['control_hz']:g} Hz"
             + ("   SHS task terms: needs a calibration and a support reference" if d["needs_task"] else "")]
    for n in d["networks"]:
        lines += ["", f"network '{n['network']}'  {Path(n['file']).name}  sha256 {n['sha256'][:12]}  "
                      f"opset {n['opset']}  {n['input']}{n['input_shape']} -> {n['output']}{n['output_shape']}  "
                      f"normaliser {n['normalizer']}  history {n['history_order'].replace('_', ' ')}  "
                      f"action clip {n['action_clip']}",
                  f"  {'offset':>6} {'size':>4} {'hist':>4}  {'term':<24} {'unit':<16} {'frame':<14} "
                  f"{'scale':<10} {'clip':<14} params"]
        for t in n["terms"]:
            sc = t["scale"] if isinstance(t["scale"], float) else "per element"
            lines.append(f"  {t['offset']:>6} {t['size']:>4} {t['history']:>4}  {t['term']:<24} {t['unit']:<16} "
                         f"{t['frame']:<14} {sc!s:<10} {t['clip']!s:<14} {t['params'] or ''}")
        lines.append(f"  {'total':>6} {n['input_size']:>4}")
    lines += ["", f"{'net':<8} {'out':>3}  {'joint':<28} {'motor':>5} {'default':>8} {'offset':>8} {'scale':>6} "
                  f"{'kp':>8} {'kd':>7}"]
    lines += [f"{j['network']:<8} {j['output_index']:>3}  {j['name']:<28} {j['motor_index']:>5} "
              f"{j['default_rad']:>8.3f} {j['offset_rad']:>8.3f} {j['scale_rad']:>6.3f} {j['kp']:>8.2f} {j['kd']:>7.3f}"
              for j in d["joints"]]
    if d["held"]:
        lines += ["", "held at the default pose: " + ", ".join(f"{h['name']} ({h['default_rad']:.3f} rad, "
                                                               f"kp {h['kp']:g})" for h in d["held"])]
    lines += ["", "provenance   " + (json.dumps(d["provenance"], default=str) if d["provenance"] else "none")]
    lines += [f"note         {n}" for n in d["notes"]]
    return "\n".join(lines)


def write_imported_spec(source: Path, out: Path | None, force: bool = False) -> tuple[str, list[tuple[str, str]]]:
    """`shs-policy spec --from`: the import as YAML (to `out`, its network paths relative to it)."""
    import os

    from policies.importers import import_policy, spec_yaml

    imp = import_policy(source)
    base = (out.parent if out is not None else Path.cwd()).resolve()
    for net in imp.spec.get("networks", []):
        net["file"] = os.path.relpath((imp.path.parent / net["file"]).resolve(), base)
    text = spec_yaml(imp)
    if out is not None:
        if out.exists() and not force:
            raise ConfigError("the output file exists", source="argument", key="--out",
                              expected="a new file (or --force)", found=str(out))
        out.write_text(text)
    return text, imp.missing


# ---------------------------------------------------------------------------------------
# check
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class CheckConfig:
    """What `shs-policy check` runs."""

    bundle: Path
    seconds: Annotated[float, Range(0.0, 3600.0, lo_open=True)] = 3.0
    """Time in ACTIVE, after the 2 s ramp and 1 s hold [s] (a bundle that takes over once braced:
    after the bracing controller's approach, 6.4 s)."""
    seed: Annotated[int, Range(0, 2**32 - 1)] = 0
    """Seed of the sim's noise generator."""
    velocity: tuple[LinearSpeed, LinearSpeed, YawRate] = (0.0, 0.0, 0.0)
    """The base-velocity command of a locomotion policy [m/s, m/s, rad/s]."""
    strict: bool = False
    """Also fail on a fall or any safety fault (an untrained bundle will fall)."""


def run_check(cfg: CheckConfig) -> dict[str, Any]:
    """Load the bundle, run it in the sim in lockstep through the real runner, report.

    The runner and the sim backend sit above `policies` in the dependency order; the CLI is
    the top of the stack, so they are imported here and nowhere else in this package.
    """
    from hal.sim.backend import SimBackend, SimConfig
    from hal.sim.scene import SceneConfig
    from policies.braced_policy import takes_over_braced
    from policies.task import SceneSurfaces, policy_for_scene
    from shs_runtime.eval.experiments import make_controller as trial_controller
    from shs_runtime.eval.experiments import stance_foot
    from shs_runtime.eval.truth import TruthSink
    from shs_runtime.runner import Runner, RunnerConfig

    if cfg.seconds <= 0:
        raise ConfigError("must be > 0", source="argument", key="--seconds", found=cfg.seconds)
    if not is_bundle_dir(cfg.bundle):
        return _run_spec_check(cfg)
    bundle = load_bundle(cfg.bundle)
    runner_cfg = RunnerConfig()
    # Placed where its task puts it: the feet of the support configuration it braces from (the
    # scene's start would leave a trained policy out of reach of its panels, falling at once).
    sim_cfg = SimConfig(scene=SceneConfig(working_side=bundle.working_side), seed=cfg.seed,
                        initial_base_xy=stance_foot("policy", "T1"))
    sc = sim_cfg.scene
    surfaces = SceneSurfaces.from_scene(sc, start_xy=sim_cfg.initial_base_xy, start_yaw=sim_cfg.initial_yaw,
                                        who="shs-policy check")
    controller: Any
    controller, task = policy_for_scene(
        cfg.bundle, surfaces, working_side=bundle.working_side,
        control_dt=runner_cfg.pd_period * runner_cfg.control_decimation,
        pd_period=runner_cfg.pd_period,
    )
    approach = 0.0
    if takes_over_braced(bundle.manifest.provenance):  # braced by the bracing controller first
        controller, _, approach = trial_controller("policy", "T1", str(cfg.bundle))
    backend = SimBackend(sim_cfg)
    runner = Runner(backend, controller=controller, task=task, config=runner_cfg,
                    working_side=bundle.working_side, inline_sinks=[TruthSink(backend)])
    duration = runner_cfg.ramp_duration + runner_cfg.hold_duration + approach + cfg.seconds
    summary = runner.run(duration, handle_signals=False)
    return _check_result(cfg, controller, summary, runner_cfg)


def _check_result(cfg: CheckConfig, controller: Any, summary: Any, runner_cfg: Any) -> dict[str, Any]:
    rep = controller.report()
    ranges = {k: v for k, v in rep["action_range"].items() if v is not None}
    non_finite = [f for f in summary.faults if f["watchdog"] in ("controller", "command")]
    peak = max((max(abs(lo), abs(hi)) for lo, hi in ranges.values()), default=0.0)
    problems = [f"{f['watchdog']}: {f['reason']}" for f in non_finite]
    if controller.ticks == 0:
        problems.append("the controller never ran (the runner did not reach ACTIVE)")
    if cfg.strict and (summary.fell or summary.faults):
        problems += [f"{f['watchdog']}: {f['reason']}" for f in summary.faults if f not in non_finite]
        if summary.fell:
            problems.append("the robot fell")
    return {
        "bundle": str(cfg.bundle),
        "ok": not problems,
        "problems": problems,
        "policy_ticks": controller.ticks,
        "active_s": summary.modes.get("active", 0) * runner_cfg.pd_period,
        "non_finite_actions": bool(non_finite),
        "action_abs_max": peak,
        "action_range": ranges,
        "latency_us": rep["latency_us"],
        "run": {
            "final_mode": summary.final_mode,
            "fell": summary.fell,
            "faults": summary.faults,
            "truth": summary.truth,
            "error": summary.error,
        },
    }


def _run_spec_check(cfg: CheckConfig) -> dict[str, Any]:
    """`run_check` for a policy that is not an SHS bundle: on the empty floor, the command
    `cfg.velocity`, the hand-over to its own pose and gains, then `seconds` in ACTIVE."""
    from dataclasses import replace

    import numpy as np

    from hal.sim.backend import SimBackend, SimConfig
    from hal.sim.scene import SceneConfig
    from policies.controller import TaskCommand
    from policies.importers import load_policy
    from policies.spec_policy import SpecPolicyController
    from shs_runtime.eval.truth import TruthSink
    from shs_runtime.runner import Runner, RunnerConfig

    spec = load_policy(cfg.bundle)
    if spec.needs_task:
        raise ConfigError("a policy with SHS task terms is checked from its bundle directory", source=str(spec.path),
                          key="networks", expected="a bundle directory (manifest.yaml)")
    controller = SpecPolicyController(spec)
    runner_cfg = RunnerConfig()
    decimation = max(1, round(1.0 / (spec.spec.control_hz * runner_cfg.pd_period)))
    runner_cfg = replace(runner_cfg, control_decimation=decimation)
    scene = replace(SceneConfig(), task_surface=None, support_surface=None)
    backend = SimBackend(SimConfig(scene=scene, seed=cfg.seed))
    v = np.array(cfg.velocity, dtype=float)
    runner = Runner(backend, controller=controller, task=lambda t: TaskCommand(t=t, base_velocity=v),
                    config=runner_cfg, inline_sinks=[TruthSink(backend)])
    duration = runner_cfg.ramp_duration + runner_cfg.hold_duration + runner_cfg.handover_duration + cfg.seconds
    summary = runner.run(duration, handle_signals=False)
    return _check_result(cfg, controller, summary, runner_cfg)


def format_check(r: dict[str, Any]) -> str:
    lat = r["latency_us"]
    lines = [
        f"shs-policy check: {r['bundle']}: {'OK' if r['ok'] else 'PROBLEMS'}",
        f"  policy ticks  {r['policy_ticks']} ({r['active_s']:.2f} s active)",
        f"  actions       finite: {'no' if r['non_finite_actions'] else 'yes'}   max |a| {r['action_abs_max']:.3f}",
        "  latency [us]  " + "   ".join(
            f"{k} p50 {v['p50_us']:.0f} p99 {v['p99_us']:.0f}" for k, v in lat.items()
        ),
        f"  run           final mode {r['run']['final_mode']}, fell {'YES' if r['run']['fell'] else 'no'}, "
        f"{len(r['run']['faults'])} fault(s)",
    ]
    bv = (r["run"].get("truth") or {}).get("base_velocity")
    if bv:
        lines.append(f"  base velocity vx {bv['vx']:+.3f} vy {bv['vy']:+.3f} m/s, wz {bv['wz']:+.3f} rad/s (ACTIVE)")
    lines += [f"    tick {f['tick']}: {f['watchdog']} -> {f['level']}: {f['reason']}" for f in r["run"]["faults"]]
    if r["action_range"]:
        lines.append("  action range per joint (policy order):")
        lines += [f"    {n:<28} [{lo:+.3f}, {hi:+.3f}]" for n, (lo, hi) in r["action_range"].items()]
    lines += [f"  problem: {p}" for p in r["problems"]]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shs-policy", description="Inspect and check SHS dual-policy bundles.")
    sub = p.add_subparsers(dest="command", required=True)
    i = sub.add_parser("inspect", help="print a policy's contract: observation layout term by term, joints, gains")
    i.add_argument("bundle", type=Path, metavar="PATH",
                   help="a bundle directory, spec YAML, ONNX file or framework export (deploy.yaml, run directory)")
    i.add_argument("--json", action="store_true", help="print JSON")
    sp = sub.add_parser("spec", help="write a policy spec from a framework export (unitree_rl_lab, mjlab)")
    sp.add_argument("--from", dest="source", type=Path, required=True, metavar="FILE",
                    help="deploy.yaml, an ONNX file with mjlab metadata, or an export directory")
    sp.add_argument("--out", type=Path, help="write here (default: print)")
    sp.add_argument("--force", action="store_true", help="overwrite --out")
    t = sub.add_parser("terms", help="list the observation terms a spec can use")
    t.add_argument("--json", action="store_true", help="print JSON")
    c = sub.add_parser("check", help="load, run a few seconds in the sim, report actions and latency")
    c.add_argument("bundle", type=Path, metavar="PATH", help="a bundle directory or any policy (spec, ONNX, export)")
    c.add_argument("--velocity", type=float, nargs=3, metavar=("VX", "VY", "WZ"), default=(0.0, 0.0, 0.0),
                   help="base-velocity command of a locomotion policy (default: stand)")
    c.add_argument("--seconds", type=arg_type(CheckConfig, "seconds"), default=3.0,
                   help="time in ACTIVE [s] (default 3)")
    c.add_argument("--seed", type=arg_type(CheckConfig, "seed"), default=0, help="sim noise seed")
    c.add_argument("--strict", action="store_true", help="also fail on a fall or any safety fault")
    c.add_argument("--json", action="store_true", help="print JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "inspect":
            if is_bundle_dir(args.bundle):
                d = describe(load_bundle(args.bundle))
                print(json.dumps(d, indent=2, default=str) if args.json else format_description(d))
                return 0
            from policies.importers import load_policy

            d = describe_spec(load_policy(args.bundle))
            print(json.dumps(d, indent=2, default=str) if args.json else format_spec(d))
            return 0
        if args.command == "terms":
            from policies.terms import term_table

            rows = term_table()
            if args.json:
                print(json.dumps(rows, indent=2))
            else:
                for r in rows:
                    print(f"{r['name']:<24} {r['unit']:<16} {r['frame']:<16} {r['formula']}"
                          + (f"  [params: {r['params']}]" if r["params"] else ""))
            return 0
        if args.command == "spec":
            text, missing = write_imported_spec(args.source, args.out, args.force)
            if args.out is None:
                print(text, end="")
            else:
                print(f"shs-policy: spec written to {args.out}")
            if missing:
                print(f"shs-policy: {len(missing)} part(s) to fill in (marked FILL_IN): "
                      + "; ".join(f"{k}: {why}" for k, why in missing), file=sys.stderr)
            return 0
        r = run_check(CheckConfig(bundle=args.bundle, seconds=args.seconds, seed=args.seed, strict=args.strict,
                                  velocity=tuple(args.velocity)))
    except ShsError as exc:
        print(f"shs-policy: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(r, indent=2, default=str) if args.json else format_check(r))
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
