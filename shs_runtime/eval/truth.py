"""Sim ground-truth statistics of a run: an evaluation sink, never part of the loop.

`TruthSink` reads `SimBackend.truth` (the explicit `SimTruth` channel) at a fixed tick
interval while the run goes on, and contributes to the run summary: `summary.truth` (pelvis
height range, largest foot slip in stance, the mean base velocity of the ACTIVE phase, the
truth-based fall verdict) and `summary.fell` (the runner already sets it from fall-type safety
faults; the truth can only add a fall, never clear one).

Foot slip counts a foot only while it stands: loaded (the floor's normal force on it at least
`TruthConfig.stance_load_fraction` of the robot's weight) and on the floor (its sole within
`stance_max_height_m` of it). Each touchdown (the first sample of a stance) restarts the foot's
reference, so a step is not slip; a foot sliding while it carries load is. The mean base
velocity is the pelvis displacement over the first ACTIVE phase divided by its time, in the
heading frame at activation (vx forward, vy left), with the mean yaw rate; the phase's ends are
sampled at the ticks the mode changes, between them at the sampling interval.

Whoever knows the backend is the sim constructs it and passes it to the runner in
`inline_sinks` (shs-run, shs-policy check, the experiments in `shs_runtime.eval`):

    backend = SimBackend(cfg)
    runner = Runner(backend, inline_sinks=[TruthSink(backend)])
"""

from __future__ import annotations

import math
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
    stance_load_fraction: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.2
    """A foot is in stance (its slip counts) while the floor's normal force on it is at least this
    fraction of the robot's weight (0.2: ~65 N on the 33 kg G1; standing, each foot carries about
    half, a swing foot none; a foot touching down or lifting off passes through it within one
    sample at 10 Hz)."""
    stance_max_height_m: Annotated[float, Range(0.0, 0.1, lo_open=True)] = 0.01
    """... and its sole site is at most this high above the floor (z = 0) [m]: a foot lifting (heel
    or toe first) leaves stance. Standing flat the sole site is at about -2 mm (contact
    penetration)."""

    def validate(self, source: str) -> None:
        check_declared(self, source)  # also when built in code


def _yaw(quat_wxyz: FloatArray) -> float:
    """Heading of the pelvis x axis about world z [rad]."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class TruthSink:
    """Pelvis height (min, max), largest horizontal foot slip in stance, the mean base velocity
    of the ACTIVE phase and a fall verdict from sim truth.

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
        self.foot_slip = {"left": 0.0, "right": 0.0}
        """Largest horizontal displacement of each sole during one stance, from its position at
        the stance's first sample (the larger of x and y, world frame) [m]."""
        self.stance_load_n = self.config.stance_load_fraction * backend.desc.total_mass_kg * 9.81
        """The normal force above which a foot is loaded [N]."""
        self._touchdown: dict[str, FloatArray | None] = {"left": None, "right": None}
        """Each foot's sole xy at the first sample of its current stance (None: not in stance)."""
        self._was_active = False
        self._active_start: tuple[float, FloatArray, float] | None = None
        """The first ACTIVE sample: (t [s], pelvis xy [m], yaw [rad])."""
        self._active_last: tuple[float, FloatArray, float] | None = None
        """The latest sample of the first ACTIVE phase (its end once `_active_done`): (t, pelvis
        xy, yaw unwrapped from the start)."""
        self._active_done = False
        self.listeners: list[Callable[[int, float, SimTruth], None]] = []
        """Also given every sample `(tick, t, truth)`, in the loop (e.g. the telemetry's `truth`
        channel, so the truth is measured once): a listener only hands the sample over, it never
        blocks or raises."""

    @property
    def max_foot_slip(self) -> float:
        """Largest horizontal slip of either sole in stance [m]."""
        return max(self.foot_slip.values())

    def publish(self, record: TickRecord) -> None:
        active = record.mode == "active"
        edge = active != self._was_active  # the ACTIVE phase starts or ends at this tick
        self._was_active = active
        periodic = record.tick % self.config.every_ticks == 0
        if not periodic and not (edge and not self._active_done):
            return
        truth = self.backend.truth
        if periodic:
            for listener in self.listeners:
                listener(record.tick, record.t, truth)
            self.add_sample(truth)
        self.add_base_pose(record.t, active, truth)

    def add_sample(self, truth: SimTruth) -> None:
        """One periodic sample: the pelvis height and each foot's slip in stance."""
        self.pelvis_height.append(float(truth.base_pos[2]))
        for side, ref in self._touchdown.items():
            p = truth.foot_pos[side]
            stance = truth.foot_force[side][2] >= self.stance_load_n and p[2] <= self.config.stance_max_height_m
            if not stance:
                self._touchdown[side] = None
            elif ref is None:
                self._touchdown[side] = np.array(p[:2])  # touchdown: this stance's reference
            else:
                self.foot_slip[side] = max(self.foot_slip[side], float(np.abs(p[:2] - ref).max()))

    def add_base_pose(self, t: float, active: bool, truth: SimTruth) -> None:
        """The base pose at runner time `t` [s] for the mean velocity of the first ACTIVE phase:
        every sample while `active`, and the first one after it (the phase's end)."""
        if self._active_done or (not active and self._active_start is None):
            return
        xy, yaw = np.array(truth.base_pos[:2]), _yaw(truth.base_quat)
        if self._active_start is None:
            self._active_start = self._active_last = (t, xy, yaw)
            return
        assert self._active_last is not None
        yaw_unwrapped = self._active_last[2] + _wrap(yaw - self._active_last[2])
        self._active_last = (t, xy, yaw_unwrapped)
        self._active_done = not active

    def base_velocity(self) -> dict[str, Any] | None:
        """The mean base velocity over the first ACTIVE phase: `vx` forward and `vy` left [m/s] in
        the heading frame at activation, `wz` the mean yaw rate [rad/s], `window_s` its [t0, t1]
        in runner time [s]; None without an ACTIVE phase of at least two samples."""
        if self._active_start is None or self._active_last is None:
            return None
        (t0, p0, yaw0), (t1, p1, yaw1) = self._active_start, self._active_last
        if t1 <= t0:
            return None
        dx, dy = (p1 - p0).tolist()
        c, s = math.cos(yaw0), math.sin(yaw0)
        dt = t1 - t0
        return {
            "vx": (c * dx + s * dy) / dt,
            "vy": (-s * dx + c * dy) / dt,
            "wz": (yaw1 - yaw0) / dt,
            "window_s": [t0, t1],
        }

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
            "base_velocity": self.base_velocity(),
            "fell": self.fell,
            "fall_height_m": self.config.fall_height_m,
        }

    def contribute(self, summary: RunSummary) -> None:
        summary.truth = self.results()
        summary.fell = summary.fell or self.fell
