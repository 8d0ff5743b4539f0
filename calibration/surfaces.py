"""Surface geometry in the task-aligned heading frame {H}: what a controller is told at activation.

One type for the task and support surfaces, whether the numbers come from a calibration
(the robot measuring where the surfaces are) or, in the simulation only, from the scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from hal.schema import Annotated, Range, require

FloatArray = NDArray[np.float64]
UnitComponent = Annotated[float, Range(-1.0, 1.0)]
Vec3 = tuple[UnitComponent, UnitComponent, UnitComponent]

UNIT_TOLERANCE = 1e-3
"""How far |n| may be from 1 for a surface normal."""


@dataclass(frozen=True, kw_only=True)
class SurfacePlane:
    """A planar surface ``{p : n . p + d = 0}`` in {H}.

    ``n`` is its outward unit normal (pointing towards the robot) and ``d`` the distance from
    the {H} origin to the plane (d-hat, positive with the origin in front of the surface).
    """

    normal_H: Vec3
    """Outward unit normal in {H}."""
    distance: Annotated[float, Range(0.0, 5.0, lo_open=True)]
    """d-hat: distance from the {H} origin to the plane, along the normal [m]."""
    _n: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = np.array(self.normal_H, dtype=np.float64)
        n.flags.writeable = False
        object.__setattr__(self, "_n", n)

    def validate(self, source: str) -> None:
        norm = float(np.linalg.norm(self._n))
        require(abs(norm - 1.0) < UNIT_TOLERANCE, "must be a unit vector", source=source, key="normal_H",
                expected="|n| = 1", found=self.normal_H)

    @property
    def n(self) -> FloatArray:
        """The normal as a read-only array."""
        return self._n

    def gap(self, p_H: FloatArray, radius: float = 0.0) -> float:
        """Signed distance of a sphere (centre `p_H` [m], `radius` [m]) in front of the plane [m]."""
        return float(self._n @ p_H + self.distance - radius)


@dataclass(frozen=True, kw_only=True)
class SurfaceCalibration:
    """The support surface (always) and the task surface (when the task pushes on one), in {H}."""

    support: SurfacePlane
    """The surface the supporting hand braces on (the policies observe its n_S and d-hat)."""
    task: SurfacePlane | None = None
    """The surface the working hand pushes on."""

    def plane(self, which: Literal["task", "support"]) -> SurfacePlane:
        if which == "support":
            return self.support
        if self.task is None:
            raise ValueError("this calibration has no task surface")
        return self.task

    def gap(self, which: Literal["task", "support"], p_H: FloatArray, radius: float = 0.0) -> float:
        """Signed distance of a sphere in front of the task or support surface [m]."""
        return self.plane(which).gap(p_H, radius)
