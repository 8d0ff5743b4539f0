"""Surface geometry in the task-aligned heading frame {H}: what a controller is told at activation.

One type for the task and support surfaces, whether the numbers were measured by the robot
touching them (`method: touch`, `shs-calibrate`) or, in the simulation only, taken from the
scene (`method: nominal`). A measured plane carries its evidence: the contact points, the fit
residuals, the repeatability, the peak contact force.

Stored as YAML (`SurfaceCalibration.save` / `load_calibration`) through the project's schema
layer; `check_calibration` is what a run asks of a file before it trusts it (valid, fresh,
measured at the stance the robot is in now).
"""

from __future__ import annotations

import datetime as dt
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.robot.description import Side
from hal.schema import Annotated, MaxLen, Range, from_dict, load_yaml, require

FloatArray = NDArray[np.float64]
UnitComponent = Annotated[float, Range(-1.0, 1.0)]
Vec3 = tuple[UnitComponent, UnitComponent, UnitComponent]
HCoord = Annotated[float, Range(-5.0, 5.0)]
"""A coordinate in {H} [m] (the hands reach within a few metres of the origin)."""
Point3 = tuple[HCoord, HCoord, HCoord]
Residual = Annotated[float, Range(-0.5, 0.5)]
"""A point's signed distance from its fitted plane [m]."""
Angle = Annotated[float, Range(-math.pi, math.pi)]

SCHEMA_VERSION = 1
UNIT_TOLERANCE = 1e-3
"""How far |n| may be from 1 for a surface normal."""
MIN_POINTS = 3
"""A measured plane needs at least this many contact points."""


@dataclass(frozen=True, kw_only=True)
class SurfacePlane:
    """A planar surface ``{p : n . p + d = 0}`` in {H}, with the evidence when it was measured.

    ``n`` is its outward unit normal (pointing towards the robot) and ``d`` the distance from
    the {H} origin to the plane (d-hat, positive with the origin in front of the surface).
    """

    normal_H: Vec3
    """Outward unit normal in {H}."""
    distance_m: Annotated[float, Range(0.0, 5.0, lo_open=True)]
    """d-hat: distance from the {H} origin to the plane, along the normal [m]."""
    points_H: Annotated[tuple[Point3, ...], MaxLen(64)] = ()
    """Measured contact points on the surface, {H} [m] (empty for a nominal plane)."""
    residuals_m: Annotated[tuple[Residual, ...], MaxLen(64)] = ()
    """Signed distance of each contact point from the fitted plane [m]."""
    rms_m: Annotated[float, Range(0.0, 0.5)] = 0.0
    """RMS of the residuals [m]."""
    repeatability_m: Annotated[float, Range(0.0, 0.5)] = 0.0
    """Distance along the normal between repeated touches of the same point [m]."""
    spread_m: Annotated[float, Range(0.0, 5.0)] = 0.0
    """Smallest extent of the contact points in the plane (how well they pin the normal) [m]."""
    peak_force_n: Annotated[float, Range(0.0, 1000.0)] = 0.0
    """Largest contact force while measuring [N]."""
    duration_s: Annotated[float, Range(0.0, 3600.0)] = 0.0
    """Time the measurement of this surface took [s]."""
    hand: Side | None = None
    """The hand that touched it."""
    _n: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = np.array(self.normal_H, dtype=np.float64)
        n.flags.writeable = False
        object.__setattr__(self, "_n", n)

    def validate(self, source: str) -> None:
        norm = float(np.linalg.norm(self._n))
        require(
            abs(norm - 1.0) < UNIT_TOLERANCE,
            "must be a unit vector",
            source=source,
            key="normal_H",
            expected="|n| = 1",
            found=self.normal_H,
        )
        require(
            len(self.residuals_m) in (0, len(self.points_H)),
            "needs one residual per contact point",
            source=source,
            key="residuals_m",
            expected=len(self.points_H),
            found=len(self.residuals_m),
        )

    @property
    def n(self) -> FloatArray:
        """The normal as a read-only array."""
        return self._n

    @property
    def distance(self) -> float:
        """d-hat [m] (short for `distance_m` in the controllers' formulas)."""
        return self.distance_m

    @property
    def measured(self) -> bool:
        return bool(self.points_H)

    def gap(self, p_H: FloatArray, radius: float = 0.0) -> float:
        """Signed distance of a sphere (centre `p_H` [m], `radius` [m]) in front of the plane [m]."""
        return float(self._n @ p_H + self.distance_m - radius)


@dataclass(frozen=True, kw_only=True)
class Stance:
    """Where the robot stood when {H} was latched for a measurement.

    {H} is re-latched at every activation from the feet and the IMU heading, so a calibration
    holds only while the robot stands as it did: the same heading (IMU yaw) and the same feet
    (left sole relative to the right, from the encoders). Proprioception can not see the whole
    robot carried sideways with the same feet and heading: that is what the age check is for.
    In the sim the placement is known and stored as well.
    """

    heading_rad: Angle
    """IMU heading (yaw of the pelvis) at the latch [rad]."""
    feet_offset_m: Point3
    """Left sole origin minus right sole origin, in {H} [m]."""
    feet_yaw_rad: Angle
    """Heading of the left sole relative to the right [rad]."""
    sim_base_xy: tuple[Annotated[float, Range(-100.0, 100.0)], Annotated[float, Range(-100.0, 100.0)]] | None = None
    """Sim only: the configured foot-midpoint placement [m]."""
    sim_yaw_rad: Angle | None = None
    """Sim only: the configured initial heading [rad]."""


@dataclass(frozen=True, kw_only=True)
class StanceTolerance:
    """How far the stance may differ from the calibration's before a run refuses it."""

    heading_rad: Annotated[float, Range(0.0, 0.5, lo_open=True)] = 0.0524  # 3 deg
    """IMU heading change [rad] (it also bounds the IMU's yaw drift between the two)."""
    feet_offset_m: Annotated[float, Range(0.0, 0.5, lo_open=True)] = 0.015
    """Change of the left-to-right sole offset [m]."""
    feet_yaw_rad: Annotated[float, Range(0.0, 0.5, lo_open=True)] = 0.0524  # 3 deg
    sim_placement_m: Annotated[float, Range(0.0, 0.5, lo_open=True)] = 0.002
    """Sim: change of the configured placement [m] (a different placement is a different {H})."""


@dataclass(frozen=True, kw_only=True)
class Freshness:
    """When a stored calibration is too old to trust without a warning, and to trust at all."""

    warn_after_s: Annotated[float, Range(0.0, 1.0e7, lo_open=True)] = 3600.0
    """Warn when the calibration is older than this [s]."""
    refuse_after_s: Annotated[float, Range(0.0, 1.0e8, lo_open=True)] = 8 * 3600.0
    """On the robot, refuse a calibration older than this [s] (the sim only warns)."""
    max_rms_m: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.002
    """Refuse a measured plane whose fit RMS is larger [m]."""
    max_repeatability_m: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.003
    """Refuse a measured plane whose repeated touches differ by more [m]."""
    min_distance_m: Annotated[float, Range(0.0, 5.0)] = 0.2
    """Plausible d-hat: a surface this close to the feet can not be braced on [m]."""
    max_distance_m: Annotated[float, Range(0.0, 5.0, lo_open=True)] = 1.2
    """Plausible d-hat: the G1's hands do not reach farther [m]."""
    stance: StanceTolerance = field(default_factory=StanceTolerance)


@dataclass(frozen=True, kw_only=True)
class SurfaceCalibration:
    """The support surface (always) and the task surface (when the task pushes on one), in {H}.

    As stored by `shs-calibrate` (these are the YAML keys), or built from nominal geometry.
    """

    support_surface: SurfacePlane | None = None
    """The surface the supporting hand braces on (the policies observe its n_S and d-hat)."""
    task_surface: SurfacePlane | None = None
    """The surface the working hand pushes on."""
    schema_version: Annotated[int, Range(1, 1)] = SCHEMA_VERSION
    method: Literal["touch", "nominal"] = "nominal"
    """touch: measured by the robot (`shs-calibrate`); nominal: given geometry (sim scene)."""
    created_utc: Annotated[str, MaxLen(40)] = ""
    """When it was measured (ISO 8601, UTC)."""
    robot_id: Annotated[str, MaxLen(64)] = ""
    backend: Literal["sim", "g1", ""] = ""
    """Where it was measured."""
    working_side: Side = "right"
    stance: Stance | None = None
    """Where the robot stood (None for a nominal calibration)."""

    def validate(self, source: str) -> None:
        require(
            self.support_surface is not None or self.task_surface is not None,
            "needs at least one surface",
            source=source,
            key="support_surface",
            expected="support_surface and/or task_surface",
            found="none",
        )
        for plane in (self.support_surface, self.task_surface):
            if plane is not None:
                plane.validate(source)
        if self.created_utc:
            require(
                _parse_time(self.created_utc) is not None,
                "is not an ISO 8601 time",
                source=source,
                key="created_utc",
                expected="e.g. 2026-12-15T06:20:00+00:00",
                found=self.created_utc,
            )

    @property
    def support(self) -> SurfacePlane:
        """The support surface (a controller that braces needs it)."""
        return self.plane("support")

    def plane(self, which: Literal["task", "support"]) -> SurfacePlane:
        plane = self.support_surface if which == "support" else self.task_surface
        if plane is None:
            raise ValueError(f"this calibration has no {which} surface")
        return plane

    def gap(self, which: Literal["task", "support"], p_H: FloatArray, radius: float = 0.0) -> float:
        """Signed distance of a sphere in front of the task or support surface [m]."""
        return self.plane(which).gap(p_H, radius)

    def age_s(self, now: dt.datetime | None = None) -> float | None:
        """Seconds since it was measured (None when it carries no time)."""
        t = _parse_time(self.created_utc)
        if t is None:
            return None
        return ((now or dt.datetime.now(dt.UTC)) - t).total_seconds()

    def as_dict(self) -> dict[str, Any]:
        """The YAML document (plain types; `load_calibration` reads it back exactly)."""
        d = asdict(self)
        for key in ("support_surface", "task_surface"):
            if d[key] is not None:
                d[key].pop("_n", None)
        return _plain(d)

    def save(self, path: str | Path) -> None:
        """Write atomically (a temporary file renamed over `path`): never a half-written file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = "# SHS surface calibration (shs-calibrate); frame {H}, SI units\n" + yaml.safe_dump(
            self.as_dict(), sort_keys=False
        )
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def load_calibration(path: str | Path) -> SurfaceCalibration:
    """Read and validate a calibration file.

    Raises:
        ConfigError: unreadable, malformed or invalid, naming the file and the key.
    """
    source = str(path)
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(
            "a calibration file is a mapping",
            source=source,
            key="(top level)",
            expected="task_surface, support_surface, ...",
            found=type(data).__name__,
        )
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(
            "unsupported calibration schema version",
            source=source,
            key="schema_version",
            expected=SCHEMA_VERSION,
            found=version,
        )
    return from_dict(SurfaceCalibration, data, source=source)


def check_calibration(
    cal: SurfaceCalibration,
    *,
    source: str,
    needs_task: bool,
    backend: str,
    limits: Freshness | None = None,
    now: dt.datetime | None = None,
) -> list[str]:
    """What a run asks of a calibration before it starts: measured, plausible, fresh enough.

    Returns the warnings (e.g. older than `warn_after_s`). The stance is checked at activation
    (`check_stance`), when the robot stands.

    Raises:
        ConfigError: naming `source` and the key, with expected and found.
    """
    lim = limits or Freshness()
    warnings: list[str] = []
    if cal.support_surface is None:
        raise ConfigError(
            "the task braces on a support surface; this calibration has none",
            source=source,
            key="support_surface",
            expected="a measured support surface",
            found="absent",
        )
    if needs_task and cal.task_surface is None:
        raise ConfigError(
            "the task needs a task surface; this calibration has only the support surface",
            source=source,
            key="task_surface",
            expected="a measured task surface",
            found="absent",
        )
    for key in ("support_surface", "task_surface"):
        plane: SurfacePlane | None = getattr(cal, key)
        if plane is None:
            continue
        d = plane.distance_m
        require(
            lim.min_distance_m <= d <= lim.max_distance_m,
            "implausible surface distance",
            source=source,
            key=f"{key}.distance_m",
            expected=f"{lim.min_distance_m}..{lim.max_distance_m} m",
            found=d,
        )
        if cal.method != "touch":
            continue
        require(
            len(plane.points_H) >= MIN_POINTS,
            "too few contact points for a plane",
            source=source,
            key=f"{key}.points_H",
            expected=f">= {MIN_POINTS}",
            found=len(plane.points_H),
        )
        require(
            plane.rms_m <= lim.max_rms_m,
            "plane fit residual too large",
            source=source,
            key=f"{key}.rms_m",
            expected=f"<= {lim.max_rms_m} m",
            found=plane.rms_m,
        )
        require(
            plane.repeatability_m <= lim.max_repeatability_m,
            "repeated touches disagree",
            source=source,
            key=f"{key}.repeatability_m",
            expected=f"<= {lim.max_repeatability_m} m",
            found=plane.repeatability_m,
        )
    if backend == "g1" and cal.backend != "g1":
        raise ConfigError(
            "this calibration was not measured on the robot",
            source=source,
            key="backend",
            expected="g1 (shs-calibrate --backend g1)",
            found=cal.backend or cal.method,
        )
    if cal.method == "touch":
        age = cal.age_s(now)
        if age is None:
            raise ConfigError(
                "a measured calibration needs its time",
                source=source,
                key="created_utc",
                expected="an ISO 8601 time",
                found=cal.created_utc,
            )
        if backend == "g1" and age > lim.refuse_after_s:
            raise ConfigError(
                "calibration too old: measure again with shs-calibrate",
                source=source,
                key="created_utc",
                expected=f"younger than {lim.refuse_after_s:.0f} s",
                found=f"{age:.0f} s old",
            )
        if age > lim.warn_after_s:
            warnings.append(
                f"{source}: calibration is {age / 3600:.1f} h old (warn after {lim.warn_after_s / 3600:.1f} h)"
            )
        if age < -60.0:
            raise ConfigError(
                "calibration time is in the future",
                source=source,
                key="created_utc",
                expected="a past time",
                found=cal.created_utc,
            )
    return warnings


def stance_change(then: Stance, now: Stance, tol: StanceTolerance | None = None) -> str | None:
    """Why `now` is not the stance `then` was measured at (None: the same, within `tol`)."""
    t = tol or StanceTolerance()
    dyaw = _wrap(now.heading_rad - then.heading_rad)
    if abs(dyaw) > t.heading_rad:
        return f"heading changed by {math.degrees(dyaw):.1f} deg (tolerance {math.degrees(t.heading_rad):.1f})"
    df = float(np.linalg.norm(np.subtract(now.feet_offset_m, then.feet_offset_m)))
    if df > t.feet_offset_m:
        return f"feet moved by {df * 1000:.0f} mm relative to each other (tolerance {t.feet_offset_m * 1000:.0f})"
    dfy = _wrap(now.feet_yaw_rad - then.feet_yaw_rad)
    if abs(dfy) > t.feet_yaw_rad:
        return f"feet turned by {math.degrees(dfy):.1f} deg relative to each other"
    if then.sim_base_xy is not None and now.sim_base_xy is not None:
        dp = float(np.linalg.norm(np.subtract(now.sim_base_xy, then.sim_base_xy)))
        dy = abs(_wrap((now.sim_yaw_rad or 0.0) - (then.sim_yaw_rad or 0.0)))
        if dp > t.sim_placement_m or dy > t.heading_rad:
            return f"the sim places the robot elsewhere ({dp * 1000:.0f} mm, {math.degrees(dy):.1f} deg away)"
    return None


def check_stance(cal: SurfaceCalibration, now: Stance, *, source: str, tol: StanceTolerance | None = None) -> None:
    """Refuse a measured calibration when the robot does not stand as it did.

    Raises:
        ConfigError: naming `stance` and why.
    """
    if cal.stance is None:
        return
    why = stance_change(cal.stance, now, tol)
    if why is not None:
        raise ConfigError(
            f"the robot's stance changed since the calibration: {why}; calibrate again",
            source=source,
            key="stance",
            expected="the stance of the calibration",
            found=why,
        )


def utc_now() -> str:
    """Now, as stored in `created_utc`."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _parse_time(text: str) -> dt.datetime | None:
    try:
        t = dt.datetime.fromisoformat(text)
    except (TypeError, ValueError):
        return None
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.UTC)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _plain(x: Any) -> Any:
    """Tuples -> lists and numpy scalars -> floats, for YAML."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x
