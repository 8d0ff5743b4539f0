"""Experiments calibrate first (issue 11): the trial's controller runs on the measured surfaces,
the residual against the sim truth is recorded, and a failed calibration fails the trial."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from calibration.surfaces import SurfaceCalibration, SurfacePlane
from hal.sim.backend import SimConfig
from hal.sim.scene import SceneConfig
from shs_runtime.eval import metrics as mt
from shs_runtime.eval.experiments import (
    MODULAR_FOOT_MIDPOINT,
    MainJob,
    TrialSpec,
    exp_specs,
    failed_trial,
    make_controller,
    nominal_calibration,
    probe_config,
    run_trial,
    stance_foot,
    surface_truth,
)
from shs_runtime.eval.report import load_table, write_tables


def test_surface_truth_in_the_placed_and_turned_H() -> None:
    scene = SceneConfig()
    cfg = SimConfig(scene=scene, initial_base_xy=(-0.15, 0.02), initial_yaw=0.1)
    truth = surface_truth(cfg, "task")
    assert truth is not None
    n, d = truth
    assert d == pytest.approx(0.65)  # the panel face is at x = 0.5, the feet at x = -0.15
    # the world normal (-1, 0, 0) seen from a robot turned by +0.1 rad
    assert n == pytest.approx([-math.cos(0.1), math.sin(0.1), 0.0])
    off = dataclasses.replace(scene, support_surface=dataclasses.replace(scene.support_surface, enabled=False))
    assert surface_truth(dataclasses.replace(cfg, scene=off), "support") is None


def test_plane_error_distance_normal_and_patch() -> None:
    n_true = np.array([-1.0, 0.0, 0.0])
    a = math.radians(1.0)
    n_meas = np.array([-math.cos(a), 0.0, math.sin(a)])
    pts = np.array([[0.65, 0.0, 1.0]])
    e = mt.plane_error(n_meas, 0.652, n_true, 0.65, pts)
    assert e.distance_m == pytest.approx(0.002)
    assert e.normal_deg == pytest.approx(1.0)
    assert math.isfinite(e.patch_m)
    assert math.isnan(mt.plane_error(n_true, 0.65, n_true, 0.65).patch_m)


def test_probe_is_told_the_nominal_geometry_of_the_stance() -> None:
    trso = stance_foot("bracing", "T1")
    assert stance_foot("generic", "T1") == trso == stance_foot("policy", "T1")
    assert stance_foot("modular", "T1") == MODULAR_FOOT_MIDPOINT
    for name in ("bracing", "modular"):
        nom = nominal_calibration(name, "T1")
        pc = probe_config(name, "T1")
        assert pc.task.distance_m == pytest.approx(nom.plane("task").distance_m)
        assert pc.support.distance_m == pytest.approx(nom.plane("support").distance_m)
    assert probe_config("modular", "T1").task.distance_m == pytest.approx(0.35)
    assert probe_config("modular", "T1").task.centre_H == pytest.approx((0.35, -0.15, 1.0))


def test_controllers_are_built_from_the_given_calibration() -> None:
    nom = nominal_calibration("bracing", "T1")
    moved = SurfaceCalibration(
        task_surface=SurfacePlane(normal_H=(-1.0, 0.0, 0.0), distance_m=nom.plane("task").distance_m + 0.01),
        support_surface=nom.support_surface,
        method="touch",
    )
    ctrl, _, _ = make_controller("bracing", "T1", calibration=moved)
    assert ctrl.cal is moved  # type: ignore[attr-defined]
    assert MainJob(calibration=moved).controller.cal is moved  # type: ignore[attr-defined]
    assert MainJob().controller.cal.method == "nominal"  # type: ignore[attr-defined]
    mod, _, _ = make_controller("modular", "T1", calibration=moved)
    assert mod.cal is moved  # type: ignore[attr-defined]


def test_specs_calibrate_by_default() -> None:
    assert all(s.calibrate for s in exp_specs("exp1", "bracing", trials=1))
    assert not any(s.calibrate for s in exp_specs("exp2", "bracing", trials=1, calibrate=False))


def test_a_failed_trial_is_a_valid_table_row(tmp_path) -> None:  # type: ignore[no-untyped-def]
    for spec in (
        TrialSpec(experiment="exp1", controller="bracing", levels=(0.0, 10.0)),
        TrialSpec(experiment="exp2", controller="bracing"),
    ):
        d = failed_trial(spec, "calibration failed: no contact", {"calibrated": True, "cal_ok": False})
        assert d.metrics["failed"] and d.metrics["failure"] == "calibration failed: no contact"
        assert not d.metrics["fell"]
        write_tables([d], tmp_path, spec.experiment, save_traces=False)
        (row,) = load_table(tmp_path / f"{spec.experiment}.json")
        assert row["failed"] and row["failure"].startswith("calibration failed")
        if spec.experiment == "exp1":
            assert row["sustained"] == [False, False]
        else:
            assert not row["success"] and math.isnan(row["e_f"])


@pytest.mark.slow
def test_calibrated_trial_records_its_residual_against_the_truth() -> None:
    # The task panel 1 cm farther than the nominal geometry says: the calibration must find it.
    scene = SceneConfig()
    ts = scene.task_surface
    scene = dataclasses.replace(
        scene, task_surface=dataclasses.replace(ts, center=(ts.center[0] + 0.01, ts.center[1], ts.center[2]))
    )
    spec = TrialSpec(
        experiment="exp1", controller="bracing", levels=(0.0, 10.0), hold=2.0, randomise=False, scene=scene
    )
    d = run_trial(spec)
    m = d.metrics
    assert not m["failed"], m["failure"]
    assert m["calibrated"] and m["cal_ok"]
    for w in ("task", "support"):
        assert abs(m[f"cal_{w}_d_err_m"]) < 0.003
        assert abs(m[f"cal_{w}_patch_err_m"]) < 0.003
        assert m[f"cal_{w}_normal_err_deg"] < 1.5
        assert m[f"cal_{w}_touches"] >= 3
        assert 0.0 < m[f"cal_{w}_peak_force_n"] <= 15.0
        assert m[f"cal_{w}_rms_m"] < 0.0015
    assert m["cal_time_s"] > 0 and m["cal_wall_s"] > 0
    assert d.t.size > 0  # and the trial ran


@pytest.mark.slow
def test_trial_without_a_support_surface_fails_with_the_calibration_reason() -> None:
    scene = SceneConfig()
    scene = dataclasses.replace(scene, support_surface=dataclasses.replace(scene.support_surface, enabled=False))
    spec = TrialSpec(experiment="exp2", controller="bracing", force=25.0, cycles=1, randomise=False, scene=scene)
    d = run_trial(spec)
    m = d.metrics
    assert m["failed"]
    assert m["failure"].startswith("calibration failed: ")
    assert m["cal_problems"] and m["cal_problems"][0] in m["failure"]
    assert not m["cal_ok"]
    assert math.isnan(m["cal_support_d_err_m"])  # nothing measured on a surface that is not there
    assert d.t.size == 0 and not m["success"]  # it never ran on the nominal geometry
    assert m["final_mode"] == "not run"
