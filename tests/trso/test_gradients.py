"""Every objective term's analytic gradient against central finite differences.

The points are chosen so each piecewise branch is exercised: tangential support force
inside and rescaled onto the friction cone, ZMP inside and outside the shrunk rectangle,
ground friction within and beyond its cone, the supporting hand inside and outside the
admissible rectangle.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from shs_runtime.trso.model import NXS
from shs_runtime.trso.optimiser import FiniteDifferenceProblem
from shs_runtime.trso.problem import TERM_NAMES, TrsoProblem
from shs_runtime.trso.regions import bundled_region_path, region_from_dict

SUBSET = [0, 5, 10, 17, 24, 29]  # corners and centre, low and high forces


def _problem(support_model, t1_result, ground_mu: float = 0.8) -> tuple[TrsoProblem, np.ndarray]:
    d = copy.deepcopy(yaml.safe_load(bundled_region_path("T1").read_text()))
    d["friction"]["ground"] = ground_mu
    region = region_from_dict(d).subset(SUBSET)
    P = TrsoProblem(region, model=support_model)
    x_s, q_w, f_n = t1_result.problem.split(t1_result.x)
    return P, P.pack(x_s, q_w[SUBSET], f_n[SUBSET])


def _central_fd(P: TrsoProblem, x: np.ndarray, name: str, h: float = 1e-6) -> np.ndarray:
    g = np.zeros(P.n)
    for j in range(P.n):
        e = np.zeros(P.n)
        e[j] = h
        g[j] = (P.evaluate(x + e, False).values[name] - P.evaluate(x - e, False).values[name]) / (2 * h)
    return g


def _check_all_terms(P: TrsoProblem, x: np.ndarray) -> None:
    ev = P.evaluate(x)
    for name in TERM_NAMES:
        g = ev.term_grad(name)
        fd = _central_fd(P, x, name)
        scale = max(1.0, float(np.abs(g).max()))
        np.testing.assert_allclose(g, fd, atol=2e-6 * scale, rtol=1e-5, err_msg=name)
    np.testing.assert_allclose(ev.total_grad(), sum(ev.term_grad(n) for n in TERM_NAMES), rtol=1e-12, atol=1e-9)


def _clipped(P: TrsoProblem, x: np.ndarray) -> np.ndarray:
    ev = P.evaluate(x, False)
    _, _, f_n = P.split(x)
    return np.linalg.norm(ev.balance.f_tangential, axis=1) >= P.mu_s * f_n - 1e-9


def test_gradients_near_the_solution(support_model, t1_result):
    P, x = _problem(support_model, t1_result)
    rng = np.random.default_rng(0)
    x = np.clip(x + 0.02 * rng.normal(size=x.size) * P.scale, P.lower, P.upper)
    x[NXS + 7 :: 8] = np.array([60.0, 1.0, 40.0, 0.5, 20.0, 3.0])  # some samples on the cone, some inside
    clip = _clipped(P, x)
    assert clip.any() and not clip.all(), "both friction branches must be exercised"
    _check_all_terms(P, x)


def test_gradients_with_zmp_support_and_ground_friction_violated(support_model, t1_result):
    P, x = _problem(support_model, t1_result, ground_mu=0.1)
    rng = np.random.default_rng(1)
    x = x + 0.05 * rng.normal(size=x.size) * P.scale
    x[7:14] += 0.3  # supporting hand off the plane and out of its rectangle
    x[NXS + 7 :: 8] = np.array([0.0, 150.0, 5.0, 120.0, 30.0, 60.0])  # unbraced lean / pushed back: ZMP outside
    x = np.clip(x, P.lower, P.upper)
    ev = P.evaluate(x, False)
    assert ev.values["zmp"] > 0 and ev.values["friction_ground"] > 0
    assert ev.values["support_position"] > 0
    _check_all_terms(P, x)


def test_scaled_solver_interface(support_model, t1_result):
    P, x = _problem(support_model, t1_result)
    z = x / P.scale
    f, g = P.fun_and_grad(z)
    assert f == pytest.approx(P.fun_only(z))
    h = 1e-6
    j = NXS + 7  # a supporting-hand force, scaled by force_scale
    e = np.zeros_like(z)
    e[j] = h
    assert g[j] == pytest.approx((P.fun_only(z + e) - P.fun_only(z - e)) / (2 * h), rel=1e-5)


def test_finite_difference_baseline_agrees(support_model, t1_result):
    P, x = _problem(support_model, t1_result)
    F = FiniteDifferenceProblem(P.region, model=support_model)
    a, b = P.evaluate(x), F.evaluate(x)
    np.testing.assert_allclose(b.total_grad(), a.total_grad(), rtol=1e-3, atol=1e-3 * np.abs(a.total_grad()).max())
