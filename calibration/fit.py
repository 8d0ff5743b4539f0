"""Least-squares plane fit of touch points, and the checks a fit must pass before it is stored."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numpy.typing import NDArray

from calibration.surfaces import MIN_POINTS, SurfacePlane
from hal.robot.description import Side
from hal.schema import Range

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class FitLimits:
    """What a fit must meet to be accepted."""

    max_rms_m: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.0015
    """RMS of the residuals [m]."""
    max_residual_m: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.003
    """Largest single residual [m] (a touch on something else stands out here)."""
    max_repeatability_m: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.002
    """Repeated touches of one point may differ this much along the normal [m]."""
    min_spread_m: Annotated[float, Range(0.0, 1.0)] = 0.04
    """The points must span at least this in both in-plane directions [m]."""
    max_normal_deviation_rad: Annotated[float, Range(0.0, 1.6, lo_open=True)] = 0.35
    """The fitted normal may differ this much from the expected one (20 deg) [rad]."""


@dataclass(frozen=True)
class Touch:
    """One touch: where the hand's contact sphere stopped, and how hard it pressed."""

    centre_H: FloatArray
    """Contact-sphere centre at contact, {H} [m] (FK from the encoders and IMU)."""
    radius: float
    """Contact-sphere radius [m]."""
    point: int
    """Index of the touch pattern point (a repeated touch has an earlier touch's index)."""
    force_n: float
    """Normal contact force estimate when it stopped [N]."""
    peak_force_n: float
    """Largest normal force estimate during the touch [N]."""
    travel_m: float
    """How far along the approach the contact came [m]."""
    source: str = "joints"
    """What detected it: "joints" (torque residual) or "wrench" (wrist F/T)."""


@dataclass(frozen=True)
class PlaneFit:
    """A fitted plane and whether it passed its checks."""

    plane: SurfacePlane
    problems: list[str] = field(default_factory=list)
    max_residual_m: float = 0.0
    normal_deviation_rad: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.problems


def fit_plane(
    touches: list[Touch],
    expected_normal: FloatArray,
    *,
    hand: Side,
    duration_s: float = 0.0,
    limits: FitLimits | None = None,
) -> PlaneFit:
    """Fit ``n . p + d = 0`` to the touches' contact points, oriented like `expected_normal`.

    The plane is fitted through the sphere centres (a plane offset by the radius along the
    normal, whatever the tilt), then moved by the radius onto the surface; the contact points
    reported are the centres minus radius x the fitted normal.
    """
    lim = limits or FitLimits()
    problems: list[str] = []
    if len(touches) < MIN_POINTS:
        raise ValueError(f"need >= {MIN_POINTS} touches, got {len(touches)}")
    c = np.array([t.centre_H for t in touches], dtype=float)
    r = float(np.mean([t.radius for t in touches]))
    mean = c.mean(axis=0)
    _, s, vt = np.linalg.svd(c - mean)
    n = vt[2] / np.linalg.norm(vt[2])
    n_exp = np.asarray(expected_normal, dtype=float) / np.linalg.norm(expected_normal)
    if n @ n_exp < 0:
        n = -n
    d_centres = -float(n @ mean)
    d = d_centres + r
    residuals = c @ n + d_centres
    points = c - r * n
    in_plane = (c - mean) @ vt[:2].T
    spread = float(min(np.ptp(in_plane[:, 0]), np.ptp(in_plane[:, 1])))
    del s
    repeat = 0.0
    for k in {t.point for t in touches}:
        along = [float(n @ t.centre_H) for t in touches if t.point == k]
        if len(along) > 1:
            repeat = max(repeat, max(along) - min(along))
    rms = float(np.sqrt(np.mean(residuals**2)))
    max_res = float(np.abs(residuals).max())
    dev = float(np.arccos(np.clip(n @ n_exp, -1.0, 1.0)))
    if rms > lim.max_rms_m:
        problems.append(f"fit RMS {rms * 1000:.2f} mm > {lim.max_rms_m * 1000:.2f} mm")
    if max_res > lim.max_residual_m:
        worst = int(np.argmax(np.abs(residuals)))
        problems.append(
            f"touch {worst + 1} is {residuals[worst] * 1000:+.1f} mm off the plane "
            f"(limit {lim.max_residual_m * 1000:.1f} mm): touched something else?"
        )
    if repeat > lim.max_repeatability_m:
        problems.append(f"repeated touches differ by {repeat * 1000:.2f} mm > {lim.max_repeatability_m * 1000:.1f} mm")
    if spread < lim.min_spread_m:
        problems.append(f"touches span {spread * 100:.1f} cm < {lim.min_spread_m * 100:.1f} cm")
    if dev > lim.max_normal_deviation_rad:
        problems.append(
            f"normal {np.degrees(dev):.1f} deg from the expected one "
            f"(limit {np.degrees(lim.max_normal_deviation_rad):.0f} deg)"
        )
    if d <= 0:
        problems.append(f"the {{H}} origin is behind the plane (d = {d:.3f} m)")
    plane = SurfacePlane(
        normal_H=(float(n[0]), float(n[1]), float(n[2])),
        distance_m=max(d, 1e-6),
        points_H=tuple((float(p[0]), float(p[1]), float(p[2])) for p in points),
        residuals_m=tuple(float(v) for v in residuals),
        rms_m=rms,
        repeatability_m=repeat,
        spread_m=spread,
        peak_force_n=float(max(t.peak_force_n for t in touches)),
        duration_s=duration_s,
        hand=hand,
    )
    return PlaneFit(plane=plane, problems=problems, max_residual_m=max_res, normal_deviation_rad=dev)
