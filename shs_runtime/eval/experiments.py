"""Trials of the paper's experiments in the lockstep sim: set-up, recording, per-trial metrics.

A trial is one sim run (`Runner` in lockstep) of one controller on one trajectory. Trials
differ by seed: sensor noise (`SimConfig.noise`), task/support friction (+-25 %) and the
robot's placement (+-5 mm, +-0.01 rad heading).

Calibration (`TrialSpec.calibrate`, on by default): before the trial, the surfaces the
controller uses are measured by the surface probe (`shs_runtime.calibrate.sim_calibration`) in
a sim episode of their own with the trial's placement (so the same {H}), the probe told only
the nominal geometry seen from the controller's stance; the controller then gets the measured
calibration. Its residual against the sim truth is recorded with the trial's metrics
(`cal_*`). A calibration that fails fails the trial (`failed`, `failure`): it never falls back
to the nominal geometry. With `calibrate=False` the controller is told the nominal geometry,
so the placement error is its calibration residual (the behaviour before issue 11).

Measured normal force (evaluation only): the sim-truth contact force of the task surface on
the working hand, along the task normal (`SimTruth.hand_force`, the role of the paper's
evaluation F/T sensor); counted only while the hand touches the task surface. Hand and
shoulder positions: FK from the reported joint encoders and IMU in {H} (soles flat at the
origin, heading latched at activation), as the paper reconstructs them on hardware. The hand
position is the contact point of the hand's distal cap (cap centre minus radius x normal).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from calibration.surfaces import SurfaceCalibration
from hal.errors import UnknownNameError
from hal.robot.description import default_description, quat_to_matrix
from hal.robot.pinocchio_model import RobotKinematics
from hal.schema import MaxLen, Range
from hal.sim.backend import NoiseConfig, SimBackend, SimConfig
from hal.sim.scene import PANEL_OF, SceneConfig, SurfaceConfig
from policies.bracing import (
    TIP_FRAME,
    BracingConfig,
    BracingController,
    add_tip_frames,
    state_in_H,
)
from policies.controller import Controller, TaskCommand
from policies.modular import ModularController
from policies.probe import ProbeConfig, Which
from policies.wbkr import yaw_of
from shs_runtime.calibrate import Calibration, expected_surfaces, sim_calibration
from shs_runtime.eval import metrics as mt
from shs_runtime.eval.executors import Executor, LocalExecutor
from shs_runtime.eval.support import bundled_region, support_reference, surface_calibration
from shs_runtime.eval.truth import TruthSink
from shs_runtime.runner import Runner, RunnerConfig, RunSummary
from shs_runtime.sinks import TickRecord
from shs_runtime.tasks import EXP1_LEVELS, FigureEight, RegionGeometry, StaticForceSteps, Window, world_to_H

FloatArray = NDArray[np.float64]
CONTROLLERS = ("bracing", "generic", "modular", "policy")
Experiment = Literal["exp1", "exp2", "transfer", "main"]

#: Where the Modular baseline stands (upright, unbraced: it must be closer to reach T1) [m].
MODULAR_FOOT_MIDPOINT = (0.15, 0.0)
#: Runner RAMP + HOLD before ACTIVE [s].
RUNNER_PREP = 3.0


@dataclass(frozen=True, kw_only=True)
class TrialSpec:
    """One trial."""

    experiment: Experiment
    controller: str
    region: str = "T1"
    position: str = "C"
    """Experiment 1 target position (C, UL, UR, LL, LR)."""
    force: Annotated[float, Range(0.0, 1000.0)] = 25.0
    """Experiments 2/3: target force [N]."""
    trial: Annotated[int, Range(0, 1000)] = 0
    seed: Annotated[int, Range(0, 2**31 - 1)] = 0
    randomise: bool = True
    bundle: str | None = None
    levels: Annotated[tuple[Annotated[float, Range(0.0, 1000.0)], ...], MaxLen(100)] = EXP1_LEVELS
    hold: Annotated[float, Range(0.0, 600.0, lo_open=True)] = 2.5
    settle: Annotated[float, Range(0.0, 600.0)] = 1.0
    cycles: Annotated[int, Range(1, 1000)] = 4
    task_friction: Annotated[float, Range(0.0, 3.0, lo_open=True)] | None = None
    """Task-surface friction coefficient (None: the scene default, 0.3), before randomisation."""
    calibrate: bool = True
    """Measure the surfaces first (a `SurfaceProbe` episode with the trial's placement, told only
    the nominal geometry) and run the controller on the measured calibration; a failed
    calibration fails the trial. False: the controller is told the nominal geometry."""
    scene: SceneConfig | None = None
    """The sim scene before randomisation (None: the default scene); it must have the panels the
    controller uses (`required_panels`)."""

    @property
    def key(self) -> str:
        what = self.position if self.experiment == "exp1" else f"{self.force:g}N"
        return f"{self.experiment}/{self.controller}/{self.region}/{what}/trial{self.trial}"


@dataclass
class TrialData:
    """What one trial recorded (control rate, ACTIVE mode only) and its metrics."""

    spec: TrialSpec
    t: FloatArray
    force: FloatArray
    """Measured normal force (sim truth) [N]."""
    target_force: FloatArray
    contact: NDArray[np.bool_]
    p_hand: FloatArray
    """Working-hand contact point, {H} [m] (N, 3)."""
    p_target: FloatArray
    """Commanded position, {H} [m] (N, 3); NaN without a command."""
    shoulder: FloatArray
    """Working shoulder, {H} [m] (N, 3)."""
    has_cmd: NDArray[np.bool_]
    normal_H: FloatArray
    windows: list[Window]
    cycle_starts: list[float] = field(default_factory=list)
    period: float = 8.0
    fell: bool = False
    wall_time_s: float = 0.0
    sim_time_s: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)

    def in_window(self, w: Window) -> NDArray[np.bool_]:
        return np.asarray((self.t >= w.t0) & (self.t < w.t1))


class EvalSink:
    """Records evaluation signals at the control rate from the state and the sim truth.

    In the loop it keeps only what is of that tick (the state's arrays, immutable, and the truth's
    hand force); the kinematics ({H} positions) and the task's command, a function of time, are
    computed from them when the rows are read, after the run, off the 200 Hz loop.
    """

    def __init__(self, backend: SimBackend, task: Any, normal_world: FloatArray, working_side: str = "right") -> None:
        self.backend = backend
        self.task = task
        self.n_world = np.asarray(normal_world, dtype=float)
        self.side = working_side
        self.kin = RobotKinematics.build(default_description())
        tips = add_tip_frames(self.kin)
        self.radius = tips[working_side].radius
        self.tip = self.kin.frame_id(TIP_FRAME.format(side=working_side))
        self.sh = self.kin.frame_id(f"{working_side}_shoulder_pitch_link")
        self.yaw0: float | None = None
        self._rows: list[tuple[Any, ...]] = []
        self._samples: list[tuple[Any, ...]] = []
        """(t, yaw0, q, imu_quat, hand force, on task) of each sample whose row is not computed yet."""

    @property
    def rows(self) -> list[tuple[Any, ...]]:
        """One row per sample: (t, normal force, target force, on task, hand {H}, target {H},
        shoulder {H}, has command)."""
        for sample in self._samples:
            self._row(*sample)
        self._samples.clear()
        return self._rows

    def publish(self, r: TickRecord) -> None:
        if r.mode != "active" or not r.control_tick:
            if r.mode != "active":
                self.yaw0 = None
            return
        st = r.state
        if self.yaw0 is None:
            self.yaw0 = yaw_of(quat_to_matrix(st.imu_quat))
        truth = self.backend.hand_truth  # the hands of `backend.truth`, without the rest
        on_task = truth.hand_contact[self.side] == "task_surface"
        self._samples.append((r.t, self.yaw0, st.q, st.imu_quat, truth.hand_force[self.side], on_task))

    def _row(self, *sample: Any) -> None:
        t, yaw0, q, imu_quat, hand_force, on_task = sample
        f = float(-(hand_force @ -self.n_world)) if on_task else 0.0
        f = max(f, 0.0) if on_task else 0.0
        qp = state_in_H(self.kin, np.asarray(q), np.asarray(imu_quat), yaw0)
        pin.forwardKinematics(self.kin.model, self.kin.data, qp)
        pin.updateFramePlacement(self.kin.model, self.kin.data, self.tip)
        pin.updateFramePlacement(self.kin.model, self.kin.data, self.sh)
        cmd: TaskCommand | None = self.task(t)
        p_t = np.full(3, np.nan) if cmd is None or cmd.p_hand_H is None else np.asarray(cmd.p_hand_H)
        n_H = self.n_world  # zero nominal heading: {H} axes = world axes
        p_hand = self.kin.data.oMf[self.tip].translation - self.radius * n_H
        self._rows.append(
            (
                t,
                f,
                0.0 if cmd is None else float(cmd.force),
                on_task,
                p_hand.copy(),
                p_t,
                self.kin.data.oMf[self.sh].translation.copy(),
                cmd is not None,
            )
        )

    def close(self) -> None:
        pass

    def trial_data(self, spec: TrialSpec, task: StaticForceSteps | FigureEight, *, fell: bool) -> TrialData:
        """The recorded rows as a `TrialData` of `spec` on `task` (metrics not yet computed)."""
        rows = self.rows
        return TrialData(
            spec=spec,
            t=np.array([r[0] for r in rows]),
            force=np.array([r[1] for r in rows]),
            target_force=np.array([r[2] for r in rows]),
            contact=np.array([r[3] for r in rows], dtype=bool),
            p_hand=np.array([r[4] for r in rows]).reshape(-1, 3),
            p_target=np.array([r[5] for r in rows]).reshape(-1, 3),
            shoulder=np.array([r[6] for r in rows]).reshape(-1, 3),
            has_cmd=np.array([r[7] for r in rows], dtype=bool),
            normal_H=self.n_world,
            windows=task.windows(),
            cycle_starts=task.cycle_starts() if isinstance(task, FigureEight) else [],
            period=task.period if isinstance(task, FigureEight) else 0.0,
            fell=fell,
        )


FRICTION_RANGE = (0.75, 1.25)
"""Per-trial factor on both hands' surface friction (the paper randomises hand-surface friction
in training; a controller sees only its nominal value): 0.225..0.375 around the task surface's
0.3 (docs/experiments.md, "Task-surface friction")."""
TRIAL_STALL_S = 30.0
"""Wall time after which a trial's controller step counts as stalled [s]: the runner's 1 s is for
a hung controller on an operator's run; an experiment shares the machine with other jobs (at load
9 a calibration-probe step passed 1 s and two trials were lost), and a lockstep trial's result does
not depend on how long a step takes, so only a real hang should end it."""


def _randomised(spec: TrialSpec, foot: tuple[float, float]) -> SimConfig:
    rng = np.random.default_rng(10_000 + spec.seed)
    scene = spec.scene or SceneConfig()
    if spec.task_friction is not None:
        ts = scene.require("task_surface", f"--task-friction {spec.task_friction:g} is its friction")
        scene = dataclasses.replace(scene, task_surface=dataclasses.replace(ts, friction=spec.task_friction))
    if not spec.randomise:
        return SimConfig(scene=scene, initial_base_xy=foot)
    # Both factors are drawn whether or not the panel is there: the placement draws after them
    # stay those of the same seed.
    k_task, k_support = (float(rng.uniform(*FRICTION_RANGE)) for _ in range(2))
    scene = dataclasses.replace(
        scene,
        task_surface=_scaled_friction(scene.task_surface, k_task),
        support_surface=_scaled_friction(scene.support_surface, k_support),
    )
    dxy = rng.uniform(-0.005, 0.005, 2)
    return SimConfig(
        scene=scene,
        noise=NoiseConfig(q=5e-4, dq=0.02, gyro=0.005, acc=0.05, wrench_force=0.5),
        initial_base_xy=(foot[0] + float(dxy[0]), foot[1] + float(dxy[1])),
        initial_yaw=float(rng.uniform(-0.01, 0.01)),
        seed=spec.seed,
    )


def _scaled_friction(panel: SurfaceConfig | None, k: float) -> SurfaceConfig | None:
    return None if panel is None else dataclasses.replace(panel, friction=panel.friction * k)


def region_geometry(region_name: str, foot: tuple[float, float]) -> RegionGeometry:
    reg = bundled_region(region_name)
    return RegionGeometry(
        centre_H=world_to_H(reg.task.centre, foot),
        u_H=np.asarray(reg.task.u),
        v_H=np.asarray(reg.task.v),
        normal_H=np.asarray(reg.task.normal),
        half_size=(float(reg.task.half_size[0]), float(reg.task.half_size[1])),
    )


#: The surfaces each controller reads of its calibration (what a trial measures for it).
CALIBRATED_SURFACES: dict[str, tuple[Which, ...]] = {
    "bracing": ("task", "support"),
    "generic": ("task", "support"),
    "modular": ("task",),
    "policy": ("task", "support"),
}


PANEL_USE: dict[Which, str] = {"task": "presses on it", "support": "braces on it"}
"""What a controller does with each panel it uses (the refusal of a scene without it says so)."""


def required_panels(scene: SceneConfig, controller: str, who: str | None = None) -> dict[Which, SurfaceConfig]:
    """The panels controller `controller` uses (`CALIBRATED_SURFACES`: the bracing, Generic and the
    policy press on the task surface and brace on the support; the Modular baseline only presses).

    Args:
        who: what runs it, for the message (default "the <controller> controller").

    Raises:
        ConfigError: the scene lacks one (`sim.scene.task_surface: null`), naming the key.
        UnknownNameError: no such controller.
    """
    if controller not in CALIBRATED_SURFACES:
        raise UnknownNameError("controller", controller, CONTROLLERS)
    who = who or f"the {controller} controller"
    return {w: scene.require(PANEL_OF[w], f"{who} {PANEL_USE[w]}") for w in CALIBRATED_SURFACES[controller]}


def _trial_panels(spec: TrialSpec) -> dict[Which, SurfaceConfig]:
    """`required_panels` of a trial's scene (refused before the trial calibrates or runs)."""
    who = f"the {spec.controller} controller of an {spec.experiment} trial"
    return required_panels(spec.scene or SceneConfig(), spec.controller, who)


def stance_foot(name: str, region_name: str) -> tuple[float, float]:
    """Where controller `name` stands for `region_name`: the foot midpoint, world [m]."""
    if name == "modular":
        return MODULAR_FOOT_MIDPOINT
    if name in CONTROLLERS:  # Generic and the policy stand where the region's TRSO solution does
        return support_reference(bundled_region(region_name), "shs").foot_midpoint_world
    raise UnknownNameError("controller", name, CONTROLLERS)


def nominal_calibration(name: str, region_name: str) -> SurfaceCalibration:
    """The region's nominal geometry in the {H} of controller `name`'s stance (zero heading)."""
    return surface_calibration(bundled_region(region_name), stance_foot(name, region_name))


def probe_config(name: str, region_name: str, base: ProbeConfig | None = None) -> ProbeConfig:
    """A probe expecting the region's nominal surfaces from controller `name`'s stance.

    The task surface is touched around the region's task centre; the support surface where the
    probe's configuration touches it by default (`ProbeConfig().support.centre_H`, chosen for
    the supporting arm's reach), projected onto the expected plane."""
    reg = bundled_region(region_name)
    foot = stance_foot(name, region_name)
    return expected_surfaces(
        surface_calibration(reg, foot),
        task_centre_H=_vec3(world_to_H(reg.task.centre, foot)),
        base=base,
    )


def _vec3(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


POLICY_READY_S = BracingConfig().ready_time
"""Time a policy trial gives the policy before the first command [s]: the bracing controller's,
so a policy and its teacher are measured on the same task timeline."""


def make_controller(
    name: str,
    region_name: str,
    bundle: str | None = None,
    calibration: SurfaceCalibration | None = None,
) -> tuple[Controller, tuple[float, float], float]:
    """(controller, foot midpoint [m], time until it takes commands [s]) for a region.

    `calibration`: the surfaces in the {H} of the controller's stance (`stance_foot`), e.g.
    measured by `calibrate_trial`; None: the region's nominal geometry (`nominal_calibration`).
    """
    reg = bundled_region(region_name)
    if name in ("bracing", "generic"):
        variant = "shs" if name == "bracing" else "generic"
        ref = support_reference(reg, variant)
        cal = calibration or surface_calibration(reg, ref.foot_midpoint_world)
        ctrl = BracingController(ref, cal, BracingConfig(variant=variant))  # type: ignore[arg-type]
        return ctrl, ref.foot_midpoint_world, ctrl.ready_time
    if name == "modular":
        cal = calibration or surface_calibration(reg, MODULAR_FOOT_MIDPOINT)
        mod = ModularController(cal)
        return mod, MODULAR_FOOT_MIDPOINT, mod.ready_time
    if name == "policy":
        from hal.errors import ConfigError
        from policies.braced_policy import APPROACH_CONFIG, BracedPolicyController, takes_over_braced
        from policies.bundle import SHIPPED_BUNDLE, load_bundle, shipped_bundle
        from policies.dual_policy import DualPolicyConfig, DualPolicyController, SupportReference

        if bundle is None:
            shipped = shipped_bundle()
            if shipped is None:
                raise ConfigError(
                    "--controller policy needs a bundle (the shipped one is not installed)",
                    source="argument",
                    key="--bundle",
                    expected="a policy bundle directory",
                    found=str(SHIPPED_BUNDLE),
                )
            bundle = str(shipped)
        ref = support_reference(reg, "shs")
        cal = calibration or surface_calibration(reg, ref.foot_midpoint_world)
        pcfg = DualPolicyConfig(
            calibration=cal,
            support=SupportReference(joint_q=tuple(float(v) for v in ref.q_support)),
        )
        loaded = load_bundle(bundle)
        policy = DualPolicyController(loaded, pcfg)
        if takes_over_braced(loaded.manifest.provenance):  # trained to take over once braced
            approach = BracingController(ref, cal, APPROACH_CONFIG)
            return BracedPolicyController(approach, policy), ref.foot_midpoint_world, POLICY_READY_S
        return policy, ref.foot_midpoint_world, POLICY_READY_S
    raise UnknownNameError("controller", name, CONTROLLERS)


def build_task(spec: TrialSpec, foot: tuple[float, float], ready: float) -> StaticForceSteps | FigureEight:
    geo = region_geometry(spec.region, foot)
    t_start = RUNNER_PREP + ready + 0.2
    if spec.experiment == "exp1":
        return StaticForceSteps(
            position_H=geo.position(spec.position),
            normal_H=geo.normal_H,
            levels=spec.levels,
            hold=spec.hold,
            settle=spec.settle,
            t_start=t_start,
        )
    return FigureEight(region=geo, force=spec.force, cycles=spec.cycles, t_start=t_start)


# ---------------------------------------------------------------------------------------
# calibration before a trial
# ---------------------------------------------------------------------------------------
def surface_truth(cfg: SimConfig, which: Which) -> tuple[FloatArray, float] | None:
    """The sim scene's plane of the task or support surface in the {H} of `cfg`'s placement:
    (outward unit normal, d-hat [m]); None when the panel is disabled or not in the scene.

    {H} is the world translated to the configured foot midpoint (on the floor) and turned by
    the configured heading: n_H = Rz(-yaw) n, d = n . (origin - centre)."""
    s = cfg.scene.panel(PANEL_OF[which])
    if s is None or not s.enabled:
        return None
    n_w = s.unit_normal()
    origin = np.array([cfg.initial_base_xy[0], cfg.initial_base_xy[1], 0.0])
    d = float(n_w @ (origin - np.asarray(s.center, dtype=float)))
    c, sn = np.cos(cfg.initial_yaw), np.sin(cfg.initial_yaw)
    n_H = np.array([c * n_w[0] + sn * n_w[1], -sn * n_w[0] + c * n_w[1], n_w[2]])
    return n_H, d


def calibration_metrics(out: Calibration, cfg: SimConfig, surfaces: tuple[Which, ...]) -> dict[str, Any]:
    """The `cal_*` metrics of a calibration run on `cfg` against the sim truth (SI units; NaN
    where a surface was not measured or is not in the scene).

    Per surface `w` (task, support): ``cal_w_d_err_m`` (d-hat measured - true, at the {H}
    origin), ``cal_w_patch_err_m`` (the measured plane's offset from the true one along its
    normal at the centre of the touches; positive: measured in front of the true surface),
    ``cal_w_normal_err_deg``, ``cal_w_rms_m`` (fit RMS), ``cal_w_repeat_m``,
    ``cal_w_peak_force_n``, ``cal_w_time_s`` (sim time of that surface), ``cal_w_touches``.
    Overall: ``cal_ok``, ``cal_peak_force_n``, ``cal_time_s`` (sim time of the episode),
    ``cal_problems``. The errors are those of the fitted plane even when the fit was refused
    (`cal_ok` False), for diagnosis."""
    nan = float("nan")
    m: dict[str, Any] = {"calibrated": True, "cal_ok": out.ok, "cal_surfaces": list(surfaces)}
    for which in ("task", "support"):
        res = out.result.surfaces.get(which)
        plane = res.fit.plane if res is not None and res.fit is not None else None
        truth = surface_truth(cfg, which)
        err = (
            mt.plane_error(plane.n, plane.distance_m, truth[0], truth[1], np.asarray(plane.points_H))
            if plane is not None and truth is not None
            else None
        )
        m[f"cal_{which}_d_err_m"] = err.distance_m if err is not None else nan
        m[f"cal_{which}_patch_err_m"] = err.patch_m if err is not None else nan
        m[f"cal_{which}_normal_err_deg"] = err.normal_deg if err is not None else nan
        m[f"cal_{which}_rms_m"] = plane.rms_m if plane is not None else nan
        m[f"cal_{which}_repeat_m"] = plane.repeatability_m if plane is not None else nan
        m[f"cal_{which}_peak_force_n"] = res.peak_force_n if res is not None else nan
        m[f"cal_{which}_time_s"] = res.duration_s if res is not None and res.duration_s > 0 else nan
        m[f"cal_{which}_touches"] = len(res.touches) if res is not None else 0
    m["cal_peak_force_n"] = out.result.peak_force_n
    m["cal_time_s"] = out.summary.duration_s
    m["cal_problems"] = list(out.problems)
    return m


def calibrate_trial(spec: TrialSpec, sim_cfg: SimConfig) -> tuple[Calibration, dict[str, Any]]:
    """Measure the surfaces `spec.controller` uses on `sim_cfg` (the trial's placement), the
    probe told only the nominal geometry from the controller's stance; (outcome, `cal_*` metrics)."""
    import time

    surfaces = CALIBRATED_SURFACES[spec.controller]
    w0 = time.perf_counter()
    out = sim_calibration(sim_cfg, surfaces=surfaces, probe_config=probe_config(spec.controller, spec.region),
                          runner_config=RunnerConfig(lockstep_stall_s=TRIAL_STALL_S))
    m = calibration_metrics(out, sim_cfg, surfaces)
    m["cal_wall_s"] = time.perf_counter() - w0
    return out, m


def failed_trial(spec: TrialSpec, reason: str, extra: dict[str, Any] | None = None) -> TrialData:
    """A trial that did not run (its calibration failed): no samples, every level unsustained,
    every error NaN, ``failed`` with the `reason`."""
    foot = stance_foot(spec.controller, spec.region)
    task = build_task(spec, foot, 0.0)
    z3 = np.zeros((0, 3))
    data = TrialData(
        spec=spec,
        t=np.zeros(0),
        force=np.zeros(0),
        target_force=np.zeros(0),
        contact=np.zeros(0, dtype=bool),
        p_hand=z3,
        p_target=z3,
        shoulder=z3,
        has_cmd=np.zeros(0, dtype=bool),
        normal_H=np.asarray(_trial_panels(spec)["task"].unit_normal()),
        windows=task.windows(),
        cycle_starts=task.cycle_starts() if isinstance(task, FigureEight) else [],
        period=task.period if isinstance(task, FigureEight) else 0.0,
    )
    data.metrics = {
        "final_mode": "not run",
        "faults": [],
        "fault_kinds": [],
        "first_fault_s": None,
        **_not_run_metrics(data),
        "failed": True,
        "failure": reason,
        **(extra or {}),
    }
    return data


def _not_run_metrics(d: TrialData) -> dict[str, Any]:
    """`trial_metrics` of a trial with no samples: nothing sustained, every error NaN."""
    if d.spec.experiment == "exp1":
        return trial_metrics(d)
    nan = float("nan")
    out: dict[str, Any] = {"fell": False}
    out |= dict.fromkeys(("e_f", "e_tan", "mean_force", "wobble", "shoulder_rms_speed"), nan)
    out["contact_fraction"] = 0.0
    out |= {"has_window": False, "hold_ratio": nan, "success": False, "force_mae": nan, "position_mae": nan}
    return out


def run_trial(spec: TrialSpec) -> TrialData:
    """Run one trial in lockstep (after calibrating, with `spec.calibrate`) and compute its metrics.

    Raises:
        ConfigError: the trial's scene lacks a panel the controller uses (before anything moves).
    """
    import time

    _trial_panels(spec)
    foot = stance_foot(spec.controller, spec.region)
    sim_cfg = _randomised(spec, foot)
    cal: SurfaceCalibration | None = None
    cal_m: dict[str, Any] = {"calibrated": False}
    if spec.calibrate:
        outcome, cal_m = calibrate_trial(spec, sim_cfg)
        if outcome.calibration is None:
            why = "; ".join(outcome.problems) or "the calibration produced nothing to store"
            return failed_trial(spec, f"calibration failed: {why}", cal_m)
        cal = outcome.calibration
    ctrl, foot, ready = make_controller(spec.controller, spec.region, spec.bundle, calibration=cal)
    task = build_task(spec, foot, ready)
    backend = SimBackend(sim_cfg)
    n_world = np.asarray(sim_cfg.scene.require("task_surface", "the trial measures the force on it").unit_normal())
    sink = EvalSink(backend, task, n_world)
    truth = TruthSink(backend)
    runner = Runner(
        backend,
        controller=ctrl,
        task=task,
        inline_sinks=[truth, sink],
        config=RunnerConfig(finally_damping_s=0.05, lockstep_stall_s=TRIAL_STALL_S),
    )
    duration = task.t_end + 0.5
    w0 = time.perf_counter()
    summary = runner.run(duration, handle_signals=False)
    data = sink.trial_data(spec, task, fell=bool(summary.fell))
    data.wall_time_s = time.perf_counter() - w0
    data.sim_time_s = summary.duration_s
    faults = {
        "final_mode": summary.final_mode,
        "faults": [f["reason"] for f in summary.faults][:3],
        "fault_kinds": summary.safety["fault_kinds"],
        "first_fault_s": summary.faults[0]["tick"] * runner.config.pd_period if summary.faults else None,
    }
    data.metrics = {**faults, **trial_metrics(data), "failed": False, "failure": "", **cal_m,
                    "max_foot_slip_m": truth.max_foot_slip}
    return data


def trial_metrics(d: TrialData) -> dict[str, Any]:
    """Per-trial metrics: Exp. 1 level results or Exp. 2 errors, plus the episode criteria."""
    out: dict[str, Any] = {"fell": d.fell}
    if d.spec.experiment == "exp1":
        levels = [w.force for w in d.windows]
        res = []
        max_f = 0.0
        for k, w in enumerate(d.windows):
            m = d.in_window(w)
            nxt = (
                levels[k + 1] if k + 1 < len(levels) else w.force + (levels[1] - levels[0] if len(levels) > 1 else 10.0)
            )
            lr = mt.level_sustained(d.force[m], w.force, nxt)
            # A level counts only if its whole window was recorded in ACTIVE (a fall ends the
            # recording: the levels before it stand, the one it happened in and later do not).
            complete = d.t.size > 0 and float(d.t[-1]) >= w.t1 - 0.05
            if not complete:
                lr = mt.LevelResult(level=lr.level, mean=lr.mean, std=lr.std, sustained=False)
            else:
                max_f = max(max_f, mt.max_sustained_force(d.t[m], d.force[m]))
            res.append(lr)
        out["levels"] = levels
        out["level_mean"] = [r.mean for r in res]
        out["level_std"] = [r.std for r in res]
        out["sustained"] = [r.sustained for r in res]
        out["max_sustained_1s"] = max_f
        return out
    w = d.windows[0]
    m = d.in_window(w)
    e_p = d.p_hand[m] - d.p_target[m]
    out["e_f"] = mt.rms_force_error(d.force[m], d.target_force[m])
    out["e_tan"] = mt.rms_tangential_error(e_p, d.normal_H) if m.any() else float("nan")
    out["mean_force"] = float(d.force[m].mean()) if m.any() else float("nan")
    out["contact_fraction"] = float(d.contact[m].mean()) if m.any() else 0.0
    out["wobble"] = mt.shoulder_wobble(d.t, d.shoulder, d.cycle_starts, d.period)
    cm = m & d.contact
    out["shoulder_rms_speed"] = mt.rms_speed(d.t[cm], d.shoulder[cm]) if cm.sum() > 2 else float("nan")
    cmd = d.has_cmd
    ep = mt.episode_success(
        d.t[cmd],
        d.contact[cmd],
        d.force[cmd],
        d.target_force[cmd],
        mt.tangential(d.p_hand[cmd] - d.p_target[cmd], d.normal_H) if cmd.any() else np.zeros((0, 3)),
        d.fell,
    )
    out["has_window"] = ep.has_window
    out["hold_ratio"] = ep.hold_ratio
    out["success"] = ep.success
    out["force_mae"] = ep.force_mae
    out["position_mae"] = ep.position_mae
    return out


def exp_specs(
    experiment: Experiment,
    controller: str,
    *,
    trials: int = 3,
    bundle: str | None = None,
    forces: tuple[float, ...] | None = None,
    regions: tuple[str, ...] | None = None,
    positions: tuple[str, ...] = ("C", "UL", "UR", "LL", "LR"),
    cycles: int = 4,
    calibrate: bool = True,
    task_friction: float | None = None,
) -> list[TrialSpec]:
    """All trials of an experiment for one controller; seeds are shared across controllers
    (trial k of every controller sees the same randomisation: paired comparisons).
    `calibrate`, `task_friction`: `TrialSpec.calibrate` / `.task_friction` of every trial."""
    specs: list[TrialSpec] = []
    if experiment == "exp1":
        for p in positions:
            for k in range(trials):
                specs.append(
                    TrialSpec(
                        experiment="exp1",
                        controller=controller,
                        position=p,
                        trial=k,
                        seed=1000 * (1 + positions.index(p)) + k,
                        bundle=bundle,
                        calibrate=calibrate,
                        task_friction=task_friction,
                    )
                )
    elif experiment in ("exp2", "transfer"):
        fs = forces or ((10.0, 25.0, 40.0, 55.0, 70.0) if experiment == "exp2" else (10.0, 25.0, 40.0, 55.0))
        regs = regions or (("T1",) if experiment == "exp2" else ("T2", "T3"))
        for r in regs:
            for f in fs:
                for k in range(trials):
                    specs.append(
                        TrialSpec(
                            experiment=experiment,
                            controller=controller,
                            region=r,
                            force=f,
                            trial=k,
                            seed=int(f) * 100 + k + (0 if r == "T1" else 50),
                            bundle=bundle,
                            cycles=cycles,
                            calibrate=calibrate,
                            task_friction=task_friction,
                        )
                    )
    else:
        raise UnknownNameError("experiment", experiment, ("exp1", "exp2", "transfer"))
    return specs


def run_many(
    specs: list[TrialSpec], jobs: int = 1, progress: bool = True, executor: Executor | None = None
) -> list[TrialData]:
    """Run trials on `executor` (None: `LocalExecutor(jobs)`, `jobs` processes in parallel) with
    a progress bar; the results in the order of `specs`, whatever order they complete in. A trial
    that raises (on any executor) stops the run with its exception; the trials not started are
    not run. A trial whose scene lacks a panel its controller uses is refused before any runs."""
    from contextlib import closing

    from tqdm import tqdm

    for spec in specs:
        _trial_panels(spec)
    ex = executor if executor is not None else LocalExecutor(jobs)
    done: dict[int, TrialData] = {}
    with (
        tqdm(total=len(specs), disable=not progress, desc="trials", unit="trial") as bar,
        closing(ex.map_unordered(run_trial, specs)) as results,  # an interrupt stops the trials at once
    ):
        for i, data in results:
            done[i] = data
            bar.update()
    return [done[i] for i in range(len(specs))]


# ---------------------------------------------------------------------------------------
# the main job: a braced figure-eight at 25 N on T1
# ---------------------------------------------------------------------------------------
@dataclass
class MainJob:
    """`shs-run --backend sim` with no arguments: bracing on T1, figure-eight at 25 N (and
    `--controller policy` with no policy named: the shipped bundle on the same task).

    `calibration`: the surfaces in {H} of the bracing stance on `region` (e.g. measured by
    `shs_runtime.calibrate.sim_calibration` with `probe_config("bracing", region)` on the run's
    sim config); None: the region's nominal geometry. The scene must have both panels
    (`check_scene`; `sim_config` checks it)."""

    force: float = 25.0
    region: str = "T1"
    cycles: int = 4
    calibration: SurfaceCalibration | None = None
    controller_name: str = "bracing"
    """bracing, or policy (an SHS bundle on the same task: `bundle`, default the shipped one)."""
    bundle: str | None = None
    spec: TrialSpec = field(init=False)
    controller: Controller = field(init=False)
    task: FigureEight = field(init=False)
    foot: tuple[float, float] = field(init=False)

    def __post_init__(self) -> None:
        self.spec = TrialSpec(
            experiment="main",
            controller=self.controller_name,
            region=self.region,
            force=self.force,
            randomise=False,
            cycles=self.cycles,
            calibrate=self.calibration is not None,
            bundle=self.bundle,
        )
        self.controller, self.foot, ready = make_controller(self.controller_name, self.region, self.bundle,
                                                            calibration=self.calibration)
        task = build_task(self.spec, self.foot, ready)
        assert isinstance(task, FigureEight)
        self.task = task

    @property
    def duration(self) -> float:
        """Run time that covers the whole trajectory [s]."""
        return self.task.t_end + 0.5

    @staticmethod
    def check_scene(scene: SceneConfig, source: str | None = None) -> None:
        """Refuse a scene without the panels the main job needs (it presses on the task surface and
        braces on the support surface), before anything moves.

        Raises:
            ConfigError: naming `sim.scene.task_surface` (or `support_surface`), found null.
        """
        for which, use in PANEL_USE.items():
            scene.require(PANEL_OF[which], f"the bracing main job {use}", source=source)

    def sim_config(self, base: SimConfig) -> SimConfig:
        """The run's sim config with the robot placed at the support configuration's feet.

        Raises:
            ConfigError: `base.scene` lacks a panel (`check_scene`).
        """
        self.check_scene(base.scene)
        return dataclasses.replace(base, initial_base_xy=self.foot)

    def sink(self, backend: SimBackend) -> MainJobSink:
        """The job's evaluation sink for `Runner(inline_sinks=[TruthSink(backend), job.sink(backend)])`:
        it records the run and contributes `summary.task` (after the truth sink, so its episode
        criteria see the truth-based `fell`)."""
        self._sink = MainJobSink(self, backend)
        return self._sink

    def result(self, fell: bool = False) -> dict[str, Any]:
        """`trial_metrics` of what the sink recorded."""
        return trial_metrics(self._sink.trial_data(self.spec, self.task, fell=fell))

    def task_summary(self, m: dict[str, Any]) -> dict[str, Any]:
        """The run summary's `task` document from `result()`: SI units (forces [N], e_tan [m]);
        a value is None when the run ended before the steady window."""
        w = self.task.windows()[0]
        return {
            "job": "main",
            "controller": self.spec.controller,
            "region": self.region,
            "trajectory": "figure_eight",
            "evaluated_cycles": self.cycles - self.task.skip_cycles,
            "window_s": [w.t0, w.t1],
            "e_f_n": _finite_or_none(m["e_f"]),
            "e_tan_m": _finite_or_none(m["e_tan"]),
            "contact_ratio": _finite_or_none(m["contact_fraction"]),
            "mean_force_n": _finite_or_none(m["mean_force"]),
            "target_force_n": self.force,
            "success": bool(m["success"]),
        }

    def format(self, task: dict[str, Any]) -> str:
        """The shs-run lines of a `task_summary` document."""

        def num(key: str, scale: float = 1.0, fmt: str = ".2f") -> str:
            v = task.get(key)
            return "-" if v is None else format(scale * v, fmt)

        return (
            f"  task         {task['controller']}, {task['region']}, figure-eight at {task['target_force_n']:g} N, "
            f"{task['evaluated_cycles']} evaluated cycles\n"
            f"  e_f          {num('e_f_n')} N   (paper SHS at 25 N: 3.3 N)\n"
            f"  e_tan        {num('e_tan_m', 100.0)} cm  (paper SHS at 25 N: 3.1 cm)\n"
            f"  contact      {num('contact_ratio', 100.0, '.1f')} % of the steady window, "
            f"mean force {num('mean_force_n', fmt='.1f')} N"
        )


class MainJobSink(EvalSink):
    """The main job's evaluation sink: records like `EvalSink`, contributes `summary.task`
    (a `shs_runtime.runner.Evaluator`)."""

    def __init__(self, job: MainJob, backend: SimBackend) -> None:
        task_surface = backend.config.scene.require("task_surface", "the bracing main job presses on it")
        super().__init__(backend, job.task, np.asarray(task_surface.unit_normal()))
        self.job = job

    def contribute(self, summary: RunSummary) -> None:
        summary.task = self.job.task_summary(self.job.result(fell=summary.fell))


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def save_npz(d: TrialData, path: Path) -> None:
    np.savez_compressed(
        path,
        t=d.t,
        force=d.force,
        target_force=d.target_force,
        contact=d.contact,
        p_hand=d.p_hand,
        p_target=d.p_target,
        shoulder=d.shoulder,
    )
