"""Hardware-in-the-loop style: the real runner holds the G1 standing in MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

from hal.sim.backend import SimBackend, SimConfig
from shs_runtime.runner import Runner
from shs_runtime.sinks import TickRecord


class TruthLog:
    """Samples sim ground truth from the loop (evaluation only)."""

    def __init__(self, backend: SimBackend) -> None:
        self.backend = backend
        self.height: list[float] = []
        self.tilt: list[float] = []
        self.feet: list[np.ndarray] = []

    def publish(self, r: TickRecord) -> None:
        if r.tick % 10 == 0:
            t = self.backend.truth
            self.height.append(float(t.base_pos[2]))
            self.tilt.append(max(t.foot_tilt.values()))
            self.feet.append(np.concatenate([t.foot_pos["left"], t.foot_pos["right"]]))

    def close(self) -> None:
        pass


@pytest.mark.parametrize("initial_pose", ["stand", "arms_down"])
def test_holds_default_pose_for_10_s(initial_pose):
    backend = SimBackend(SimConfig(initial_pose=initial_pose))
    log = TruthLog(backend)
    summary = Runner(backend, inline_sinks=[log]).run(10.0, handle_signals=False)
    assert summary.faults == [] and not summary.fell and summary.final_mode == "hold"
    h = np.array(log.height)
    nominal = h[0]
    assert np.abs(h - nominal).max() < 0.03, "pelvis height within 3 cm"
    assert max(log.tilt) < np.deg2rad(2.0), "feet stay flat"
    feet = np.array(log.feet)
    slip = np.abs(feet[:, [0, 1, 3, 4]] - feet[0, [0, 1, 3, 4]]).max()
    assert slip < 0.005, f"feet slipped {slip * 1000:.1f} mm"
    # The encoder + IMU estimate agrees with the truth to a few mm (no base position used).
    assert abs(summary.pelvis_height_est["min_m"] - (h.min() + 0.002)) < 0.01
