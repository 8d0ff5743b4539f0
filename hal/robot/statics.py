"""Quasi-static whole-body statics: joint torques that hold a posture against gravity and
prescribed contact forces, with the foot wrenches solved so the floating base is balanced.

For a floating-base robot at rest, `g(q) = sum_c J_c(q)^T w_c`: the generalised gravity
vector equals the contact wrenches mapped through the contact Jacobians. The six base rows
fix the foot wrenches (up to the null space: the split between the feet, chosen as close as
possible to an even split with each centre of pressure under its sole site); the joint rows
then give the torques the motors must produce.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hal.robot.pinocchio_model import RobotKinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StaticsResult:
    """Joint torques and contact wrenches of a quasi-static posture."""

    tau: FloatArray
    """Joint torques [Nm], motor order (29,)."""
    foot_wrench: dict[str, FloatArray]
    """Floor wrench on each foot at its sole site, world-aligned (force, torque) [N, Nm]."""


def solve_standing_statics(
    kin: RobotKinematics,
    q_pin: FloatArray,
    external: dict[str, FloatArray] | None = None,
) -> StaticsResult:
    """Torques that hold `q_pin` standing on both feet.

    Args:
        kin: kinematics (its data is overwritten).
        q_pin: Pinocchio configuration (base pose + joints).
        external: extra forces applied *to the robot* at frames, world frame [N], e.g.
            {"right_palm": -f * n_task} for a hand pushing on a surface.
    """
    model, data = kin.model, kin.data
    pin.computeJointJacobians(model, data, q_pin)
    pin.framesForwardKinematics(model, data, q_pin)
    g = pin.computeGeneralizedGravity(model, data, q_pin).copy()
    for frame, force in (external or {}).items():
        J = pin.getFrameJacobian(model, data, kin.frame_id(frame), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        g -= J[:3].T @ np.asarray(force, dtype=float)
    feet = ("left_foot", "right_foot")
    Js = [pin.getFrameJacobian(model, data, kin.frame_id(f), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED) for f in feet]
    A = np.hstack([J[:, :6].T for J in Js])  # 6 x 12: base rows of J_c^T
    w_nom = np.zeros(12)
    w_nom[2] = w_nom[8] = g[2] / 2.0
    # Minimum-norm correction of the nominal split: w = w_nom + A^T (A A^T)^-1 (b - A w_nom).
    w = w_nom + A.T @ np.linalg.solve(A @ A.T, g[:6] - A @ w_nom)
    tau_full = g - sum(J.T @ w[6 * i : 6 * i + 6] for i, J in enumerate(Js))
    return StaticsResult(
        tau=tau_full[kin.idx_v].copy(),
        foot_wrench={"left": w[:6].copy(), "right": w[6:].copy()},
    )


@dataclass(frozen=True)
class BracedStaticsResult:
    """Quasi-static torques and forces of a posture braced with one hand."""

    tau: FloatArray
    """Joint torques [Nm], motor order (29,)."""
    support_force: FloatArray
    """Force of the support surface on the supporting hand, world frame [N] (3,)."""
    foot_wrench: dict[str, FloatArray]
    """Floor wrench on each foot at its sole site, world-aligned (force, torque) [N, Nm]."""
    zmp: FloatArray
    """Zero-moment point of the floor reaction on the ground plane z = 0 (x, y) [m]."""


def solve_braced_statics(
    kin: RobotKinematics,
    q_pin: FloatArray,
    *,
    work_frame: str,
    work_force: FloatArray,
    support_frame: str | None,
    support_normal: FloatArray,
    support_mu: float,
    support_min_normal: float = 5.0,
    support_weight: float = 1.0,
    zmp_ref: FloatArray | None = None,
    tangential_weight: float = 1e-3,
) -> BracedStaticsResult:
    """Torques holding `q_pin` on both feet, with a working-hand force and a bracing hand.

    The working-hand force is prescribed. The supporting-hand force f_s = f_n n_S + f_t is
    chosen by a 3-variable regularised least squares that puts the ZMP of the remaining floor
    reaction on `zmp_ref`; then f_n is clamped to >= `support_min_normal` (the hand keeps
    contact) and f_t is rescaled into the Coulomb cone |f_t| <= mu f_n. The floor reaction
    follows from force/moment balance of the whole robot; it is split between the feet as in
    `solve_standing_statics`.

    Args:
        kin: kinematics (its data is overwritten).
        q_pin: Pinocchio configuration, ground plane at z = 0 (e.g. `base_from_feet`).
        work_frame: frame where the working-hand force acts.
        work_force: force of the task surface *on the robot* at `work_frame`, world [N].
        support_frame: frame of the supporting-hand contact, or None when not braced.
        support_normal: outward unit normal of the support surface (force direction on the
            hand), world frame.
        support_mu: friction coefficient used for the tangential bound.
        support_min_normal: lower bound on the supporting normal force [N].
        support_weight: scales the supporting force (0..1) while bracing is blended in.
        zmp_ref: desired ZMP (x, y) [m]; default: the midpoint of the sole sites.
        tangential_weight: regularisation of the tangential supporting force, relative to the
            ZMP residual weight [1/N^2 relative to 1/(N m)^2 scaled by the weight].
    """
    model, data = kin.model, kin.data
    c = np.asarray(pin.centerOfMass(model, data, q_pin))
    pin.framesForwardKinematics(model, data, q_pin)
    mg = float(pin.computeTotalMass(model)) * 9.81
    p_w = data.oMf[kin.frame_id(work_frame)].translation.copy()
    feet_mid = 0.5 * (
        data.oMf[kin.frame_id("left_foot")].translation + data.oMf[kin.frame_id("right_foot")].translation
    )
    z_ref = np.asarray(zmp_ref, dtype=float) if zmp_ref is not None else feet_mid[:2]
    p0 = np.array([z_ref[0], z_ref[1], 0.0])
    f_w = np.asarray(work_force, dtype=float)
    gravity = np.array([0.0, 0.0, -mg])
    # Moment about p0 of everything but the floor and the support hand.
    m_known = np.cross(c - p0, gravity) + np.cross(p_w - p0, f_w)
    f_known = gravity + f_w
    f_s = np.zeros(3)
    external: dict[str, FloatArray] = {work_frame: f_w}
    if support_frame is not None and support_weight > 0:
        n = np.asarray(support_normal, dtype=float)
        n = n / np.linalg.norm(n)
        p_s = data.oMf[kin.frame_id(support_frame)].translation.copy()
        # Floor moment about p0 must have zero horizontal part: M_known + (p_s - p0) x f_s = 0.
        r = p_s - p0
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        A = skew[:2]
        b = -m_known[:2]
        t1 = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        B = np.column_stack([n, t1, t2])  # f_s = B @ (f_n, f_t1, f_t2)
        AB = A @ B
        reg = np.diag([1e-6, tangential_weight, tangential_weight])
        x = np.linalg.solve(AB.T @ AB + reg, AB.T @ b)
        x[0] = max(x[0], support_min_normal)
        ft = float(np.hypot(x[1], x[2]))
        cap = support_mu * x[0]
        if ft > cap:
            x[1:] *= cap / ft
        f_s = support_weight * (B @ x)
        external[support_frame] = f_s
    st = solve_standing_statics(kin, q_pin, external)
    f_floor = -(f_known + f_s)
    m_support = np.zeros(3)
    if support_frame is not None:
        m_support = np.cross(data.oMf[kin.frame_id(support_frame)].translation - p0, f_s)
    m_floor = -(m_known + m_support)
    fz = max(float(f_floor[2]), 1e-6)
    zmp = np.array([p0[0] - m_floor[1] / fz, p0[1] + m_floor[0] / fz])
    return BracedStaticsResult(tau=st.tau, support_force=f_s, foot_wrench=st.foot_wrench, zmp=zmp)
