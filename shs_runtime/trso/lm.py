"""A bounded Levenberg-Marquardt warm start for the TRSO program.

Every TRSO term is a weighted sum of squares (see `problem.Evaluation`), and the Jacobian
has a block-arrow structure: sample i's residuals depend on x_s (shared, 14) and x_i (8)
only. The normal equations are solved by eliminating the per-sample 8 x 8 blocks (a Schur
complement on x_s), so one iteration costs one objective evaluation plus O(N) small solves.

The warm start only has to bring SLSQP into the basin of a local solution: SLSQP's
quasi-Newton model starts from the identity and needs several hundred iterations to learn
the stiff hand-position directions from a cold start, while from a near-stationary point it
converges in tens of iterations. The result that is reported is SLSQP's.

Bounds are handled by projection with an active set: a variable on a bound whose gradient
points out of the box is held fixed for the step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shs_runtime.trso.model import NXS
from shs_runtime.trso.problem import Evaluation, TrsoProblem

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LmResult:
    """Outcome of the warm start."""

    x: FloatArray
    """Final point (physical units), inside the box."""
    objective: float
    iterations: int
    evaluations: int


def _normal_equations(ev: Evaluation) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    assert ev.J_s is not None and ev.J_i is not None
    Js, Ji = ev.J_s, ev.J_i
    A = Ji[:, :, :NXS]
    B = Ji[:, :, NXS:]
    H_ss = Js.T @ Js + np.einsum("nmi,nmj->ij", A, A)
    H_sx = np.einsum("nmi,nmj->nij", A, B)
    H_xx = np.einsum("nmi,nmj->nij", B, B)
    g_s = Js.T @ ev.r_s + np.einsum("nmi,nm->i", A, ev.r_i)
    g_x = np.einsum("nmi,nm->ni", B, ev.r_i)
    return H_ss, H_sx, H_xx, g_s, g_x


def _solve_block_arrow(
    H_ss: FloatArray, H_sx: FloatArray, H_xx: FloatArray, g_s: FloatArray, g_x: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Solve [[H_ss, B], [B^T, C]] [d_s; d_x] = -[g_s; g_x] with C block-diagonal."""
    C_inv = np.linalg.inv(H_xx)  # (N, 8, 8)
    BC = H_sx @ C_inv  # (N, 14, 8)
    S = H_ss - np.einsum("nij,nkj->ik", BC, H_sx)
    rhs = -g_s + np.einsum("nij,nj->i", BC, g_x)
    d_s = np.linalg.solve(S, rhs)
    d_x = -np.einsum("nij,nj->ni", C_inv, g_x + np.einsum("nji,j->ni", H_sx, d_s))
    return d_s, d_x


def levenberg_marquardt(problem: TrsoProblem, x0: FloatArray, *, max_iter: int = 80, rtol: float = 1e-5) -> LmResult:
    """Minimise the TRSO objective from `x0` inside the box (physical units).

    Args:
        problem: the program.
        x0: starting point (clipped into the box).
        max_iter: iteration limit.
        rtol: stop when an accepted step lowers the objective by less than this fraction.
    """
    lo, hi = problem.lower, problem.upper
    N = problem.N
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    ev = problem.evaluate(x)
    f = ev.total
    lam = 1e-3
    n_eval = 1
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        H_ss, H_sx, H_xx, g_s, g_x = _normal_equations(ev)
        g = np.r_[g_s, g_x.ravel()]
        tight = 1e-10 * (hi - lo)
        fixed = ((x <= lo + tight) & (g > 0)) | ((x >= hi - tight) & (g < 0))
        fs, fx = fixed[:NXS], fixed[NXS:].reshape(N, 8)
        accepted = False
        while lam < 1e10:
            Hs = H_ss + lam * np.diag(np.diag(H_ss)) + 1e-9 * np.eye(NXS)
            Hx = H_xx + lam * (H_xx * np.eye(8)[None]) + 1e-9 * np.eye(8)[None]
            Bx = H_sx.copy()
            gs, gx = g_s.copy(), g_x.copy()
            # fixed variables: decouple them and give them a zero step
            Hs[fs, :] = 0.0
            Hs[:, fs] = 0.0
            Hs[fs, fs] = 1.0
            gs[fs] = 0.0
            Bx[:, fs, :] = 0.0
            rows, cols = np.nonzero(fx)
            Hx[rows, cols, :] = 0.0
            Hx[rows, :, cols] = 0.0
            Hx[rows, cols, cols] = 1.0
            Bx[rows, :, cols] = 0.0
            gx[rows, cols] = 0.0
            d_s, d_x = _solve_block_arrow(Hs, Bx, Hx, gs, gx)
            x_new = np.clip(x + np.r_[d_s, d_x.ravel()], lo, hi)
            # trial points are evaluated with Jacobians only when those are cheap (analytic)
            ev_new = problem.evaluate(x_new, jacobians=problem.cheap_jacobians)
            n_eval += 1
            f_new = ev_new.total
            if np.isfinite(f_new) and f_new < f:
                accepted = True
                if not problem.cheap_jacobians:
                    ev_new = problem.evaluate(x_new)
                break
            lam *= 4.0
        if not accepted:
            break
        improvement = (f - f_new) / max(f, 1e-12)
        x, ev, f = x_new, ev_new, f_new
        lam = max(lam / 3.0, 1e-9)
        if improvement < rtol:
            break
    return LmResult(x=x, objective=f, iterations=it, evaluations=n_eval)
