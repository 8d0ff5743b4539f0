"""Safe reactions that move: the soft stop (a blend to the hold pose) and the derate filter.

Damping and passive are single commands (`JointCommand.damping`, `JointCommand.passive`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hal.types import JointCommand

FloatArray = NDArray[np.float64]


def smoothstep(x: float) -> float:
    """Quintic 0->1 blend with zero velocity and acceleration at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


@dataclass(frozen=True, slots=True)
class Gains:
    """Joint-space PD targets, motor order."""

    q: FloatArray
    """Position targets [rad]."""
    kp: FloatArray
    """Stiffness [Nm/rad]."""
    kd: FloatArray
    """Damping [Nm s/rad]."""
    tau_ff: FloatArray
    """Feedforward [Nm]."""


class SoftStop:
    """Blend from the command at entry to the hold targets; working arm first when braced.

    Phase 1 (braced only, `withdraw_ticks`): the working arm's joints blend to the hold pose
    while every other joint keeps the entry command (the supporting hand keeps bracing while
    the working hand lets go). Phase 2 (`blend_ticks`): every other joint blends to the hold.

    Args:
        start: the last command written before the soft stop.
        hold: the hold pose targets (pose, gains, feedforward) to end at.
        working: motor indices of the working arm.
        braced: withdraw the working arm first.
        withdraw_ticks: phase 1 length [PD ticks].
        blend_ticks: phase 2 length [PD ticks].
    """

    def __init__(
        self,
        start: JointCommand,
        hold: Gains,
        working: NDArray[np.intp],
        *,
        braced: bool,
        withdraw_ticks: int,
        blend_ticks: int,
    ) -> None:
        self.start = Gains(
            q=np.array(start.q), kp=np.array(start.kp), kd=np.array(start.kd), tau_ff=np.array(start.tau_ff)
        )
        self.hold = hold
        self.braced = braced
        self.withdraw_ticks = withdraw_ticks if braced else 0
        self.blend_ticks = blend_ticks
        self._arm = np.zeros(len(start.q), bool)
        self._arm[working] = True

    @property
    def total_ticks(self) -> int:
        return self.withdraw_ticks + self.blend_ticks

    def done(self, k: int) -> bool:
        return k >= self.total_ticks

    def at(self, k: int) -> Gains:
        """Targets `k` PD ticks after entry."""
        if self.withdraw_ticks:
            a_arm = smoothstep(k / self.withdraw_ticks)
            a_rest = smoothstep((k - self.withdraw_ticks) / self.blend_ticks)
        else:
            a_arm = a_rest = smoothstep(k / self.blend_ticks)
        alpha = np.where(self._arm, a_arm, a_rest)
        s, h = self.start, self.hold
        return Gains(
            q=s.q + alpha * (h.q - s.q),
            kp=s.kp + alpha * (h.kp - s.kp),
            kd=s.kd + alpha * (h.kd - s.kd),
            tau_ff=s.tau_ff + alpha * (h.tau_ff - s.tau_ff),
        )


class DerateFilter:
    """The applied derate scale: follows the supervisor's latched scale at a bounded rate.

    Args:
        rate: largest change per second [1/s].
        dt: PD tick [s].
    """

    def __init__(self, rate: float, dt: float) -> None:
        self._step = rate * dt
        self.scale = 1.0

    def reset(self) -> None:
        self.scale = 1.0

    def update(self, target: float) -> float:
        d = target - self.scale
        if d > self._step:
            d = self._step
        elif d < -self._step:
            d = -self._step
        self.scale += d
        return self.scale
