"""What the training samples and how it weighs and scores it (no sim, no fit)."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("torch")

from shs_runtime.tasks import EXP1_LEVELS, POSITIONS, RegionGeometry
from shs_runtime.train.collect import CONTROL_DT, PHASES, sample_task
from shs_runtime.train.dagger import describe, fit_repeats, score

GEO = RegionGeometry(centre_H=np.array([0.5, -0.15, 1.0]), u_H=np.array([0.0, -1.0, 0.0]),
                     v_H=np.array([0.0, 0.0, 1.0]), normal_H=np.array([-1.0, 0.0, 0.0]), half_size=(0.08, 0.06))


def _tasks(n: int, duration: float = 16.0) -> list:
    rng = np.random.default_rng(7)
    return [sample_task(rng, GEO, 8.0, duration) for _ in range(n)]


def test_the_task_mix_has_figure_eights_points_and_experiment_1_staircases() -> None:
    kinds = Counter(t.kind.split("_")[0] for t in _tasks(400))
    assert set(kinds) == {"figure", "points", "steps"}
    assert 0.3 < kinds["figure"] / 400 < 0.5 and 0.2 < kinds["points"] / 400 < 0.4 and 0.2 < kinds["steps"] / 400 < 0.4


def test_a_staircase_holds_one_position_and_climbs_experiment_1s_levels() -> None:
    steps = [t for t in _tasks(200) if t.kind.startswith("steps_")]
    assert {t.kind.removeprefix("steps_") for t in steps} == set(POSITIONS)
    for t in steps:
        where = GEO.position(t.kind.removeprefix("steps_"))
        assert np.abs(t.p - where).max() <= 0.01 + 1e-9, "at its position, +-1 cm, throughout"
        assert np.ptp(t.p, axis=0).max() == 0.0
        lead = round(2.5 / CONTROL_DT)
        assert np.all(t.f[:lead] == 0.0), "2.5 s at 0 N to reach and press"
        levels = list(dict.fromkeys(t.f.tolist()))
        assert levels == list(EXP1_LEVELS[: len(levels)]) and 50.0 <= t.f.max() <= 80.0
        assert np.all(np.diff(t.f) >= 0.0)


def test_a_staircase_is_cut_at_twice_the_episode_duration() -> None:
    for t in (t for t in _tasks(200, duration=2.0) if t.kind.startswith("steps_")):
        assert len(t.f) == 2 * round(2.0 / CONTROL_DT)


def test_a_third_of_the_point_targets_are_at_corners() -> None:
    corners = np.array([GEO.position(p) for p in POSITIONS[1:]])
    near = total = 0
    for t in (t for t in _tasks(300) if t.kind == "points"):
        still = np.r_[False, np.all(np.diff(t.p, axis=0) == 0.0, axis=1)]
        holds = np.unique(t.p[still], axis=0)  # the targets held (not the moves between them)
        d = np.linalg.norm(holds[:, None, :] - corners[None, :, :], axis=2).min(axis=1)
        near += int((d <= 0.0142).sum())
        total += len(d)
    assert 0.2 < near / total < 0.45, near / total


def test_reach_and_press_samples_count_more_in_the_fit() -> None:
    phase = np.array([PHASES.index(p) for p in ("ready", "reach", "press", "track", "track")], np.int8)
    assert fit_repeats(phase, 1, (("reach", 4), ("press", 3))).tolist() == [1, 4, 3, 1, 1]
    assert fit_repeats(phase, 2, (("reach", 4),)).tolist() == [2, 8, 2, 2, 2]
    assert fit_repeats(phase, 1, ()).tolist() == [1] * 5


def test_the_validation_score_counts_a_staircases_shortfall_and_a_figure_eights_errors() -> None:
    fig8 = {"experiment": "exp2", "force": 25.0, "e_f": 3.0, "e_tan": 0.005, "fell": False}
    ll = {"experiment": "exp1", "position": "LL", "usable": 60.0, "fell": True}
    assert score([fig8]) == pytest.approx(0.3 + 0.5)
    assert score([fig8, ll]) == pytest.approx((0.8 + 2.0) / 2), "a fall at a staircase's top only ends its range"
    assert score([dict(ll, usable=None)]) == pytest.approx(9.0), "none usable is worse than 0 N usable"
    assert score([dict(ll, usable=80.0)]) == 0.0
    assert math.isinf(score([dict(fig8, fell=True), ll])) and math.isinf(score([]))
    assert describe(fig8) == "25 N e_f 3.0 N e_tan 0.5 cm"
    assert describe(ll) == "LL usable 60 N FELL" and describe(dict(ll, usable=None)) == "LL usable none FELL"


def test_the_training_plot_draws_the_shipped_log_and_a_log_without_staircases(tmp_path) -> None:
    import json
    from pathlib import Path

    from policies.bundle import SHIPPED_BUNDLE
    from shs_runtime.train.dagger import LOG_FILE, plot_log

    log = json.loads((Path(SHIPPED_BUNDLE) / LOG_FILE).read_text())
    assert log["config"]["val_positions"]
    assert any(v.get("experiment") == "exp1" for v in log["rounds"][-1]["validation"])
    plot_log(log, tmp_path / "a.png")
    old = dict(log, config={k: v for k, v in log["config"].items() if k != "val_positions"})  # run 5's format
    plot_log(old, tmp_path / "b.png")
    for f in ("a.png", "b.png"):
        assert (tmp_path / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / f).stat().st_size > 20_000
