"""`shs-run` and the runner with a surface calibration (issue 11): what a run is told, what it
refuses, and when.

HIL-style: the good calibration is measured once per module by the surface probe in the
lockstep sim, exactly as `shs-run` measures the main job's (`measure_main_job`); file-format
cases write a `SurfaceCalibration` by hand. File problems are refused before the backend opens
(exit 2: `make_backend` is replaced by a trap); a changed stance is refused at activation
(exit 1, the robot stays in HOLD).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from calibration.surfaces import Stance, SurfaceCalibration, SurfacePlane, load_calibration, utc_now
from hal.errors import NotAvailableError
from hal.robot.description import default_description
from hal.robot.pinocchio_model import RobotKinematics
from hal.sim.backend import SimBackend, SimConfig
from policies.hold import HoldController
from policies.probe import SurfaceProbe
from policies.stance import stance_of
from shs_runtime.cli import run as run_cli
from shs_runtime.cli.run import CalibrationUse, RunConfig, main
from shs_runtime.runner import Runner, RunnerConfig

QUIET = ["--no-keyboard"]
MAIN_JOB_FOOT = (-0.15, 0.017775118360340837)
"""Where the main job stands (T1's support configuration), world [m]."""


# ------------------------------------------------------------------------------- files
def _plane(y0: float, *, hand: str = "right") -> SurfacePlane:
    pts = tuple((0.65, y0 + dy, 1.0 + dz) for dy, dz in ((0, 0), (0.04, 0.04), (-0.04, 0.04), (0.04, -0.04),
                                                          (-0.04, -0.04), (0, 0)))
    return SurfacePlane(normal_H=(-1.0, 0.0, 0.0), distance_m=0.65, points_H=pts, residuals_m=(0.0,) * 6,
                        rms_m=1e-4, repeatability_m=1e-4, spread_m=0.08, peak_force_n=8.0, duration_s=20.0,
                        hand=hand)  # type: ignore[arg-type]


def hand_made(*, backend: str = "sim", created_utc: str | None = None, **changes: object) -> SurfaceCalibration:
    """A measured-looking calibration of T1 from the main job's stance (written by hand)."""
    cal = SurfaceCalibration(
        task_surface=_plane(-0.168),
        support_surface=_plane(0.24, hand="left"),
        method="touch",
        created_utc=created_utc or utc_now(),
        robot_id="test",
        backend=backend,  # type: ignore[arg-type]
        stance=Stance(heading_rad=0.0, feet_offset_m=(0.0, 0.237, 0.0), feet_yaw_rad=0.0,
                      sim_base_xy=MAIN_JOB_FOOT if backend == "sim" else None,
                      sim_yaw_rad=0.0 if backend == "sim" else None),
    )
    return dataclasses.replace(cal, **changes)  # type: ignore[arg-type]


def write_doc(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The main job's surfaces, measured by the probe in the sim (as `shs-run` does), stored."""
    from shs_runtime.eval.experiments import MainJob

    use = run_cli.measure_main_job(MainJob(), RunConfig(), quiet=True)
    assert use.origin == "measured" and use.calibration.method == "touch"
    path = tmp_path_factory.mktemp("calibration") / "good.yaml"
    use.calibration.save(path)
    return path


@pytest.fixture
def no_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    """Opening a backend fails the test: refusals come before anything opens."""

    def trap(cfg: RunConfig) -> None:
        raise AssertionError("the backend was built before the refusal")

    monkeypatch.setattr(run_cli, "make_backend", trap)

    def no_measure(*args: object, **kwargs: object) -> None:
        raise AssertionError("the main job measured instead of refusing")

    monkeypatch.setattr(run_cli, "measure_main_job", no_measure)


def _one_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------ the main job (sim)
@pytest.mark.slow
def test_the_main_job_runs_on_a_calibration_file(good, tmp_path, capsys):
    from shs_runtime.eval.experiments import MainJob

    window = MainJob().task.windows()[0]
    out = tmp_path / "s.json"
    argv = ["--backend", "sim", "--calibration", str(good), "--duration", f"{window.t0 + 2.0:.2f}",
            "--summary-json", str(out), *QUIET]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "measuring" not in text and f"calibration  touch, from {good}" in text
    s = json.loads(out.read_text())
    cal = s["calibration"]
    assert cal["origin"] == "file" and cal["file"] == str(good) and cal["used"] is True
    assert cal["method"] == "touch" and cal["backend"] == "sim"
    assert cal["task"]["distance_m"] == pytest.approx(0.65, abs=0.005)
    assert cal["support"]["distance_m"] == pytest.approx(0.65, abs=0.005)
    assert cal["document"] == load_calibration(good).as_dict()
    assert s["error"] is None and s["faults"] == [] and s["fell"] is False
    assert s["modes"]["active"] > 0 and 0.5 < s["task"]["contact_ratio"] <= 1.0, s["task"]


@pytest.mark.slow
def test_the_main_job_measures_first_records_it_and_its_replay_reuses_it(tmp_path, capsys):
    out, rec = tmp_path / "s.json", tmp_path / "run.mcap"
    assert main(["--backend", "sim", "--duration", "4", "--summary-json", str(out), "--record", str(rec),
                 *QUIET]) == 0
    text = capsys.readouterr().out
    measured = re.search(r"shs-run: calibrated task (\d\.\d+) m, support (\d\.\d+) m", text)
    assert measured is not None and "s sim (" in text
    assert abs(float(measured.group(1)) - 0.65) < 0.003 and abs(float(measured.group(2)) - 0.65) < 0.003
    cal = json.loads(out.read_text())["calibration"]
    assert cal["origin"] == "measured" and cal["file"] is None and cal["method"] == "touch"
    assert cal["measurement"]["sim_time_s"] > 10.0 and cal["measurement"]["touches"] >= 6
    assert cal["task"]["distance_m"] == pytest.approx(0.65, abs=0.005)
    # The recording carries it: as a calibration file, and where it came from.
    with rec.open("rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        run_meta = next(m.metadata for m in reader.iter_metadata() if m.name == "shs.run")
    assert run_meta["calibration_origin"] == "measured" and run_meta["calibration_method"] == "touch"
    assert yaml.safe_load(attachments["calibration.yaml"]) == cal["document"]
    # A replay is told the recorded calibration (no new measurement): bit-identical.
    rep = tmp_path / "replay.json"
    assert main(["--backend", "replay", "--recording", str(rec), "--summary-json", str(rep), *QUIET]) == 0
    assert "measuring" not in capsys.readouterr().out
    r = json.loads(rep.read_text())
    assert r["replay"]["identical"] is True and r["calibration"]["origin"] == "recording"
    assert r["calibration"]["document"] == cal["document"]


@pytest.mark.slow
def test_a_failed_main_job_calibration_is_exit_1_with_the_reason(tmp_path, capsys):
    cfg = tmp_path / "far.yaml"  # the task panel 12 cm farther than the probe expects it
    cfg.write_text("sim:\n  scene:\n    task_surface:\n      center: [0.62, -0.20, 1.00]\n"
                   "      normal: [-1.0, 0.0, 0.0]\n      size: [0.60, 1.00]\n      friction: 0.6\n")
    out = tmp_path / "s.json"
    assert main(["--config", str(cfg), "--summary-json", str(out), *QUIET]) == 1
    captured = capsys.readouterr()
    assert "shs-run: error: the main job's surface calibration failed: " in _one_error(captured.err)
    assert "shs-run: sim / probe" in captured.out  # the calibration run's summary
    s = json.loads(out.read_text())
    assert s["controller"] == "probe" and s["error"].startswith("the main job's surface calibration failed")
    assert s["calibration"]["origin"] == "measured" and s["calibration"]["ok"] is False
    assert s["calibration"]["problems"]


def test_the_bracing_job_on_the_robot_says_a_calibration_is_needed(no_backend, capsys):
    assert main(["--backend", "g1", "--controller", "bracing", "--network-interface", "lo", *QUIET]) == 2
    line = _one_error(capsys.readouterr().err)
    assert "key '--controller'" in line and "sim only" in line and "calibration" in line


# -------------------------------------------------------------------- stance at activation
@pytest.mark.slow
def test_a_calibration_made_at_another_stance_is_refused_at_activation(good, tmp_path, capsys):
    doc = load_calibration(good).as_dict()
    doc["stance"]["sim_base_xy"][1] += 0.03  # measured with the robot placed 3 cm to the left
    stale = write_doc(tmp_path / "stale.yaml", doc)
    out = tmp_path / "s.json"
    assert main(["--calibration", str(stale), "--duration", "8", "--summary-json", str(out), *QUIET]) == 1
    captured = capsys.readouterr()
    assert "shs-run: activation refused: " in captured.err and "error:" not in captured.err
    s = json.loads(out.read_text())
    assert s["error"].startswith(f"activation refused: {stale}: key 'stance': the robot's stance changed")
    assert "the sim places the robot elsewhere (30 mm" in s["error"] and "calibrate again" in s["error"]
    assert s["final_mode"] == "hold" and s["modes"]["active"] == 0 and s["faults"] == []
    assert s["task"] == {}  # nothing ran to evaluate
    assert s["calibration"]["origin"] == "file"


@pytest.mark.slow
def test_the_policy_on_a_file_measured_at_the_main_jobs_placement_is_refused_at_the_default_one(
    good, tmp_path, synthetic_bundle_path
):
    out = tmp_path / "s.json"
    argv = ["--controller", "policy", "--bundle", str(synthetic_bundle_path), "--calibration", str(good),
            "--duration", "4", "--summary-json", str(out), *QUIET]
    assert main(argv) == 1
    s = json.loads(out.read_text())
    assert "activation refused" in s["error"] and "the sim places the robot elsewhere" in s["error"]
    assert s["modes"]["active"] == 0


def test_stance_of_is_the_probes_stance():
    desc = default_description()
    backend = SimBackend(SimConfig(initial_base_xy=(0.2, -0.1), initial_yaw=0.3))
    backend.open()
    try:
        state = backend.read()
    finally:
        backend.close()
    kin = RobotKinematics.build(desc)
    st = stance_of(kin, state, sim_placement=((0.2, -0.1), 0.3))
    probe = SurfaceProbe(("support",)).stance_from(state)
    assert st.heading_rad == pytest.approx(probe.heading_rad) and st.heading_rad == pytest.approx(0.3, abs=0.02)
    np.testing.assert_allclose(st.feet_offset_m, probe.feet_offset_m, atol=1e-12)
    assert st.feet_yaw_rad == pytest.approx(probe.feet_yaw_rad)
    assert st.sim_base_xy == (0.2, -0.1) and st.sim_yaw_rad == 0.3
    assert stance_of(kin, state).sim_base_xy is None


# ----------------------------------------------------------------------- the activation gate
def _gate_run(check):  # type: ignore[no-untyped-def]
    backend = SimBackend(SimConfig())
    runner = Runner(backend, controller=HoldController(default_description()), activation_check=check,
                    config=RunnerConfig(ramp_duration=0.5, hold_duration=0.25, finally_damping_s=0.02))
    return runner, runner.run(1.5, handle_signals=False)


def test_the_activation_gate_refuses_keeps_hold_and_ends_the_run():
    seen = []

    def refuse(state):  # type: ignore[no-untyped-def]
        seen.append(state)
        return "the feet moved"

    runner, s = _gate_run(refuse)
    assert len(seen) == 1 and runner.activation_refused == "the feet moved"
    assert s.error == "activation refused: the feet moved" and s.final_mode == "hold"
    assert s.modes["active"] == 0 and s.faults == []
    assert s.duration_s == pytest.approx(0.75 + 0.005, abs=0.006)  # ended right at the activation


def test_the_activation_gate_lets_an_accepted_activation_through():
    runner, s = _gate_run(lambda state: None)
    assert s.error is None and runner.activation_refused is None and s.modes["active"] > 0


def test_a_failing_activation_check_refuses():
    def broken(state):  # type: ignore[no-untyped-def]
        raise RuntimeError("no kinematics")

    _, s = _gate_run(broken)
    assert s.error == "activation refused: the activation check failed: RuntimeError: no kinematics"
    assert s.modes["active"] == 0


# ------------------------------------------------------------------- file problems: exit 2
def _past(hours: float) -> str:
    return (dt.datetime.now(dt.UTC) - dt.timedelta(hours=hours)).isoformat(timespec="seconds")


def _non_unit(doc: dict) -> None:
    doc["support_surface"]["normal_H"] = [-0.5, 0.0, 0.0]


FILE_CASES = [
    # (id, backend, controller, the file's text or a doc mutation, key the message must name)
    ("corrupt-yaml", "sim", "bracing", "support_surface: [1, 2\n", None),
    ("not-a-mapping", "sim", "bracing", "- 1\n- 2\n", "(top level)"),
    ("non-unit-normal", "sim", "bracing", _non_unit, "support_surface.normal_H"),
    ("no-task-surface-for-the-main-job", "sim", "bracing", lambda d: d.__setitem__("task_surface", None),
     "task_surface"),
    ("other-working-side", "sim", "bracing", lambda d: d.__setitem__("working_side", "left"), "working_side"),
    ("rms-too-large", "sim", "bracing", lambda d: d["task_surface"].__setitem__("rms_m", 0.01), "task_surface.rms_m"),
    ("sim-file-on-g1", "g1", "hold", None, "backend"),
    ("too-old-g1-file-on-g1", "g1", "policy",
     lambda d: d.update(backend="g1", created_utc=_past(9.0), stance=dict(d["stance"], sim_base_xy=None,
                                                                          sim_yaw_rad=None)), "created_utc"),
]


@pytest.mark.parametrize("case", [pytest.param(c[1:], id=c[0]) for c in FILE_CASES])
def test_a_bad_calibration_file_is_refused_before_the_backend_opens(
    no_backend, tmp_path, capsys, case, synthetic_bundle_path
):
    backend, controller, content, key = case
    path = tmp_path / "cal.yaml"
    if isinstance(content, str):
        path.write_text(content)
    else:
        doc = hand_made().as_dict()
        if content is not None:
            content(doc)
        write_doc(path, doc)
    out = tmp_path / "s.json"
    argv = ["--backend", backend, "--controller", controller, "--calibration", str(path), "--duration", "1",
            "--network-interface", "lo", "--summary-json", str(out), *QUIET]
    if controller == "policy":
        argv += ["--bundle", str(synthetic_bundle_path)]
    assert main(argv) == 2
    line = _one_error(capsys.readouterr().err)
    assert line.startswith(f"shs-run: error: {path}"), line
    if key is not None:
        assert f"key '{key}'" in line, line
    assert not out.exists()


def test_a_calibration_in_the_run_config_is_used(no_backend, tmp_path, capsys):
    cfg = tmp_path / "run.yaml"
    cfg.write_text(f"calibration: {tmp_path / 'absent.yaml'}\n")
    assert main(["--config", str(cfg), *QUIET]) == 2
    assert "absent.yaml" in _one_error(capsys.readouterr().err)


def test_the_policy_on_the_robot_needs_a_calibration(no_backend, tmp_path, capsys):
    argv = ["--backend", "g1", "--controller", "policy", "--bundle", str(tmp_path / "not_loaded"),
            "--network-interface", "lo", *QUIET]
    assert main(argv) == 2
    line = _one_error(capsys.readouterr().err)
    assert "key '--calibration'" in line and "a calibration file from shs-calibrate --backend g1" in line


def test_the_policy_on_the_robot_is_built_from_a_fresh_g1_calibration(
    monkeypatch, tmp_path, capsys, synthetic_bundle_path
):
    built = {}

    def stop_here(cfg: RunConfig) -> None:
        built["cfg"] = cfg
        raise NotAvailableError("no robot in this test")

    monkeypatch.setattr(run_cli, "make_backend", stop_here)
    cal = hand_made(backend="g1", created_utc=_past(0.5))
    path = tmp_path / "g1.yaml"
    cal.save(path)
    argv = ["--backend", "g1", "--controller", "policy", "--bundle", str(synthetic_bundle_path),
            "--calibration", str(path), "--network-interface", "lo", *QUIET]
    assert main(argv) == 2
    assert "no robot in this test" in _one_error(capsys.readouterr().err)
    assert built["cfg"].calibration == str(path)  # the controller was built: the backend came next


# ----------------------------------------------------------------------- the policy (sim)
def test_the_policy_is_told_the_files_surfaces(tmp_path, synthetic_bundle_path):
    plane = SurfacePlane(normal_H=(-0.995, 0.0998, 0.0), distance_m=0.55)
    task = SurfacePlane(normal_H=(-1.0, 0.0, 0.0), distance_m=0.6)
    nominal = SurfaceCalibration(support_surface=plane, task_surface=task, method="nominal")
    cfg = RunConfig(controller="policy", bundle=str(synthetic_bundle_path))
    controller, task_fn, use = run_cli.make_controller(cfg, CalibrationUse(nominal, "file", file="x.yaml"))
    assert use is not None and use.origin == "file"
    assert controller.config.calibration is nominal  # type: ignore[union-attr]
    cmd = task_fn(0.0)  # type: ignore[misc]
    assert cmd is not None and cmd.p_hand_H is not None
    np.testing.assert_allclose(cmd.p_hand_H, (0.6, -0.168, 1.0), atol=1e-12)  # on the task plane
    np.testing.assert_allclose(cmd.normal_H, (-1.0, 0.0, 0.0))
    # A measured plane: the target is the centre of its touches, on the plane.
    measured = hand_made(task_surface=dataclasses.replace(_plane(-0.15), distance_m=0.64))
    _, task_fn, _ = run_cli.make_controller(cfg, CalibrationUse(measured, "file", file="x.yaml"))
    np.testing.assert_allclose(task_fn(0.0).p_hand_H, (0.64, -0.15, 1.0), atol=1e-12)  # type: ignore[misc, union-attr]


def test_the_policy_in_the_sim_without_a_file_is_told_the_scenes_nominal_geometry(
    tmp_path, synthetic_bundle_path
):
    out = tmp_path / "s.json"
    argv = ["--controller", "policy", "--bundle", str(synthetic_bundle_path), "--duration", "0.5",
            "--summary-json", str(out), "--quiet", *QUIET]
    assert main(argv) == 0
    cal = json.loads(out.read_text())["calibration"]
    assert cal["origin"] == "scene" and cal["method"] == "nominal" and cal["file"] is None
    assert cal["support"]["distance_m"] == pytest.approx(0.5) and cal["task"]["distance_m"] == pytest.approx(0.5)


def test_the_hold_only_checks_a_calibration(tmp_path, capsys):
    path = tmp_path / "cal.yaml"
    hand_made(task_surface=None).save(path)  # the hold needs no task surface
    out = tmp_path / "s.json"
    argv = ["--controller", "hold", "--calibration", str(path), "--duration", "0.5", "--summary-json", str(out),
            *QUIET]
    assert main(argv) == 0
    assert "reads no surfaces" in capsys.readouterr().out
    cal = json.loads(out.read_text())["calibration"]
    assert cal["origin"] == "file" and cal["used"] is False


@pytest.fixture(scope="module")
def synthetic_bundle_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from policies.export import make_synthetic_bundle

    return make_synthetic_bundle(tmp_path_factory.mktemp("bundle") / "bundle", seed=1)
