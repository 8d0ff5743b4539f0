"""Observation terms: the named building blocks of a policy spec's network inputs.

A policy spec (`policies.spec`) lists, per network, the terms its input is built from, in
order. Each term here computes one vector per control tick from what the robot reports (the
`RobotState`), the task command, and what the policy itself did (its last actions); nothing
from a simulator's ground truth. Every term documents its formula, frame and unit (`TermInfo`),
which `shs-policy inspect` prints and docs/policy_contract.md lists.

The spec then post-processes every term the same way (`policies.spec.TermSpec`):
``o = clip(x - offset) * scale``, stacked over `history` ticks (oldest first).

Terms are classes registered in `TERMS` by name. A term is built once per network input
(`make_term`), with its parameters checked by the schema layer; it fills a preallocated view
on the hot path (`fill`), allocating nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.robot.description import RobotDescription, Side
from hal.schema import MaxLen, Range, from_dict
from hal.types import RobotState
from policies.controller import TaskCommand
from policies.wbkr import K_STAR_SIZE, K_T_SIZE, HeadingFrame, Wbkr

FloatArray = NDArray[np.float64]
JointNames = Annotated[tuple[str, ...], MaxLen(64)]


# ---------------------------------------------------------------------------------------
# what a term sees
# ---------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class TaskReference:
    """The SHS task-activation data (paper Sec. III-D) the SHS terms read; set by the
    controller at activation from the calibration and the support configuration."""

    k_star: FloatArray = field(default_factory=lambda: np.zeros(K_STAR_SIZE))
    """WBKR reference of the support configuration, {H} [m]."""
    support_normal_H: FloatArray = field(default_factory=lambda: np.array([-1.0, 0.0, 0.0]))
    """Calibrated support-surface outward unit normal, {H}."""
    surface_distance: float = 0.0
    """Calibrated distance from the {H} origin to the support plane [m]."""
    pelvis_ref_H: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Task-conditioned pelvis reference p*_pel, {H} [m] (s* = k*[:3])."""


@dataclass(kw_only=True)
class TickInput:
    """Everything the terms of one control tick read; one instance per controller, refreshed
    in place every tick (`begin_tick`), so the terms hold no references to stale data."""

    wbkr: Wbkr
    """Kinematics (FK for the WBKR terms; the IMU mounting for the base terms)."""
    state: RobotState | None = None
    command: TaskCommand | None = None
    t: float = 0.0
    """Time since activation [s]."""
    last_actions: dict[str, NDArray[np.float32]] = field(default_factory=dict)
    """Each network's previous action (after clipping, before scaling), by network name."""
    heading: HeadingFrame = field(default_factory=HeadingFrame)
    """{H}, latched at activation."""
    task: TaskReference = field(default_factory=TaskReference)
    hand_target_H: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Target working-hand position, {H} [m]: the command's, else the hand at activation."""
    hand_force: float = 0.0
    """Target normal force [N] (0 without a task command)."""
    world_R_pelvis: FloatArray = field(default_factory=lambda: np.eye(3))
    """Pelvis orientation from the IMU, this tick."""
    _k_t: FloatArray = field(default_factory=lambda: np.zeros(K_T_SIZE))
    _v_w_sh: FloatArray = field(default_factory=lambda: np.zeros(3))
    _fk_tick: int = -1
    tick: int = 0

    def begin_tick(self, state: RobotState, command: TaskCommand | None, t: float) -> None:
        """Refresh for a new tick (one IMU rotation; FK only when a WBKR term asks)."""
        self.state = state
        self.command = command
        self.t = t
        self.tick += 1
        self.wbkr.pelvis_rotation(state.imu_quat, self.world_R_pelvis)
        if command is not None and command.p_hand_H is not None:
            self.hand_target_H[:] = command.p_hand_H
            self.hand_force = float(command.force)

    def measured_wbkr(self) -> tuple[FloatArray, FloatArray]:
        """k_t (21) and v_w,sh (3) of this tick, {H}; one FK per tick however many terms ask."""
        if self._fk_tick != self.tick:
            s = self.state
            assert s is not None
            self.wbkr.measured(
                s.q,
                s.imu_quat,
                self.heading,
                self._k_t,
                dq=s.dq,
                gyro=s.imu_gyro,
                out_v_w_sh=self._v_w_sh,
                world_R_pelvis=self.world_R_pelvis,
            )
            self._fk_tick = self.tick
        return self._k_t, self._v_w_sh


@dataclass(frozen=True, kw_only=True)
class BuildContext:
    """What a term is built against."""

    desc: RobotDescription
    joint_names: tuple[str, ...]
    """The spec's joint order (the default of every per-joint term)."""
    default_pose: FloatArray
    """The spec's default pose, motor order [rad]."""
    action_sizes: dict[str, int]
    """Each network's action size, by name, in the spec's order."""
    working_side: Side = "right"


# ---------------------------------------------------------------------------------------
# the terms
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class NoParams:
    """A term without parameters."""


@dataclass(frozen=True, kw_only=True)
class JointParams:
    joints: JointNames | None = None
    """Joint names in the order the network sees them (default: the spec's `joints`)."""


@dataclass(frozen=True, kw_only=True)
class LastActionParams:
    networks: Annotated[tuple[str, ...], MaxLen(8)] | None = None
    """Whose actions, concatenated in this order (default: this network's own)."""


@dataclass(frozen=True, kw_only=True)
class GaitPhaseParams:
    period_s: Annotated[float, Range(0.05, 10.0)] = 0.8
    """Gait cycle period [s] (phase = (t mod period) / period, t since activation)."""


class Term:
    """One observation term: `size` values per tick, filled into a view by `fill`."""

    name: ClassVar[str]
    unit: ClassVar[str]
    frame: ClassVar[str]
    formula: ClassVar[str]
    Params: ClassVar[type] = NoParams
    needs_task: ClassVar[bool] = False
    """Reads the SHS task reference (k*, calibration): only for SHS specs."""
    constant: ClassVar[bool] = False
    """Its value is fixed at activation (filled once by `reset`, not every tick)."""

    size: int

    def __init__(self, params: Any, ctx: BuildContext, network: str) -> None:
        self.params = params

    def reset(self, tick: TickInput) -> None:
        """At activation (after the tick input is refreshed): clear any state of the term."""

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        raise NotImplementedError


class BaseAngVel(Term):
    name = "base_ang_vel"
    unit = "rad/s"
    frame = "pelvis"
    formula = "IMU gyro rotated into the pelvis frame (the G1's IMU is the pelvis frame)"
    size = 3

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        w, s = tick.wbkr, tick.state
        assert s is not None
        if w.imu_is_pelvis:
            out[:] = s.imu_gyro
        else:
            np.matmul(w.pelvis_R_imu, s.imu_gyro, out=out)


class ProjectedGravity(Term):
    name = "projected_gravity"
    unit = "1"
    frame = "pelvis"
    formula = "world_R_pelvis^T (0, 0, -1): the unit gravity direction seen from the pelvis (IMU attitude)"
    size = 3

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        np.negative(tick.world_R_pelvis[2], out=out)


class _JointTerm(Term):
    Params = JointParams

    def __init__(self, params: JointParams, ctx: BuildContext, network: str) -> None:
        super().__init__(params, ctx, network)
        names = params.joints if params.joints is not None else ctx.joint_names
        self.idx = _joint_indices(ctx.desc, names, "params.joints")
        self.size = len(names)
        self.default = ctx.default_pose[self.idx]


class JointPosRel(_JointTerm):
    name = "joint_pos_rel"
    unit = "rad"
    frame = "joint"
    formula = "q - q_default (encoders minus the spec's default pose), in `joints` order"

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        assert tick.state is not None
        tick.state.q.take(self.idx, out=out)
        out -= self.default


class JointPos(_JointTerm):
    name = "joint_pos"
    unit = "rad"
    frame = "joint"
    formula = "q (encoders), in `joints` order"

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        assert tick.state is not None
        tick.state.q.take(self.idx, out=out)


class JointVel(_JointTerm):
    name = "joint_vel"
    unit = "rad/s"
    frame = "joint"
    formula = "dq (encoder velocities, as reported: no filtering), in `joints` order"

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        assert tick.state is not None
        tick.state.dq.take(self.idx, out=out)


class LastAction(Term):
    name = "last_action"
    unit = "action"
    frame = "network output"
    formula = (
        "the previous tick's action a_{t-1} (after the spec's clip, before scale and offset) "
        "of `networks` (default: this one), concatenated; 0 at activation"
    )
    Params = LastActionParams

    def __init__(self, params: LastActionParams, ctx: BuildContext, network: str) -> None:
        super().__init__(params, ctx, network)
        nets = params.networks if params.networks is not None else (network,)
        for i, n in enumerate(nets):
            if n not in ctx.action_sizes:
                raise ConfigError(
                    "unknown network",
                    source="",
                    key=f"params.networks[{i}]",
                    expected=f"one of {list(ctx.action_sizes)}",
                    found=n,
                )
        self.networks = tuple(nets)
        self.bounds = []
        start = 0
        for n in nets:
            self.bounds.append((n, start, start + ctx.action_sizes[n]))
            start += ctx.action_sizes[n]
        self.size = start

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        for n, a, b in self.bounds:
            out[a:b] = tick.last_actions[n]


class VelocityCommand(Term):
    name = "velocity_command"
    unit = "m/s, m/s, rad/s"
    frame = "heading"
    formula = "the commanded base velocity (vx forward, vy left, yaw rate wz); 0 without a command"
    size = 3

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        c = tick.command
        if c is None or c.base_velocity is None:
            out[:] = 0.0
        else:
            out[:] = c.base_velocity


class GaitPhase(Term):
    name = "gait_phase"
    unit = "1"
    frame = "-"
    formula = "(sin 2 pi phi, cos 2 pi phi), phi = (t mod period_s) / period_s, t since activation"
    Params = GaitPhaseParams
    size = 2

    def __init__(self, params: GaitPhaseParams, ctx: BuildContext, network: str) -> None:
        super().__init__(params, ctx, network)
        self.period = params.period_s

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        phi = 2.0 * math.pi * ((tick.t % self.period) / self.period)
        out[0] = math.sin(phi)
        out[1] = math.cos(phi)


# -- the SHS terms (paper Sec. III-D) ---------------------------------------------------------
class HandTargetRelPelvis(Term):
    name = "hand_target_rel_pelvis"
    unit = "m"
    frame = "{H}"
    formula = "task command p_hand_H minus the task-conditioned pelvis reference s* (= k*[0:3])"
    needs_task = True
    size = 3

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        np.subtract(tick.hand_target_H, tick.task.pelvis_ref_H, out=out)


class HandTargetForce(Term):
    name = "hand_target_force"
    unit = "N"
    frame = "-"
    formula = "task command target normal force (pushing is positive)"
    needs_task = True
    size = 1

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        out[0] = tick.hand_force


class SupportNormal(Term):
    name = "support_normal"
    unit = "1"
    frame = "{H}"
    formula = "calibrated support-surface outward unit normal n_S"
    needs_task = True
    constant = True
    size = 3

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        out[:] = tick.task.support_normal_H


class SurfaceDistance(Term):
    name = "surface_distance"
    unit = "m"
    frame = "{H}"
    formula = "calibrated distance d_hat from the {H} origin to the support-surface plane"
    needs_task = True
    constant = True
    size = 1

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        out[0] = tick.task.surface_distance


class KStar(Term):
    name = "k_star"
    unit = "m"
    frame = "{H}"
    formula = "WBKR reference of the support configuration: s, r_tor, r_s_sh, r_w_sh, r_s_el, r_s_hand"
    needs_task = True
    constant = True
    size = K_STAR_SIZE

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        out[:] = tick.task.k_star


class KT(Term):
    name = "k_t"
    unit = "m"
    frame = "{H}"
    formula = "measured WBKR (encoders + IMU, pelvis placed from the feet): k* parts, then r_w_hand"
    needs_task = True
    size = K_T_SIZE

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        out[:] = tick.measured_wbkr()[0]


class WorkingShoulderVel(Term):
    name = "working_shoulder_vel"
    unit = "m/s"
    frame = "{H}"
    formula = "d/dt of r_w_sh: the working shoulder's velocity relative to the pelvis (gyro + dq)"
    needs_task = True
    size = 3

    def fill(self, tick: TickInput, out: FloatArray) -> None:
        out[:] = tick.measured_wbkr()[1]


TERMS: dict[str, type[Term]] = {
    t.name: t
    for t in (
        BaseAngVel, ProjectedGravity, JointPosRel, JointPos, JointVel, LastAction, VelocityCommand, GaitPhase,
        HandTargetRelPelvis, HandTargetForce, SupportNormal, SurfaceDistance, KStar, KT, WorkingShoulderVel,
    )
}  # fmt: skip
"""Every observation term by name."""


def make_term(name: str, params: dict[str, Any], ctx: BuildContext, network: str, *, source: str, key: str) -> Term:
    """Build term `name` with `params` (checked against its parameter schema).

    Raises:
        ConfigError: an unknown term (listing the known ones) or bad parameters, naming `key`.
    """
    cls = TERMS.get(name)
    if cls is None:
        raise ConfigError(
            "unknown observation term", source=source, key=f"{key}.term", expected=f"one of {sorted(TERMS)}", found=name
        )
    p: Any = from_dict(cls.Params, params, source=source, prefix=f"{key}.params.")
    try:
        return cls(p, ctx, network)
    except ConfigError as exc:
        raise ConfigError(
            exc.message,
            source=source,
            key=f"{key}.{exc.key}" if exc.key else key,
            expected=exc.expected,
            found=exc.found,
        ) from exc


def term_table() -> list[dict[str, str]]:
    """Every term's name, unit, frame, formula and parameters (for docs and `inspect`)."""
    import dataclasses

    rows = []
    for name, cls in TERMS.items():
        params = [f.name for f in dataclasses.fields(cls.Params)]
        rows.append(
            {
                "name": name,
                "unit": cls.unit,
                "frame": cls.frame,
                "formula": cls.formula,
                "params": ", ".join(params),
                "shs": "yes" if cls.needs_task else "",
            }
        )
    return rows


def _joint_indices(desc: RobotDescription, names: tuple[str, ...], key: str) -> NDArray[np.intp]:
    known = set(desc.joint_names)
    for i, n in enumerate(names):
        if n not in known:
            raise ConfigError(
                "unknown joint",
                source="",
                key=f"{key}[{i}]",
                expected=f"one of the robot's joints ({', '.join(desc.joint_names[:3])}, ...)",
                found=n,
            )
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ConfigError("duplicate joint", source="", key=key, found=dup)
    return desc.joint_indices(names)
