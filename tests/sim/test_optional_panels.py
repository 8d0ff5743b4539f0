"""The sim scene's panels are optional: `sim.scene.task_surface: null` (or `support_surface`)
gives an empty floor, and every job that needs a panel refuses before anything moves."""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np
import pytest

from hal.errors import ConfigError
from hal.robot.description import default_description
from hal.schema import from_dict, parse_yaml
from hal.sim.backend import SimBackend, SimConfig
from hal.sim.scene import SceneConfig, build_scene
from policies.probe import SurfaceProbe
from policies.task import SceneSurfaces, policy_for_scene
from shs_runtime.calibrate import calibrate, sim_calibration
from shs_runtime.eval.experiments import MainJob, TrialSpec, run_many, run_trial
from shs_runtime.runner import Runner
from shs_runtime.sinks import TickRecord

EMPTY = SceneConfig(task_surface=None, support_surface=None)
NO_TASK = SceneConfig(task_surface=None)
NO_SUPPORT = SceneConfig(support_surface=None)

DEFAULT_SCENE_DIGEST = {"4.1.0": "db606c632dd3b4a80f2cb9a9608d806d178d885962f79882c40d5455503f2399"}
"""sha256 of every `geom_*` and `body_*` array of the default scene's model, by MuJoCo version,
as built before the panels became optional."""


def _digest(m: mujoco.MjModel) -> str:
    h = hashlib.sha256()
    for name in sorted(n for n in dir(m) if n.startswith(("geom_", "body_"))):
        a = getattr(m, name)
        if isinstance(a, np.ndarray):
            h.update(name.encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _model(scene: SceneConfig) -> mujoco.MjModel:
    return build_scene(default_description(), scene).compile()


def _names(m: mujoco.MjModel, obj: mujoco.mjtObj, n: int) -> list[str]:
    return [mujoco.mj_id2name(m, obj, i) or "" for i in range(n)]


def _refused(exc: pytest.ExceptionInfo[ConfigError], key: str) -> str:
    text = str(exc.value)
    assert exc.value.key == key and f"key '{key}'" in text
    assert exc.value.found == "null" and "found 'null'" in text
    return text


class HandLog:
    """Which surface each hand touched (sim truth, evaluation only)."""

    def __init__(self, backend: SimBackend) -> None:
        self.backend = backend
        self.contacts: set[str] = set()
        self.height: list[float] = []

    def publish(self, r: TickRecord) -> None:
        if r.tick % 10 == 0:
            t = self.backend.truth
            self.contacts |= {c for c in t.hand_contact.values() if c is not None}
            self.height.append(float(t.base_pos[2]))

    def close(self) -> None:
        pass


# -- the scene ------------------------------------------------------------------------------


def test_the_default_scene_is_the_model_it_was():
    m = _model(SceneConfig())
    pinned = DEFAULT_SCENE_DIGEST.get(mujoco.__version__)
    if pinned is None:
        pytest.skip(f"no digest pinned for MuJoCo {mujoco.__version__}")
    assert _digest(m) == pinned


def test_a_missing_panel_removes_only_its_body():
    full, empty, no_support = _model(SceneConfig()), _model(EMPTY), _model(NO_SUPPORT)
    bodies = _names(full, mujoco.mjtObj.mjOBJ_BODY, full.nbody)
    assert {"task_surface", "support_surface"} <= set(bodies)
    assert _names(empty, mujoco.mjtObj.mjOBJ_BODY, empty.nbody) == [
        b for b in bodies if b not in ("task_surface", "support_surface")
    ]
    kept = [b for b in bodies if b != "support_surface"]
    assert _names(no_support, mujoco.mjtObj.mjOBJ_BODY, no_support.nbody) == kept
    # Every other geom is bit for bit the one of the default scene.
    names = _names(empty, mujoco.mjtObj.mjOBJ_GEOM, empty.ngeom)
    assert empty.ngeom == full.ngeom - 2
    for g, name in enumerate(names):
        gf = mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_GEOM, name) if name else g
        for field in ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_friction", "geom_contype"):
            np.testing.assert_array_equal(getattr(empty, field)[g], getattr(full, field)[gf], err_msg=f"{name} {field}")


def test_yaml_null_removes_a_panel():
    scene = from_dict(SceneConfig, parse_yaml("task_surface: null\n", "scene.yaml"), "scene.yaml")
    assert scene.task_surface is None and scene.support_surface == SceneConfig().support_surface
    sim = from_dict(SimConfig, {"scene": {"task_surface": None, "support_surface": None}}, "run.yaml")
    assert sim.scene == EMPTY
    assert from_dict(SceneConfig, {}, "empty.yaml") == SceneConfig()  # the defaults are unchanged


def test_require_names_the_key_what_needs_it_and_null():
    with pytest.raises(ConfigError) as exc:
        NO_TASK.require("task_surface", "the bracing main job presses on it", source="run.yaml")
    text = _refused(exc, "sim.scene.task_surface")
    assert text.startswith("run.yaml: ") and "a task surface: the bracing main job presses on it" in text
    assert NO_TASK.require("support_surface", "x") is NO_TASK.support_surface
    assert set(NO_TASK.panels()) == {"support_surface"} and set(EMPTY.panels()) == set()


# -- the sim ---------------------------------------------------------------------------------


def test_a_robot_stands_on_an_empty_floor():
    backend = SimBackend(SimConfig(scene=EMPTY))
    log = HandLog(backend)
    summary = Runner(backend, inline_sinks=[log]).run(4.0, handle_signals=False)
    assert summary.faults == [] and not summary.fell and summary.final_mode == "hold"
    h = np.array(log.height)
    assert np.abs(h - h[-1]).max() < 0.03 and h.min() > 0.6
    assert log.contacts == set()
    for which in ("task_surface", "support_surface"):
        assert mujoco.mj_name2id(backend.model, mujoco.mjtObj.mjOBJ_BODY, which) == -1
    truth = backend.truth
    assert truth.hand_contact == {"left": None, "right": None}
    with pytest.raises(ConfigError) as exc:
        backend.set_surface_enabled("task_surface", False)
    assert "set_surface_enabled" in _refused(exc, "sim.scene.task_surface")
    with pytest.raises(ConfigError) as exc:
        backend.move_surface("support_surface", np.array([0.1, 0.0, 0.0]))
    assert "move_surface" in _refused(exc, "sim.scene.support_surface")


def test_without_the_support_panel_the_task_panel_is_there():
    b = SimBackend(SimConfig(scene=NO_SUPPORT, initial_pose="stand"))
    b.open()
    try:
        g = mujoco.mj_name2id(b.model, mujoco.mjtObj.mjOBJ_GEOM, "task_surface")
        assert g >= 0 and mujoco.mj_name2id(b.model, mujoco.mjtObj.mjOBJ_GEOM, "support_surface") == -1
        assert b.model.geom_conaffinity[g] == 1
        mujoco.mj_kinematics(b.model, b.data)
        assert b.data.geom_xpos[g][0] - b.model.geom_size[g][2] == pytest.approx(0.5)  # the face at x = 0.5 m
        body = mujoco.mj_name2id(b.model, mujoco.mjtObj.mjOBJ_BODY, "task_surface")
        before = b.model.body_pos[body].copy()
        b.move_surface("task_surface", np.array([0.05, 0.0, 0.0]))
        np.testing.assert_allclose(b.model.body_pos[body], before + np.array([0.05, 0.0, 0.0]))
        b.set_surface_enabled("task_surface", False)
        assert b.model.geom_conaffinity[g] == 0
        with pytest.raises(ConfigError) as exc:
            b.set_surface_enabled("support_surface", False)
        _refused(exc, "sim.scene.support_surface")
        assert b.truth.hand_contact == {"left": None, "right": None}
    finally:
        b.close()


# -- the jobs that need a panel refuse, before anything moves ---------------------------------


def test_the_bracing_main_job_refuses_a_scene_without_a_panel():
    with pytest.raises(ConfigError) as exc:
        MainJob.check_scene(NO_TASK)
    assert "expected a task surface: the bracing main job presses on it" in _refused(exc, "sim.scene.task_surface")
    with pytest.raises(ConfigError) as exc:
        MainJob().sim_config(SimConfig(scene=NO_SUPPORT))
    assert "the bracing main job braces on it" in _refused(exc, "sim.scene.support_surface")
    MainJob.check_scene(SceneConfig())


@pytest.mark.parametrize(
    ("controller", "scene", "key"),
    [
        ("bracing", NO_SUPPORT, "sim.scene.support_surface"),
        ("modular", NO_TASK, "sim.scene.task_surface"),
        ("policy", EMPTY, "sim.scene.task_surface"),
    ],
)
def test_a_trial_refuses_a_scene_without_a_panel_its_controller_uses(controller, scene, key):
    spec = TrialSpec(experiment="exp2", controller=controller, scene=scene, bundle="/nonexistent")
    with pytest.raises(ConfigError) as exc:
        run_trial(spec)
    assert f"the {controller} controller of an exp2 trial" in _refused(exc, key)
    with pytest.raises(ConfigError):
        run_many([TrialSpec(experiment="exp2", controller="bracing"), spec], progress=False)


def test_calibration_refuses_a_scene_without_the_panel_it_touches():
    with pytest.raises(ConfigError) as exc:
        sim_calibration(SimConfig(scene=NO_TASK))
    assert "the calibration touches it (--surface task)" in _refused(exc, "sim.scene.task_surface")
    backend = SimBackend(SimConfig(scene=NO_SUPPORT))
    with pytest.raises(ConfigError) as exc:
        calibrate(backend, SurfaceProbe(("support",)))
    _refused(exc, "sim.scene.support_surface")
    assert backend.model is None, "refused before the sim was even opened"


def test_the_policy_task_from_the_scene_refuses_a_scene_without_a_panel(tmp_path):
    for scene, key in ((NO_TASK, "sim.scene.task_surface"), (NO_SUPPORT, "sim.scene.support_surface")):
        with pytest.raises(ConfigError) as exc:
            policy_for_scene(tmp_path / "no-bundle", SceneSurfaces.from_scene(scene), working_side="right",
                             control_dt=0.02, pd_period=0.005)  # fmt: skip
        assert "the policy task" in _refused(exc, key)
    sc = SceneConfig()
    assert SceneSurfaces.from_scene(sc, start_xy=(0.1, 0.0)) == SceneSurfaces(
        task_center=sc.task_surface.center, task_normal=sc.task_surface.normal,
        support_center=sc.support_surface.center, support_normal=sc.support_surface.normal, start_xy=(0.1, 0.0),
    )  # fmt: skip
