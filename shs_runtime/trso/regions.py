"""Task regions and support-contact regions (Sec. III-A): the YAML region file and its geometry.

A region file describes one manipulation task for TRSO:

- the task surface (a plane: a point and its outward unit normal, pointing towards the robot),
- the task region, a rectangle on that plane (centre, size, in-plane axes),
- the task samples: a grid over positions in the rectangle times target normal forces
  (default 2 x 2 corners + the centre = 5 positions x 6 forces 0..75 N = 30 samples),
- the support surface (a plane) and its admissible support-contact rectangle,
- friction coefficients (feet on the ground, supporting hand on the support surface),
- the foot support rectangle (the support polygon of both flat feet, in the foot-midpoint
  frame) and the bounds on where the foot midpoint may be placed.

`load_region` reads the file through the schema layer (`hal.schema`: a regular UTF-8 file of at
most `MAX_REGION_BYTES`, strict YAML) and validates it (unknown or missing keys, shapes, the
declared range of every number, the number of task samples, geometry: the rectangle centre on
its plane, axes in the plane); every refusal is a `ConfigError` naming the file and the key.
`TaskRegion` is the resolved geometry in numpy form that the optimiser uses.

World frame: x forward (towards the surfaces), y left, z up; the same as `hal.sim.scene`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from hal.errors import UnknownNameError
from hal.schema import MaxLen, Range, check_declared, from_dict, parse_yaml, read_text, require, to_dict

FloatArray = NDArray[np.float64]

#: Most task samples one region may ask for (grid positions x force levels). The solve is dense
#: in 14 + 8 N variables (SLSQP's least-squares subproblem grows with its cube): the bundled 30
#: samples take ~1 s, 100 stay within minutes; the grid (<= 20 x 20) and force-level (<= 100)
#: ranges alone would allow 401 x 100 = 40 100 samples, a solve that never ends.
MAX_SAMPLES = 100
#: Largest target force of a force level [N] (the G1 arm pushes well below this).
MAX_FORCE_N = 1000.0
#: Largest region file read [bytes] (the bundled ones are ~1.2 kB).
MAX_REGION_BYTES = 1 << 16

Metres = Annotated[float, Range(-10.0, 10.0)]
"""A point of the scene, world frame [m]."""
Direction = Annotated[float, Range(-10.0, 10.0)]
"""A component of a direction (normalised on load; must not be the zero vector)."""
Length = Annotated[float, Range(0.0, 10.0, lo_open=True)]
"""A positive extent [m]."""
FootEdge = Annotated[float, Range(-1.0, 1.0)]
"""An edge of the foot support rectangle, relative to the foot midpoint [m]."""
FootPosition = Annotated[float, Range(-2.0, 2.0)]
"""A foot-midpoint coordinate, world frame [m]."""
Friction = Annotated[float, Range(0.0, 3.0, lo_open=True)]
"""A Coulomb friction coefficient."""
Force = Annotated[float, Range(0.0, MAX_FORCE_N)]
"""A pushing force magnitude [N]."""
GridCount = Annotated[int, Range(1, 20)]
"""Grid positions along one rectangle axis."""
Vec3 = tuple[Metres, Metres, Metres]
Dir3 = tuple[Direction, Direction, Direction]

#: The only region file format this module reads and writes.
REGION_FORMAT = "shs-trso-region/1"

#: Names of the bundled example regions (files `data/<name lower>.yaml`).
BUNDLED_REGIONS = ("T1", "T2", "T3")

_PLANE_TOL_M = 1e-3
_AXIS_TOL = 1e-3


# ---------------------------------------------------------------------------------------
# file schema
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class PlaneConfig:
    """A planar surface."""

    point: Vec3
    """Any point on the surface, world frame [m]."""
    normal: Dir3
    """Outward normal (out of the surface, towards the robot); normalised on load."""

    def check(self, source: str, prefix: str) -> None:
        """Raise `ConfigError` on a bad value; keys are reported under `prefix`."""
        n = float(np.linalg.norm(self.normal))
        require(
            n > 1e-6,
            "normal must be a non-zero vector",
            source=source,
            key=f"{prefix}normal",
            expected="a non-zero 3-vector",
            found=list(self.normal),
        )


@dataclass(frozen=True, kw_only=True)
class RectangleConfig:
    """A rectangle on a plane."""

    centre: Vec3
    """Centre, world frame [m]; must lie on the plane."""
    size: tuple[Length, Length]
    """Extent along (u_axis, v_axis) [m]."""
    u_axis: Dir3 | None = None
    """First in-plane axis (unit vector, normalised on load). Default: horizontal, z x n
    (for a wall facing the robot, n = -x, this is -y: to the robot's right); the second axis
    is v = n x u (up, for a vertical wall)."""


@dataclass(frozen=True, kw_only=True)
class ForceLevels:
    """Target normal-force levels of the working hand, evenly spaced."""

    min: Force = 0.0
    """Lowest target force [N] (forces are pushing magnitudes, >= 0)."""
    max: Force = 75.0
    """Highest target force [N]."""
    count: Annotated[int, Range(1, 100)] = 6
    """Number of levels (1 gives `min` only)."""

    def check(self, source: str, prefix: str) -> None:
        """Raise `ConfigError` on a bad value; keys are reported under `prefix`."""
        require(
            self.max >= self.min,
            "max must be >= min",
            source=source,
            key=f"{prefix}max",
            expected=f">= {self.min}",
            found=self.max,
        )


@dataclass(frozen=True, kw_only=True)
class SampleConfig:
    """Task samples: every grid position combined with every force level."""

    grid: tuple[GridCount, GridCount] = (2, 2)
    """Positions along (u, v); 2 x 2 are the four corners, 1 is the centre line."""
    include_centre: bool = True
    """Add the rectangle centre when the grid does not contain it."""
    forces: ForceLevels = field(default_factory=ForceLevels)

    @property
    def n_positions(self) -> int:
        """Target positions: the grid, plus the centre when asked for and not on the grid (the
        grid holds the centre when both counts are odd)."""
        nu, nv = self.grid
        centre_on_grid = nu % 2 == 1 and nv % 2 == 1
        return nu * nv + (1 if self.include_centre and not centre_on_grid else 0)

    @property
    def n_samples(self) -> int:
        """Task samples: every position with every force level."""
        return self.n_positions * self.forces.count

    def check(self, source: str, prefix: str) -> None:
        """Raise `ConfigError` on a bad value; keys are reported under `prefix`."""
        self.forces.check(source, f"{prefix}forces.")
        nu, nv = self.grid
        centre = " + centre" if self.n_positions > nu * nv else ""
        require(
            self.n_samples <= MAX_SAMPLES,
            f"asks for {self.n_samples} task samples (grid {nu} x {nv}{centre} = {self.n_positions} "
            f"positions x forces.count {self.forces.count}), more than one solve accepts",
            source=source,
            key=prefix.rstrip("."),
            expected=f"at most {MAX_SAMPLES} samples",
            found=f"{self.n_samples} samples",
        )


@dataclass(frozen=True, kw_only=True)
class FrictionConfig:
    """Coulomb friction coefficients."""

    ground: Friction = 0.8
    """Feet on the floor."""
    support_hand: Friction = 0.5
    """Supporting hand on the support surface."""


@dataclass(frozen=True, kw_only=True)
class FeetConfig:
    """Where the feet may stand and the support polygon they make."""

    rectangle_x: tuple[FootEdge, FootEdge] = (-0.09, 0.09)
    """Support polygon of both flat feet along x, relative to the foot midpoint [m]
    (G1 soles: -0.094..0.093 about the sole site)."""
    rectangle_y: tuple[FootEdge, FootEdge] = (-0.145, 0.145)
    """Support polygon along y relative to the foot midpoint [m] (outer sole edges at the
    fixed stance width: soles at +-0.1185 m, edge capsules reach +-0.028 m beyond)."""
    nominal_position: tuple[FootPosition, FootPosition] = (0.0, 0.0)
    """Preferred foot-midpoint position (b_x, b_y), world frame [m] (regularisation target)."""
    position_bounds_x: tuple[FootPosition, FootPosition] = (-0.45, 0.25)
    """Box bounds on b_x [m]."""
    position_bounds_y: tuple[FootPosition, FootPosition] = (-0.30, 0.30)
    """Box bounds on b_y [m]."""

    def check(self, source: str, prefix: str) -> None:
        """Raise `ConfigError` on a bad value; keys are reported under `prefix`."""
        for key in ("rectangle_x", "rectangle_y", "position_bounds_x", "position_bounds_y"):
            lo, hi = getattr(self, key)
            require(
                lo < hi,
                "lower bound must be below upper bound",
                source=source,
                key=f"{prefix}{key}",
                expected="[low, high] with low < high",
                found=[lo, hi],
            )
        for key in ("rectangle_x", "rectangle_y"):
            lo, hi = getattr(self, key)
            require(
                lo < 0 < hi,
                "the rectangle must contain the foot midpoint",
                source=source,
                key=f"{prefix}{key}",
                expected="low < 0 < high",
                found=[lo, hi],
            )
        for i, key in enumerate(("position_bounds_x", "position_bounds_y")):
            lo, hi = getattr(self, key)
            v = self.nominal_position[i]
            require(
                lo <= v <= hi,
                "nominal position outside its bounds",
                source=source,
                key=f"{prefix}nominal_position",
                expected=f"{key} = [{lo}, {hi}]",
                found=list(self.nominal_position),
            )


@dataclass(frozen=True, kw_only=True)
class RegionFile:
    """The region YAML file, as written."""

    format: Annotated[str, MaxLen(64)] = REGION_FORMAT
    """File format tag."""
    name: Annotated[str, MaxLen(64)]
    """Short name (e.g. "T1")."""
    description: Annotated[str, MaxLen(1024)] = ""
    working_side: Literal["left", "right"] = "right"
    """The hand that does the task; the other one braces."""
    task_surface: PlaneConfig
    task_region: RectangleConfig
    samples: SampleConfig = field(default_factory=SampleConfig)
    support_surface: PlaneConfig
    support_region: RectangleConfig
    friction: FrictionConfig = field(default_factory=FrictionConfig)
    feet: FeetConfig = field(default_factory=FeetConfig)

    def validate(self, source: str) -> None:
        """Check every value (the declared ranges too, for a region built in code) and the
        geometry; errors name the dotted key."""
        check_declared(self, source)
        require(
            self.format == REGION_FORMAT,
            "unsupported region file format",
            source=source,
            key="format",
            expected=REGION_FORMAT,
            found=self.format,
        )
        require(bool(self.name.strip()), "name must not be empty", source=source, key="name")
        self.task_surface.check(source, "task_surface.")
        self.support_surface.check(source, "support_surface.")
        self.samples.check(source, "samples.")
        self.feet.check(source, "feet.")
        for plane_key, rect_key in (("task_surface", "task_region"), ("support_surface", "support_region")):
            plane: PlaneConfig = getattr(self, plane_key)
            rect: RectangleConfig = getattr(self, rect_key)
            n = _unit(plane.normal)
            dist = float(n @ (np.asarray(rect.centre) - np.asarray(plane.point)))
            require(
                abs(dist) <= _PLANE_TOL_M,
                f"centre is not on the {plane_key} plane",
                source=source,
                key=f"{rect_key}.centre",
                expected=f"|distance to plane| <= {_PLANE_TOL_M} m",
                found=round(dist, 6),
            )
            if rect.u_axis is not None:
                u = np.asarray(rect.u_axis, dtype=float)
                nu = float(np.linalg.norm(u))
                require(
                    nu > 1e-6,
                    "u_axis must be non-zero",
                    source=source,
                    key=f"{rect_key}.u_axis",
                    found=list(rect.u_axis),
                )
                require(
                    abs(float(n @ u)) / nu <= _AXIS_TOL,
                    f"u_axis must lie in the {plane_key} plane",
                    source=source,
                    key=f"{rect_key}.u_axis",
                    expected="u . normal = 0",
                    found=round(float(n @ u) / nu, 6),
                )
            else:
                require(
                    abs(n[2]) < 0.9,
                    "a near-horizontal plane needs an explicit u_axis",
                    source=source,
                    key=f"{rect_key}.u_axis",
                    expected="a unit 3-vector in the plane",
                )


# ---------------------------------------------------------------------------------------
# resolved geometry
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Rectangle:
    """A rectangle on a plane, resolved."""

    centre: FloatArray
    """Centre, world frame [m]."""
    u: FloatArray
    """First in-plane unit axis."""
    v: FloatArray
    """Second in-plane unit axis, v = n x u."""
    normal: FloatArray
    """Outward unit normal of the plane."""
    half_size: FloatArray
    """Half extents along (u, v) [m]."""

    def local(self, p: FloatArray) -> FloatArray:
        """(u, v, n) coordinates of world points `p` (..., 3) relative to the centre [m]."""
        d = np.asarray(p) - self.centre
        return np.stack([d @ self.u, d @ self.v, d @ self.normal], axis=-1)

    def margin(self, p: FloatArray) -> FloatArray:
        """Signed in-plane distance of points to the rectangle edges [m] (> 0 inside)."""
        uv = self.local(p)[..., :2]
        return np.min(self.half_size - np.abs(uv), axis=-1)

    def corners(self) -> FloatArray:
        """The four corners (4, 3), world frame [m], in drawing order."""
        hu, hv = self.half_size
        return np.array(
            [self.centre + su * hu * self.u + sv * hv * self.v for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        )


@dataclass(frozen=True, kw_only=True)
class TaskRegion:
    """A region file resolved into the arrays TRSO uses (all world frame, SI)."""

    spec: RegionFile
    """The file contents as loaded."""
    source: str
    """Where it came from (path, or "<dict>")."""
    sha256: str
    """sha256 of the file bytes (of the canonical YAML dump for in-memory regions)."""
    task: Rectangle
    support: Rectangle
    positions: FloatArray
    """Task-sample target positions p*_w,i on the task surface (N, 3) [m]."""
    normals: FloatArray
    """Task-surface outward unit normal per sample (N, 3)."""
    forces: FloatArray
    """Target normal force magnitudes f*_w,i (N,) [N]."""
    position_index: NDArray[np.intp]
    """Which grid position each sample uses (N,)."""

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def working_side(self) -> Literal["left", "right"]:
        return self.spec.working_side

    @property
    def support_side(self) -> Literal["left", "right"]:
        return "left" if self.spec.working_side == "right" else "right"

    @property
    def n_samples(self) -> int:
        return int(self.forces.shape[0])

    @cached_property
    def foot_rectangle(self) -> FloatArray:
        """[[x_min, x_max], [y_min, y_max]] relative to the foot midpoint [m]."""
        return np.array([self.spec.feet.rectangle_x, self.spec.feet.rectangle_y], dtype=float)

    def subset(self, index: NDArray[np.intp] | list[int]) -> TaskRegion:
        """The same region with only the samples in `index` (for staged solves)."""
        idx = np.asarray(index, dtype=np.intp)
        return TaskRegion(
            spec=self.spec,
            source=self.source,
            sha256=self.sha256,
            task=self.task,
            support=self.support,
            positions=self.positions[idx],
            normals=self.normals[idx],
            forces=self.forces[idx],
            position_index=self.position_index[idx],
        )


def _unit(v: Any) -> FloatArray:
    a = np.asarray(v, dtype=float)
    return np.asarray(a / np.linalg.norm(a))


def _rectangle(plane: PlaneConfig, rect: RectangleConfig) -> Rectangle:
    n = _unit(plane.normal)
    if rect.u_axis is not None:
        u = np.asarray(rect.u_axis, dtype=float)
        u = u - (u @ n) * n
        u /= np.linalg.norm(u)
    else:
        u = np.cross([0.0, 0.0, 1.0], n)
        u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return Rectangle(
        centre=np.asarray(rect.centre, dtype=float),
        u=u,
        v=v,
        normal=n,
        half_size=0.5 * np.asarray(rect.size, dtype=float),
    )


def _grid_positions(rect: Rectangle, samples: SampleConfig) -> FloatArray:
    nu, nv = samples.grid
    su = np.linspace(-1.0, 1.0, nu) if nu > 1 else np.zeros(1)
    sv = np.linspace(-1.0, 1.0, nv) if nv > 1 else np.zeros(1)
    coords = [(a, b) for b in sv for a in su]
    if samples.include_centre and not any(abs(a) < 1e-12 and abs(b) < 1e-12 for a, b in coords):
        coords.append((0.0, 0.0))
    return np.array([rect.centre + a * rect.half_size[0] * rect.u + b * rect.half_size[1] * rect.v for a, b in coords])


def resolve(spec: RegionFile, source: str, sha256: str) -> TaskRegion:
    """Resolve a validated `RegionFile` into a `TaskRegion`."""
    task = _rectangle(spec.task_surface, spec.task_region)
    support = _rectangle(spec.support_surface, spec.support_region)
    grid = _grid_positions(task, spec.samples)
    fl = spec.samples.forces
    levels = np.linspace(fl.min, fl.max, fl.count) if fl.count > 1 else np.array([fl.min])
    pos_idx = np.repeat(np.arange(len(grid)), len(levels))
    forces = np.tile(levels, len(grid))
    return TaskRegion(
        spec=spec,
        source=source,
        sha256=sha256,
        task=task,
        support=support,
        positions=grid[pos_idx],
        normals=np.tile(task.normal, (len(pos_idx), 1)),
        forces=forces,
        position_index=pos_idx,
    )


def region_from_dict(data: Any, source: str = "<dict>", sha256: str | None = None) -> TaskRegion:
    """Validate plain data (as parsed from YAML) and resolve it.

    Raises:
        ConfigError: naming `source` and the offending key.
    """
    spec = from_dict(RegionFile, data, source=source)
    digest = sha256 or hashlib.sha256(region_yaml(spec).encode()).hexdigest()
    return resolve(spec, source, digest)


def load_region(path: str | Path) -> TaskRegion:
    """Load and validate a region YAML file (through `hal.schema`, see the module docstring).

    `TaskRegion.sha256` is the sha256 of the file's bytes: strict UTF-8 decoding is lossless,
    so the re-encoded text is exactly those bytes.

    Raises:
        ConfigError: unreadable, not a regular file, too large, not UTF-8, malformed YAML
            (aliases, merge keys, duplicate keys, too deep), unknown/missing key, a value out of
            its range, too many task samples (named).
    """
    src = str(path)
    text = read_text(path, what="region file", max_bytes=MAX_REGION_BYTES)
    data = parse_yaml(text, src)
    return region_from_dict(data, source=src, sha256=hashlib.sha256(text.encode("utf-8")).hexdigest())


def region_yaml(spec: RegionFile) -> str:
    """The canonical YAML text of a region file."""
    return yaml.safe_dump(to_dict(spec), sort_keys=False, default_flow_style=None)


def save_region(spec: RegionFile, path: str | Path) -> None:
    """Write a region file (the canonical YAML dump)."""
    Path(path).write_text(region_yaml(spec))


def bundled_region_path(name: str = "T1") -> Path:
    """Path of a bundled example region (T1, T2, T3)."""
    if name not in BUNDLED_REGIONS:
        raise UnknownNameError("bundled region", name, BUNDLED_REGIONS)
    return Path(str(resources.files("shs_runtime.trso").joinpath(f"data/{name.lower()}.yaml")))


def load_bundled_region(name: str = "T1") -> TaskRegion:
    """Load a bundled example region (T1, T2, T3)."""
    return load_region(bundled_region_path(name))
