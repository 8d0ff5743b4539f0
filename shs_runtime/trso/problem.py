"""The TRSO program (Sec. III-B): decision vector, box set X, objective terms and their gradients.

    x = [x_s, x_1, ..., x_N],  x_s in R^14 (see `model`),  x_i = [q_w,i (7), f_s,n,i] in R^8

    min_x  J_s + sum_i J_i,
    J_i = J_w,i + lambda_e ||W_e eps_i||^2 + lambda_phi phi_i + lambda_z zeta_i + lambda_q J_q,i

Quasi-static model of sample i (forces on the robot, world frame):

    f_g = -m g e_z at the CoM c_i,   f_w,i = f*_i n_w at the working-hand contact point,
    f_s,i = f_s,n,i n_S + f_s,t,i at the supporting-hand contact point p_s,
    F_i = f_g + f_w,i + f_s,i,   tau_i = sum (p - p0) x f,   p0 = [b_x, b_y, 0],
    eps_i = [F_i, tau_i]: the residual wrench the ground must balance.

f_s,t,i = T a_i lies in the support plane (T = [u_S v_S]); a_i minimises the weighted
residual moment ||W_tau tau_i||^2 (least squares, closed form) and is then rescaled onto the
Coulomb bound ||a_i|| <= mu_s f_s,n,i when it exceeds it. The ZMP (relative to p0) follows
from the ground reaction -F_i and moment -tau_i: z = (tau_y, -tau_x) / N, N = -F_z.

Every term returns its value and its analytic gradient (Pinocchio frame/CoM Jacobians through
the chain rule; the tangential least squares and its clipping are differentiated in closed
form). `tests/trso/test_gradients.py` checks each one against finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray

from hal.schema import Range, check_declared, require
from shs_runtime.trso.model import NLOCAL, NQW, NXS, SupportModel, skew, skew_batch
from shs_runtime.trso.regions import TaskRegion

FloatArray = NDArray[np.float64]
GRAVITY = 9.81

Weight = Annotated[float, Range(0.0, 1.0e8)]
"""A cost weight (>= 0; the largest default is 1e5)."""
Margin = Annotated[float, Range(0.0, 0.2, hi_open=True)]
"""A safety margin [m] or [rad]."""
Pitch = Annotated[float, Range(-1.6, 1.6)]
"""A body pitch angle (ankle, pelvis) [rad]."""
UnitComponent = Annotated[float, Range(-1.0, 1.0)]
"""A component of a direction (normalised on use; must not be the zero vector)."""
Iterations = Annotated[int, Range(0, 10_000)]
"""An iteration limit (sets the work of a solve)."""
_FN = NLOCAL - 1  # local index of f_s,n

#: Objective terms, in the order they are reported.
TERM_NAMES: tuple[str, ...] = (
    "support_position",
    "support_orientation",
    "feet",
    "body",
    "support_arm",  # J_s
    "work_position",
    "work_orientation",  # J_w,i
    "wrench",
    "friction_ground",
    "friction_support",
    "zmp",
    "joint",  # balance + J_q,i
)


@dataclass(frozen=True, kw_only=True)
class TrsoWeights:
    """Cost weights (see docs/trso.md for how the defaults were chosen)."""

    support_position: Weight = 1.0e5
    """J_s: supporting-hand contact point off the support plane or outside the admissible
    rectangle (shrunk by `support_margin`) [1/m^2]."""
    support_orientation: Weight = 300.0
    """J_s: ||R_s a + n_S||^2 (about the squared palm-normal angle) [-]."""
    feet: Weight = 1.0
    """J_s: ||b - b_nominal||^2 [1/m^2]."""
    body: Weight = 0.1
    """J_s: (q_ankle, q_pelvis, q_waist) from their nominal values [1/rad^2]."""
    support_arm: Weight = 0.05
    """J_s: supporting-arm joints from the nominal arm posture [1/rad^2]."""
    work_position: Weight = 1.0e4
    """J_w,i: ||p_w,i - p*_w,i||^2 [1/m^2] (1 cm error costs 1)."""
    work_orientation: Weight = 30.0
    """J_w,i: ||R_w,i a + n*_w,i||^2 [-] (10 deg costs ~0.9)."""
    wrench: Weight = 1.0
    """lambda_e."""
    wrench_matrix: tuple[Weight, Weight, Weight, Weight, Weight, Weight] = (0.01, 0.01, 0.0, 0.05, 0.05, 0.05)
    """Diagonal of W_e for (F_x, F_y, F_z, tau_x, tau_y, tau_z) [1/N, 1/Nm]. F_z has zero
    weight: the floor supplies the normal reaction. The moment entries also weight the
    tangential least squares."""
    friction: Weight = 10.0
    """lambda_phi."""
    support_friction_share: Weight = 0.1
    """Weight of the supporting-hand friction utilisation (||f_t|| / mu_s f_n)^2 inside phi_i,
    relative to the ground-friction excess ((|F_xy| - mu_g N)_+ / m g)^2."""
    zmp: Weight = 1.0e4
    """lambda_z: ZMP excursion outside the foot rectangle shrunk by `zmp_margin` [1/m^2]."""
    joint: Weight = 0.01
    """lambda_q: working-arm joints from the nominal arm posture [1/rad^2]."""


@dataclass(frozen=True, kw_only=True)
class Tolerances:
    """What a valid support configuration must satisfy (checked after the solve)."""

    work_position: Annotated[float, Range(0.0, 1.0)] = 0.01
    """Max working-hand contact-point error per sample [m]."""
    work_angle_deg: Annotated[float, Range(0.0, 180.0)] = 10.0
    """Max angle between the working palm normal and -n_task [deg]."""
    support_plane: Annotated[float, Range(0.0, 1.0)] = 0.01
    """Max distance of the supporting-hand contact point from the support plane [m]."""
    support_angle_deg: Annotated[float, Range(0.0, 180.0)] = 10.0
    """Max angle between the supporting palm normal and -n_S [deg]."""
    zmp_margin: Annotated[float, Range(-0.5, 0.5)] = 0.0
    """Min ZMP distance inside the foot rectangle [m]."""
    ground_friction: Annotated[float, Range(0.0, 100.0)] = 1.0
    """Max ground friction utilisation |F_xy| / (mu_g N)."""
    min_ground_normal: Annotated[float, Range(0.0, 1.0)] = 0.2
    """Min ground normal force as a fraction of m g (the feet must stay loaded)."""
    torque_utilisation: Annotated[float, Range(0.0, 100.0)] = 1.0
    """Max quasi-static joint torque as a fraction of the effort limit (not an objective
    term: checked on the solution with `hal.robot.statics`)."""


@dataclass(frozen=True, kw_only=True)
class TrsoSettings:
    """Everything about the optimiser that is not the region."""

    palm_axis: tuple[UnitComponent, UnitComponent, UnitComponent] | None = None
    """Palm-normal axis of the right hand in its hand frame (the left hand uses the mirror
    image): the direction the hand pushes, aligned with -n by the orientation terms. None:
    from the wrist-yaw joint through the far cap of the hand capsule (`model.push_axis`,
    ~(0.991, +0.132, 0) for the right hand: end-on, through the wrist)."""
    knee_angle: Annotated[float, Range(0.0, 2.8)] | None = None
    """Fixed knee bend [rad] (the G1 knee joint range is -0.087..2.88); None: the
    `knees_bent_stand` keyframe (0.669)."""
    weights: TrsoWeights = field(default_factory=TrsoWeights)
    zmp_margin: Margin = 0.02
    """The ZMP penalty acts outside the foot rectangle shrunk by this [m]."""
    support_margin: Margin = 0.02
    """The supporting-hand penalty acts outside the admissible rectangle shrunk by this [m]."""
    joint_limit_margin: Margin = 0.05
    """Box bounds keep every joint this far inside its limits [rad]."""
    q_pelvis_bounds: tuple[Pitch, Pitch] = (-0.3, 0.9)
    """Box bounds on the pelvis pitch [rad]."""
    support_force_max: Annotated[float, Range(0.0, 1000.0, lo_open=True)] = 200.0
    """Upper bound on f_s,n [N] (lower bound 0)."""
    nominal_ankle: Pitch = -0.363
    """Regularisation target of q_ankle [rad] (keyframe value)."""
    nominal_pelvis: Pitch = 0.2
    """Regularisation target of q_pelvis [rad] (a slight forward lean)."""
    force_scale: Annotated[float, Range(0.0, 1.0e4, lo_open=True)] = 100.0
    """f_s,n is optimised in units of this [N] so all variables have similar scale."""
    warm_start: Literal["lm", "none"] = "lm"
    """Start SLSQP from a bounded Levenberg-Marquardt solve of the same objective ("lm"), or
    from the nominal posture ("none": the paper's plain SLSQP, ~10x slower)."""
    lm_max_iter: Iterations = 200
    """Iteration limit of the warm start."""
    lm_rtol: Annotated[float, Range(0.0, 1.0, hi_open=True)] = 1e-7
    """The warm start stops when a step lowers the objective by less than this fraction."""
    maxiter: Annotated[int, Range(1, 10_000)] = 300
    """SLSQP iteration limit."""
    ftol: Annotated[float, Range(0.0, 1.0, lo_open=True, hi_open=True)] = 1e-4
    """SLSQP precision goal on the objective (absolute; 1 is the cost of a 1 cm working-hand
    error at one sample)."""
    tolerances: Tolerances = field(default_factory=Tolerances)

    def validate(self, source: str) -> None:
        """The declared ranges (also for settings built in code) and the checks across fields."""
        check_declared(self, source)
        if self.palm_axis is not None:
            require(
                float(np.linalg.norm(self.palm_axis)) > 1e-6,
                "palm_axis must be non-zero",
                source=source,
                key="palm_axis",
                found=list(self.palm_axis),
            )
        lo, hi = self.q_pelvis_bounds
        require(lo < hi, "lower bound must be below upper bound", source=source, key="q_pelvis_bounds", found=[lo, hi])


@dataclass(frozen=True, kw_only=True)
class Balance:
    """Quasi-static quantities of every sample (values only)."""

    F: FloatArray
    """Resultant force on the robot without the ground (N, 3) [N]."""
    tau: FloatArray
    """Resultant moment about p0 (N, 3) [Nm]."""
    f_support: FloatArray
    """Supporting-hand force on the robot (N, 3) [N]."""
    f_tangential: FloatArray
    """Its tangential part (N, 3) [N]."""
    zmp: FloatArray
    """ZMP relative to p0 (N, 2) [m]."""
    ground_normal: FloatArray
    """Ground normal reaction N = -F_z (N,) [N]."""


#: Residual blocks: (term, length). Shared terms depend on x_s only; sample terms on (x_s, x_i).
SHARED_BLOCKS: tuple[tuple[str, int], ...] = (
    ("support_position", 5),
    ("support_orientation", 3),
    ("feet", 2),
    ("body", 5),
    ("support_arm", 7),
)
SAMPLE_BLOCKS: tuple[tuple[str, int], ...] = (
    ("work_position", 3),
    ("work_orientation", 3),
    ("wrench", 6),
    ("friction_ground", 1),
    ("friction_support", 2),
    ("zmp", 4),
    ("joint", 7),
)
M_SHARED = sum(k for _, k in SHARED_BLOCKS)
M_SAMPLE = sum(k for _, k in SAMPLE_BLOCKS)


def _slices(blocks: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    out, i = {}, 0
    for name, k in blocks:
        out[name] = slice(i, i + k)
        i += k
    return out


SHARED_SLICES = _slices(SHARED_BLOCKS)
SAMPLE_SLICES = _slices(SAMPLE_BLOCKS)


@dataclass
class Evaluation:
    """The objective at one x as weighted residuals: every term is a sum of squares.

    J = ||r_s||^2 + sum_i ||r_i||^2, with r_s (M_SHARED,) the J_s residuals and r_i
    (M_SAMPLE,) those of sample i; the blocks are named in SHARED_BLOCKS / SAMPLE_BLOCKS.
    """

    r_s: FloatArray
    """Shared residuals (M_SHARED,)."""
    r_i: FloatArray
    """Per-sample residuals (N, M_SAMPLE)."""
    J_s: FloatArray | None
    """dr_s/dx_s (M_SHARED, 14); None for value-only evaluations."""
    J_i: FloatArray | None
    """dr_i/d[x_s, x_i] (N, M_SAMPLE, 22)."""
    balance: Balance
    com: FloatArray
    p_w: FloatArray
    n_w: FloatArray
    p_s: FloatArray
    n_s: FloatArray

    @property
    def values(self) -> dict[str, float]:
        """Value of every term (in TERM_NAMES order)."""
        out = {name: float(self.r_s[sl] @ self.r_s[sl]) for name, sl in SHARED_SLICES.items()}
        out.update({name: float(np.sum(self.r_i[:, sl] ** 2)) for name, sl in SAMPLE_SLICES.items()})
        return {k: out[k] for k in TERM_NAMES}

    @property
    def per_sample(self) -> dict[str, FloatArray]:
        """Per-sample value of every sample term (N,)."""
        return {name: np.sum(self.r_i[:, sl] ** 2, axis=1) for name, sl in SAMPLE_SLICES.items()}

    @property
    def total(self) -> float:
        return float(self.r_s @ self.r_s + np.sum(self.r_i**2))

    def term_grad(self, name: str) -> FloatArray:
        """Gradient of one term w.r.t. the physical decision vector x."""
        if self.J_s is None or self.J_i is None:
            raise ValueError("value-only evaluation has no gradient")
        N = self.r_i.shape[0]
        g = np.zeros(NXS + 8 * N)
        if name in SHARED_SLICES:
            sl = SHARED_SLICES[name]
            g[:NXS] = 2 * self.r_s[sl] @ self.J_s[sl]
            return g
        sl = SAMPLE_SLICES[name]
        gl = 2 * np.einsum("nk,nkl->nl", self.r_i[:, sl], self.J_i[:, sl])
        g[:NXS] = gl[:, :NXS].sum(axis=0)
        g[NXS:] = gl[:, NXS:].ravel()
        return g

    @property
    def grads(self) -> dict[str, FloatArray]:
        return {k: self.term_grad(k) for k in TERM_NAMES}

    def total_grad(self) -> FloatArray:
        if self.J_s is None or self.J_i is None:
            raise ValueError("value-only evaluation has no gradient")
        N = self.r_i.shape[0]
        g = np.zeros(NXS + 8 * N)
        gl = 2 * np.einsum("nk,nkl->nl", self.r_i, self.J_i)
        g[:NXS] = 2 * self.r_s @ self.J_s + gl[:, :NXS].sum(axis=0)
        g[NXS:] = gl[:, NXS:].ravel()
        return g


class TrsoProblem:
    """The TRSO program for one region.

    Attributes:
        cheap_jacobians: Jacobians cost about as much as values (analytic); the warm start
            then evaluates trial points with them.

    Args:
        region: task and support regions.
        settings: weights, margins, bounds.
        model: kinematics (built for the region's working side when None).
    """

    cheap_jacobians = True

    def __init__(
        self, region: TaskRegion, settings: TrsoSettings | None = None, model: SupportModel | None = None
    ) -> None:
        self.region = region
        self.settings = settings or TrsoSettings()
        s = self.settings
        if model is None or not model.matches(region.working_side, s.palm_axis, s.knee_angle):
            model = SupportModel(working_side=region.working_side, palm_axis=s.palm_axis, knee_angle=s.knee_angle)
        self.model = model
        self.N = region.n_samples
        self.n = NXS + 8 * self.N
        m = model
        kf = m.desc.keyframe_q("knees_bent_stand")
        self.q_w_nominal = kf[m.i_working].copy()
        self.q_s_nominal = kf[m.i_support].copy()
        self.body_nominal = np.array([s.nominal_ankle, s.nominal_pelvis, 0.0, 0.0, 0.0])
        self.b_nominal = np.asarray(region.spec.feet.nominal_position, dtype=float)
        self.f_w = region.forces[:, None] * region.normals  # (N, 3) force on the robot
        self.mg = m.mass * GRAVITY
        self.f_g = np.array([0.0, 0.0, -self.mg])
        sup = region.support
        self.n_S = sup.normal
        self.T = np.column_stack([sup.u, sup.v])
        w = s.weights
        self.we = np.asarray(w.wrench_matrix, dtype=float)
        self.wt = self.we[3:6].copy()
        if not np.any(self.wt > 0):
            self.wt = np.ones(3)
        self.mu_s = region.spec.friction.support_hand
        self.mu_g = region.spec.friction.ground
        self.scale = np.ones(self.n)
        self.scale[NXS + NQW :: 8] = s.force_scale
        self.lower, self.upper = self._bounds()

    # -- layout ---------------------------------------------------------------------------
    def _bounds(self) -> tuple[FloatArray, FloatArray]:
        m, s, feet = self.model, self.settings, self.region.spec.feet
        ql = m.q_lower + s.joint_limit_margin
        qu = m.q_upper - s.joint_limit_margin
        lo_s = np.r_[
            feet.position_bounds_x[0],
            feet.position_bounds_y[0],
            ql[m.i_ankle[0]],
            s.q_pelvis_bounds[0],
            ql[m.i_waist],
            ql[m.i_support],
        ]
        hi_s = np.r_[
            feet.position_bounds_x[1],
            feet.position_bounds_y[1],
            qu[m.i_ankle[0]],
            s.q_pelvis_bounds[1],
            qu[m.i_waist],
            qu[m.i_support],
        ]
        lo_i = np.r_[ql[m.i_working], 0.0]
        hi_i = np.r_[qu[m.i_working], s.support_force_max]
        return np.r_[lo_s, np.tile(lo_i, self.N)], np.r_[hi_s, np.tile(hi_i, self.N)]

    def split(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """x -> (x_s (14,), q_w (N, 7), f_s,n (N,))."""
        X = np.asarray(x)[NXS:].reshape(self.N, 8)
        return np.asarray(x)[:NXS], X[:, :NQW], X[:, NQW]

    def pack(self, x_s: FloatArray, q_w: FloatArray, f_n: FloatArray) -> FloatArray:
        """(x_s, q_w (N, 7), f_s,n (N,)) -> x."""
        return np.r_[x_s, np.column_stack([q_w, f_n]).ravel()]

    def nominal_x(self) -> FloatArray:
        """A neutral starting point (not a solution): nominal posture, 20 N support force."""
        x_s = np.r_[self.b_nominal, self.body_nominal, self.q_s_nominal]
        return np.clip(
            self.pack(x_s, np.tile(self.q_w_nominal, (self.N, 1)), np.full(self.N, 20.0)), self.lower, self.upper
        )

    # -- evaluation -----------------------------------------------------------------------
    def evaluate(self, x: FloatArray, jacobians: bool = True) -> Evaluation:
        """Weighted residuals of every term at physical x, with analytic Jacobians."""
        m, s, w, reg = self.model, self.settings, self.settings.weights, self.region
        N, L = self.N, NLOCAL
        jac = jacobians
        x_s, q_w, f_n = self.split(np.asarray(x, dtype=float))
        sh = m.shared(x_s, q_w[0], jac)
        sk = m.samples(x_s, q_w, sh, jac)
        r_s = np.zeros(M_SHARED)
        r_i = np.zeros((N, M_SAMPLE))
        J_s = np.zeros((M_SHARED, NXS)) if jac else None
        J_i = np.zeros((N, M_SAMPLE, L)) if jac else None
        S, SI = SHARED_SLICES, SAMPLE_SLICES

        # ---- J_s: supporting hand on the support plane, inside the admissible rectangle ----
        sup = reg.support
        d = sh.p_s - sup.centre
        E = np.vstack([sup.u, sup.v, sup.normal])
        uvn = E @ d
        h = sup.half_size - s.support_margin
        sw = np.sqrt(w.support_position)
        gaps = np.array([uvn[0] - h[0], -uvn[0] - h[0], uvn[1] - h[1], -uvn[1] - h[1]])
        act = gaps > 0
        r_s[S["support_position"]] = sw * np.r_[uvn[2], np.where(act, gaps, 0.0)]
        so = np.sqrt(w.support_orientation)
        r_s[S["support_orientation"]] = so * (sh.n_s + sup.normal)
        r_s[S["feet"]] = np.sqrt(w.feet) * (x_s[:2] - self.b_nominal)
        r_s[S["body"]] = np.sqrt(w.body) * (x_s[2:7] - self.body_nominal)
        r_s[S["support_arm"]] = np.sqrt(w.support_arm) * (x_s[7:14] - self.q_s_nominal)
        if J_s is not None:
            J_uvn = E @ sh.J_ps
            signs = np.array([1.0, -1.0, 1.0, -1.0])[:, None]
            J_gap = signs * J_uvn[[0, 0, 1, 1]]
            J_s[S["support_position"]] = sw * np.vstack([J_uvn[2], np.where(act[:, None], J_gap, 0.0)])
            J_s[S["support_orientation"]] = so * sh.J_ns
            J_s[S["feet"], 0:2] = np.sqrt(w.feet) * np.eye(2)
            J_s[S["body"], 2:7] = np.sqrt(w.body) * np.eye(5)
            J_s[S["support_arm"], 7:14] = np.sqrt(w.support_arm) * np.eye(7)

        # ---- J_w,i and J_q,i ------------------------------------------------------------
        wp, wo, wq = np.sqrt(w.work_position), np.sqrt(w.work_orientation), np.sqrt(w.joint)
        r_i[:, SI["work_position"]] = wp * (sk.p_w - reg.positions)
        r_i[:, SI["work_orientation"]] = wo * (sk.n_w + reg.normals)
        r_i[:, SI["joint"]] = wq * (q_w - self.q_w_nominal)
        if J_i is not None:
            J_i[:, SI["work_position"], : NXS + NQW] = wp * sk.J_pw
            J_i[:, SI["work_orientation"], : NXS + NQW] = wo * sk.J_nw
            J_i[:, SI["joint"], NXS : NXS + NQW] = wq * np.eye(NQW)

        # ---- quasi-static balance -------------------------------------------------------
        p0 = np.array([x_s[0], x_s[1], 0.0])
        r = sh.p_s - p0
        nS, T, wt = self.n_S, self.T, self.wt
        fsn = f_n[:, None] * nS
        fw = self.f_w
        tau0 = np.cross(sk.com - p0, self.f_g) + np.cross(sk.p_w - p0, fw) + np.cross(r, fsn)
        A = wt[:, None] * (skew(r) @ T)  # (3, 2): weighted moment of a unit tangential force
        Minv = np.linalg.inv(A.T @ A)
        wtau0 = wt * tau0
        a_star = -(wtau0 @ A) @ Minv  # least-squares tangential force coordinates (N, 2)
        na = np.linalg.norm(a_star, axis=1)
        lim = self.mu_s * f_n
        clip = na > lim
        safe_na = np.maximum(na, 1e-12)
        a = np.where(clip[:, None], a_star * (lim / safe_na)[:, None], a_star)
        f_t = a @ T.T
        F = self.f_g + fw + fsn + f_t
        tau = tau0 + np.cross(r, f_t)
        sqe = np.sqrt(w.wrench)
        eps = np.concatenate([F, tau], axis=1)
        r_i[:, SI["wrench"]] = sqe * self.we * eps
        Nz = -F[:, 2]
        Nz_safe = np.maximum(Nz, 1e-3 * self.mg)
        zx, zy = tau[:, 1] / Nz_safe, -tau[:, 0] / Nz_safe
        rect = reg.foot_rectangle
        mz = s.zmp_margin
        zg = np.column_stack([rect[0, 0] + mz - zx, zx - rect[0, 1] + mz, rect[1, 0] + mz - zy, zy - rect[1, 1] + mz])
        zact = zg > 0
        sz = np.sqrt(w.zmp)
        r_i[:, SI["zmp"]] = sz * np.where(zact, zg, 0.0)
        delta = 1e-3
        Fh = np.sqrt(F[:, 0] ** 2 + F[:, 1] ** 2 + delta**2)
        exc = Fh - self.mu_g * Nz
        gact = exc > 0
        sf = np.sqrt(w.friction) / self.mg
        r_i[:, SI["friction_ground"]][:, 0] = sf * np.where(gact, exc, 0.0)
        f_eps = 1.0
        den = self.mu_s * f_n + f_eps
        su = np.sqrt(w.friction * w.support_friction_share)
        r_i[:, SI["friction_support"]] = su * a_star / den[:, None]

        if J_i is not None:
            J_pw = _pad(sk.J_pw, L)
            J_c = _pad(sk.J_com, L)
            J_ps = _pad(sh.J_ps, L)
            J_p0 = np.zeros((3, L))
            J_p0[0, 0] = J_p0[1, 1] = 1.0
            J_r = J_ps - J_p0
            e_fn = np.zeros(L)
            e_fn[_FN] = 1.0
            dtau0 = (
                -skew(self.f_g) @ (J_c - J_p0)
                - skew_batch(fw) @ (J_pw - J_p0)
                - skew_batch(fsn) @ J_r
                + np.cross(r, nS)[None, :, None] * e_fn[None, None, :]
            )
            rho = wtau0 + a_star @ A.T  # W tau at the least-squares solution
            K1 = np.stack([np.cross(T[:, j], wt * rho) for j in range(2)], axis=1)  # (N, 2, 3)
            K2 = (A.T * wt) @ skew_batch(a_star @ T.T)  # (N, 2, 3)
            da_star = -Minv @ ((K1 - K2) @ J_r + (A.T * wt) @ dtau0)  # (N, 2, L)
            da = da_star.copy()
            if np.any(clip):
                ahat = a_star[clip] / safe_na[clip][:, None]
                ratio = lim[clip] / safe_na[clip]
                P = np.eye(2)[None] - ahat[:, :, None] * ahat[:, None, :]
                da[clip] = (
                    ratio[:, None, None] * (P @ da_star[clip]) + self.mu_s * ahat[:, :, None] * e_fn[None, None, :]
                )
            df_t = T[None] @ da
            dF = nS[None, :, None] * e_fn[None, None, :] + df_t
            dtau = dtau0 + skew(r)[None] @ df_t - skew_batch(f_t) @ J_r
            J_i[:, SI["wrench"]] = sqe * self.we[None, :, None] * np.concatenate([dF, dtau], axis=1)
            dzx = dtau[:, 1] / Nz_safe[:, None] + (tau[:, 1] / Nz_safe**2)[:, None] * dF[:, 2]
            dzy = -dtau[:, 0] / Nz_safe[:, None] - (tau[:, 0] / Nz_safe**2)[:, None] * dF[:, 2]
            dzg = np.stack([-dzx, dzx, -dzy, dzy], axis=1)
            J_i[:, SI["zmp"]] = sz * np.where(zact[:, :, None], dzg, 0.0)
            dFh = (F[:, 0, None] * dF[:, 0] + F[:, 1, None] * dF[:, 1]) / Fh[:, None]
            dexc = dFh + self.mu_g * dF[:, 2]
            J_i[:, SI["friction_ground"]] = sf * np.where(gact[:, None], dexc, 0.0)[:, None, :]
            J_i[:, SI["friction_support"]] = su * (
                da_star / den[:, None, None]
                - (a_star * self.mu_s / den[:, None] ** 2)[:, :, None] * e_fn[None, None, :]
            )

        balance = Balance(
            F=F, tau=tau, f_support=fsn + f_t, f_tangential=f_t, zmp=np.column_stack([zx, zy]), ground_normal=Nz
        )
        return Evaluation(
            r_s=r_s,
            r_i=r_i,
            J_s=J_s,
            J_i=J_i,
            balance=balance,
            com=sk.com,
            p_w=sk.p_w,
            n_w=sk.n_w,
            p_s=sh.p_s,
            n_s=sh.n_s,
        )

    def value(self, x: FloatArray) -> float:
        """Objective value only, without Jacobians (what a finite-difference gradient calls)."""
        return self.evaluate(x, jacobians=False).total

    # -- scaled interface for the solver --------------------------------------------------
    def fun_and_grad(self, z: FloatArray) -> tuple[float, FloatArray]:
        """Objective and analytic gradient in the solver's scaled variables z = x / scale."""
        ev = self.evaluate(z * self.scale)
        return ev.total, ev.total_grad() * self.scale

    def fun_only(self, z: FloatArray) -> float:
        """Objective in scaled variables, without Jacobians."""
        return self.value(z * self.scale)


def _pad(J: FloatArray, L: int) -> FloatArray:
    out = np.zeros((*J.shape[:-1], L))
    out[..., : J.shape[-1]] = J
    return out
