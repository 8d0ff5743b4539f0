"""Motor thermal model of the sim backend (the "plant": what a real motor's sensors would read).

Two first-order nodes per joint, each driven by the joint's torque utilisation squared
(copper losses are proportional to current squared, current to torque)::

    T' = T + (Ta + rise_at_peak * (tau / tau_max)^2 - T) * dt / time_constant

for the winding (fast, hot) and the casing (slow, cooler). With `tau_max` the joint's torque
limit, a joint driven by two motors in parallel (ankles, waist roll/pitch) heats like one
motor carrying half the torque. Parameters are per motor class (`RobotDescription.
motor_classes`); the numbers are plausible assumptions for Unitree's 4010/5020/7520 motors, not
measurements: under bracing loads the 5020 joints that carry a large share of their small
torque limit (shoulder pitch, ankles) heat first, as reported for the G1.

The safety supervisor runs its own estimator (`safety.thermal`); it never reads this model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numpy.typing import NDArray

from hal.robot.description import NUM_JOINTS, RobotDescription
from hal.schema import MaxLen, Range

FloatArray = NDArray[np.float64]
TimeConstantS = Annotated[float, Range(0.0, 36_000.0, lo_open=True)]
"""A thermal time constant [s] (at most 10 h)."""
RiseC = Annotated[float, Range(0.0, 2000.0, lo_open=True)]
"""A steady-state temperature rise at the peak torque [deg C] (an extrapolation: ~400..750)."""


@dataclass(frozen=True, kw_only=True)
class MotorThermalClass:
    """Thermal parameters of one motor class."""

    winding_time_constant_s: TimeConstantS
    """Winding time constant [s]."""
    casing_time_constant_s: TimeConstantS
    """Casing time constant [s]."""
    winding_rise_at_peak_c: RiseC
    """Steady-state winding rise above ambient at the peak torque [deg C]."""
    casing_rise_at_peak_c: RiseC
    """Steady-state casing rise above ambient at the peak torque [deg C]."""


def _default_classes() -> dict[str, MotorThermalClass]:
    # Steady state at ~35 % of the peak torque sits just under the G1 limits (120 C winding,
    # 85 C casing) from a 30 C ambient: roughly a continuous rating of a third of the peak.
    small = {"winding_rise_at_peak_c": 750.0, "casing_rise_at_peak_c": 420.0}
    large = {"winding_rise_at_peak_c": 650.0, "casing_rise_at_peak_c": 380.0}
    return {
        "4010": MotorThermalClass(winding_time_constant_s=30.0, casing_time_constant_s=300.0, **small),
        "5020": MotorThermalClass(winding_time_constant_s=45.0, casing_time_constant_s=450.0, **small),
        "7520_14": MotorThermalClass(winding_time_constant_s=90.0, casing_time_constant_s=900.0, **large),
        "7520_22": MotorThermalClass(winding_time_constant_s=90.0, casing_time_constant_s=900.0, **large),
    }


@dataclass(frozen=True, kw_only=True)
class ThermalConfig:
    """Configuration of the sim's motor thermal model."""

    enabled: bool = True
    """False reports a constant ambient temperature (the previous behaviour)."""
    classes: Annotated[dict[str, MotorThermalClass], MaxLen(64)] = field(default_factory=_default_classes)
    """Parameters per motor class name (keys of the robot data's `motor_classes`)."""
    time_scale: Annotated[float, Range(0.0, 1000.0, lo_open=True)] = 1.0
    """Speeds up heating and cooling (tests: 10 runs the thermal transient 10x faster)."""
    quantise: bool = True
    """Report whole degrees, as the G1's int16 temperature fields do."""


class MotorThermalModel:
    """Casing and winding temperature of every joint's motor(s), motor order.

    Args:
        desc: robot description (motor class and torque limit per joint).
        config: thermal parameters.
        ambient: ambient temperature [deg C].
        dt: update period [s] (one PD tick).
    """

    def __init__(self, desc: RobotDescription, config: ThermalConfig, ambient: float, dt: float) -> None:
        missing = sorted({a.motor_class for a in desc.actuators} - set(config.classes))
        if missing:
            from hal.errors import ConfigError

            raise ConfigError(
                f"no thermal parameters for motor class(es) {missing}",
                key="thermal.classes",
                expected=f"entries for {sorted({a.motor_class for a in desc.actuators})}",
            )
        self.ambient = float(ambient)
        tau_c = np.empty((NUM_JOINTS, 2))
        rise = np.empty((NUM_JOINTS, 2))
        for i, a in enumerate(desc.actuators):
            c = config.classes[a.motor_class]
            tau_c[i] = (c.casing_time_constant_s, c.winding_time_constant_s)
            rise[i] = (c.casing_rise_at_peak_c, c.winding_rise_at_peak_c)
        self._k = np.minimum(dt * config.time_scale / tau_c, 1.0)
        """Per-tick blend factor dt / time_constant, (29, 2)."""
        self._dt = dt * config.time_scale
        self._rise = rise
        self._inv_effort_sq = 1.0 / desc.effort_limit**2
        self._extra = np.zeros((NUM_JOINTS, 2))
        self._extra_on = False
        self.temperature = np.full((NUM_JOINTS, 2), self.ambient)
        """Current temperatures [deg C], (29, 2): column 0 casing, column 1 winding."""

    def reset(self) -> None:
        self.temperature[:] = self.ambient
        self._extra[:] = 0.0
        self._extra_on = False

    def step(self, tau: FloatArray) -> None:
        """Advance one tick with joint torques `tau` [Nm] applied over it."""
        u2 = tau * tau * self._inv_effort_sq
        target = self._rise * u2[:, None]
        target += self.ambient
        target -= self.temperature
        target *= self._k
        self.temperature += target
        if self._extra_on:
            self.temperature += self._extra * self._dt

    def set_temperature(self, joint: int, casing: float | None = None, winding: float | None = None) -> None:
        """Overwrite a motor's temperatures [deg C] (fault injection)."""
        if casing is not None:
            self.temperature[joint, 0] = casing
        if winding is not None:
            self.temperature[joint, 1] = winding

    def heat(self, joint: int, casing_rate: float = 0.0, winding_rate: float = 0.0) -> None:
        """Add a constant extra heating rate [deg C/s] to a motor (0 clears it)."""
        self._extra[joint] = (casing_rate, winding_rate)
        self._extra_on = bool(self._extra.any())

    def reading(self, quantise: bool) -> FloatArray:
        """What the motor's sensors report [deg C], (29, 2)."""
        return np.rint(self.temperature) if quantise else self.temperature.copy()
