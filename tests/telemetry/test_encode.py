"""The `control` channel: what the runner samples on ticks with new targets, and its encoding."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest

from hal.record.schema import CHANNELS, decode_targets, dumps
from hal.sim.backend import SimBackend
from hal.types import JointTargets
from policies.controller import TelemetrySource
from policies.dual_policy import DualPolicyController
from policies.export import make_synthetic_bundle
from policies.task import SceneSurfaces, policy_for_scene
from shs_runtime.runner import Runner, RunnerConfig
from shs_runtime.sinks import ListSink
from shs_runtime.telemetry.encode import RecordEncoder


@pytest.fixture(scope="module")
def policy_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[list, DualPolicyController]:
    """3.3 s with a synthetic policy: ramp 2 s, hold 1 s, then ACTIVE on the worker thread."""
    bundle = make_synthetic_bundle(tmp_path_factory.mktemp("b") / "bundle", seed=1)
    sc = SimBackend().config.scene
    surfaces = SceneSurfaces(task_center=sc.task_surface.center, task_normal=sc.task_surface.normal,
                             support_center=sc.support_surface.center, support_normal=sc.support_surface.normal)
    controller, task = policy_for_scene(bundle, surfaces, working_side="right", control_dt=0.02, pd_period=0.005)
    sink = ListSink()
    Runner(SimBackend(), controller=controller, task=task, config=RunnerConfig(), inline_sinks=[sink]).run(
        3.3, handle_signals=False)
    return sink.records, controller


def test_control_samples_only_where_targets_are_new(policy_run):
    records, _ = policy_run
    for r in records:
        if r.mode == "ramp" or not r.control_tick:
            assert r.control is None and r.extras is None, r.tick
        else:
            assert r.control is not None and isinstance(r.control.targets, JointTargets)
            assert r.control.controller == ("hold" if r.mode == "hold" else "policy")
            assert r.control.submitted_tick == r.tick  # lockstep: a result is used in its tick


def test_the_policy_reports_copies_of_its_observation_and_actions(policy_run):
    records, controller = policy_run
    assert isinstance(controller, TelemetrySource)
    active = [r for r in records if r.control is not None and r.control.controller == "policy"]
    assert len(active) == 15  # 0.3 s at 50 Hz
    obs = [r.extras["observation"] for r in active]
    assert all(o.shape == (143,) and o is not controller.builder.obs for o in obs)
    assert not np.array_equal(obs[0], obs[-1])  # each sample is its own copy, not the live buffer
    assert active[0].extras["actions"].shape == (29,) and active[0].extras["actions"].dtype == np.float32
    assert active[0].control.task is not None and active[0].control.task.force == 15.0


def test_control_messages_validate_and_decode_exactly(policy_run):
    records, _ = policy_run
    validator = jsonschema.Draft202012Validator(CHANNELS["control"].schema)
    enc = RecordEncoder()
    n = 0
    for r in records:
        for channel, msg in enc.encode(r):
            if channel != "control":
                continue
            data = json.loads(dumps(msg))
            validator.validate(data)
            assert decode_targets(data["targets"]).q.tobytes() == r.control.targets.q.tobytes()
            if r.extras is not None:
                assert np.array_equal(np.array(data["extras"]["actions"], np.float32), r.extras["actions"])
                assert np.array(data["extras"]["observation"]).tobytes() == r.extras["observation"].tobytes()
            n += 1
    assert n == sum(r.control is not None for r in records)


def test_the_encoder_orders_control_after_the_command(policy_run):
    records, _ = policy_run
    r = next(r for r in records if r.control is not None)
    assert [c for c, _ in RecordEncoder().encode(r)][:3] == ["state", "command", "control"]
