"""Basic watchdogs: non-finite state, stale state, tilt / body rate / joint velocity.

Thresholds come from `SafetyConfig` (defaults from SAFETY.md and Unitree's G1 checks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.types import JointCommand, RobotState
from safety.supervisor import OK, Level, Verdict
from shs_runtime.config import require


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """Watchdog thresholds."""

    stale_ticks: int = 4
    """Damp when no fresh state arrived for more than this many PD ticks (~20 ms)."""
    max_tilt: float = 1.0
    """Pelvis tilt from upright that counts as a fall [rad]."""
    max_gyro: float = 6.0
    """Body rate limit [rad/s]."""
    max_joint_velocity: float = 10.0
    """Joint speed limit [rad/s]."""
    quat_norm_tolerance: float = 0.05
    """Allowed deviation of |imu_quat| from 1."""

    def validate(self, source: str) -> None:
        require(self.stale_ticks >= 1, "must be >= 1", source=source, key="stale_ticks", found=self.stale_ticks)
        require(0 < self.max_tilt < np.pi, "must be in (0, pi)", source=source, key="max_tilt", found=self.max_tilt)
        require(self.max_gyro > 0, "must be > 0", source=source, key="max_gyro", found=self.max_gyro)
        require(self.max_joint_velocity > 0, "must be > 0", source=source, key="max_joint_velocity", found=self.max_joint_velocity)


def tilt_of(imu_quat: np.ndarray) -> float:
    """Angle between the pelvis z axis and world up [rad]."""
    w, x, y, z = (float(v) for v in imu_quat)
    n2 = w * w + x * x + y * y + z * z
    cos_tilt = 1.0 - 2.0 * (x * x + y * y) / n2 if n2 > 0 else -1.0
    return math.acos(min(1.0, max(-1.0, cos_tilt)))


class NonFiniteState:
    """NaN/Inf anywhere in the state, or a non-unit IMU quaternion -> damping."""

    name = "state_finite"

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg

    def check(self, state: RobotState, command: JointCommand | None, tick: int) -> Verdict:
        if not state.is_finite():
            bad = [k for k in ("q", "dq", "tau_est", "imu_quat", "imu_gyro", "imu_acc", "temperature") if not np.all(np.isfinite(getattr(state, k)))]
            return Verdict(Level.DAMP, f"non-finite state field(s) {bad}", {"fields": bad})
        norm = math.sqrt(float(state.imu_quat @ state.imu_quat))
        if abs(norm - 1.0) > self.cfg.quat_norm_tolerance:
            return Verdict(Level.DAMP, f"IMU quaternion norm {norm:.3f} is not 1", {"norm": norm})
        return OK

    def reset(self) -> None:
        pass


class StaleState:
    """The robot tick must advance; no fresh state for > `stale_ticks` PD ticks -> damping."""

    name = "state_fresh"

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self.reset()

    def check(self, state: RobotState, command: JointCommand | None, tick: int) -> Verdict:
        if self._last_tick is None or state.tick > self._last_tick:
            self._last_tick = state.tick
            self._stale = 0
            return OK
        self._stale += 1
        if self._stale > self.cfg.stale_ticks:
            return Verdict(
                Level.DAMP,
                f"no fresh state for {self._stale} ticks (robot tick {state.tick})",
                {"stale_ticks": self._stale, "robot_tick": state.tick},
            )
        return Verdict(Level.WARN, "state not fresh", {"stale_ticks": self._stale})

    def reset(self) -> None:
        self._last_tick: int | None = None
        self._stale = 0


class Motion:
    """Fall and runaway: tilt, body rate, joint velocity -> damping."""

    name = "motion"

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg

    def check(self, state: RobotState, command: JointCommand | None, tick: int) -> Verdict:
        tilt = tilt_of(state.imu_quat)
        if tilt > self.cfg.max_tilt:
            return Verdict(Level.DAMP, f"tilt {tilt:.2f} rad > {self.cfg.max_tilt}", {"tilt": tilt})
        rate = math.sqrt(float(state.imu_gyro @ state.imu_gyro))
        if rate > self.cfg.max_gyro:
            return Verdict(Level.DAMP, f"body rate {rate:.2f} rad/s > {self.cfg.max_gyro}", {"gyro": rate})
        j = int(np.argmax(np.abs(state.dq)))
        if abs(float(state.dq[j])) > self.cfg.max_joint_velocity:
            return Verdict(
                Level.DAMP,
                f"joint {j} speed {state.dq[j]:.1f} rad/s > {self.cfg.max_joint_velocity}",
                {"joint": j, "dq": float(state.dq[j])},
            )
        return OK

    def reset(self) -> None:
        pass


def default_watchdogs(cfg: SafetyConfig | None = None) -> list[NonFiniteState | StaleState | Motion]:
    cfg = cfg or SafetyConfig()
    return [NonFiniteState(cfg), StaleState(cfg), Motion(cfg)]
