"""The command sanitiser: every target passes here before it reaches a motor.

- Non-finite targets are rejected as a whole (`command` returns None; the runner damps): a
  NaN is never clipped into a number (`np.clip(nan)` is nan, and a clipped NaN in a G1
  LowCmd is undefined behaviour of the motor driver).
- Position targets are clamped to the joint limits minus a margin, and their change per PD
  tick is capped (a jumping action becomes a ramp).
- Velocity targets are clamped to the joint velocity limits, feedforward to the effort limits,
  gains to [0, max] (max: a multiple of the reference gains).

Property tests (tests/safety/test_command_sanitiser.py) check: any input -> None or a finite
command within every bound, and rate-limited against the previous one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hal.robot.description import RobotDescription
from hal.types import JointCommand, JointTargets, RobotState

FloatArray = NDArray[np.float64]


class CommandSanitiser:
    """Checks, clamps and rate-limits joint targets into a `JointCommand`.

    Args:
        desc: robot description (limits, reference gains).
        limit_margin: targets stay this far inside the joint limits [rad].
        max_step: cap on the change of a position target per PD tick [rad].
        max_gain_scale: kp and kd are capped at this multiple of the reference gains.
        damping_kd: kd of the damping command [Nm s/rad].
    """

    def __init__(
        self,
        desc: RobotDescription,
        *,
        limit_margin: float = 0.02,
        max_step: float = 0.05,
        max_gain_scale: float = 25.0,
        damping_kd: float = 5.0,
    ) -> None:
        self.lower = desc.q_lower + limit_margin
        self.upper = desc.q_upper - limit_margin
        self.effort = desc.effort_limit
        self.velocity = desc.velocity_limit
        self.max_kp = desc.reference_kp * max_gain_scale
        self.max_kd = desc.reference_kd * max_gain_scale
        self.max_step = max_step
        self.damping_kd = damping_kd
        self._last_q: FloatArray | None = None
        self._last: tuple[JointTargets, JointCommand] | None = None

    def reset(self, q: FloatArray | None = None) -> None:
        """Forget the previous command; with `q` [rad], rate-limit the next one from there."""
        self._last = None
        self._last_q = None if q is None else np.clip(np.where(np.isfinite(q), q, 0.0), self.lower, self.upper)

    @property
    def last_q(self) -> FloatArray | None:
        """The last position targets written [rad] (None after a reset without a pose)."""
        return self._last_q

    def command(self, targets: JointTargets) -> JointCommand | None:
        """The command for `targets`, or None if they are not finite (rejected as a whole)."""
        if self._last is not None and self._last[0] is targets:
            # Same targets object as last tick and already reached (not rate-limited): reuse.
            return self._last[1]
        if not targets.is_finite():
            return None
        q_goal = np.clip(targets.q, self.lower, self.upper)
        q = q_goal
        if self._last_q is not None:
            step = q_goal - self._last_q
            if float(np.abs(step).max()) > self.max_step:
                q = self._last_q + np.clip(step, -self.max_step, self.max_step)
        self._last_q = q
        cmd = JointCommand(
            q=q,
            dq=np.clip(targets.dq, -self.velocity, self.velocity),
            kp=np.clip(targets.kp, 0.0, self.max_kp),
            kd=np.clip(targets.kd, 0.0, self.max_kd),
            tau_ff=np.clip(targets.tau_ff, -self.effort, self.effort),
        )
        self._last = (targets, cmd) if q is q_goal else None
        return cmd

    def damping(self, state: RobotState) -> JointCommand:
        """kp = 0, kd > 0, tau = 0 (q only informs the log); forgets the previous command."""
        self._last_q = None
        self._last = None
        return JointCommand.damping(state.q, self.damping_kd)
