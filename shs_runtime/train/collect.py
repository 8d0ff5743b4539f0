"""Episodes for DAgger: the teacher labels every tick while the teacher, the student or a blend drives.

An episode is one lockstep sim run through the real `Runner` (ramp, hold, then ACTIVE) of a
`DaggerController`. Until the teacher has braced the robot it drives alone and nothing is
recorded (the shipped policy takes over once braced, `policies.braced_policy`); from then on,
on every control tick, it:

1. passes the reported state (plus the episode's base-attitude drift on the IMU) to the
   teacher (`BracingController` on the state schedule: its phase and progress are read from the
   state, the command and the previous executed targets, i.e. from what o_t holds, so a label
   never contradicts the state it labels; it runs in shadow while the student drives) and takes
   its targets q*_T; its label is the action that maps to them exactly,
   ``a_T = (q*_T - q0) / scale`` per joint;
2. runs the student, a `DualPolicyController` on the current bundle: the SHS-143 observation
   is built by the runtime's own code, with a_{t-1} set to the action that was executed at the
   previous tick (the teacher's, the student's or their blend), and normalised and run by ONNX
   Runtime exactly as in deployment;
3. records (o_t, a_T) and executes ``a = beta a_T + (1 - beta) a_S`` (beta 1: the teacher
   drives, round 0; beta 0: the student drives).

Everything an episode varies is drawn from its seed (`EpisodeSpec`): the region (T1 or a
generated one with its TRSO solution), the task (figure-eights of varying period, size,
direction and force; point targets with force steps, a third of them at the region's corners,
forces 0-60 N; or Experiment 1's force staircase to 50-80 N at the centre or a corner; starting
5.4-11.1 s into the run so commands also arrive before the teacher is braced), and the domain
randomisation (`Randomisation`). The teacher and the student see only what the robot reports.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.surfaces import SurfaceCalibration
from hal.sim.backend import NoiseConfig, SimBackend, SimConfig
from hal.types import JointTargets, RobotState
from policies.braced_policy import APPROACH_CONFIG, BRACED_PHASES, set_last_action
from policies.bracing import BracingController, Phase
from policies.bundle import load_bundle
from policies.controller import ControllerContext, TaskCommand
from policies.dual_policy import DualPolicyConfig, DualPolicyController, SupportReference
from policies.observation import OBS_SIZE
from shs_runtime.eval.experiments import FRICTION_RANGE, POLICY_READY_S, RUNNER_PREP
from shs_runtime.eval.truth import TruthSink
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.tasks import EXP1_LEVELS, POSITIONS, RegionGeometry
from shs_runtime.train.regions import RegionSource, TrainingRegion, load_training_region

FloatArray = NDArray[np.float64]
ACTION_SIZE = 29
"""Labels per tick: the working arm's 7 joints, then the body's 22."""
CONTROL_DT = 0.02
"""Control period [s] (50 Hz)."""
PHASES = tuple(p.value for p in Phase)
"""Teacher phase names; an episode records each tick's phase as its index here."""
POLICY_TASK_START = RUNNER_PREP + POLICY_READY_S + 0.2
"""Runner time of the first command in the experiments' policy trials [s]
(`shs_runtime.eval.experiments.make_controller` gives the policy the teacher's time)."""


@dataclass(frozen=True, kw_only=True)
class Randomisation:
    """Domain randomisation of the training episodes (the paper's list, Sec. IV-B)."""

    friction: tuple[float, float] = FRICTION_RANGE
    """Factor on each panel's friction (the trials' range)."""
    solref_timeconst: tuple[float, float] = (0.008, 0.014)
    """Contact compliance: MuJoCo solref time constant [s] (default 0.01)."""
    support_shift: float = 0.006
    """Support panel moved along its normal by up to this, unknown to the controllers [m]."""
    placement_xy: float = 0.005
    """Robot placement error [m] (the trials': +-5 mm)."""
    placement_yaw: float = 0.01
    """Heading error [rad] (the trials')."""
    calibration_residual: float = 0.003
    """Extra error of each told d_hat, on top of the placement's [m] (sd; clipped at 2 sd)."""
    noise_scale: tuple[float, float] = (0.5, 1.5)
    """Factor on the trials' sensor noise (q 0.5 mrad, dq 0.02 rad/s, gyro, acc, F/T)."""
    attitude_drift: float = 0.005
    """Largest roll/pitch drift of the reported IMU attitude over 30 s [rad] (~0.3 deg)."""


@dataclass(frozen=True, kw_only=True)
class EpisodeSpec:
    """One episode; everything else is drawn from `seed`."""

    index: int
    seed: int
    region: RegionSource
    bundle: str
    """The student's bundle directory (round 0: an untrained one, ignored by beta 1)."""
    beta: float = 1.0
    """Teacher share of the executed action (1: teacher drives, 0: student drives)."""
    task_time: tuple[float, float] = (12.0, 20.0)
    """Duration of the commanded part [s]."""
    randomise: Randomisation | None = field(default_factory=Randomisation)
    """None: the nominal scene, no noise, no drift."""
    from_braced: bool = True
    """The student takes over once the teacher is braced (`policies.braced_policy`); before,
    the teacher drives and nothing is recorded. False: from activation."""


# ---------------------------------------------------------------------------------------
# tasks
# ---------------------------------------------------------------------------------------
class SampledTask:
    """A command trajectory sampled at the control rate: runner time -> `TaskCommand`."""

    def __init__(self, t_start: float, p_H: FloatArray, force: FloatArray, normal_H: FloatArray, kind: str) -> None:
        self.t_start = t_start
        self.p = np.asarray(p_H, dtype=float)
        self.f = np.asarray(force, dtype=float)
        self.normal_H = np.asarray(normal_H, dtype=float)
        self.kind = kind
        self.t_end = t_start + CONTROL_DT * len(self.f)

    def __call__(self, t: float) -> TaskCommand | None:
        if t < self.t_start or t >= self.t_end:
            return None
        i = min(int((t - self.t_start) / CONTROL_DT + 1e-6), len(self.f) - 1)
        return TaskCommand(t=t - self.t_start, p_hand_H=self.p[i], force=float(self.f[i]), normal_H=self.normal_H)


def _force_profile(rng: np.random.Generator, n: int, f_max: float) -> FloatArray:
    """Constant (60 %) or piecewise-linear between levels every 3-5 s (variable force)."""
    if rng.random() < 0.6:
        return np.full(n, float(rng.uniform(0.0, f_max)))
    knots_t = [0.0]
    while knots_t[-1] < n * CONTROL_DT:
        knots_t.append(knots_t[-1] + float(rng.uniform(3.0, 5.0)))
    levels = rng.uniform(0.0, f_max, len(knots_t))
    return np.interp(np.arange(n) * CONTROL_DT, knots_t, levels)


CORNER_SHARE = 0.3
"""Share of point targets placed at a corner of the region (Experiment 1's positions)."""


def _near(rng: np.random.Generator, geo: RegionGeometry, name: str) -> FloatArray:
    """Experiment 1's position `name` on the region, +-1 cm along each in-plane axis."""
    p = geo.position(name)
    return np.asarray(p + rng.uniform(-0.01, 0.01) * geo.u_H + rng.uniform(-0.01, 0.01) * geo.v_H)


def _region_point(rng: np.random.Generator, geo: RegionGeometry) -> FloatArray:
    """A target on the region: a corner (`CORNER_SHARE`, +-1 cm) or anywhere uniformly."""
    hu, hv = geo.half_size
    if rng.random() < CORNER_SHARE:
        return _near(rng, geo, POSITIONS[1 + int(rng.integers(4))])
    return np.asarray(geo.centre_H + rng.uniform(-hu, hu) * geo.u_H + rng.uniform(-hv, hv) * geo.v_H)


def sample_task(rng: np.random.Generator, geo: RegionGeometry, t_start: float, duration: float,
                f_max: float = 60.0) -> SampledTask:
    """A figure-eight (45 % of the episodes), point targets with force steps on the region (25 %),
    or Experiment 1's force staircase at the centre or a corner (30 %)."""
    n = max(1, round(duration / CONTROL_DT))
    t = np.arange(n) * CONTROL_DT
    hu, hv = geo.half_size
    kind = rng.random()
    if kind < 0.45:
        lead = float(rng.uniform(2.5, 3.5))
        period = float(rng.uniform(6.0, 12.0))
        cov = float(rng.uniform(0.5, 0.95))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        w = 2.0 * math.pi / period
        s = np.clip(t - lead, 0.0, None)
        p = (geo.centre_H[None, :] + (cov * hu * np.sin(sign * w * s))[:, None] * geo.u_H[None, :]
             + (cov * hv * np.sin(2.0 * w * s))[:, None] * geo.v_H[None, :])
        return SampledTask(t_start, p, _force_profile(rng, n, f_max), geo.normal_H, "figure_eight")
    if kind < 0.7:  # points
        return _points_task(rng, geo, t_start, n, f_max)
    return _steps_task(rng, geo, t_start, n)


def _steps_task(rng: np.random.Generator, geo: RegionGeometry, t_start: float, n: int) -> SampledTask:
    """Experiment 1 as the trials run it (`shs_runtime.tasks.StaticForceSteps`): one position
    (C or a corner, +-1 cm) from the first command, 2.5 s at 0 N to reach and press, then the
    staircase 0, 10, ... N holding 2-3 s a level, up to 50-80 N (the teacher's usable force).
    As long as its staircase, up to 2 `n` ticks (the default episodes' 12-20 s: whole staircases)."""
    name = POSITIONS[int(rng.integers(len(POSITIONS)))]
    p0 = _near(rng, geo, name)
    top = int(rng.integers(5, len(EXP1_LEVELS)))  # the last level: 50..80 N
    hold = float(rng.uniform(2.0, 3.0))
    f = [np.zeros(round(2.5 / CONTROL_DT))]
    f += [np.full(round(hold / CONTROL_DT), EXP1_LEVELS[k]) for k in range(top + 1)]
    force = np.concatenate(f)[: 2 * n]
    return SampledTask(t_start, np.repeat(p0[None, :], len(force), axis=0), force, geo.normal_H, f"steps_{name}")


def _points_task(rng: np.random.Generator, geo: RegionGeometry, t_start: float, n: int,
                 f_max: float) -> SampledTask:
    """Move (smoothstep, 0.6-1.5 s) then hold 2-3.5 s at a force level, repeated."""
    p = np.zeros((n, 3))
    f = np.zeros(n)
    cur = _region_point(rng, geo)
    i = 0
    first = True
    while i < n:
        nxt = _region_point(rng, geo)
        level = 0.0 if rng.random() < 0.1 else float(rng.uniform(0.0, f_max))
        k_move = 0 if first else round(float(rng.uniform(0.6, 1.5)) / CONTROL_DT)
        k_hold = round(float(rng.uniform(2.0, 3.5) + (2.5 if first else 0.0)) / CONTROL_DT)
        if first:
            nxt = cur
        f_prev = f[i - 1] if i > 0 else level
        for k in range(k_move):
            if i >= n:
                break
            a = (k + 1) / k_move
            a = a * a * (3.0 - 2.0 * a)
            p[i] = cur + a * (nxt - cur)
            f[i] = f_prev
            i += 1
        for _ in range(k_hold):
            if i >= n:
                break
            p[i] = nxt
            f[i] = level
            i += 1
        cur = nxt
        first = False
    return SampledTask(t_start, p, f, geo.normal_H, "points")


# ---------------------------------------------------------------------------------------
# the controller that runs teacher and student together
# ---------------------------------------------------------------------------------------
def _quat_mul(a: FloatArray, b: FloatArray) -> FloatArray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


class DaggerController:
    """Teacher and student on one state stream; records (o_t, a_T), executes the blend.

    Args:
        teacher: the bracing controller (labels every tick).
        student: the dual-policy controller on the current bundle (builds o_t).
        beta: teacher share of the executed action.
        drift_rate: roll/pitch drift of the reported IMU attitude [rad/s] (2,).
    """

    name = "dagger"

    def __init__(self, teacher: BracingController, student: DualPolicyController, beta: float,
                 drift_rate: FloatArray | None = None, *, from_braced: bool = True) -> None:
        self.teacher = teacher
        self.from_braced = from_braced
        self.active = not from_braced
        """Recording and blending (before: the teacher braces alone, as `BracedPolicyController`)."""
        self.student = student
        self.beta = float(beta)
        self.drift_rate = np.zeros(2) if drift_rate is None else np.asarray(drift_rate, dtype=float)
        self.nets = student.networks  # arm then body: the order of a_t and of the labels
        self.q0 = [n.net.action_offset for n in self.nets]
        self.scale = [n.net.action_scale for n in self.nets]
        self.idx = [n.net.action_idx for n in self.nets]
        self.obs: list[NDArray[np.float32]] = []
        self.labels: list[NDArray[np.float32]] = []
        self.phase: list[int] = []
        self.gap: list[float] = []
        """Mean |a_S - a_T| per tick (how far the student is from the teacher)."""
        self._t = 0.0
        self._phase_index = {p: i for i, p in enumerate(PHASES)}

    def _reported(self, state: RobotState) -> RobotState:
        if not np.any(self.drift_rate):
            return state
        rx, ry = self.drift_rate * self._t
        dq = _quat_mul(np.array([math.cos(rx / 2), math.sin(rx / 2), 0.0, 0.0]),
                       np.array([math.cos(ry / 2), 0.0, math.sin(ry / 2), 0.0]))
        return dataclasses.replace(state, imu_quat=_quat_mul(dq, np.asarray(state.imu_quat, dtype=float)))

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        self._t = 0.0
        self.active = not self.from_braced
        s = self._reported(state)
        self.teacher.reset(s, context)
        self.student.reset(s, context)

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        s = self._reported(state)
        self._t += CONTROL_DT
        qt = np.asarray(self.teacher.step(s, command).q)
        self.student.step(s, command)  # o_t with a_{t-1} = the executed action (set below)
        if not self.active:
            if self.teacher.phase not in BRACED_PHASES:  # the teacher braces alone, unrecorded
                q_exec = set_last_action(self.student, qt)
                self.teacher.executed(q_exec)
                return JointTargets(q=q_exec, kp=self.student.kp, kd=self.student.kd)
            self.active = True
        obs = self.student.observation
        labels = [(qt[i] - q0) / sc for i, q0, sc in zip(self.idx, self.q0, self.scale, strict=True)]
        self.obs.append(obs.astype(np.float32))
        self.labels.append(np.concatenate(labels).astype(np.float32))
        self.phase.append(self._phase_index[self.teacher.phase.value])
        q = np.array(qt)
        gap = 0.0
        for n, a_t, i, q0, sc in zip(self.nets, labels, self.idx, self.q0, self.scale, strict=True):
            a_s = n.action.astype(float)  # the student's (clipped) output of this tick
            gap += float(np.abs(a_s - a_t).sum())
            a = self.beta * a_t + (1.0 - self.beta) * a_s
            if n.clip is not None:
                a = np.clip(a, -n.clip, n.clip)
            n.action[:] = a  # a_{t-1} of the next observation
            if self.beta < 1.0:
                q[i] = q0 + sc * a
        self.gap.append(gap / 29.0)
        self.teacher.executed(q)  # its state schedule reads the force these targets imply
        return JointTargets(q=q, kp=self.student.kp, kd=self.student.kd)


# ---------------------------------------------------------------------------------------
# one episode
# ---------------------------------------------------------------------------------------
@dataclass
class EpisodeResult:
    """What one episode recorded (ACTIVE control ticks only)."""

    spec: EpisodeSpec
    obs: NDArray[np.float32]
    """o_t before normalisation (N, 143)."""
    labels: NDArray[np.float32]
    """The teacher's action a_T (N, 29): arm joints then body joints, the bundle's order."""
    phase: NDArray[np.int8]
    """The teacher's phase per tick (index into `PHASES`)."""
    fell: bool
    final_mode: str
    task_kind: str
    mean_force: float
    gap: float
    """Mean |a_S - a_T| over the episode (action units)."""
    wall_s: float
    sim_s: float
    faults: list[str] = field(default_factory=list)


def episode_setup(spec: EpisodeSpec) -> tuple[TrainingRegion, SimConfig, SurfaceCalibration, FloatArray,
                                              SampledTask]:
    """(region, sim config, the calibration the controllers are told, IMU drift rate, task) of `spec`."""
    rng = np.random.default_rng(spec.seed)
    reg = load_training_region(spec.region)
    scene = reg.scene()
    cal = reg.calibration()
    foot = reg.foot
    r = spec.randomise
    drift = np.zeros(2)
    sim = SimConfig(scene=scene, initial_base_xy=foot, seed=spec.seed)
    if r is not None:
        ts, ss = scene.task_surface, scene.support_surface
        assert ts is not None and ss is not None
        k_t, k_s = (float(rng.uniform(*r.friction)) for _ in range(2))
        shift = float(rng.uniform(-r.support_shift, r.support_shift))
        n_s = ss.unit_normal()
        sc = np.asarray(ss.center) - shift * n_s
        scene = dataclasses.replace(
            scene,
            task_surface=dataclasses.replace(ts, friction=ts.friction * k_t),
            support_surface=dataclasses.replace(ss, friction=ss.friction * k_s,
                                                center=(float(sc[0]), float(sc[1]), float(sc[2]))),
            contact=dataclasses.replace(scene.contact, solref=(float(rng.uniform(*r.solref_timeconst)),
                                                               scene.contact.solref[1])),
        )
        ns = float(rng.uniform(*r.noise_scale))
        dxy = rng.uniform(-r.placement_xy, r.placement_xy, 2)
        sim = SimConfig(
            scene=scene,
            noise=NoiseConfig(q=5e-4 * ns, dq=0.02 * ns, gyro=0.005 * ns, acc=0.05 * ns, wrench_force=0.5 * ns),
            initial_base_xy=(foot[0] + float(dxy[0]), foot[1] + float(dxy[1])),
            initial_yaw=float(rng.uniform(-r.placement_yaw, r.placement_yaw)),
            seed=spec.seed,
        )
        res = np.clip(rng.normal(0.0, r.calibration_residual, 2), -2 * r.calibration_residual,
                      2 * r.calibration_residual)
        task_p, sup_p = cal.plane("task"), cal.plane("support")
        cal = dataclasses.replace(
            cal,
            task_surface=dataclasses.replace(task_p, distance_m=task_p.distance_m + float(res[0])),
            support_surface=dataclasses.replace(sup_p, distance_m=sup_p.distance_m + float(res[1])),
        )
        drift = rng.uniform(-r.attitude_drift, r.attitude_drift, 2) / 30.0
    t_start = float(rng.uniform(POLICY_TASK_START - 4.2, POLICY_TASK_START + 1.5))
    task = sample_task(rng, reg.geometry(), t_start, float(rng.uniform(*spec.task_time)))
    return reg, sim, cal, drift, task


_STUDENTS: dict[str, Any] = {}
"""Per process: the last loaded bundle (directory -> `PolicyBundle`)."""


def run_episode(spec: EpisodeSpec) -> EpisodeResult:
    """Run one episode in lockstep (a pool task)."""
    w0 = time.perf_counter()
    reg, sim, cal, drift, task = episode_setup(spec)
    # the bracing controller on the state schedule: every label a function of what the student
    # observes (SHS-143 has no clock; docs/training.md)
    teacher = BracingController(reg.reference, cal, APPROACH_CONFIG)
    bundle = _STUDENTS.get(spec.bundle)
    if bundle is None:
        _STUDENTS.clear()
        bundle = _STUDENTS[spec.bundle] = load_bundle(spec.bundle)
    student = DualPolicyController(bundle, DualPolicyConfig(
        calibration=cal, support=SupportReference(joint_q=tuple(float(v) for v in reg.reference.q_support))))
    ctrl = DaggerController(teacher, student, spec.beta, drift, from_braced=spec.from_braced)
    backend = SimBackend(sim)
    truth = TruthSink(backend)
    runner = Runner(backend, controller=ctrl, task=task, inline_sinks=[truth],
                    config=RunnerConfig(finally_damping_s=0.05, controller_thread=False))
    summary = runner.run(task.t_end + 0.5, handle_signals=False)
    n = len(ctrl.obs)
    # (nothing recorded: the teacher never braced, or fell first)
    obs = np.array(ctrl.obs, dtype=np.float32).reshape(n, OBS_SIZE)
    labels = np.array(ctrl.labels, dtype=np.float32).reshape(n, ACTION_SIZE)
    f_obs = obs[:, 96] if n else np.zeros(0)
    return EpisodeResult(
        spec=spec,
        obs=obs,
        labels=labels,
        phase=np.array(ctrl.phase, dtype=np.int8),
        fell=bool(summary.fell),
        final_mode=str(summary.final_mode),
        task_kind=task.kind,
        mean_force=float(f_obs.mean()) if n else 0.0,
        gap=float(np.mean(ctrl.gap)) if ctrl.gap else 0.0,
        wall_s=time.perf_counter() - w0,
        sim_s=float(summary.duration_s),
        faults=[str(f["reason"]) for f in summary.faults][:3],
    )
