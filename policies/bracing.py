"""The model-based bracing controller (SHS without learning) and its Generic variant.

One hand braces against the support surface, the other tracks the position-force command
on the task surface. Force is regulated open loop, without force feedback: every joint gets a
position target ``q* = q_ref + tau_ff / kp`` where ``tau_ff`` comes from a quasi-static
whole-body model (gravity, the commanded working-hand force along the task normal, the
supporting-hand force with its friction cone and a ZMP target, and the foot wrenches;
`hal.robot.statics.solve_braced_statics`), recomputed at the measured configuration
every control tick. ``q_ref`` is the support configuration for the legs and waist and a
damped-least-squares IK solution for each arm. Along each surface normal the IK target
follows the measured hand (clamped a little behind the calibrated plane), so the position
loop adds no normal force and the normal force is the feedforward alone; tangentially the IK
holds the commanded point (plus a friction feedforward along the commanded motion).

Phases (controller time, see `BracingConfig`): APPROACH (standing -> a "bow" posture whose
supporting hand is a few cm off the support surface with the centre of mass still over the
feet), TOUCH (supporting hand onto the surface, gently), BRACE (bow -> the support
configuration, leaning on the supporting hand, support force blended in), READY (settle;
working hand a few cm off the task surface), then per command REACH (to the commanded point,
off the surface), PRESS (onto the surface), TRACK (force ramped at a rate limit), and when the
commands stop RELEASE (force to zero, hand back) and RETURN (back to standing).

Inputs are only what a policy observes: the state (encoders, IMU), the task command, the
surface calibration (d-hat and the normals) and the support configuration (and its k*). The
Generic variant is the same controller built from the Generic (medoid) support
configuration instead of the task-conditioned one (`BracingConfig(variant="generic")`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, Literal, NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from scipy.optimize import least_squares

from calibration.surfaces import SurfaceCalibration
from hal.errors import ConfigError
from hal.mathutil import smoothstep
from hal.robot.description import NUM_JOINTS, RobotDescription, Side, default_description, other_side, quat_to_matrix
from hal.robot.pinocchio_model import RobotKinematics
from hal.robot.statics import BracedStaticsResult, solve_braced_statics, solve_small
from hal.schema import Range, check_declared, require
from hal.types import JointTargets, RobotState
from policies.controller import ControllerContext, TaskCommand, check_working_side
from policies.hold import GainScale
from policies.wbkr import yaw_of

FloatArray = NDArray[np.float64]
PhaseTime = Annotated[float, Range(0.0, 60.0, lo_open=True)]
"""The duration of a controller phase [s]."""
Gap = Annotated[float, Range(0.0, 0.5)]
"""A hand-to-surface gap or preload depth [m]."""
Force = Annotated[float, Range(0.0, 500.0)]
"""A hand force [N] (the G1's arms carry well under 500 N)."""
FrictionCoefficient = Annotated[float, Range(0.0, 2.0)]
ZmpOffset = Annotated[float, Range(-0.2, 0.2)]
"""A ZMP offset from the foot midpoint [m] (the G1's sole is ~0.2 m long)."""

IK_LIMIT_MARGIN = 0.07
"""The bracing controller's arms stay this far inside their joint limits [rad]: TRSO's own
0.05 plus the ~0.025 rad the pressed supporting wrist yaw gives under its contact torque at 2x
gains, so the measured joint stays outside the joint-limit watchdog's warn margin (0.03)."""

#: Name of the added hand-contact frame (centre of the hand capsule's distal cap).
TIP_FRAME = "{side}_hand_tip"

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_EYE6 = np.eye(6)
_EYE6.flags.writeable = False
_EYE7 = np.eye(7)
_EYE7.flags.writeable = False


# ---------------------------------------------------------------------------------------
# hand contact geometry and kinematics helpers
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandTip:
    """The distal spherical cap of a hand's collision capsule: what touches a surface."""

    offset: FloatArray
    """Cap centre in the hand-link frame [m]."""
    radius: float
    """Cap radius [m]."""
    push_axis: FloatArray
    """Unit vector, hand-link frame, from the wrist-yaw axis through the cap centre: a force
    along it loads the small wrist motors (5 Nm) least, so the IK aligns it with the normal."""


def hand_tip(desc: RobotDescription, side: Side) -> HandTip:
    """Cap of the hand capsule farthest along the hand's x axis (the knuckles)."""
    body = desc.body(f"{side}_hand_link")
    geoms = [g for g in body.geoms if g.type == "capsule"]
    if not geoms:
        raise ConfigError("hand has no capsule collision geom", source=desc.source, key=f"{side}_hand_link.geoms")
    g = geoms[0]
    w, x, y, z = g.quat_wxyz / np.linalg.norm(g.quat_wxyz)
    axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    ends = [g.pos + axis * g.size[1], g.pos - axis * g.size[1]]
    end = np.asarray(max(ends, key=lambda e: float(e[0])), dtype=float)
    axis_local = end + body.pos  # the hand link sits at the flange offset from the wrist-yaw joint
    return HandTip(offset=end, radius=float(g.size[0]), push_axis=axis_local / np.linalg.norm(axis_local))


def add_tip_frames(kin: RobotKinematics) -> dict[str, HandTip]:
    """Add a `{side}_hand_tip` frame per hand to `kin`'s model (rebuilds its data)."""
    tips: dict[str, HandTip] = {}
    for side in ("left", "right"):
        name = TIP_FRAME.format(side=side)
        tip = hand_tip(kin.desc, side)
        tips[side] = tip
        if kin.model.existFrame(name):
            continue
        fid = kin.frame_id(f"{side}_hand_link")
        fr = kin.model.frames[fid]
        kin.model.addFrame(
            pin.Frame(name, fr.parentJoint, fid, fr.placement * pin.SE3(np.eye(3), tip.offset), pin.FrameType.OP_FRAME),
            False,
        )
    kin.data = kin.model.createData()
    return tips


def remove_yaw(quat_wxyz: FloatArray, yaw: float) -> FloatArray:
    """Rz(-yaw) * q: the attitude expressed in a frame rotated by `yaw` about z."""
    c, s = math.cos(-yaw / 2.0), math.sin(-yaw / 2.0)
    w, x, y, z = np.asarray(quat_wxyz, dtype=float).tolist()
    return np.array([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])


def state_in_H(kin: RobotKinematics, q: FloatArray, imu_quat: FloatArray, yaw0: float) -> FloatArray:
    """Pinocchio configuration in {H}: soles flat at the origin, heading relative to `yaw0`."""
    return kin.base_from_feet(q, remove_yaw(imu_quat, yaw0))


def place_flat(kin: RobotKinematics, q: FloatArray) -> FloatArray:
    """Pinocchio configuration of joints `q` standing flat-footed with the foot midpoint at the
    origin and zero heading (a model configuration, no measurement)."""
    qp = kin.pin_q(q)
    kin.forward(qp)
    R = kin.frame_pose("left_foot").rotation
    quat = pin.Quaternion(R.T)
    qp[3:7] = quat.coeffs()
    kin.forward(qp)
    mid = 0.5 * (kin.frame_pose("left_foot").translation + kin.frame_pose("right_foot").translation)
    qp[0:3] -= mid
    kin.forward(qp)
    return qp


# ---------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class BracingReference:
    """A support configuration, as the controller uses it (from TRSO or the Generic medoid)."""

    name: str
    """Where it came from (e.g. "T1", "generic")."""
    q_support: FloatArray
    """Support configuration [rad], motor order (29,): legs, waist and supporting arm shared
    across the task region; the working arm at the region's centre sample."""
    support_point_H: FloatArray
    """Supporting-hand contact point on the support surface in {H} [m]."""
    foot_midpoint_world: tuple[float, float] = (0.0, 0.0)
    """Foot-midpoint position (b_x, b_y) the configuration was solved for, world frame [m]
    (sets up the experiment; the controller works in {H})."""
    k_star: FloatArray | None = None
    """The WBKR reference k* (18,) [m], when known (reported, not used by the model)."""

    def validate(self, source: str) -> None:
        """Raise `ConfigError` naming the key on a malformed reference."""
        require(
            np.shape(self.q_support) == (NUM_JOINTS,),
            "must have 29 joint values",
            source=source,
            key="q_support",
            expected="29 values, motor order",
            found=np.shape(self.q_support),
        )
        require(
            np.shape(self.support_point_H) == (3,),
            "must be a 3-vector",
            source=source,
            key="support_point_H",
            found=np.shape(self.support_point_H),
        )
        require(bool(np.all(np.isfinite(self.q_support))), "must be finite", source=source, key="q_support")


class Phase(enum.Enum):
    APPROACH = "approach"
    TOUCH = "touch"
    BRACE = "brace"
    READY = "ready"
    REACH = "reach"
    PRESS = "press"
    TRACK = "track"
    RELEASE = "release"
    RETURN = "return"


@dataclass(frozen=True, kw_only=True)
class BracingConfig:
    """Bracing controller settings (times [s], lengths [m], forces [N])."""

    variant: Literal["shs", "generic"] = "shs"
    """Which support configuration it was built from (names the controller)."""
    legs_kp_scale: GainScale = 2.0
    """Hip and knee stiffness, multiple of the reference kp."""
    ankles_kp_scale: GainScale = 10.0
    waist_kp_scale: GainScale = 4.0
    support_arm_kp_scale: GainScale = 2.0
    working_arm_kp_scale: GainScale = 8.0
    """Working arm: stiff tangentially (tracking through friction); the normal direction has no
    position stiffness (the IK target follows the measured hand)."""
    working_wrist_kp_scale: GainScale | None = 1.0
    """Working wrist pitch/yaw (the 5 Nm motors) stiffness multiple; None: as the working arm.
    Soft: while the hand sticks the IK's wrist error would otherwise command 15-20 Nm (clamped
    at 5 Nm) and trip the torque watchdog; the wrist carries its friction moment by the
    feedforward, and the shoulder and elbow (8x) push the hand along."""
    kd_scale: GainScale = 2.0
    """Damping multiple on top of sqrt(kp scale)."""
    t_approach: PhaseTime = 2.5
    """Standing -> bow posture."""
    t_touch: PhaseTime = 0.8
    """Supporting hand from the approach gap onto the surface."""
    t_brace: PhaseTime = 2.5
    """Bow -> support configuration while leaning on the supporting hand."""
    t_ready: Annotated[float, Range(0.0, 60.0)] = 0.6
    """Settle braced before the first command is accepted."""
    t_reach: PhaseTime = 1.0
    """Working hand to the commanded point, `approach_gap` off the surface."""
    t_press: PhaseTime = 0.5
    """Working hand onto the surface."""
    t_release: PhaseTime = 0.8
    t_return: PhaseTime = 3.0
    return_after: Annotated[float, Range(0.0, 60.0)] = 1.0
    """Commands absent this long after RELEASE -> RETURN."""
    approach_gap: Gap = 0.05
    """Hand-to-surface gap while approaching [m]."""
    support_preload: Gap = 0.01
    """Supporting hand IK target behind the surface at contact [m] (gentle position preload)."""
    work_preload: Gap = 0.004
    """Working hand IK target behind the surface while pressing [m]."""
    normal_floor: Gap = 0.02
    """The normal IK target never goes farther than this behind the calibrated surface [m]."""
    lean_bow: Annotated[float, Range(-0.2, 0.2)] = 0.04
    """Centre of mass ahead of the foot midpoint in the bow posture [m]."""
    bow_waist_weight: Annotated[float, Range(0.0, 100.0)] = 0.5
    """Weight of the bow's waist pitch staying at the support configuration's [1/rad]."""
    support_mu: FrictionCoefficient = 0.4
    """Friction used to bound the tangential supporting force (below the surface's)."""
    support_min_normal: Force = 8.0
    """Smallest supporting normal force kept while braced [N]."""
    zmp_ref: tuple[ZmpOffset, ZmpOffset] = (0.04, 0.0)
    """ZMP target relative to the foot midpoint [m]. 4 cm forward (5 cm inside the toe edge):
    it lowers the supporting-hand force at low task forces (~80 N at 0 N with the ZMP at the
    midpoint), which otherwise keeps the supporting elbow at ~0.5 of its limit and trips the
    thermal watchdog's derate while waiting for commands. Faded out linearly with the applied
    force, to zero at `zmp_ref_fade` (30 N; a slower fade tipped the figure-eight at 55 N
    during its fast force ramp): at high forces the supporting hand's normal force is small
    already and its friction capacity is needed (T1's upper-right corner at 80 N)."""
    zmp_ref_fade: Annotated[float, Range(0.0, 500.0, lo_open=True)] = 30.0
    """Applied force at which the forward ZMP shift is gone [N]."""
    task_mu: FrictionCoefficient = 0.3
    """Friction feedforward along the commanded motion: tangential force task_mu x f_n (the
    default scene's nominal task-surface friction; trials randomise the true one)."""
    friction_ff_max: Force = 15.0
    """Cap of the friction feedforward [N]: more lateral push tips the braced robot sideways
    (55 N at mu 0.6 would need 33 N at ~1 m height: the ZMP moves 0.1 m to the side) and
    overloads the 5 Nm working wrist (0.13-0.14 Nm per N of tangential force)."""
    friction_speed: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.02
    """Commanded speed at which the friction feedforward reaches full size [m/s]."""
    force_rate: Annotated[float, Range(0.0, 10_000.0, lo_open=True)] = 80.0
    """Rate limit of the applied force command [N/s]."""
    force_margin: Annotated[float, Range(0.0, 20.0)] = 1.0
    """Aim this much above a non-zero command [N]. The paper's sustained-level criterion counts
    a level only when the mean measured force is at least the level, so a zero-bias open-loop
    controller would fail half its levels on noise alone; the margin shows up in e_f."""
    max_force: Annotated[float, Range(0.0, 500.0, lo_open=True)] = 120.0
    """Commands above this are clamped [N]."""
    schedule: Literal["clock", "state"] = "clock"
    """What advances the phases. "clock": the controller's own time (the `t_*` above). "state":
    the measured state alone (the `state_*` below): every tick reads its phase and progress
    from the posture along stand -> bow -> support configuration, the two hand gaps, the body's
    motion and the command, and leads the measured state by a fixed step, so its output is a
    function of what a policy observes. It is the teacher `shs-train` imitates: SHS-143 has
    no clock, so labels from a clock contradict each other on the student's own states."""
    state_lead: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.04
    """Body path target ahead of the measured posture, in fractions of a path segment."""
    state_touch_lead: Gap = 0.01
    """Supporting hand target this much nearer its surface than measured (TOUCH) [m]."""
    state_press_lead: Gap = 0.03
    """Working hand target this much nearer the task surface than measured (PRESS) [m], never
    deeper than `work_preload`. As far as the reach leads: at 1 cm the first press target was so
    near the reach's goal (`approach_gap` off the surface) that a student trained on it stopped
    there, 5 cm short of the surface (runs 5 and 6 at Experiment 1's LL corner)."""
    state_reach_lead: Gap = 0.03
    """Working hand target at most this far ahead of the measured hand (REACH) [m]."""
    state_contact_gap: Gap = 0.005
    """A hand this near its surface is in contact [m]."""
    state_force_gap: Gap = 0.008
    """The task force fades in as the working hand closes the last this of its gap [m]."""
    state_commit: Annotated[float, Range(0.0, 1.0)] = 0.1
    """Body this far (segment fractions) into the lean: braced even if the hand lifts a little."""
    state_settled: Annotated[float, Range(0.0, 10.0, lo_open=True)] = 0.1
    """Body joint speed (RMS) below which the braced robot has settled and takes commands [rad/s]."""
    state_reach_tol: Gap = 0.01
    """Working hand this near the commanded point (along the surface): REACH is done [m]."""
    state_hold_force: Force = 3.0
    """Working hand pushing at least this (and 30 % of the command; the force the last targets
    imply) within `state_hold_gap`: still in TRACK, though the measured gap reads a few mm open
    (a calibration residual, the feet slipping) [N]."""
    state_hold_gap: Gap = 0.015
    """Largest measured gap at which a pushing hand is in contact (either hand) [m]."""
    state_touch_force: Force = 5.0
    """Supporting hand pushing at least this within `state_hold_gap`: it touches (TOUCH is done) [N]."""
    ik_iterations: Annotated[int, Range(1, 100)] = 2
    state_ik_iterations: Annotated[int, Range(1, 100)] = 8
    """IK iterations per tick on the state schedule (from the support configuration's arms)."""
    ik_damping: Annotated[float, Range(0.0, 1.0)] = 1e-4
    ik_orientation_weight: Annotated[float, Range(0.0, 10.0)] = 0.15
    """IK weight of the hand-axis alignment [m/rad]."""
    ik_posture_weight: Annotated[float, Range(0.0, 10.0)] = 0.1
    """Null-space pull of each arm towards its support-configuration posture (per iteration)."""

    def validate(self, source: str) -> None:
        """Raise `ConfigError` naming the key on a bad value (built in code: checks the declared ranges)."""
        check_declared(self, source)

    @property
    def ready_time(self) -> float:
        """Time from reset until the first command is taken on the clock schedule [s]."""
        return self.t_approach + self.t_touch + self.t_brace + self.t_ready

    def gains(self, desc: RobotDescription, working_side: Side) -> tuple[FloatArray, FloatArray]:
        """(kp, kd) per joint, motor order."""
        scale = np.empty(NUM_JOINTS)
        for i, n in enumerate(desc.joint_names):
            if "ankle" in n:
                scale[i] = self.ankles_kp_scale
            elif "hip" in n or "knee" in n:
                scale[i] = self.legs_kp_scale
            elif n.startswith("waist"):
                scale[i] = self.waist_kp_scale
            elif n.startswith(working_side):
                wrist = ("wrist_pitch" in n or "wrist_yaw" in n) and self.working_wrist_kp_scale is not None
                scale[i] = self.working_wrist_kp_scale if wrist else self.working_arm_kp_scale
            else:
                scale[i] = self.support_arm_kp_scale
        return desc.reference_kp * scale, desc.reference_kd * np.sqrt(scale) * self.kd_scale


@dataclass
class _Arm:
    side: Side
    idx: NDArray[np.intp]
    """Motor indices of the 7 joints."""
    vidx: NDArray[np.intp]
    """Pinocchio v indices."""
    qidx: NDArray[np.intp]
    tip_id: int
    radius: float
    push_axis: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    q_ik: FloatArray = field(default_factory=lambda: np.zeros(7))
    limit_margin: float = 0.02
    """The IK keeps the joints this far inside their limits [rad]."""
    _limits: tuple[RobotDescription, FloatArray, FloatArray] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    def limits(self, desc: RobotDescription) -> tuple[FloatArray, FloatArray]:
        """The IK's joint bounds (`limit_margin` inside `desc`'s limits) [rad], computed once per description."""
        if self._limits is None or self._limits[0] is not desc:
            m = self.limit_margin
            self._limits = (desc, desc.q_lower[self.idx] + m, desc.q_upper[self.idx] - m)
        return self._limits[1], self._limits[2]


def make_arm(kin: RobotKinematics, side: Side, radius: float) -> _Arm:
    """Index maps of one arm for `solve_arm_ik` (`kin` must have the tip frames)."""
    idx = kin.desc.joint_indices(kin.desc.arm_joints(side))
    tip = hand_tip(kin.desc, side)
    return _Arm(
        side=side,
        idx=idx,
        vidx=kin.idx_v[idx],
        qidx=kin.idx_q[idx],
        tip_id=kin.frame_id(TIP_FRAME.format(side=side)),
        radius=radius,
        push_axis=tip.push_axis,
    )


class IkGoal(NamedTuple):
    """What one arm's IK solves for (see `solve_arm_ik`)."""

    q_arm0: FloatArray
    """Warm start (7,) [rad], motor order of the arm's joints."""
    target: FloatArray
    """Cap-centre position [m], same frame as the configuration."""
    axis: FloatArray
    """Desired direction of the hand's push axis (unit)."""
    q_posture: FloatArray
    """Null-space posture (7,) [rad]."""


@dataclass(frozen=True)
class _IkPlan:
    """Index maps and limits of a set of arms solved together, stacked once."""

    qidx: NDArray[np.intp]
    vidx: tuple[NDArray[np.intp], ...]
    tips: tuple[int, ...]
    push_axes: tuple[FloatArray, ...]
    lo: FloatArray
    hi: FloatArray


class ArmIk:
    """`solve_arm_ik` for several arms at once: the arms' chains are disjoint, so one FK serves
    all of them and every matrix step runs once on the stacked (arms, 6, 7) problem. The
    stacked numpy calls make the per-arm LAPACK / BLAS calls of the one-arm formula, so each
    arm's result is bit-identical to solving it alone.

    Args:
        kin: kinematics with the tip frames (`add_tip_frames`).
        arms: the arms, in the order `solve` takes their goals.
        data: Pinocchio data used as scratch (not `kin.data`); default a new one.
    """

    def __init__(self, kin: RobotKinematics, arms: Sequence[_Arm], data: pin.Data | None = None) -> None:
        self.kin = kin
        self.arms = tuple(arms)
        self.data = data if data is not None else kin.model.createData()
        self._plans: dict[tuple[int, ...], _IkPlan] = {}
        self._weights: dict[tuple[float, float], tuple[FloatArray, FloatArray]] = {}

    def _row_weight_and_damping(self, wo: float, damping: float) -> tuple[FloatArray, FloatArray]:
        """(rows (1, 1, 1, wo, wo, wo) as a column: J_w = [J_pos; wo J_rot], x 1.0 is exact;
        damping x I6), built once per setting."""
        key = (wo, damping)
        got = self._weights.get(key)
        if got is None:
            got = self._weights[key] = (np.array([[1.0], [1.0], [1.0], [wo], [wo], [wo]]), damping * _EYE6)
        return got

    def _plan(self, active: tuple[int, ...]) -> _IkPlan:
        plan = self._plans.get(active)
        if plan is None:
            arms = [self.arms[i] for i in active]
            limits = [a.limits(self.kin.desc) for a in arms]
            plan = self._plans[active] = _IkPlan(
                qidx=np.concatenate([a.qidx for a in arms]),
                vidx=tuple(a.vidx for a in arms),
                tips=tuple(a.tip_id for a in arms),
                push_axes=tuple(np.asarray(a.push_axis, dtype=float) for a in arms),
                lo=np.array([lo for lo, _ in limits])[..., None],
                hi=np.array([hi for _, hi in limits])[..., None],
            )
        return plan

    def solve(
        self,
        q_pin: FloatArray,
        goals: Sequence[IkGoal | None],
        *,
        iters: int = 2,
        damping: float = 1e-4,
        orientation_weight: float = 0.15,
        posture_weight: float = 0.1,
    ) -> list[FloatArray | None]:
        """Each arm's joints for its goal, `solve_arm_ik`'s iterations on all of them at once.

        Args:
            q_pin: Pinocchio configuration of the body (the arms' joints are replaced).
            goals: one per arm of the constructor, None for an arm not solved this time.

        Returns:
            Per arm its joints (7,) [rad], or None where the goal was None.
        """
        active = tuple(i for i, g in enumerate(goals) if g is not None)
        out: list[FloatArray | None] = [None] * len(goals)
        if not active:
            return out
        plan = self._plan(active)
        gs = [g for g in goals if g is not None]
        k = len(gs)
        model, data = self.kin.model, self.data
        q = q_pin.copy()
        # Joint vectors as (k, 7, 1) columns: the matrix products take them as they are.
        qa = np.array([g.q_arm0 for g in gs], dtype=float)[..., None]
        post = np.array([g.q_posture for g in gs], dtype=float)[..., None]
        targets = [np.asarray(g.target, dtype=float).tolist() for g in gs]
        axes = [np.asarray(g.axis, dtype=float).tolist() for g in gs]
        wo = orientation_weight
        row_w, reg = self._row_weight_and_damping(wo, damping)
        Jw = np.empty((k, 6, 7))
        E = np.empty((k, 6, 1))
        for _ in range(iters):
            q[plan.qidx] = qa.ravel()
            pin.forwardKinematics(model, data, q)
            for j in range(k):
                tip = plan.tips[j]
                oMf = pin.updateFramePlacement(model, data, tip)
                pin.computeFrameJacobian(model, data, q, tip, _LWA).take(plan.vidx[j], axis=1, out=Jw[j])
                p0, p1, p2 = oMf.translation.tolist()
                h0, h1, h2 = oMf.rotation.dot(plan.push_axes[j]).tolist()
                t0, t1, t2 = targets[j]
                a0, a1, a2 = axes[j]
                # [target - p; wo (h x axis)] (np.cross's products and differences)
                E[j, :, 0] = (t0 - p0, t1 - p1, t2 - p2,
                              wo * (h1 * a2 - h2 * a1), wo * (h2 * a0 - h0 * a2), wo * (h0 * a1 - h1 * a0))  # fmt: skip
            Jw *= row_w
            JwT = Jw.transpose(0, 2, 1)
            G = solve_small(Jw @ JwT + reg, Jw)  # (J J^T + l I)^-1 J
            pull = posture_weight * (post - qa)
            dq = G.transpose(0, 2, 1) @ E + (_EYE7 - JwT @ G) @ pull
            qa = np.minimum(np.maximum(qa + dq, plan.lo), plan.hi)  # np.clip's result
        for j, i in enumerate(active):
            out[i] = qa[j, :, 0].copy()
        return out


def solve_arm_ik(
    kin: RobotKinematics,
    data: pin.Data,
    arm: _Arm,
    *,
    q_pin: FloatArray,
    q_arm0: FloatArray,
    target: FloatArray,
    axis: FloatArray,
    q_posture: FloatArray,
    iters: int = 2,
    damping: float = 1e-4,
    orientation_weight: float = 0.15,
    posture_weight: float = 0.1,
) -> FloatArray:
    """Damped least squares for an arm's cap centre at `target` with its x axis along `axis`.

    The rest of the body stays at `q_pin`; iterations start from `q_arm0` (warm start at the
    control rate). A pull towards `q_posture` acts only in the task's null space, so it never
    biases the hand off its target (which would push on a surface). Per iteration::

        e  = [target - p_tip; wo (R_tip push_axis) x axis]     J_w = [J_pos; wo J_rot]
        G  = (J_w J_w^T + damping I)^-1 J_w
        dq = G^T e + (I - J_w^T G) posture_weight (q_posture - q_a)
        q_a = clip(q_a + dq, lower + m, upper - m)      (m: the arm's limit_margin)

    Args:
        data: a Pinocchio data object used as scratch (not the caller's main one).
        target: cap-centre position [m], same frame as `q_pin`.
        axis: desired direction of the hand's x axis (unit).
    """
    qa = ArmIk(kin, [arm], data).solve(
        q_pin,
        [IkGoal(q_arm0=q_arm0, target=target, axis=axis, q_posture=q_posture)],
        iters=iters,
        damping=damping,
        orientation_weight=orientation_weight,
        posture_weight=posture_weight,
    )[0]
    assert qa is not None
    return qa


def solve_bow(
    kin: RobotKinematics,
    arm: _Arm,
    q_base: FloatArray,
    target: FloatArray,
    axis: FloatArray,
    *,
    lean: float,
    waist_weight: float,
    com_y_weight: float | None = None,
    limit_margin: float = 0.03,
    max_nfev: int = 200,
) -> FloatArray:
    """A bow that brings `arm`'s cap centre to `target` with its push axis along `axis`, feet
    flat, the CoM `lean` ahead of the foot midpoint: symmetric hip pitch, knee and ankle pitch,
    the waist pitch and the arm are solved (least squares, offline), the rest stays at `q_base`.

    Args:
        waist_weight: how strongly the waist pitch stays at `q_base`'s [1/rad].
        com_y_weight: also keep the CoM on the sagittal plane with this weight (None: free).
        limit_margin: solved joints stay this far inside their limits [rad].
    """
    desc = kin.desc
    j = desc.joint_index
    pairs = [(j(f"left_{n}"), j(f"right_{n}")) for n in ("hip_pitch_joint", "knee_joint", "ankle_pitch_joint")]
    waist = j("waist_pitch_joint")

    def unpack(x: FloatArray) -> FloatArray:
        q = q_base.copy()
        for k, (a, b) in enumerate(pairs):
            q[a] = q[b] = x[k]
        q[waist] = x[3]
        q[arm.idx] = x[4:11]
        return q

    x0 = np.concatenate([[q_base[a] for a, _ in pairs], [q_base[waist]], q_base[arm.idx]])
    sel = [a for a, _ in pairs] + [waist] + list(arm.idx)
    lo, hi = desc.q_lower[sel] + limit_margin, desc.q_upper[sel] - limit_margin

    def residual(x: FloatArray) -> FloatArray:
        q = unpack(x)
        qp = place_flat(kin, q)
        oMf = kin.data.oMf[arm.tip_id]
        c = kin.com(qp)
        com = [10.0 * (c[0] - lean)] if com_y_weight is None else [10.0 * (c[0] - lean), com_y_weight * c[1]]
        return np.concatenate(
            [
                10.0 * (oMf.translation - target),
                1.0 * (oMf.rotation @ arm.push_axis - axis),
                com,
                0.02 * (x - x0),
                [waist_weight * (x[3] - x0[3])],
            ]
        )

    sol = least_squares(residual, np.clip(x0, lo + 1e-6, hi - 1e-6), bounds=(lo, hi), max_nfev=max_nfev)
    return unpack(sol.x)


@dataclass(frozen=True)
class BracingDiagnostics:
    """What the controller believes at the last tick (for logs and tests)."""

    phase: str
    force_cmd: float
    """Applied (rate-limited) working-hand force [N]."""
    support_force: FloatArray
    """Modelled supporting-hand force on the robot, {H} [N]."""
    zmp: FloatArray
    """Modelled ZMP, {H} [m]."""
    work_gap: float
    """Measured working-hand gap to the calibrated task plane [m]."""
    support_gap: float


class _StatePlan(NamedTuple):
    """One tick of the state schedule: the phase and its progress, read from the state."""

    phase: Phase
    progress: float
    """The phase's blend target in [0, 1] (what ``smoothstep(tp / t_phase)`` is on the clock)."""
    force_share: float = 0.0
    """Share of the commanded force applied (fades in over the last `state_force_gap`)."""


def _segment(q: FloatArray, a: FloatArray, b: FloatArray) -> tuple[float, float]:
    """(position in [0, 1] of q's projection on the segment a -> b, squared distance to it)."""
    ab = b - a
    u = float(np.clip((q - a).dot(ab) / max(float(ab.dot(ab)), 1e-12), 0.0, 1.0))
    d = q - a - u * ab
    return u, float(d.dot(d))


class BracingController:
    """The model-based SHS controller (see the module docstring)."""

    def __init__(
        self,
        reference: BracingReference,
        calibration: SurfaceCalibration,
        config: BracingConfig | None = None,
        *,
        desc: RobotDescription | None = None,
        working_side: Side = "right",
    ) -> None:
        self.cfg = config or BracingConfig()
        self.cfg.validate("BracingConfig")
        reference.validate(f"BracingReference({reference.name})")
        self.ref = reference
        self.cal = calibration
        self.cal_task = calibration.plane("task")  # these controllers push on a task surface
        self.desc = desc or default_description()
        self.kin = RobotKinematics.build(self.desc)
        self.tips = add_tip_frames(self.kin)
        self.ik_data = self.kin.model.createData()
        self.working_side: Side = working_side
        self.support_side: Side = other_side(working_side)
        self.kp, self.kd = self.cfg.gains(self.desc, working_side)
        self.arms = {s: self._make_arm(s) for s in ("left", "right")}
        self.body_idx = np.array(
            [i for i, n in enumerate(self.desc.joint_names) if not any(k in n for k in ("shoulder", "elbow", "wrist"))]
        )
        self.q_final = np.asarray(reference.q_support, dtype=float).copy()
        self._design_postures()
        # Per-tick constants, looked up once: both arms' IK in one stacked solve, the frames and
        # directions the statics and the IK are given every tick.
        s, w = self.arms[self.support_side], self.arms[self.working_side]
        self._ik = ArmIk(self.kin, [s, w], self.ik_data)
        self._posture = (self.q_final[s.idx], self.q_final[w.idx])
        self._axis = (-self.cal.support.n, -self.cal_task.n)
        sup, task = self.cal.plane("support"), self.cal.plane("task")
        self._n_support, self._d_support = sup.n, sup.distance
        self._n_task, self._d_task = task.n, task.distance
        n0, n1, n2 = task.n.tolist()
        self._n_task_xyz = (n0, n1, n2)
        p = np.asarray(self.ref.support_point_H, dtype=float)
        self._support_point_on_plane = p - (self._n_support @ p + self._d_support) * self._n_support
        self._frames = (TIP_FRAME.format(side=self.support_side), TIP_FRAME.format(side=self.working_side))
        self._zmp_ref = np.asarray(self.cfg.zmp_ref, dtype=float)
        self._no_tau_ff = np.zeros(NUM_JOINTS)
        for a in (self.kp, self.kd, self._no_tau_ff):  # constant: `JointTargets` may share them
            a.setflags(write=False)
        self.dt = 0.02
        self._reset_runtime(np.array(self.desc.keyframe_q("knees_bent_stand")))

    @property
    def name(self) -> str:
        return "bracing" if self.cfg.variant == "shs" else "generic"

    # -- set-up --------------------------------------------------------------------------
    def _make_arm(self, side: Side) -> _Arm:
        names = self.desc.arm_joints(side)
        idx = self.desc.joint_indices(names)
        return _Arm(
            side=side,
            idx=idx,
            vidx=self.kin.idx_v[idx],
            qidx=self.kin.idx_q[idx],
            tip_id=self.kin.frame_id(TIP_FRAME.format(side=side)),
            radius=self.tips[side].radius,
            push_axis=self.tips[side].push_axis,
            limit_margin=IK_LIMIT_MARGIN,
        )

    def _tip_target_on(self, which: Literal["task", "support"], p_surface_H: FloatArray, gap: float) -> FloatArray:
        """Cap-centre position that puts the cap `gap` in front of the surface at `p_surface_H`."""
        plane = self.cal.plane(which)
        n, d = plane.n, plane.distance
        r = self.arms[self.working_side if which == "task" else self.support_side].radius
        # p = p_surface - (n . p_surface + d) n (onto the calibrated plane), then p + (r + gap) n;
        # element by element in scalars (the same operations as the array formula).
        k = float(n.dot(p_surface_H) + d)
        c = r + gap
        (n0, n1, n2), (p0, p1, p2) = n.tolist(), np.asarray(p_surface_H, dtype=float).tolist()
        return np.array([p0 - k * n0 + c * n0, p1 - k * n1 + c * n1, p2 - k * n2 + c * n2])

    def _design_postures(self) -> None:
        """Ready posture (working hand off the surface) and the bow posture (offline, once)."""
        cfg = self.cfg
        w, s = self.arms[self.working_side], self.arms[self.support_side]
        qp = place_flat(self.kin, self.q_final)
        p_w = self.kin.data.oMf[w.tip_id].translation.copy()
        self.work_centre_H = p_w - w.radius * self.cal_task.n * 0  # cap centre at the centre sample
        gap_now = self.cal.gap("task", p_w, w.radius)
        target = p_w + (cfg.approach_gap - gap_now) * self.cal_task.n
        q_ready = self.q_final.copy()
        q_ready[w.idx] = self._solve_arm_ik(w, qp, self.q_final[w.idx], target, -self.cal_task.n, iters=30)
        self.q_ready = q_ready
        # The bow's body is solved with the supporting hand on the surface (so TOUCH only has
        # to extend the arm to a point it can reach), then the arm alone retracts it by
        # `approach_gap` for the approach.
        q_touch = self._solve_bow(q_ready, gap=0.0)
        qp_t = place_flat(self.kin, q_touch)
        target = self._tip_target_on("support", np.asarray(self.ref.support_point_H, dtype=float), cfg.approach_gap)
        self.q_bow = q_touch.copy()
        self.q_bow[s.idx] = self._solve_arm_ik(s, qp_t, q_touch[s.idx], target, -self.cal.support.n, iters=30)
        place_flat(self.kin, self.q_bow)
        self.bow_support_tip = self.kin.data.oMf[s.tip_id].translation.copy()

    def _solve_arm_ik(  # noqa: PLR0917 - a private wrapper of solve_arm_ik
        self, arm: _Arm, q_pin: FloatArray, q_arm0: FloatArray, target: FloatArray, axis: FloatArray, iters: int
    ) -> FloatArray:
        cfg = self.cfg
        return solve_arm_ik(
            self.kin,
            self.ik_data,
            arm,
            q_pin=q_pin,
            q_arm0=q_arm0,
            target=target,
            axis=axis,
            q_posture=self.q_final[arm.idx],
            iters=iters,
            damping=cfg.ik_damping,
            orientation_weight=cfg.ik_orientation_weight,
            posture_weight=cfg.ik_posture_weight,
        )

    def _solve_bow(self, q_ready: FloatArray, gap: float) -> FloatArray:
        """A posture with the supporting hand `gap` off its contact point and the CoM
        `lean_bow` ahead of the foot midpoint (feet flat): reachable without support."""
        cfg = self.cfg
        target = self._tip_target_on("support", np.asarray(self.ref.support_point_H, dtype=float), gap)
        # Bow at the hips, not the waist: the waist pitch motor would carry the cantilevered
        # trunk (thermal derate within ~3 s in the sim).
        return solve_bow(self.kin, self.arms[self.support_side], q_ready, target, -self.cal.support.n,
                         lean=cfg.lean_bow, waist_weight=cfg.bow_waist_weight)

    # -- runtime -------------------------------------------------------------------------
    def _reset_runtime(self, q_start: FloatArray) -> None:
        self.t = 0.0
        self.phase = Phase.APPROACH
        self._phase_t0 = 0.0
        self.q_start = np.array(q_start)
        self.yaw0 = 0.0
        self.force = 0.0
        self.last_q: FloatArray | None = None
        """The joint targets executed at the previous tick: this controller's own unless the
        caller says otherwise (`executed`); the state schedule reads the force they imply."""
        self._p_cmd_prev: FloatArray | None = None
        self._p_goal: FloatArray | None = None
        self._reach_from: FloatArray | None = None
        self._last_cmd_t = -1e9
        self._release_t0 = 0.0
        self._return_from: FloatArray | None = None
        for arm in self.arms.values():
            arm.q_ik = self.q_start[arm.idx].copy()
        self.diag = BracingDiagnostics(
            phase=self.phase.value,
            force_cmd=0.0,
            support_force=np.zeros(3),
            zmp=np.zeros(2),
            work_gap=np.inf,
            support_gap=np.inf,
        )

    def reset(self, state: RobotState, context: ControllerContext) -> None:
        check_working_side(context, self.working_side)
        self.dt = context.control_dt
        self._reset_runtime(np.array(state.q))
        self.yaw0 = yaw_of(quat_to_matrix(state.imu_quat))

    @property
    def ready_time(self) -> float:
        """Controller time from reset until the first command is taken [s] (on the clock schedule)."""
        return self.cfg.ready_time

    def executed(self, q: FloatArray) -> None:
        """Tell the controller the targets actually executed this tick (when they were not its own)."""
        self.last_q = np.asarray(q, dtype=float)

    def _implied_force(self, qp: FloatArray, q: FloatArray, arm: _Arm, normal: FloatArray) -> float:
        """The hand's force on its surface that the last targets imply at the measured configuration
        [N]: the PD torque ``kp (q*_{t-1} - q)`` less gravity, through the hand Jacobian, along the
        surface normal (what a policy reads from a_{t-1}: whether this hand is pushing)."""
        if self.last_q is None:
            return 0.0
        model, data = self.kin.model, self.ik_data
        jac = pin.computeFrameJacobian(model, data, qp, arm.tip_id, _LWA)[:3, arm.vidx]
        g = pin.computeGeneralizedGravity(model, data, qp)[arm.vidx]
        tau_pd = self.kp[arm.idx] * (self.last_q[arm.idx] - q[arm.idx])
        f_ext = np.linalg.lstsq(jac.T, g - tau_pd, rcond=1e-3)[0]
        return float(f_ext.dot(normal))

    def _enter(self, phase: Phase) -> None:
        self.phase = phase
        self._phase_t0 = self.t

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        cfg = self.cfg
        self.t += self.dt
        tp = self.t - self._phase_t0
        has_cmd = command is not None and command.p_hand_H is not None
        if has_cmd:
            self._last_cmd_t = self.t
        w, s = self.arms[self.working_side], self.arms[self.support_side]

        # ---- measured configuration in {H}
        q_meas = np.asarray(state.q)
        qp = state_in_H(self.kin, q_meas, np.asarray(state.imu_quat), self.yaw0)
        model, data = self.kin.model, self.kin.data
        pin.forwardKinematics(model, data, qp)
        p_w = pin.updateFramePlacement(model, data, w.tip_id).translation.copy()
        p_s = pin.updateFramePlacement(model, data, s.tip_id).translation.copy()
        # SurfaceCalibration.gap; `.dot` is `@`'s BLAS call without the ufunc dispatch
        gap_w = float(self._n_task.dot(p_w) + self._d_task - w.radius)
        gap_s = float(self._n_support.dot(p_s) + self._d_support - s.radius)


        # ---- phase and progress: the controller's clock, or read from the state alone
        plan: _StatePlan | None = None
        if cfg.schedule == "clock":
            self._advance_clock(has_cmd, tp)
        else:
            plan = self._plan_from_state(qp, q_meas, np.asarray(state.dq), p_w, gap_s, gap_w,
                                         command if has_cmd else None)
            if plan.phase is not self.phase:
                self._enter(plan.phase)
            # The IK starts from the support configuration's arms and runs to convergence: its
            # answer is then a function of the target alone. (Started from the measured arms it
            # would keep whatever null-space drift the arm has, and a student's drift would go
            # uncorrected; READY's blend starts from the measured arm: it converges on its own.)
            for arm in (w, s):
                arm.q_ik = self.q_final[arm.idx].copy()
            w_measured = q_meas[w.idx].copy()
        tp = self.t - self._phase_t0

        # ---- body posture and phase-dependent targets
        q_ref: FloatArray  # each phase below makes its own (the IK's arms are written into it)
        support_weight = 0.0
        support_goal: tuple[float, bool] | None = None  # (scheduled gap, follow measured normal)
        work_goal: tuple[FloatArray, float, bool] | None = None  # (surface point, gap, follow normal)
        f_target = 0.0
        ph = self.phase
        if ph is Phase.APPROACH:
            a = smoothstep(tp / cfg.t_approach) if plan is None else plan.progress
            q_ref = self.q_start + a * (self.q_bow - self.q_start)
            for arm in (w, s):
                arm.q_ik = q_ref[arm.idx].copy()
        elif ph is Phase.TOUCH:
            q_ref = self.q_bow.copy()
            a = smoothstep(tp / cfg.t_touch) if plan is None else plan.progress
            support_goal = (cfg.approach_gap + a * (-cfg.support_preload - cfg.approach_gap), False)
            w.q_ik = self.q_bow[w.idx].copy()
        elif ph is Phase.BRACE:
            a = smoothstep(tp / cfg.t_brace) if plan is None else plan.progress
            q_ref = self.q_bow + a * (self.q_ready - self.q_bow)
            support_goal = (-cfg.support_preload, True)
            support_weight = a
            w.q_ik = q_ref[w.idx].copy()
        elif ph in (Phase.READY,):
            q_ref = self.q_ready.copy()
            support_goal = (-cfg.support_preload, True)
            support_weight = 1.0
            if plan is not None:
                w.q_ik = w_measured
            w.q_ik = self._blend_arm(w, self.q_ready[w.idx], 0.2)
        elif ph is Phase.RETURN:
            a = smoothstep(tp / cfg.t_return)
            # Lean back onto the feet first, then lift the supporting hand and stand.
            if a < 0.5:
                b = a / 0.5
                q_ref = self.q_ready + b * (self.q_bow - self.q_ready)
                support_goal = (-cfg.support_preload, True)
                support_weight = 1.0 - b
            else:
                b = (a - 0.5) / 0.5
                q_ref = self.q_bow + b * (self.q_start - self.q_bow)
                for arm in (w, s):
                    arm.q_ik = q_ref[arm.idx].copy()
        else:  # REACH, PRESS, TRACK, RELEASE: braced, working hand on the task
            q_ref = self.q_ready.copy()
            support_goal = (-cfg.support_preload, True)
            support_weight = 1.0
            if has_cmd:
                assert command is not None and command.p_hand_H is not None
                self._p_goal = np.asarray(command.p_hand_H, dtype=float)
                f_cmd = float(command.force)
                f_target = min(max(f_cmd + cfg.force_margin, 0.0), cfg.max_force) if f_cmd > 0 else 0.0
            assert self._p_goal is not None
            if ph is Phase.REACH:
                goal = self._tip_target_on("task", self._p_goal, cfg.approach_gap)
                if plan is not None:  # from the measured hand, at most `state_reach_lead` ahead
                    self._reach_from = p_w.copy()
                    a = min(1.0, cfg.state_reach_lead / max(float(np.linalg.norm(goal - p_w)), 1e-9))
                else:
                    if self._reach_from is None:
                        self._reach_from = p_w.copy()
                    a = smoothstep(tp / cfg.t_reach)
                p_t = self._reach_from + a * (goal - self._reach_from)
                work_goal = (p_t, float("nan"), False)
                f_target = 0.0
            elif ph is Phase.PRESS:
                a = smoothstep(tp / cfg.t_press) if plan is None else plan.progress
                work_goal = (self._p_goal, cfg.approach_gap + a * (-cfg.work_preload - cfg.approach_gap), False)
                if plan is None:
                    f_target = 0.0
            elif ph is Phase.TRACK:
                work_goal = (self._p_goal, -cfg.work_preload, True)
            else:  # RELEASE: unload first (hand held on the surface), then lift off
                f_target = 0.0
                if self.force > 0.0:
                    self._release_t0 = self.t
                    work_goal = (self._p_goal, -cfg.work_preload, True)
                else:
                    a = smoothstep((self.t - self._release_t0) / cfg.t_release)
                    work_goal = (self._p_goal, a * cfg.approach_gap, False)

        # ---- force command: rate limited on the clock; faded in by the working gap on the state
        if plan is None:
            step = cfg.force_rate * self.dt
            self.force += min(max(f_target - self.force, -step), step)
            if ph not in (Phase.TRACK, Phase.RELEASE):
                self.force = 0.0 if ph is not Phase.PRESS else min(self.force, 0.0)
        else:
            self.force = f_target * plan.force_share

        # ---- arm IK at the measured body (both arms in one stacked solve)
        goals: list[IkGoal | None] = [None, None]  # support, working
        if support_goal is not None:
            gap_sched, follow = support_goal
            gap = max(gap_s, -cfg.normal_floor) if follow else gap_sched
            # _tip_target_on("support", ...), its projection onto the plane done once
            target = np.asarray(self._support_point_on_plane + (s.radius + gap) * self._n_support)
            goals[0] = IkGoal(q_arm0=s.q_ik, target=target, axis=self._axis[0], q_posture=self._posture[0])
        v_cmd = np.zeros(3)
        if work_goal is not None:
            p_goal, gap_sched, follow = work_goal
            if math.isnan(gap_sched):
                target = p_goal
            else:
                gap = max(gap_w, -cfg.normal_floor) if follow else gap_sched
                target = self._tip_target_on("task", p_goal, gap)
            goals[1] = IkGoal(q_arm0=w.q_ik, target=target, axis=self._axis[1], q_posture=self._posture[1])
            if self._p_cmd_prev is not None and self._p_goal is not None and ph is Phase.TRACK:
                v_cmd = (self._p_goal - self._p_cmd_prev) / self.dt
            self._p_cmd_prev = None if self._p_goal is None else self._p_goal.copy()
        q_s, q_w = self._ik.solve(
            qp,
            goals,
            iters=cfg.ik_iterations if plan is None else cfg.state_ik_iterations,
            damping=cfg.ik_damping,
            orientation_weight=cfg.ik_orientation_weight,
            posture_weight=cfg.ik_posture_weight,
        )
        if q_s is not None:
            s.q_ik = q_s
        if q_w is not None:
            w.q_ik = q_w
        q_ref[w.idx] = w.q_ik
        q_ref[s.idx] = s.q_ik

        # ---- quasi-static feedforward at the measured configuration
        # (3-vectors element by element in scalars: the operations of the array formula)
        n_t = self.cal_task.n
        n0, n1, n2 = self._n_task_xyz
        force = self.force
        f0, f1, f2 = force * n0, force * n1, force * n2  # f_on_hand = force n_t
        if force > 0 and cfg.task_mu > 0:
            vn = float(v_cmd.dot(n_t))
            v0, v1, v2 = v_cmd.tolist()
            v_t = np.array([v0 - vn * n0, v1 - vn * n1, v2 - vn * n2])  # v_cmd - (v_cmd . n_t) n_t
            speed = math.sqrt(v_t.dot(v_t))  # np.linalg.norm's own formula, without its wrapper
            if speed > 1e-6:
                f_t = min(cfg.task_mu * force, cfg.friction_ff_max) * min(speed / cfg.friction_speed, 1.0)
                t0, t1, t2 = v_t.tolist()
                f0, f1, f2 = f0 - f_t * t0 / speed, f1 - f_t * t1 / speed, f2 - f_t * t2 / speed
        f_on_hand = np.array([f0, f1, f2])
        zmp_ref = self._zmp_ref * max(0.0, 1.0 - self.force / cfg.zmp_ref_fade)
        st: BracedStaticsResult = solve_braced_statics(
            self.kin,
            qp,
            work_frame=self._frames[1],
            work_force=f_on_hand,
            support_frame=self._frames[0] if support_weight > 0 else None,
            support_normal=self.cal.support.n,
            support_mu=cfg.support_mu,
            support_min_normal=cfg.support_min_normal,
            support_weight=support_weight,
            zmp_ref=zmp_ref,
        )
        q_star = q_ref + st.tau / self.kp
        q_star.setflags(write=False)  # handed over: `JointTargets` may take it without a copy
        self.last_q = q_star
        self.diag = BracingDiagnostics(
            phase=self.phase.value,
            force_cmd=self.force,
            support_force=st.support_force,
            zmp=st.zmp,
            work_gap=gap_w,
            support_gap=gap_s,
        )
        return JointTargets(q=q_star, kp=self.kp, kd=self.kd, tau_ff=self._no_tau_ff)

    def _plan_from_state(  # noqa: PLR0917 - the measured quantities step() has at hand
        self, qp: FloatArray, q: FloatArray, dq: FloatArray, p_w: FloatArray, gap_s: float, gap_w: float,
        command: TaskCommand | None,
    ) -> _StatePlan:
        """The state schedule (`BracingConfig.schedule`): phase and progress from the state alone."""
        cfg = self.cfg
        b = self.body_idx
        qb = q[b]
        u1, d1 = _segment(qb, self.q_start[b], self.q_bow[b])
        u2, d2 = _segment(qb, self.q_bow[b], self.q_ready[b])
        leaning = u2 > 0.0 and d2 <= d1
        lead = cfg.state_lead
        # the working hand already at the task: whatever the body does, keep working
        engaged = command is not None and gap_w < 0.5 * cfg.approach_gap
        # touching: near and pushing, though the told d_hat may be off by a few mm
        touching = gap_s <= cfg.state_contact_gap or (
            gap_s <= cfg.state_hold_gap
            and self._implied_force(qp, q, self.arms[self.support_side], self._n_support) >= cfg.state_touch_force
        )
        braced = touching or (leaning and u2 >= cfg.state_commit)
        if not braced and not engaged:
            if not leaning and u1 < 1.0 - lead:
                return _StatePlan(Phase.APPROACH, min(u1 + lead, 1.0))
            span = cfg.approach_gap + cfg.support_preload
            return _StatePlan(Phase.TOUCH, min(max((cfg.approach_gap - gap_s + cfg.state_touch_lead) / span, 0.0), 1.0))
        settled = float(np.sqrt(np.mean(dq[b] ** 2))) < cfg.state_settled
        # a body that has settled short of the support configuration (held by its own statics):
        # the full target, as the clock's BRACE ends on
        if not engaged and u2 < 1.0 - lead and not (settled and u2 >= 0.7):
            return _StatePlan(Phase.BRACE, min(u2 + lead, 1.0))  # touching: along bow -> support
        if command is None or not (settled or engaged):
            return _StatePlan(Phase.READY, 1.0)
        assert command.p_hand_H is not None
        n = self._n_task
        d = np.asarray(command.p_hand_H, dtype=float) - p_w
        d_tan = float(np.linalg.norm(d - d.dot(n) * n))
        if gap_w <= cfg.state_contact_gap or (
            gap_w <= cfg.state_hold_gap
            and self._implied_force(qp, q, self.arms[self.working_side], self._n_task)
            >= max(cfg.state_hold_force, 0.3 * float(command.force))
        ):
            return _StatePlan(Phase.TRACK, 1.0, 1.0)
        # not yet pushing: the force fades in over the last `state_force_gap` before contact
        fade = cfg.state_force_gap - cfg.state_contact_gap
        share = min(max((cfg.state_force_gap - gap_w) / fade, 0.0), 1.0) if fade > 0 else 0.0
        if d_tan > cfg.state_reach_tol and gap_w > 0.5 * cfg.approach_gap:
            return _StatePlan(Phase.REACH, 0.0)
        span = cfg.approach_gap + cfg.work_preload
        return _StatePlan(Phase.PRESS, min(max((cfg.approach_gap - gap_w + cfg.state_press_lead) / span, 0.0), 1.0),
                          share)

    def _advance_clock(self, has_cmd: bool, tp: float) -> None:
        """The clock schedule's phase transitions (times from `BracingConfig`)."""
        cfg = self.cfg
        if self.phase is Phase.APPROACH and tp >= cfg.t_approach:
            self._enter(Phase.TOUCH)
        elif self.phase is Phase.TOUCH and tp >= cfg.t_touch:
            self._enter(Phase.BRACE)
        elif self.phase is Phase.BRACE and tp >= cfg.t_brace:
            self._enter(Phase.READY)
        elif self.phase is Phase.READY and tp >= cfg.t_ready and has_cmd:
            self._enter(Phase.REACH)
            self._reach_from = None
        elif self.phase is Phase.REACH and tp >= cfg.t_reach:
            self._enter(Phase.PRESS)
        elif self.phase is Phase.PRESS and tp >= cfg.t_press:
            self._enter(Phase.TRACK)
        elif self.phase is Phase.TRACK and not has_cmd:
            self._enter(Phase.RELEASE)
        elif self.phase is Phase.RELEASE and self.force <= 0.0 and self.t - self._release_t0 >= cfg.t_release:
            self._enter(Phase.READY)
        elif (
            self.phase is Phase.READY
            and self._last_cmd_t > 0
            and self.t - self._last_cmd_t > cfg.return_after + cfg.t_release
        ):
            self._enter(Phase.RETURN)

    def _blend_arm(self, arm: _Arm, q_goal: FloatArray, rate: float) -> FloatArray:
        """First-order move of an arm's IK posture towards `q_goal` (rate per tick, 0..1)."""
        return np.asarray(arm.q_ik + rate * (q_goal - arm.q_ik))
