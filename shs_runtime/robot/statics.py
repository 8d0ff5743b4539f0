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

from shs_runtime.robot.pinocchio_model import RobotKinematics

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
