"""Trajectories: timing, positions and steady-state windows."""

from __future__ import annotations

import numpy as np
import pytest

from shs_runtime.tasks import FigureEight, RegionGeometry, StaticForceSteps

GEO = RegionGeometry(
    centre_H=np.array([0.6, -0.15, 0.95]),
    u_H=np.array([0.0, -1.0, 0.0]),
    v_H=np.array([0.0, 0.0, 1.0]),
    normal_H=np.array([-1.0, 0.0, 0.0]),
    half_size=(0.1, 0.1),
)


def test_positions_named_from_the_robot() -> None:
    assert GEO.position("UL")[1] == pytest.approx(-0.05)  # left = +y
    assert GEO.position("LR")[2] == pytest.approx(0.85)
    assert GEO.shifted(0.05, 0.0).centre_H[1] == pytest.approx(-0.2)


def test_force_steps() -> None:
    s = StaticForceSteps(position_H=GEO.centre_H, normal_H=GEO.normal_H, t_start=5.0)
    assert s(4.9) is None
    assert s(5.0 + 2.5 + 2.5 * 3 + 0.1).force == 30.0  # type: ignore[union-attr]
    w = s.windows()
    assert len(w) == 9 and w[3].force == 30.0 and w[3].t1 - w[3].t0 == pytest.approx(1.5)
    assert s(s.t_end) is None


def test_figure_eight_covers_region_and_repeats() -> None:
    f = FigureEight(region=GEO, force=25.0, t_start=1.0)
    f.validate("test")
    pts = np.array([f.point(s) for s in np.linspace(0, 8, 801)])
    assert np.ptp(pts[:, 1]) == pytest.approx(0.18, rel=0.01) and np.ptp(pts[:, 2]) == pytest.approx(0.18, rel=0.01)
    assert np.allclose(f.point(0.0), f.point(8.0)) and np.allclose(f.point(0.0), GEO.centre_H)
    assert len(f.cycle_starts()) == 3
    (w,) = f.windows()
    assert w.t1 - w.t0 == pytest.approx(24.0)
