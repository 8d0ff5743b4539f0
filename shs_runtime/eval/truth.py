"""Sim ground-truth statistics of a run: an evaluation sink, never part of the loop.

`TruthSink` reads `SimBackend.truth` (the explicit `SimTruth` channel) at a fixed tick
interval while the run goes on, and contributes to the run summary: `summary.truth` (pelvis
height range, largest foot slip, the truth-based fall verdict) and `summary.fell` (the runner
already sets it from fall-type safety faults; the truth can only add a fall, never clear one).

Whoever knows the backend is the sim constructs it and passes it to the runner in
`inline_sinks` (shs-run, shs-policy check, the experiments in `shs_runtime.eval`):

    backend = SimBackend(cfg)
    runner = Runner(backend, inline_sinks=[TruthSink(backend)])
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.schema import Annotated, Range, check_declared
from hal.sim.backend import SimBackend
from hal.sim.truth import SimTruth
from shs_runtime.runner import RunSummary
from shs_runtime.sinks import TickRecord

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class TruthConfig:
    """How the sim truth is sampled and judged."""

    fall_height_m: Annotated[float, Range(0.0, 2.0, lo_open=True)] = 0.5
    """The robot fell when the true pelvis height (world z of the pelvis origin, the floor at 0)
    went below this [m]. In the sim the G1 stands at ~0.76 m (knees bent), the main job's braced
    lean dips to ~0.69 m and a robot lying on the floor is at ~0.1 m; the safety layer's own
    pelvis-drop limit is 0.55 m above the feet (encoders + IMU)."""
    every_ticks: Annotated[int, Range(1, 1000)] = 20
    """Sample the truth every this many PD ticks (20: 10 Hz at 200 Hz) [ticks]."""

    def validate(self, source: str) -> None:
        check_declared(self, source)  # also when built in code


class TruthSink:
    """Pelvis height (min, max), largest horizontal foot slip and a fall verdict from sim truth.

    An inline sink and `shs_runtime.runner.Evaluator`.

    Args:
        backend: the sim backend of the run (its `truth` is read in the loop, at the ticks the
            runner publishes, so every sample is the state of that tick).
        config: sampling and the fall threshold.
    """

    name = "truth"

    def __init__(self, backend: SimBackend, config: TruthConfig | None = None) -> None:
        self.backend = backend
        self.config = config or TruthConfig()
        self.config.validate("TruthConfig")
        self.pelvis_height: list[float] = []
        """Sampled true pelvis heights [m]."""
        self.max_foot_slip = 0.0
        """Largest horizontal displacement of either sole from its first sample [m]."""
        self._feet0: FloatArray | None = None
        self.listeners: list[Callable[[int, float, SimTruth], None]] = []
        """Also given every sample `(tick, t, truth)`, in the loop (e.g. the telemetry's `truth`
        channel, so the truth is measured once): a listener only hands the sample over, it never
        blocks or raises."""

    def publish(self, record: TickRecord) -> None:
        if record.tick % self.config.every_ticks:
            return
        truth = self.backend.truth
        for listener in self.listeners:
            listener(record.tick, record.t, truth)
        self.pelvis_height.append(float(truth.base_pos[2]))
        feet = np.concatenate([truth.foot_pos["left"][:2], truth.foot_pos["right"][:2]])
        if self._feet0 is None:
            self._feet0 = feet
        self.max_foot_slip = max(self.max_foot_slip, float(np.abs(feet - self._feet0).max()))

    def close(self) -> None:
        pass

    @property
    def fell(self) -> bool:
        """The true pelvis height went below `TruthConfig.fall_height_m`."""
        return bool(self.pelvis_height) and min(self.pelvis_height) < self.config.fall_height_m

    def results(self) -> dict[str, Any]:
        """The `summary.truth` document (empty before the first sample)."""
        if not self.pelvis_height:
            return {}
        return {
            "pelvis_height_min_m": min(self.pelvis_height),
            "pelvis_height_max_m": max(self.pelvis_height),
            "max_foot_slip_m": self.max_foot_slip,
            "fell": self.fell,
            "fall_height_m": self.config.fall_height_m,
        }

    def contribute(self, summary: RunSummary) -> None:
        summary.truth = self.results()
        summary.fell = summary.fell or self.fell
