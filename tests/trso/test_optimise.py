"""Solving T1 (and T2, T3): the paper's validity requirements, the file, and failures."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from shs_runtime.trso.optimiser import optimise
from shs_runtime.trso.regions import bundled_region_path, load_bundled_region, region_from_dict
from shs_runtime.trso.support import (
    InvalidSupportConfigurationError,
    SupportConfiguration,
    bundled_configuration_path,
    load_bundled_configuration,
)


def test_t1_solves(t1_result):
    cfg = t1_result.configuration
    assert cfg.status == "success" and cfg.valid, cfg.violations
    assert cfg.solver.exit_mode in (0, 8)
    assert len(cfg.samples) == 30


def test_t1_working_hand_within_1_cm_with_palm_normal_within_10_deg(t1_result, t1):
    ev = t1_result.evaluation
    err = np.linalg.norm(ev.p_w - t1.positions, axis=1)
    assert err.max() <= 0.01
    angle = np.degrees(np.arccos(np.clip(-np.sum(ev.n_w * t1.normals, axis=1), -1, 1)))
    assert angle.max() <= 10.0
    for s in t1_result.configuration.samples:
        assert s.diagnostics.hand_position_error <= 0.01
        assert s.diagnostics.hand_angle_error_deg <= 10.0


def test_t1_supporting_hand_inside_admissible_rectangle_on_the_plane(t1_result, t1):
    p = t1_result.evaluation.p_s
    uvn = t1.support.local(p)
    assert abs(uvn[2]) <= 0.01
    assert np.all(np.abs(uvn[:2]) <= t1.support.half_size)
    n = t1_result.evaluation.n_s
    assert np.degrees(np.arccos(np.clip(-n @ t1.support.normal, -1, 1))) <= 10.0
    sup = t1_result.configuration.support
    assert sup.region_margin >= 0 and abs(sup.plane_distance) <= 0.01


def test_t1_zmp_inside_the_foot_rectangle(t1_result, t1):
    cfg = t1_result.configuration
    rect = t1.foot_rectangle
    for s in cfg.samples:
        z = s.diagnostics.zmp - cfg.foot_midpoint[:2]
        assert rect[0, 0] <= z[0] <= rect[0, 1] and rect[1, 0] <= z[1] <= rect[1, 1]
        assert s.diagnostics.zmp_margin > 0
        assert s.diagnostics.friction_ground <= 1.0
        assert s.diagnostics.friction_support <= 1.0 + 1e-9
        assert s.support_normal_force >= 0.0
        assert s.diagnostics.torque_utilisation <= 1.0


def test_t1_quasi_static_balance_is_consistent(t1_result, t1, support_model):
    """The residual wrench reproduces the ZMP, and the forces add up."""
    cfg = t1_result.configuration
    mg = support_model.mass * 9.81
    for s in cfg.samples:
        eps = s.diagnostics.residual_wrench
        F, tau = eps[:3], eps[3:]
        np.testing.assert_allclose(
            F, [0, 0, -mg] + s.target_force * s.target_normal + s.diagnostics.support_force, atol=1e-9
        )
        normal = -F[2]
        assert normal == pytest.approx(s.diagnostics.ground_normal_force)
        np.testing.assert_allclose(
            s.diagnostics.zmp - cfg.foot_midpoint[:2], [tau[1] / normal, -tau[0] / normal], atol=1e-12
        )
        # support force: f_n along -n_S (onto the robot) plus a tangential part in the plane
        f = s.diagnostics.support_force
        assert f @ t1.support.normal == pytest.approx(s.support_normal_force)


def test_t1_postures_within_limits_and_consistent(t1_result, support_model):
    cfg = t1_result.configuration
    d = support_model.desc
    post = cfg.postures()
    assert post.shape == (30, 29)
    assert np.all(post >= d.q_lower - 1e-9) and np.all(post <= d.q_upper + 1e-9)
    # the shared part is identical across samples, the working arm varies
    shared = np.setdiff1d(np.arange(29), support_model.i_working)
    assert np.ptp(post[:, shared], axis=0).max() == 0.0
    assert np.ptp(post[:, support_model.i_working], axis=0).max() > 0.05
    np.testing.assert_allclose(post[:, support_model.i_working], [s.q_working for s in cfg.samples])
    assert cfg.joint_names == d.joint_names


def test_support_configuration_round_trip(t1_result, tmp_path: Path):
    cfg = t1_result.configuration
    p = tmp_path / "t1_support.yaml"
    cfg.save(p)
    back = SupportConfiguration.load(p)
    np.testing.assert_array_equal(back.k_star, cfg.k_star)
    np.testing.assert_array_equal(back.x_s, cfg.x_s)
    np.testing.assert_array_equal(back.postures(), cfg.postures())
    assert back.region_sha256 == cfg.region_sha256
    assert back.solver.iterations == cfg.solver.iterations
    np.testing.assert_array_equal(
        back.samples[7].diagnostics.residual_wrench, cfg.samples[7].diagnostics.residual_wrench
    )
    assert back.samples[7].diagnostics.zmp_margin == cfg.samples[7].diagnostics.zmp_margin
    ref = back.reference_sample()
    assert ref.target_force in {30.0, 45.0}
    np.testing.assert_allclose(ref.target_position, load_bundled_region("T1").task.centre)
    assert back.nearest_sample(back.samples[3].target_position, 45.0).index == 3


def test_bundled_configurations_load_and_match_their_regions():
    for name in ("T1", "T2", "T3"):
        cfg = load_bundled_configuration(name)
        assert cfg.region_name == name and cfg.valid
        import hashlib

        assert cfg.region_sha256 == hashlib.sha256(bundled_region_path(name).read_bytes()).hexdigest(), (
            f"{bundled_configuration_path(name)} is stale: regenerate it (docs/trso.md)"
        )


def test_t2_t3_give_different_valid_configurations(t1_result, support_model):
    k1 = t1_result.configuration.k_star
    ks = []
    for name in ("T2", "T3"):
        r = optimise(load_bundled_region(name), model=support_model)
        cfg = r.configuration
        assert cfg.valid, cfg.violations
        assert max(s.diagnostics.hand_position_error for s in cfg.samples) <= 0.01
        assert min(s.diagnostics.zmp_margin for s in cfg.samples) > 0
        assert np.linalg.norm(cfg.k_star - k1) > 0.01
        assert np.linalg.norm(cfg.x_s - t1_result.configuration.x_s) > 0.01
        ks.append(cfg.k_star)
    assert np.linalg.norm(ks[0] - ks[1]) > 0.01


def test_unreachable_region_fails_naming_terms_and_samples(support_model, tmp_path: Path):
    d = copy.deepcopy(yaml.safe_load(bundled_region_path("T1").read_text()))
    d["name"] = "far"
    d["task_region"]["centre"] = [0.50, -0.60, 1.60]  # far out of reach of the right hand
    d["task_region"]["size"] = [0.1, 0.1]
    d["task_surface"]["point"] = [0.50, -0.60, 1.60]
    r = optimise(region_from_dict(d), model=support_model)
    cfg = r.configuration
    assert cfg.status == "failed" and not cfg.valid
    terms = {v.term: v for v in cfg.violations}
    assert "work_position" in terms
    assert len(terms["work_position"].samples) > 0
    assert "limit 0.01 m" in terms["work_position"].message
    p = tmp_path / "far_support.yaml"
    cfg.save(p)
    with pytest.raises(InvalidSupportConfigurationError, match="work_position"):
        SupportConfiguration.load(p)
    assert SupportConfiguration.load(p, allow_invalid=True).status == "failed"
