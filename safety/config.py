"""Safety thresholds: frozen dataclasses loaded from YAML and validated on load.

Defaults come from the project's SAFETY.md and Unitree's G1 termination checks; they are
starting configuration, not constants. `safety/default_safety.yaml` lists every key with its
default (a test keeps the two in sync). Load a file with `load_safety_config(path)`, or nest the
same keys under `runner.safety` in a `shs-run --config` file.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

from hal.schema import load_config, require


def _ordered(source: str, key: str, values: tuple[float, ...], strict: bool = True) -> None:
    ok = all(a < b if strict else a <= b for a, b in itertools.pairwise(values))
    require(ok, "thresholds must increase (warn < derate < stop)", source=source, key=key, found=values)


@dataclass(frozen=True, kw_only=True)
class StateLimits:
    """Freshness and plausibility of the state."""

    stale_ticks: int = 4
    """Damp when no fresh state arrived for more than this many PD ticks (4 x 5 ms = 20 ms)."""
    stale_warn_ticks: int = 2
    """Warn from this many consecutive PD ticks without a fresh state."""
    quat_norm_tolerance: float = 0.05
    """Allowed deviation of |imu_quat| from 1."""

    def validate(self, source: str) -> None:
        require(self.stale_ticks >= 1, "must be >= 1", source=source, key="stale_ticks", found=self.stale_ticks)
        require(
            1 <= self.stale_warn_ticks <= self.stale_ticks,
            "must be in [1, stale_ticks]",
            source=source,
            key="stale_warn_ticks",
            found=self.stale_warn_ticks,
        )
        require(
            0 < self.quat_norm_tolerance < 0.5,
            "must be in (0, 0.5)",
            source=source,
            key="quat_norm_tolerance",
            found=self.quat_norm_tolerance,
        )


@dataclass(frozen=True, kw_only=True)
class MotionLimits:
    """Falls and runaway motion (damping)."""

    max_tilt: float = 1.0
    """Pelvis tilt from upright [rad]."""
    max_gyro: float = 6.0
    """Body rate |gyro| [rad/s]."""
    max_joint_velocity: float = 10.0
    """Any joint speed [rad/s]."""
    min_pelvis_height: float = 0.55
    """Pelvis height above the mean sole from encoders + IMU [m] (the stand is ~0.76 m)."""

    def validate(self, source: str) -> None:
        require(0 < self.max_tilt < math.pi, "must be in (0, pi)", source=source, key="max_tilt", found=self.max_tilt)
        require(self.max_gyro > 0, "must be > 0", source=source, key="max_gyro", found=self.max_gyro)
        require(
            self.max_joint_velocity > 0,
            "must be > 0",
            source=source,
            key="max_joint_velocity",
            found=self.max_joint_velocity,
        )
        require(
            0 <= self.min_pelvis_height < 1.0,
            "must be in [0, 1) m (0 disables)",
            source=source,
            key="min_pelvis_height",
            found=self.min_pelvis_height,
        )


@dataclass(frozen=True, kw_only=True)
class JointLimitConfig:
    """Measured joint positions against the joint ranges."""

    warn_margin: float = 0.05
    """Warn when a joint is closer than this to its limit [rad]."""
    hard_tolerance: float = 0.03
    """Soft stop when a joint is beyond its limit by more than this [rad] (MuJoCo's soft
    constraints and encoder offsets let a pressed joint pass the limit by a few mrad)."""
    implausible: float = 0.5
    """Beyond the limit by more than this is not a position but a broken reading: damp [rad]."""

    def validate(self, source: str) -> None:
        require(self.warn_margin >= 0, "must be >= 0", source=source, key="warn_margin", found=self.warn_margin)
        _ordered(source, "hard_tolerance", (0.0, self.hard_tolerance, self.implausible), strict=False)


@dataclass(frozen=True, kw_only=True)
class TorqueLimits:
    """Torque utilisation |tau| / tau_max: per joint, and the paper's per-arm rho_r."""

    window_s: float = 0.5
    """Time constant of the exponential window over |tau| / tau_max [s]."""
    joint_warn: float = 0.70
    joint_derate: float = 0.80
    joint_stop: float = 0.95
    """Per-joint windowed utilisation thresholds (warn, derate, soft stop)."""
    arm_warn: float = 0.30
    arm_derate: float = 0.40
    arm_stop: float = 0.55
    """Per-arm rho_r = sqrt(mean_j u_j^4) thresholds (uniform u gives rho = u^2)."""
    hysteresis: float = 0.05
    """A level clears only when the quantity is this far below its threshold."""
    min_derate: float = 0.3
    """Derate scale at the soft-stop threshold (1 at the derate threshold, linear between)."""

    def validate(self, source: str) -> None:
        require(self.window_s > 0, "must be > 0", source=source, key="window_s", found=self.window_s)
        _ordered(source, "joint_warn", (0.0, self.joint_warn, self.joint_derate, self.joint_stop))
        _ordered(source, "arm_warn", (0.0, self.arm_warn, self.arm_derate, self.arm_stop))
        require(self.hysteresis >= 0, "must be >= 0", source=source, key="hysteresis", found=self.hysteresis)
        require(0 < self.min_derate <= 1, "must be in (0, 1]", source=source, key="min_derate", found=self.min_derate)


@dataclass(frozen=True, kw_only=True)
class MotorThermalParams:
    """The supervisor's winding heat model for one motor class (an estimate, not the plant)."""

    time_constant_s: float
    """Winding time constant [s]."""
    rise_at_peak_c: float
    """Steady-state winding rise above ambient at the joint's peak torque [deg C]."""

    def validate(self, source: str) -> None:
        require(
            self.time_constant_s > 0, "must be > 0", source=source, key="time_constant_s", found=self.time_constant_s
        )
        require(self.rise_at_peak_c > 0, "must be > 0", source=source, key="rise_at_peak_c", found=self.rise_at_peak_c)


def _default_thermal_model() -> dict[str, MotorThermalParams]:
    return {
        "4010": MotorThermalParams(time_constant_s=30.0, rise_at_peak_c=750.0),
        "5020": MotorThermalParams(time_constant_s=45.0, rise_at_peak_c=750.0),
        "7520_14": MotorThermalParams(time_constant_s=90.0, rise_at_peak_c=650.0),
        "7520_22": MotorThermalParams(time_constant_s=90.0, rise_at_peak_c=650.0),
    }


@dataclass(frozen=True, kw_only=True)
class ThermalLimits:
    """Motor temperatures, measured (casing, winding) and predicted (winding heat model)."""

    winding_warn: float = 85.0
    winding_derate: float = 100.0
    winding_passive: float = 120.0
    """Measured winding thresholds [deg C] (Unitree: passive above 120)."""
    casing_warn: float = 60.0
    casing_derate: float = 70.0
    casing_passive: float = 85.0
    """Measured casing thresholds [deg C] (Unitree: passive above 85)."""
    hysteresis: float = 5.0
    """A temperature level clears only this far below its threshold [deg C]."""
    plausible_range: tuple[float, float] = (-40.0, 200.0)
    """Readings outside are broken sensors: damp [deg C]."""
    min_derate: float = 0.3
    """Derate scale at the passive threshold (and the floor of the predicted derate)."""
    predict: bool = True
    """Run the heat model and derate before a motor trips."""
    horizon_s: float = 30.0
    """Prediction horizon [s]: derate when the winding would pass `winding_passive` within it."""
    load_window_s: float = 2.0
    """Time constant of the window over (tau / tau_max)^2 the prediction assumes persists [s]."""
    ambient_c: float = 30.0
    """Ambient temperature the model cools towards [deg C]."""
    observer_time_constant_s: float = 5.0
    """How fast the model state is pulled to the (quantised) measured winding temperature [s]."""
    model: dict[str, MotorThermalParams] = field(default_factory=_default_thermal_model)
    """Heat model per motor class."""

    def validate(self, source: str) -> None:
        _ordered(source, "winding_warn", (self.winding_warn, self.winding_derate, self.winding_passive))
        _ordered(source, "casing_warn", (self.casing_warn, self.casing_derate, self.casing_passive))
        require(self.hysteresis >= 0, "must be >= 0", source=source, key="hysteresis", found=self.hysteresis)
        _ordered(source, "plausible_range", self.plausible_range)
        require(0 < self.min_derate <= 1, "must be in (0, 1]", source=source, key="min_derate", found=self.min_derate)
        for k in ("horizon_s", "load_window_s", "observer_time_constant_s"):
            require(getattr(self, k) > 0, "must be > 0", source=source, key=k, found=getattr(self, k))
        for name, p in self.model.items():
            p.validate(f"{source}: model.{name}")


@dataclass(frozen=True, kw_only=True)
class TimingLimits:
    """Controller overruns and target expiry."""

    controller_budget_s: float = 0.020
    """A controller step that takes longer than this is an overrun [s]."""
    overrun_limit: int = 3
    """K: this many controller overruns in a row -> soft stop."""
    loop_overrun_limit: int = 10
    """This many late PD ticks in a row (wall clock) -> soft stop."""
    target_expiry_periods: float = 2.5
    """Targets expire (-> damping) after this many control periods without a new one (~2 policy
    periods; 2.5 = 50 ms at 50 Hz, so an overrunning controller that still delivers within
    30 ms is handled by the overrun count, and only a stalled or dead one expires)."""

    def validate(self, source: str) -> None:
        require(
            self.controller_budget_s > 0,
            "must be > 0",
            source=source,
            key="controller_budget_s",
            found=self.controller_budget_s,
        )
        require(self.overrun_limit >= 1, "must be >= 1", source=source, key="overrun_limit", found=self.overrun_limit)
        require(
            self.loop_overrun_limit >= 1,
            "must be >= 1",
            source=source,
            key="loop_overrun_limit",
            found=self.loop_overrun_limit,
        )
        require(
            self.target_expiry_periods >= 1,
            "must be >= 1",
            source=source,
            key="target_expiry_periods",
            found=self.target_expiry_periods,
        )


@dataclass(frozen=True, kw_only=True)
class PowerLimits:
    """Motor error bits and battery (where the backend reports them)."""

    motor_error_passive_mask: int = 0x280
    """Error bits that switch the motors off (reported: 0x200 winding, 0x80 casing overheat)."""
    motor_error_ignore_mask: int = 0
    """Error bits that are only reported; any other bit -> soft stop."""
    battery_warn: float = 0.25
    battery_stop: float = 0.20
    battery_damp: float = 0.10
    """Battery state of charge thresholds [0..1] (warn, soft stop, damp)."""

    def validate(self, source: str) -> None:
        for k in ("motor_error_passive_mask", "motor_error_ignore_mask"):
            v = getattr(self, k)
            require(0 <= v < 2**32, "must be a 32-bit mask", source=source, key=k, found=v)
        _ordered(source, "battery_warn", (0.0, self.battery_damp, self.battery_stop, self.battery_warn), strict=False)
        require(self.battery_warn <= 1, "must be <= 1", source=source, key="battery_warn", found=self.battery_warn)


@dataclass(frozen=True, kw_only=True)
class ReactionConfig:
    """How the safe reactions move."""

    release_duration_s: float = 6.0
    """Soft stop from ACTIVE, when the fault is not the controller's own (overruns, expired or
    rejected targets): the controller keeps running, first with the working-hand force command
    ramping to zero (`release_ramp_s`), then without a task command (its contract: no task ->
    let go and return to standing), until its targets are back near the hold pose, for at most
    this long; then the runner blends to the hold. 0 disables it [s]."""
    release_ramp_s: float = 1.0
    """Release: the force command ramps to zero over this time [s]."""
    release_tolerance: float = 0.2
    """The release ends when every target is this close to the hold pose [rad]."""
    soft_stop_duration_s: float = 2.0
    """Soft stop: blend from the last command to the hold pose over this time [s]."""
    withdraw_duration_s: float = 1.0
    """Soft stop when braced: withdraw the working arm first, over this time [s]."""
    braced_tolerance: float = 0.15
    """The supporting arm counts as braced when a joint is this far from the hold pose [rad]."""
    derate_rate: float = 0.5
    """The derate scale changes by at most this much per second [1/s] (no torque step)."""

    def validate(self, source: str) -> None:
        require(
            self.release_duration_s >= 0,
            "must be >= 0",
            source=source,
            key="release_duration_s",
            found=self.release_duration_s,
        )
        for k in ("soft_stop_duration_s", "withdraw_duration_s", "derate_rate", "release_ramp_s"):
            require(getattr(self, k) > 0, "must be > 0", source=source, key=k, found=getattr(self, k))
        require(
            self.braced_tolerance > 0, "must be > 0", source=source, key="braced_tolerance", found=self.braced_tolerance
        )


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """Every safety threshold, by watchdog."""

    state: StateLimits = field(default_factory=StateLimits)
    motion: MotionLimits = field(default_factory=MotionLimits)
    joint_limits: JointLimitConfig = field(default_factory=JointLimitConfig)
    torque: TorqueLimits = field(default_factory=TorqueLimits)
    thermal: ThermalLimits = field(default_factory=ThermalLimits)
    timing: TimingLimits = field(default_factory=TimingLimits)
    power: PowerLimits = field(default_factory=PowerLimits)
    reactions: ReactionConfig = field(default_factory=ReactionConfig)
    max_events: int = 10000
    """Events kept per run (later ones are counted, not stored)."""

    def validate(self, source: str) -> None:
        require(self.max_events >= 10, "must be >= 10", source=source, key="max_events", found=self.max_events)


DEFAULT_YAML = Path(__file__).with_name("default_safety.yaml")
"""The shipped file with every key at its default."""


def load_safety_config(path: str | Path) -> SafetyConfig:
    """Load and validate a safety YAML file (an empty file gives the defaults).

    Raises:
        ConfigError: naming the file and the dotted key of the first bad value.
    """
    return load_config(SafetyConfig, path)
