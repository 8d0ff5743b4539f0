"""Solve a region: warm start, SLSQP on the full TRSO program, diagnostics, validity.

    result = optimise(load_region("t1.yaml"))
    result.configuration.save("t1_support.yaml")     # status/valid recorded in the file

The program (variables, terms, box bounds) is `problem.TrsoProblem`. It is solved with
scipy's SLSQP, started from a bounded Levenberg-Marquardt solve of the same objective
(`lm.py`; `settings.warm_start = "none"` starts SLSQP from the nominal posture instead).
After the solve every sample is checked against `settings.tolerances`; the result is a
success only if SLSQP ended normally and nothing is violated, and the violations name the
term and the samples.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from hal.errors import ConfigError
from hal.robot.statics import solve_standing_statics
from hal.schema import to_dict
from shs_runtime.trso.lm import levenberg_marquardt
from shs_runtime.trso.model import NLOCAL, NXS, SupportModel
from shs_runtime.trso.problem import (
    M_SAMPLE,
    M_SHARED,
    TERM_NAMES,
    Evaluation,
    TrsoProblem,
    TrsoSettings,
)
from shs_runtime.trso.regions import MAX_SAMPLES, TaskRegion
from shs_runtime.trso.support import (
    SampleDiagnostics,
    SolverInfo,
    SupportConfiguration,
    SupportHandDiagnostics,
    SupportSample,
    Violation,
)

FloatArray = NDArray[np.float64]
Gradients = Literal["analytic", "finite-difference"]

#: SLSQP exit modes that end a solve normally: converged, or stopped at a point where the
#: line search can make no further progress.
_SLSQP_OK = {0: "converged", 8: "positive directional derivative in line search"}


@dataclass(frozen=True)
class TrsoResult:
    """A solved (or failed) region."""

    configuration: SupportConfiguration
    x: FloatArray
    """The decision vector (physical units: m, rad, N)."""
    problem: TrsoProblem
    evaluation: Evaluation

    @property
    def success(self) -> bool:
        return self.configuration.status == "success"


class FiniteDifferenceProblem(TrsoProblem):
    """The same program with forward-difference Jacobians (the benchmark's baseline)."""

    step = 1e-7
    cheap_jacobians = False

    def evaluate(self, x: FloatArray, jacobians: bool = True) -> Evaluation:
        ev = super().evaluate(x, jacobians=False)
        if not jacobians:
            return ev
        x = np.asarray(x, dtype=float)
        N = self.N
        J_s = np.zeros((M_SHARED, NXS))
        J_i = np.zeros((N, M_SAMPLE, NLOCAL))
        for j in range(self.n):
            h = self.step * max(1.0, abs(x[j]))
            xp = x.copy()
            xp[j] += h
            e = super().evaluate(xp, jacobians=False)
            if j < NXS:
                J_s[:, j] = (e.r_s - ev.r_s) / h
                J_i[:, :, j] = (e.r_i - ev.r_i) / h
            else:
                i, k = divmod(j - NXS, 8)
                J_i[i, :, NXS + k] = (e.r_i[i] - ev.r_i[i]) / h
        ev.J_s, ev.J_i = J_s, J_i
        return ev


def optimise(
    region: TaskRegion,
    settings: TrsoSettings | None = None,
    *,
    model: SupportModel | None = None,
    gradients: Gradients = "analytic",
    x0: FloatArray | None = None,
) -> TrsoResult:
    """Solve the TRSO program for `region` and check the result.

    Args:
        region: task and support regions.
        settings: optimiser settings (defaults: `TrsoSettings()`).
        model: a prebuilt kinematic model for the region's working side (saves ~50 ms).
        gradients: "analytic" (Pinocchio Jacobians) or "finite-difference" (the baseline).
        x0: starting point (physical units); default: the nominal posture.

    Returns:
        The result; `result.configuration.status` is "success" only if SLSQP ended normally
        and every tolerance holds.

    Raises:
        ConfigError: settings outside their declared ranges, or a region with more than
            `MAX_SAMPLES` task samples (both also refused when read from a file).
    """
    settings = settings or TrsoSettings()
    settings.validate("settings")
    if region.n_samples > MAX_SAMPLES:
        raise ConfigError(
            f"asks for {region.n_samples} task samples, more than one solve accepts",
            source=region.source,
            key="samples",
            expected=f"at most {MAX_SAMPLES} samples",
            found=f"{region.n_samples} samples",
        )
    cls = TrsoProblem if gradients == "analytic" else FiniteDifferenceProblem
    problem = cls(region, settings, model)
    t0 = time.perf_counter()
    x = problem.nominal_x() if x0 is None else np.clip(np.asarray(x0, dtype=float), problem.lower, problem.upper)
    lm_iters, n_eval = 0, 0
    if settings.warm_start == "lm" and settings.lm_max_iter > 0:
        warm = levenberg_marquardt(problem, x, max_iter=settings.lm_max_iter, rtol=settings.lm_rtol)
        x, lm_iters, n_eval = warm.x, warm.iterations, warm.evaluations
    scale = problem.scale
    counter = {"n": 0}

    def fun_grad(z: FloatArray) -> tuple[float, FloatArray]:
        counter["n"] += 1
        return problem.fun_and_grad(z)

    def fun(z: FloatArray) -> float:
        counter["n"] += 1
        return problem.fun_only(z)

    bounds = list(zip(problem.lower / scale, problem.upper / scale, strict=True))
    opts = {"maxiter": settings.maxiter, "ftol": settings.ftol}
    if gradients == "analytic":
        res = minimize(fun_grad, x / scale, jac=True, method="SLSQP", bounds=bounds, options=opts)
    else:
        res = minimize(fun, x / scale, jac=None, method="SLSQP", bounds=bounds, options=opts)
    x = np.clip(np.asarray(res.x) * scale, problem.lower, problem.upper)
    elapsed = time.perf_counter() - t0
    ev = TrsoProblem.evaluate(problem, x, jacobians=False)
    solver = SolverInfo(
        status="failed",
        message=str(res.message),
        exit_mode=int(res.status),
        iterations=int(res.nit),
        warm_start_iterations=lm_iters,
        evaluations=n_eval + counter["n"],
        time_s=elapsed,
        objective=ev.total,
        terms=ev.values,
        gradients=gradients,
    )
    config = build_configuration(problem, x, ev, solver)
    return TrsoResult(configuration=config, x=x, problem=problem, evaluation=ev)


def _angle_deg(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angle between unit vectors a and -b, row-wise [deg]."""
    c = -np.sum(np.atleast_2d(a) * np.atleast_2d(b), axis=1)
    return np.asarray(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def build_configuration(
    problem: TrsoProblem, x: FloatArray, ev: Evaluation, solver: SolverInfo
) -> SupportConfiguration:
    """Diagnostics, validity checks and the support-configuration record of a solution."""
    m, reg, tol = problem.model, problem.region, problem.settings.tolerances
    x_s, q_w, f_n = problem.split(x)
    N = problem.N
    bal = ev.balance
    p0 = np.array([x_s[0], x_s[1], 0.0])
    # per-sample diagnostics
    herr = np.linalg.norm(ev.p_w - reg.positions, axis=1)
    hang = _angle_deg(ev.n_w, reg.normals)
    rect = reg.foot_rectangle
    z = bal.zmp
    zmargin = np.min(
        np.column_stack([z[:, 0] - rect[0, 0], rect[0, 1] - z[:, 0], z[:, 1] - rect[1, 0], rect[1, 1] - z[:, 1]]),
        axis=1,
    )
    Fh = np.linalg.norm(bal.F[:, :2], axis=1)
    Ng = bal.ground_normal
    fric_g = Fh / np.maximum(problem.mu_g * Ng, 1e-9)
    ft = np.linalg.norm(bal.f_tangential, axis=1)
    fric_s = np.where(f_n > 1e-9, ft / np.maximum(problem.mu_s * f_n, 1e-12), 0.0)
    eps = np.concatenate([bal.F, bal.tau], axis=1)
    # supporting hand
    sup = reg.support
    plane_d = float((ev.p_s - sup.centre) @ sup.normal)
    sup_margin = float(sup.margin(ev.p_s))
    sup_ang = float(_angle_deg(ev.n_s, sup.normal)[0])

    violations: list[Violation] = []

    def check(term: str, bad: NDArray[np.bool_], worst: float, unit: str, limit: float, *, what: str) -> None:
        if np.any(bad):
            idx = tuple(int(i) for i in np.flatnonzero(bad))
            violations.append(
                Violation(
                    term=term,
                    samples=idx,
                    message=f"{what} {worst:.4g} {unit} (limit {limit:.4g} {unit}) at {len(idx)} of {N} samples",
                )
            )

    finite = np.all(np.isfinite(x)) and np.isfinite(ev.total)
    if not finite:
        violations.append(Violation(term="finite", samples=(), message="non-finite values in the solution"))
    check(
        "work_position",
        herr > tol.work_position,
        float(herr.max()),
        "m",
        tol.work_position,
        what="working-hand position error up to",
    )
    check(
        "work_orientation",
        hang > tol.work_angle_deg,
        float(hang.max()),
        "deg",
        tol.work_angle_deg,
        what="working palm-normal angle up to",
    )
    check(
        "zmp",
        zmargin < tol.zmp_margin,
        float(zmargin.min()),
        "m",
        tol.zmp_margin,
        what="ZMP margin to the foot rectangle down to",
    )
    check(
        "friction_ground",
        fric_g > tol.ground_friction,
        float(fric_g.max()),
        "",
        tol.ground_friction,
        what="ground friction utilisation up to",
    )
    check(
        "ground_normal",
        Ng < tol.min_ground_normal * problem.mg,
        float(Ng.min()),
        "N",
        tol.min_ground_normal * problem.mg,
        what="ground normal force down to",
    )
    if abs(plane_d) > tol.support_plane:
        violations.append(
            Violation(
                term="support_position",
                samples=(),
                message=f"supporting hand {plane_d:+.4f} m from the support plane (limit {tol.support_plane} m)",
            )
        )
    if sup_margin < 0:
        violations.append(
            Violation(
                term="support_position",
                samples=(),
                message=f"supporting hand {-sup_margin:.4f} m outside the admissible rectangle",
            )
        )
    if sup_ang > tol.support_angle_deg:
        violations.append(
            Violation(
                term="support_orientation",
                samples=(),
                message=f"supporting palm-normal angle {sup_ang:.2f} deg (limit {tol.support_angle_deg} deg)",
            )
        )
    out_of_box = (x < problem.lower - 1e-9) | (x > problem.upper + 1e-9)
    if np.any(out_of_box):
        violations.append(Violation(term="bounds", samples=(), message=f"{int(out_of_box.sum())} variables outside X"))
    solver_ok = solver.exit_mode in _SLSQP_OK
    if not solver_ok:
        violations.append(
            Violation(term="solver", samples=(), message=f"SLSQP exit mode {solver.exit_mode}: {solver.message}")
        )
    # postures and quasi-static joint torques
    postures = np.array([m.joint_q(x_s, q_w[i]) for i in range(N)])
    base_pos, base_quat = m.base_pose(x_s)
    tq_util = np.zeros(N)
    tq_joint: list[str] = []
    for i in range(N):
        st = solve_standing_statics(
            m.kin,
            m.kin.pin_q(postures[i], base_pos, base_quat),
            {f"{m.working_side}_hand_contact": problem.f_w[i], f"{m.support_side}_hand_contact": bal.f_support[i]},
        )
        u = np.abs(st.tau) / m.desc.effort_limit
        tq_util[i] = float(u.max())
        tq_joint.append(m.desc.joint_names[int(u.argmax())])
    check(
        "torque",
        tq_util > tol.torque_utilisation,
        float(tq_util.max()),
        "",
        tol.torque_utilisation,
        what="quasi-static joint torque utilisation up to",
    )
    valid = not violations
    solver = dataclasses.replace(solver, status="success" if valid else "failed")
    palms = []
    for i in range(N):
        kp = m.keypoints(x_s, q_w[i])
        palms.append(kp[f"{m.working_side}_palm"])
    kp0 = m.keypoints(x_s, q_w[0])
    k_star = m.k_star(x_s, q_w[0])
    samples = tuple(
        SupportSample(
            index=i,
            target_position=reg.positions[i].copy(),
            target_normal=reg.normals[i].copy(),
            target_force=float(reg.forces[i]),
            q_working=q_w[i].copy(),
            support_normal_force=float(f_n[i]),
            posture=postures[i],
            palm_position=palms[i],
            diagnostics=SampleDiagnostics(
                hand_position_error=float(herr[i]),
                hand_angle_error_deg=float(hang[i]),
                zmp=p0[:2] + z[i],
                zmp_margin=float(zmargin[i]),
                residual_wrench=eps[i].copy(),
                ground_normal_force=float(Ng[i]),
                friction_ground=float(fric_g[i]),
                friction_support=float(fric_s[i]),
                support_force=bal.f_support[i].copy(),
                com=ev.com[i].copy(),
                torque_utilisation=float(tq_util[i]),
                torque_joint=tq_joint[i],
            ),
        )
        for i in range(N)
    )
    return SupportConfiguration(
        region_name=reg.name,
        region_file=reg.source,
        region_sha256=reg.sha256,
        robot=m.desc.name,
        working_side=reg.working_side,
        joint_names=tuple(m.desc.joint_names),
        x_s=x_s.copy(),
        base_position=base_pos,
        base_quat_wxyz=base_quat,
        k_star=k_star,
        contact_offset=m.contact_offset[m.working_side],
        palm_axis=m.a_w.copy(),
        support=SupportHandDiagnostics(
            contact_point=ev.p_s.copy(),
            palm_position=kp0[f"{m.support_side}_palm"],
            plane_distance=plane_d,
            region_margin=sup_margin,
            angle_error_deg=sup_ang,
        ),
        samples=samples,
        solver=solver,
        valid=valid,
        violations=tuple(violations),
        settings=to_dict(problem.settings),
    )


__all__ = ["TERM_NAMES", "FiniteDifferenceProblem", "TrsoResult", "build_configuration", "optimise"]
