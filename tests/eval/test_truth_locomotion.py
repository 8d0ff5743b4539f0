"""The sim-truth sink for locomotion: foot slip counts only feet in stance (a step is not slip),
and the mean base velocity of the ACTIVE phase in the heading frame at activation.

Driven with synthetic `SimTruth` samples through `TruthSink.publish` (a stub backend hands them
out), then once with the runner against the sim."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from hal.robot.description import default_description
from hal.sim.backend import SimBackend, SimConfig
from hal.sim.truth import SimTruth
from shs_runtime.eval.truth import TruthConfig, TruthSink

DT = 0.005
WEIGHT_N = default_description().total_mass_kg * 9.81


class StubBackend:
    """What the sink reads of a `SimBackend`: the description (the weight) and `truth`."""

    def __init__(self) -> None:
        self.desc = default_description()
        self.truth: SimTruth | None = None


def _truth(
    base_xy: tuple[float, float] = (0.0, 0.0),
    yaw: float = 0.0,
    feet: dict[str, tuple[float, float, float]] | None = None,
    load: dict[str, float] | None = None,
) -> SimTruth:
    """A truth sample: `feet` sole (x, y, z) [m] and `load` normal force [N] per side."""
    feet = feet or {"left": (0.0, 0.12, -0.002), "right": (0.0, -0.12, -0.002)}
    load = load or {"left": WEIGHT_N / 2, "right": WEIGHT_N / 2}
    z3 = np.zeros(3)
    return SimTruth(
        time=0.0,
        base_pos=np.array([base_xy[0], base_xy[1], 0.76]),
        base_quat=np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]),
        base_lin_vel=z3,
        com=z3,
        foot_force={s: np.array([0.0, 0.0, load[s]]) for s in ("left", "right")},
        foot_pos={s: np.array(feet[s]) for s in ("left", "right")},
        foot_tilt={"left": 0.0, "right": 0.0},
        hand_force={"left": z3, "right": z3},
        hand_contact={"left": None, "right": None},
        zmp=None,
        palm_pos={"left": z3, "right": z3},
    )


def _sink(config: TruthConfig | None = None) -> tuple[TruthSink, StubBackend]:
    backend = StubBackend()
    return TruthSink(backend, config), backend  # type: ignore[arg-type]


def _publish(sink: TruthSink, backend: StubBackend, tick: int, mode: str, truth: SimTruth) -> None:
    backend.truth = truth
    sink.publish(SimpleNamespace(tick=tick, t=tick * DT, mode=mode))  # type: ignore[arg-type]


def _walk(steps: int, step_len: float, jitter: float = 0.0) -> list[SimTruth]:
    """A gait at 10 Hz samples: each foot in turn lifts (unloaded, 6 cm up), swings and lands
    `step_len` ahead; the stance foot carries the weight (with `jitter` [m] of noise)."""
    rng = np.random.default_rng(0)
    x = {"left": 0.0, "right": 0.0}
    y = {"left": 0.12, "right": -0.12}
    out: list[SimTruth] = []
    for k in range(steps):
        swing = "left" if k % 2 == 0 else "right"
        stance = "right" if swing == "left" else "left"
        for phase in range(4):  # 0.4 s per step: lift, two swing samples, land
            x_swing = x[swing] + step_len * phase / 3
            z_swing = 0.06 if phase in (1, 2) else (0.02 if phase == 0 else -0.002)
            load_swing = 0.0 if phase < 3 else 0.5 * WEIGHT_N
            feet = {
                swing: (x_swing, y[swing], z_swing),
                stance: (x[stance] + jitter * rng.standard_normal(), y[stance], -0.002),
            }
            load = {swing: load_swing, stance: WEIGHT_N - load_swing}
            out.append(_truth(base_xy=(0.5 * (x_swing + x[stance]), 0.0), feet=feet, load=load))
        x[swing] += step_len
    return out


def test_walking_is_not_slip():
    sink, backend = _sink()
    samples = _walk(steps=8, step_len=0.25, jitter=0.0003)
    for i, truth in enumerate(samples):
        _publish(sink, backend, 20 * i, "active", truth)
    assert samples[-1].foot_pos["left"][0] > 0.9  # each foot travelled 1 m
    assert sink.max_foot_slip < 0.002, sink.foot_slip  # only the stance foot's jitter
    assert sink.results()["max_foot_slip_m"] == sink.max_foot_slip


def test_a_foot_sliding_under_load_is_slip_and_an_unloaded_or_lifted_one_is_not():
    sink, backend = _sink()
    for i in range(11):  # the right foot slides 3 cm while it carries half the weight
        feet = {"left": (0.0, 0.12, -0.002), "right": (0.003 * i, -0.12, -0.002)}
        _publish(sink, backend, 20 * i, "active", _truth(feet=feet))
    assert sink.foot_slip["right"] == pytest.approx(0.03) and sink.foot_slip["left"] == 0.0

    sink, backend = _sink()
    light = 0.1 * WEIGHT_N  # below the 20 % of the weight: not in stance
    for i in range(11):  # sliding while barely touching: the left foot, 3 cm
        feet = {"left": (0.003 * i, 0.12, -0.002), "right": (0.0, -0.12, -0.002)}
        _publish(sink, backend, 20 * i, "active", _truth(feet=feet, load={"left": light, "right": WEIGHT_N - light}))
    for i in range(11, 22):  # loaded, but lifted 3 cm (e.g. a heel raised): not in stance either
        feet = {"left": (0.003 * i, 0.12, 0.03), "right": (0.0, -0.12, -0.002)}
        _publish(sink, backend, 20 * i, "active", _truth(feet=feet))
    assert sink.max_foot_slip == 0.0

    # The threshold is configuration: at 5 % of the weight the light foot's slide counts.
    sink, backend = _sink(TruthConfig(stance_load_fraction=0.05))
    for i in range(11):
        feet = {"left": (0.003 * i, 0.12, -0.002), "right": (0.0, -0.12, -0.002)}
        _publish(sink, backend, 20 * i, "active", _truth(feet=feet, load={"left": light, "right": WEIGHT_N - light}))
    assert sink.foot_slip["left"] == pytest.approx(0.03)


@pytest.mark.parametrize(("yaw0", "wz"), [(0.0, 0.0), (0.7, -0.4), (3.0, 0.5)])  # the last turns through +-pi
def test_the_mean_base_velocity_of_the_active_phase_in_the_heading_frame_at_activation(yaw0, wz):
    vx, vy = 0.5, -0.1  # [m/s] in the heading frame at activation
    start, end = 151, 1337  # ACTIVE from tick 151 to 1336 (neither on the 20-tick sampling grid)
    c, s = math.cos(yaw0), math.sin(yaw0)
    sink, backend = _sink()
    for tick in range(1600):
        mode = "hold" if tick < start else ("active" if tick < end else "soft_stop")
        tau = (min(max(tick, start), end) - start) * DT  # the base moves only while ACTIVE
        xy = (1.0 + (c * vx - s * vy) * tau, -2.0 + (s * vx + c * vy) * tau)
        _publish(sink, backend, tick, mode, _truth(base_xy=xy, yaw=yaw0 + wz * tau))
    v = sink.results()["base_velocity"]
    assert v["window_s"] == [pytest.approx(start * DT), pytest.approx(end * DT)]
    assert v["vx"] == pytest.approx(vx, abs=1e-9) and v["vy"] == pytest.approx(vy, abs=1e-9)
    assert v["wz"] == pytest.approx(wz, abs=1e-9)


def test_the_window_is_the_first_active_phase_and_none_without_one():
    sink, backend = _sink()
    for tick in range(400):
        _publish(sink, backend, tick, "hold", _truth())
    assert sink.results()["base_velocity"] is None and sink.results()["max_foot_slip_m"] == 0.0

    sink, backend = _sink()
    modes = ["active"] * 100 + ["soft_stop"] * 100 + ["active"] * 100
    for tick, mode in enumerate(modes):
        _publish(sink, backend, tick, mode, _truth(base_xy=(0.001 * tick, 0.0)))
    v = sink.base_velocity()
    assert v is not None and v["window_s"] == [0.0, pytest.approx(100 * DT)] and v["vx"] == pytest.approx(0.2)


def test_a_sim_run_reports_the_active_window_and_a_standing_robot_barely_moves():
    from hal.types import JointTargets, RobotState
    from policies.controller import ControllerContext, TaskCommand
    from policies.hold import HoldController
    from shs_runtime.runner import Runner, RunnerConfig

    class Stand:
        name = "stand"

        def __init__(self) -> None:
            self.hold = HoldController()

        def reset(self, state: RobotState, context: ControllerContext) -> None:
            pass

        def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
            return self.hold.step(state, None)

    backend = SimBackend(SimConfig())
    truth = TruthSink(backend)
    cfg = RunnerConfig(ramp_duration=0.5, hold_duration=0.25, finally_damping_s=0.02)
    summary = Runner(backend, controller=Stand(), config=cfg, inline_sinks=[truth]).run(2.0, handle_signals=False)
    t: dict[str, Any] = summary.truth
    v = t["base_velocity"]
    assert v["window_s"] == [pytest.approx(0.75), pytest.approx(1.9)]  # the first ACTIVE tick .. the last sample
    assert abs(v["vx"]) < 0.01 and abs(v["vy"]) < 0.01 and abs(v["wz"]) < 0.01, v
    assert t["max_foot_slip_m"] < 0.005 and 0.6 < t["pelvis_height_min_m"] <= t["pelvis_height_max_m"] < 0.9
    assert len(truth.pelvis_height) == 20  # the periodic samples only (the edges feed the velocity)
