"""Working-hand task trajectories in {H} for the paper's experiments (Sec. IV-D).

- `StaticForceSteps` (Experiment 1): a fixed target position, the target normal force
  stepped through levels (0..80 N in 10 N steps), each held `hold` seconds.
- `FigureEight` (Experiment 2 and transfer): an eight-second figure-eight scaled to the task
  region, at a constant target force, for a number of complete cycles.

Both are callables ``task(t) -> TaskCommand | None`` of runner time [s]; they return None
before `t_start` (the controller is still getting ready) and after the end. They also report
their steady-state windows (the time steps metrics use), so trajectories and metrics agree on
what "steady state" means.

{H} here is the world frame translated to the foot midpoint (the sim starts the robot with
zero heading): ``p_H = p_world - (b_x, b_y, 0)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numpy.typing import NDArray

from hal.schema import MaxLen, Range, require
from policies.controller import TaskCommand

FloatArray = NDArray[np.float64]

Force = Annotated[float, Range(0.0, 1000.0)]
"""A target normal force [N]."""
Duration = Annotated[float, Range(0.0, 600.0)]
"""A phase of a trajectory [s]."""
RunTime = Annotated[float, Range(0.0, 1.0e5)]
"""Runner time [s]."""
Cycles = Annotated[int, Range(0, 1000)]
"""A number of figure-eight cycles."""

#: Experiment 1 positions, named from the robot's point of view.
POSITIONS: tuple[str, ...] = ("C", "UL", "UR", "LL", "LR")
#: Experiment 1 force levels [N], stepped through in order.
EXP1_LEVELS: tuple[float, ...] = tuple(float(f) for f in range(0, 81, 10))


def world_to_H(p_world: FloatArray, foot_midpoint: tuple[float, float]) -> FloatArray:
    """A world point in {H} for a robot standing at `foot_midpoint` with zero heading [m]."""
    return np.asarray(p_world, dtype=float) - np.array([foot_midpoint[0], foot_midpoint[1], 0.0])


@dataclass(frozen=True, kw_only=True)
class RegionGeometry:
    """A task region rectangle in {H}."""

    centre_H: FloatArray
    """Centre [m]."""
    u_H: FloatArray
    """First in-plane axis (horizontal, to the robot's right for a wall it faces)."""
    v_H: FloatArray
    """Second in-plane axis (up)."""
    normal_H: FloatArray
    """Outward surface normal."""
    half_size: tuple[float, float]
    """Half extents along (u, v) [m]."""

    def position(self, name: str) -> FloatArray:
        """Centre "C" or a corner "UL", "UR", "LL", "LR" (upper/lower, robot's left/right)."""
        if name not in POSITIONS:
            from hal.errors import UnknownNameError

            raise UnknownNameError("position", name, POSITIONS)
        if name == "C":
            return self.centre_H.copy()
        su = -1.0 if name[1] == "L" else 1.0  # u points to the robot's right
        sv = 1.0 if name[0] == "U" else -1.0
        return np.asarray(self.centre_H + su * self.half_size[0] * self.u_H + sv * self.half_size[1] * self.v_H)

    def shifted(self, du: float, dv: float) -> RegionGeometry:
        """The region translated in its plane (T2: lateral, T3: vertical) [m]."""
        return RegionGeometry(
            centre_H=self.centre_H + du * self.u_H + dv * self.v_H,
            u_H=self.u_H,
            v_H=self.v_H,
            normal_H=self.normal_H,
            half_size=self.half_size,
        )


@dataclass(frozen=True, kw_only=True)
class Window:
    """A steady-state window of a trajectory."""

    t0: RunTime
    """Start, runner time [s]."""
    t1: RunTime
    """End, runner time [s]."""
    force: Force
    """Target force in the window [N]."""
    label: Annotated[str, MaxLen(64)] = ""


@dataclass(frozen=True, kw_only=True)
class StaticForceSteps:
    """Experiment 1: hold `position_H`, step the target force through `levels`."""

    position_H: FloatArray
    normal_H: FloatArray
    levels: Annotated[tuple[Force, ...], MaxLen(100)] = EXP1_LEVELS
    """Target forces [N], in order."""
    hold: Annotated[float, Range(0.0, 600.0, lo_open=True)] = 2.5
    """Time at each level [s]."""
    settle: Duration = 1.0
    """Start of each level's steady window after its step [s]."""
    lead_in: Duration = 2.5
    """Time at the first level before the first level's own hold starts (reach, press) [s]."""
    t_start: RunTime = 0.0
    """Runner time of the first command [s]."""

    def validate(self, source: str) -> None:
        require(
            self.hold > self.settle >= 0,
            "need hold > settle >= 0",
            source=source,
            key="hold",
            found=(self.hold, self.settle),
        )
        require(len(self.levels) >= 1, "need at least one level", source=source, key="levels")

    @property
    def t_end(self) -> float:
        return self.t_start + self.lead_in + self.hold * len(self.levels)

    def __call__(self, t: float) -> TaskCommand | None:
        tau = t - self.t_start
        if tau < 0 or t >= self.t_end:
            return None
        k = 0 if tau < self.lead_in else min(int((tau - self.lead_in) // self.hold), len(self.levels) - 1)
        return TaskCommand(t=tau, p_hand_H=self.position_H, force=self.levels[k], normal_H=self.normal_H)

    def windows(self) -> list[Window]:
        """One steady window per level: from `settle` after the step to the next step."""
        out = []
        for k, f in enumerate(self.levels):
            t_step = self.t_start + self.lead_in + k * self.hold
            out.append(Window(t0=t_step + self.settle, t1=t_step + self.hold, force=f, label=f"{f:g}N"))
        return out


@dataclass(frozen=True, kw_only=True)
class FigureEight:
    """Experiments 2/3: a figure-eight ``u = a_u sin(w t), v = a_v sin(2 w t)`` on the region."""

    region: RegionGeometry
    force: Force
    """Target normal force [N]."""
    period: Annotated[float, Range(0.1, 600.0)] = 8.0
    """One cycle [s] (the paper's eight-second figure-eight)."""
    cycles: Cycles = 4
    """Complete cycles commanded; the first is a transient, the rest are evaluated."""
    coverage: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.9
    """Amplitude as a fraction of the region's half sizes."""
    lead_in: Duration = 3.0
    """Hold at the start point (the region centre) before moving: reach, press, force ramp [s]."""
    t_start: RunTime = 0.0
    """Runner time of the first command [s]."""
    skip_cycles: Cycles = 1
    """Cycles excluded from the steady-state window."""

    def validate(self, source: str) -> None:
        require(
            self.cycles - self.skip_cycles >= 3,
            "need >= 3 evaluated complete cycles",
            source=source,
            key="cycles",
            expected=f">= {self.skip_cycles + 3}",
            found=self.cycles,
        )
        require(0 < self.coverage <= 1, "must be in (0, 1]", source=source, key="coverage", found=self.coverage)

    @property
    def t_motion(self) -> float:
        """Runner time at which the motion starts [s]."""
        return self.t_start + self.lead_in

    @property
    def t_end(self) -> float:
        return self.t_motion + self.cycles * self.period

    def point(self, s: float) -> FloatArray:
        """Target position at motion time `s` [s] (clamped to the motion)."""
        s = min(max(s, 0.0), self.cycles * self.period)
        w = 2.0 * math.pi / self.period
        g = self.region
        return np.asarray(
            g.centre_H
            + self.coverage * g.half_size[0] * math.sin(w * s) * g.u_H
            + self.coverage * g.half_size[1] * math.sin(2.0 * w * s) * g.v_H
        )

    def __call__(self, t: float) -> TaskCommand | None:
        if t < self.t_start or t >= self.t_end:
            return None
        return TaskCommand(
            t=t - self.t_start, p_hand_H=self.point(t - self.t_motion), force=self.force, normal_H=self.region.normal_H
        )

    def windows(self) -> list[Window]:
        """The steady-state window: every complete cycle after the skipped ones (one window)."""
        t0 = self.t_motion + self.skip_cycles * self.period
        return [Window(t0=t0, t1=self.t_end, force=self.force, label=f"{self.force:g}N")]

    def cycle_starts(self) -> list[float]:
        """Runner times at which each evaluated cycle starts [s]."""
        return [self.t_motion + k * self.period for k in range(self.skip_cycles, self.cycles)]


@dataclass(frozen=True, kw_only=True)
class ExperimentTiming:
    """Shared timing of the experiments (the defaults keep Exp. 1 + 2 under 10 min wall)."""

    exp1_levels: Annotated[tuple[Force, ...], MaxLen(100)] = EXP1_LEVELS
    exp1_hold: Annotated[float, Range(0.0, 600.0, lo_open=True)] = 2.5
    exp1_settle: Duration = 1.0
    exp2_forces: Annotated[tuple[Force, ...], MaxLen(100)] = (10.0, 25.0, 40.0, 55.0, 70.0)
    transfer_forces: Annotated[tuple[Force, ...], MaxLen(100)] = (10.0, 25.0, 40.0, 55.0)
    cycles: Cycles = 4
    trials: Annotated[int, Range(1, 100)] = 3
    extra: Annotated[dict[Annotated[str, MaxLen(64)], Annotated[float, Range(-1.0e6, 1.0e6)]], MaxLen(64)] = field(
        default_factory=dict
    )
