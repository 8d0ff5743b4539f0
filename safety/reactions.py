"""Safe reactions that move: the soft stop (a blend to the hold pose) and the derate filter.

Damping and passive are single commands (`JointCommand.damping`, `JointCommand.passive`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hal.mathutil import smoothstep
from hal.types import JointCommand, JointTargets

FloatArray = NDArray[np.float64]


class SoftStop:
    """Blend from the command at entry to the hold targets; when braced, unbrace in order.

    Not braced: every joint blends to the hold over `blend_ticks`. Braced (the supporting hand
    leans on a surface), three phases, so the robot never loses its support before its centre
    of mass is back over the feet:

    1. `withdraw_ticks`: the working arm blends to the hold pose (the working hand lets go);
       every other joint keeps the entry command (still leaning on the supporting hand);
    2. `blend_ticks`: the legs and waist blend to the stand (the supporting arm keeps its
       entry command, so the support unloads as the body comes back);
    3. `withdraw_ticks`: the supporting arm blends to the hold pose.

    Args:
        start: the last command written before the soft stop.
        hold: the hold pose targets (pose, gains, feedforward) to end at.
        working: motor indices of the working arm.
        supporting: motor indices of the supporting arm.
        braced: unbrace in the three phases above.
        withdraw_ticks: arm phase length [PD ticks].
        blend_ticks: body phase length [PD ticks].
    """

    def __init__(
        self,
        start: JointCommand,
        hold: JointTargets,
        working: NDArray[np.intp],
        supporting: NDArray[np.intp],
        *,
        braced: bool,
        withdraw_ticks: int,
        blend_ticks: int,
    ) -> None:
        self.start = JointTargets(q=start.q, kp=start.kp, kd=start.kd, tau_ff=start.tau_ff)
        self.hold = hold
        self.braced = braced
        self.withdraw_ticks = withdraw_ticks
        self.blend_ticks = blend_ticks
        n = len(start.q)
        self._group = np.zeros(n, np.intp)  # 0 working arm, 1 body, 2 supporting arm
        self._group[:] = 1
        self._group[working] = 0
        self._group[supporting] = 2

    @property
    def total_ticks(self) -> int:
        return 2 * self.withdraw_ticks + self.blend_ticks if self.braced else self.blend_ticks

    def done(self, k: int) -> bool:
        return k >= self.total_ticks

    def at(self, k: int) -> JointTargets:
        """Targets `k` PD ticks after entry."""
        if self.braced:
            w, b = self.withdraw_ticks, self.blend_ticks
            a = np.array([smoothstep(k / w), smoothstep((k - w) / b), smoothstep((k - w - b) / w)])
        else:
            a = np.full(3, smoothstep(k / self.blend_ticks))
        alpha = a[self._group]
        s, h = self.start, self.hold
        return JointTargets(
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
