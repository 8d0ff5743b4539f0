"""The support-configuration file: what TRSO produces and the bracing controller loads.

One YAML file per solved region (format `shs-support-configuration`, version 1):

- the region it was solved for (name, path, sha256 of the region file), robot, working side;
- x_s (named), the pelvis pose, the 18-D WBKR reference k* (same for every sample: it only
  involves shared keypoints), the supporting-hand contact point;
- every task sample: target, x_i (working arm, supporting-hand normal force), the full
  29-joint posture in Unitree motor order, and its diagnostics (ZMP and its margin to the foot
  rectangle, residual wrench, friction utilisations, hand errors, support force);
- the solver report (status, message, iterations, time, objective and every term) and the
  validity verdict with the violated terms and samples.

A failed solve is written with `status: failed` and `valid: false`, and `load` refuses it
unless `allow_invalid=True`, so a failure can never be used as a success by accident.

Reading goes through the schema layer: `SupportConfigurationFile` (and the `*File` classes it
nests) is the file, parsed by `hal.schema.from_dict`: unknown keys refused, every number
finite and inside the range its field declares, vectors of fixed length, `working_side` a
choice. `SupportConfiguration.from_dict` / `load` build the numpy form from it and, given the
run's `working_side=`, refuse a configuration solved for the other hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from hal.errors import ConfigError, ShsError, UnknownNameError
from hal.robot.description import default_description
from hal.schema import MaxLen, Range, from_dict, load_yaml, require
from shs_runtime.trso.regions import MAX_FORCE_N, MAX_SAMPLES

FloatArray = NDArray[np.float64]
Side = Literal["left", "right"]

SUPPORT_FORMAT = "shs-support-configuration"
SUPPORT_VERSION = 1

#: Names of the 18 k* entries, in order.
K_STAR_NAMES: tuple[str, ...] = tuple(
    f"{vec}_{ax}"
    for vec in ("s", "r_torso", "r_support_shoulder", "r_working_shoulder", "r_support_elbow", "r_support_hand")
    for ax in "xyz"
)

#: Names of the 14 x_s entries, in order.
X_S_NAMES: tuple[str, ...] = (
    "b_x",
    "b_y",
    "q_ankle",
    "q_pelvis",
    "q_waist_yaw",
    "q_waist_roll",
    "q_waist_pitch",
    "q_support_0",
    "q_support_1",
    "q_support_2",
    "q_support_3",
    "q_support_4",
    "q_support_5",
    "q_support_6",
)


NUM_JOINTS = 29
"""Joints of every `posture` (the G1 29-DoF, Unitree motor order)."""

# -- the declared ranges of the file's numbers ---------------------------------------------
# Diagnostics are recorded for failed solves too (and `show` reads those), so their ranges
# cover what a diverged solve can produce: the ZMP divides by a ground normal force floored at
# 1e-3 m g, the ground friction utilisation by a floor of 1e-9.
_UNIT_SLACK = 1e-9
Metres = Annotated[float, Range(-10.0, 10.0)]
"""A point of the scene or of the robot, world frame or {H} [m]."""
Unit = Annotated[float, Range(-1.0 - _UNIT_SLACK, 1.0 + _UNIT_SLACK)]
"""A component of a unit vector or unit quaternion."""
Angle = Annotated[float, Range(-math.tau, math.tau)]
"""A joint or body angle [rad]."""
Force = Annotated[float, Range(0.0, MAX_FORCE_N)]
"""A pushing force magnitude [N]."""
WrenchComponent = Annotated[float, Range(-1.0e5, 1.0e5)]
"""A force [N] or moment [Nm] component."""
Offset = Annotated[float, Range(-1.0, 1.0)]
"""A point in a hand frame [m]."""
DiagnosticLength = Annotated[float, Range(-1.0e6, 1.0e6)]
"""A diagnostic position or distance [m] (kilometres only in a diverged solve: a moment of
~1.5 kNm over the 0.34 N floor of the ground normal force puts the ZMP ~4 km away)."""
Degrees = Annotated[float, Range(0.0, 180.0)]
"""An angle between two directions [deg]."""
Utilisation = Annotated[float, Range(0.0, 1.0e15)]
"""A utilisation ratio (<= 1 when satisfied)."""
Count = Annotated[int, Range(0, 100_000_000)]
"""An iteration or evaluation count."""
SampleIndex = Annotated[int, Range(0, MAX_SAMPLES - 1)]
Name = Annotated[str, MaxLen(64)]
Vec3 = tuple[Metres, Metres, Metres]
UnitVec3 = tuple[Unit, Unit, Unit]
if TYPE_CHECKING:
    Vec18 = tuple[float, ...]
    Joints7 = tuple[float, ...]
    Joints29 = tuple[float, ...]
else:  # fixed-length tuples the schema checks item by item (spelt out for the runtime only)
    Vec18 = tuple[(Metres,) * 18]
    Joints7 = tuple[(Angle,) * 7]
    Joints29 = tuple[(Angle,) * NUM_JOINTS]


class InvalidSupportConfigurationError(ShsError):
    """A support configuration that failed validation was loaded without `allow_invalid`."""


@dataclass(frozen=True, kw_only=True)
class Violation:
    """One violated requirement of a solve (also its form in the file)."""

    term: Name
    """What is violated (e.g. "work_position", "zmp", "solver")."""
    samples: Annotated[tuple[SampleIndex, ...], MaxLen(MAX_SAMPLES)] = ()
    """Offending sample indices (empty for shared terms)."""
    message: Annotated[str, MaxLen(1024)] = ""
    """Human-readable detail with the worst value and the tolerance."""


@dataclass(frozen=True, kw_only=True)
class SampleDiagnostics:
    """Quasi-static and kinematic checks of one sample."""

    hand_position_error: float
    """|working-hand contact point - target| [m]."""
    hand_angle_error_deg: float
    """Angle between the working palm normal and -n_task [deg]."""
    zmp: FloatArray
    """ZMP on the ground, world frame (x, y) [m]."""
    zmp_margin: float
    """Signed distance of the ZMP inside the foot rectangle [m] (> 0 inside)."""
    residual_wrench: FloatArray
    """eps_i = (F, tau about p0) the ground must balance (6,) [N, Nm]."""
    ground_normal_force: float
    """Ground normal reaction -F_z [N]."""
    friction_ground: float
    """Ground friction utilisation |F_xy| / (mu_g N)."""
    friction_support: float
    """Supporting-hand friction utilisation |f_t| / (mu_s f_n) after rescaling (<= 1; 0 when
    unloaded)."""
    support_force: FloatArray
    """Supporting-hand force on the robot, world frame (3,) [N]."""
    com: FloatArray
    """Whole-body centre of mass, world frame [m]."""
    torque_utilisation: float
    """max_j |tau_j| / tau_max,j of the quasi-static joint torques (both feet on the ground,
    both hand forces applied); not part of the paper's objective, checked afterwards."""
    torque_joint: str
    """The joint with that utilisation."""


@dataclass(frozen=True, kw_only=True)
class SupportSample:
    """One task sample of the solved configuration."""

    index: int
    target_position: FloatArray
    """p*_w,i on the task surface, world [m]."""
    target_normal: FloatArray
    """Task-surface outward normal n*_w,i."""
    target_force: float
    """f*_w,i [N]."""
    q_working: FloatArray
    """Working-arm joints q_w,i (7,) [rad], shoulder to wrist."""
    support_normal_force: float
    """f_s,n,i [N]."""
    posture: FloatArray
    """All 29 joints [rad], Unitree motor order."""
    palm_position: FloatArray
    """Working-hand palm site position, world [m] (the contact point is `contact_offset`
    ahead of it along the palm axis)."""
    diagnostics: SampleDiagnostics


@dataclass(frozen=True, kw_only=True)
class SupportHandDiagnostics:
    """Where the supporting hand braces (shared by all samples)."""

    contact_point: FloatArray
    """Supporting-hand contact point, world [m]."""
    palm_position: FloatArray
    """Supporting palm site, world [m]."""
    plane_distance: float
    """Signed distance of the contact point from the support plane [m]."""
    region_margin: float
    """Signed in-plane distance inside the admissible rectangle [m] (> 0 inside)."""
    angle_error_deg: float
    """Angle between the supporting palm normal and -n_S [deg]."""


@dataclass(frozen=True, kw_only=True)
class SolverInfo:
    """How the solve went (also its form in the file)."""

    status: Literal["success", "failed"]
    message: Annotated[str, MaxLen(1024)]
    """SLSQP's exit message."""
    exit_mode: Annotated[int, Range(-100, 100)]
    """SLSQP exit mode (0: converged; 8: line-search limit at a stationary point; 9: iteration limit)."""
    iterations: Count
    """SLSQP iterations."""
    warm_start_iterations: Count
    """Levenberg-Marquardt warm-start iterations (0 without warm start)."""
    evaluations: Count
    """Objective/gradient evaluations over both stages."""
    time_s: Annotated[float, Range(0.0, 1.0e7)]
    """Wall time of the whole solve [s]."""
    objective: Annotated[float, Range(0.0, 1.0e30)]
    """Objective value (a sum of squares)."""
    terms: Annotated[dict[Name, Annotated[float, Range(0.0, 1.0e30)]], MaxLen(64)]
    """Value of every objective term."""
    gradients: Literal["analytic", "finite-difference"] = "analytic"


# ---------------------------------------------------------------------------------------
# file schema (what `hal.schema.from_dict` reads; `SupportConfiguration` is built from it)
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class SupportHeader:
    """The keys read before the rest: a failed solve is refused before its body is parsed."""

    format: Name
    version: Annotated[int, Range(0, 1000)]
    status: Literal["success", "failed"]
    valid: bool
    violations: Annotated[tuple[Violation, ...], MaxLen(64)]


def check_k_star_names(names: tuple[str, ...], source: str) -> None:
    """A file's k* entries must be in the runtime's order (`K_STAR_NAMES`)."""
    require(
        names == K_STAR_NAMES,
        "k* entries in another order",
        source=source,
        key="k_star_names",
        expected=list(K_STAR_NAMES),
        found=list(names),
    )


@dataclass(frozen=True, kw_only=True)
class RegionRefFile:
    """`region`: the region the configuration was solved for."""

    name: Name
    file: Annotated[str, MaxLen(1024)]
    sha256: Annotated[str, MaxLen(64)]


@dataclass(frozen=True, kw_only=True)
class XsFile:
    """`x_s`, named (the order of `X_S_NAMES`)."""

    b_x: Metres
    b_y: Metres
    q_ankle: Angle
    q_pelvis: Angle
    q_waist_yaw: Angle
    q_waist_roll: Angle
    q_waist_pitch: Angle
    q_support_0: Angle
    q_support_1: Angle
    q_support_2: Angle
    q_support_3: Angle
    q_support_4: Angle
    q_support_5: Angle
    q_support_6: Angle


@dataclass(frozen=True, kw_only=True)
class BaseFile:
    """`base`: the pelvis pose."""

    position: Vec3
    quat_wxyz: tuple[Unit, Unit, Unit, Unit]

    def validate(self, source: str) -> None:
        n = math.sqrt(sum(v * v for v in self.quat_wxyz))
        require(
            abs(n - 1.0) <= 1e-6,
            "must be a unit quaternion",
            source=source,
            key="quat_wxyz",
            expected="|q| = 1",
            found=list(self.quat_wxyz),
        )


@dataclass(frozen=True, kw_only=True)
class HandFile:
    """`hand`: the palm axis and contact point of both hands (mirrored in y)."""

    palm_axis: UnitVec3
    contact_offset: tuple[Offset, Offset, Offset]


@dataclass(frozen=True, kw_only=True)
class SupportHandFile:
    """`support_hand`: see `SupportHandDiagnostics`."""

    contact_point: Vec3
    palm_position: Vec3
    plane_distance: DiagnosticLength
    region_margin: DiagnosticLength
    angle_error_deg: Degrees


@dataclass(frozen=True, kw_only=True)
class DiagnosticsFile:
    """`samples[i].diagnostics`: see `SampleDiagnostics`."""

    hand_position_error: Annotated[float, Range(0.0, 1.0e4)]
    hand_angle_error_deg: Degrees
    zmp: tuple[DiagnosticLength, DiagnosticLength]
    zmp_margin: DiagnosticLength
    residual_wrench: tuple[
        WrenchComponent, WrenchComponent, WrenchComponent, WrenchComponent, WrenchComponent, WrenchComponent
    ]
    ground_normal_force: WrenchComponent
    friction_ground: Utilisation
    friction_support: Utilisation
    support_force: tuple[WrenchComponent, WrenchComponent, WrenchComponent]
    com: Vec3
    torque_utilisation: Utilisation
    torque_joint: Name


@dataclass(frozen=True, kw_only=True)
class SampleFile:
    """`samples[i]`: see `SupportSample`."""

    index: SampleIndex
    target_position: Vec3
    target_normal: UnitVec3
    target_force: Force
    q_working: Joints7
    support_normal_force: Force
    posture: Joints29
    palm_position: Vec3
    diagnostics: DiagnosticsFile


@dataclass(frozen=True, kw_only=True)
class SupportConfigurationFile:
    """The whole support-configuration file (format `shs-support-configuration`, version 1)."""

    format: Name
    version: Annotated[int, Range(0, 1000)]
    status: Literal["success", "failed"]
    valid: bool
    violations: Annotated[tuple[Violation, ...], MaxLen(64)]
    region: RegionRefFile
    robot: Name
    working_side: Side
    joint_names: Annotated[tuple[Name, ...], MaxLen(NUM_JOINTS)]
    x_s: XsFile
    base: BaseFile
    k_star: Vec18
    k_star_names: Annotated[tuple[Name, ...], MaxLen(18)] = K_STAR_NAMES
    hand: HandFile
    support_hand: SupportHandFile
    solver: SolverInfo
    settings: Annotated[dict[Name, Any], MaxLen(64)]
    """The optimiser settings used (free-form provenance: finite numbers, bounded sizes)."""
    samples: Annotated[tuple[SampleFile, ...], MaxLen(MAX_SAMPLES)]

    def validate(self, source: str) -> None:
        desc = default_description()
        require(
            self.robot == desc.name,
            "a configuration for another robot",
            source=source,
            key="robot",
            expected=desc.name,
            found=self.robot,
        )
        require(
            len(self.joint_names) == NUM_JOINTS,
            f"expected the {NUM_JOINTS} joint names",
            source=source,
            key="joint_names",
            expected=f"{NUM_JOINTS} names",
            found=f"{len(self.joint_names)} names",
        )
        wrong = [i for i, (a, b) in enumerate(zip(self.joint_names, desc.joint_names, strict=True)) if a != b]
        require(
            not wrong,
            "not the robot's joints in Unitree motor order (the order of every posture)",
            source=source,
            key=f"joint_names[{wrong[0]}]" if wrong else "joint_names",
            expected=desc.joint_names[wrong[0]] if wrong else None,
            found=self.joint_names[wrong[0]] if wrong else None,
        )
        check_k_star_names(self.k_star_names, source)
        require(bool(self.samples), "no samples", source=source, key="samples", expected="at least one sample")
        for i, smp in enumerate(self.samples):
            require(
                smp.index == i,
                "samples out of order",
                source=source,
                key=f"samples[{i}].index",
                expected=i,
                found=smp.index,
            )


@dataclass(frozen=True, kw_only=True)
class SupportConfiguration:
    """A solved support configuration (see the module docstring for the file layout)."""

    region_name: str
    region_file: str
    region_sha256: str
    robot: str
    working_side: Literal["left", "right"]
    joint_names: tuple[str, ...]
    """The 29 joint names in Unitree motor order (the order of every `posture`)."""
    x_s: FloatArray
    """Support configuration (14,): b_x, b_y [m], q_ankle, q_pelvis, q_waist (3), q_s (7) [rad]."""
    base_position: FloatArray
    """Pelvis origin, world [m]."""
    base_quat_wxyz: FloatArray
    """Pelvis orientation (w, x, y, z)."""
    k_star: FloatArray
    """WBKR reference (18,) in {H} [m]: s, r_torso, r_support_shoulder, r_working_shoulder,
    r_support_elbow, r_support_hand."""
    contact_offset: FloatArray
    """Hand contact point in the palm-site frame [m] (both hands, mirrored in y)."""
    palm_axis: FloatArray
    """Palm-normal axis in the hand frame."""
    support: SupportHandDiagnostics
    samples: tuple[SupportSample, ...]
    solver: SolverInfo
    valid: bool
    violations: tuple[Violation, ...]
    settings: dict[str, Any]
    """The optimiser settings used (plain data)."""

    # -- convenience ----------------------------------------------------------------------
    @property
    def status(self) -> str:
        return self.solver.status

    @property
    def foot_midpoint(self) -> FloatArray:
        """p0 = (b_x, b_y, 0), world [m]."""
        return np.array([self.x_s[0], self.x_s[1], 0.0])

    def postures(self) -> FloatArray:
        """Every sample's 29-joint posture (N, 29) [rad], motor order."""
        return np.array([s.posture for s in self.samples])

    def nearest_sample(self, position: FloatArray, force: float | None = None) -> SupportSample:
        """The sample whose target is closest to `position` [m] (then to `force` [N])."""
        p = np.asarray(position, dtype=float)
        d = np.array([np.linalg.norm(s.target_position - p) for s in self.samples])
        cand = np.flatnonzero(d <= d.min() + 1e-9)
        if force is not None:
            cand = cand[np.argsort([abs(self.samples[i].target_force - force) for i in cand], kind="stable")]
        return self.samples[int(cand[0])]

    def reference_sample(self) -> SupportSample:
        """The sample at the task-region centre with the median force (a single posture to
        stand in when one is needed, e.g. the initial bracing pose)."""
        targets = np.array([s.target_position for s in self.samples])
        centre = targets.mean(axis=0)
        forces = sorted({s.target_force for s in self.samples})
        return self.nearest_sample(centre, forces[len(forces) // 2])

    # -- file IO --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain data for YAML."""
        return {
            "format": SUPPORT_FORMAT,
            "version": SUPPORT_VERSION,
            "status": self.solver.status,
            "valid": self.valid,
            "violations": [{"term": v.term, "samples": list(v.samples), "message": v.message} for v in self.violations],
            "region": {"name": self.region_name, "file": self.region_file, "sha256": self.region_sha256},
            "robot": self.robot,
            "working_side": self.working_side,
            "joint_names": list(self.joint_names),
            "x_s": {n: _f(v) for n, v in zip(X_S_NAMES, self.x_s, strict=True)},
            "base": {"position": _l(self.base_position), "quat_wxyz": _l(self.base_quat_wxyz)},
            "k_star": _l(self.k_star),
            "k_star_names": list(K_STAR_NAMES),
            "hand": {"palm_axis": _l(self.palm_axis), "contact_offset": _l(self.contact_offset)},
            "support_hand": {
                "contact_point": _l(self.support.contact_point),
                "palm_position": _l(self.support.palm_position),
                "plane_distance": _f(self.support.plane_distance),
                "region_margin": _f(self.support.region_margin),
                "angle_error_deg": _f(self.support.angle_error_deg),
            },
            "solver": {
                "status": self.solver.status,
                "message": self.solver.message,
                "exit_mode": self.solver.exit_mode,
                "iterations": self.solver.iterations,
                "warm_start_iterations": self.solver.warm_start_iterations,
                "evaluations": self.solver.evaluations,
                "time_s": _f(self.solver.time_s),
                "objective": _f(self.solver.objective),
                "gradients": self.solver.gradients,
                "terms": {k: _f(v) for k, v in self.solver.terms.items()},
            },
            "settings": self.settings,
            "samples": [_sample_dict(s) for s in self.samples],
        }

    def save(self, path: str | Path) -> None:
        """Write the YAML file."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=120))

    @classmethod
    def from_dict(
        cls, data: Any, source: str = "<dict>", *, allow_invalid: bool = False, working_side: Side | None = None
    ) -> SupportConfiguration:
        """Parse plain data (a `SupportConfigurationFile`); raises `ConfigError` naming the key.

        Args:
            data: the parsed YAML.
            source: where it came from (named in every error).
            allow_invalid: accept a failed or invalid solve (to inspect it).
            working_side: the run's working hand; a configuration solved for the other one is
                refused (None: no check).

        Raises:
            ConfigError: a malformed file (unknown or missing key, a value of the wrong type or
                out of its range, a vector of the wrong length), or a configuration for the
                other `working_side` (key `working_side`).
            InvalidSupportConfigurationError: the file records a failed or invalid solve and
                `allow_invalid` is False.
        """
        if isinstance(data, dict) and "format" in data and data["format"] != SUPPORT_FORMAT:
            raise ConfigError(
                "not a support-configuration file",
                source=source,
                key="format",
                expected=SUPPORT_FORMAT,
                found=data["format"],
            )
        head_keys = ("format", "version", "status", "valid", "violations")
        head_data = {k: data[k] for k in head_keys if k in data} if isinstance(data, dict) else data
        head = from_dict(SupportHeader, head_data, source=source)
        if head.version != SUPPORT_VERSION:
            raise ConfigError(
                "unsupported version", source=source, key="version", expected=SUPPORT_VERSION, found=head.version
            )
        if (head.status != "success" or not head.valid) and not allow_invalid:
            detail = "; ".join(f"{v.term}: {v.message}" for v in head.violations) or "no details recorded"
            raise InvalidSupportConfigurationError(
                f"{source}: records a failed TRSO solve (status {head.status}, valid {head.valid}): {detail}"
            )
        f = from_dict(SupportConfigurationFile, data, source=source)
        if working_side is not None:
            if working_side not in ("left", "right"):
                raise UnknownNameError("working side", str(working_side), ("left", "right"), source="argument")
            if f.working_side != working_side:
                raise ConfigError(
                    f"a support configuration for the {f.working_side} working hand; this run works with the "
                    f"{working_side} hand",
                    source=source,
                    key="working_side",
                    expected=f"'{working_side}' (the run's working side)",
                    found=f.working_side,
                )
        return cls(
            region_name=f.region.name,
            region_file=f.region.file,
            region_sha256=f.region.sha256,
            robot=f.robot,
            working_side=f.working_side,
            joint_names=f.joint_names,
            x_s=np.array([getattr(f.x_s, n) for n in X_S_NAMES], dtype=float),
            base_position=_a(f.base.position),
            base_quat_wxyz=_a(f.base.quat_wxyz),
            k_star=_a(f.k_star),
            contact_offset=_a(f.hand.contact_offset),
            palm_axis=_a(f.hand.palm_axis),
            support=SupportHandDiagnostics(
                contact_point=_a(f.support_hand.contact_point),
                palm_position=_a(f.support_hand.palm_position),
                plane_distance=f.support_hand.plane_distance,
                region_margin=f.support_hand.region_margin,
                angle_error_deg=f.support_hand.angle_error_deg,
            ),
            samples=tuple(_sample(s) for s in f.samples),
            solver=f.solver,
            valid=f.valid,
            violations=f.violations,
            settings=dict(f.settings),
        )

    @classmethod
    def load(
        cls, path: str | Path, *, allow_invalid: bool = False, working_side: Side | None = None
    ) -> SupportConfiguration:
        """Load a support-configuration file (read by `hal.schema.load_yaml`: a regular UTF-8
        file, strict YAML).

        Args:
            path: the file.
            allow_invalid: accept a failed or invalid solve (to inspect it).
            working_side: the run's working hand; a configuration for the other one is refused.

        Raises:
            ConfigError: unreadable or malformed file, or the other working side (naming the key).
            InvalidSupportConfigurationError: a failed solve, unless `allow_invalid`.
        """
        data = load_yaml(path, what="support configuration")
        return cls.from_dict(data, source=str(path), allow_invalid=allow_invalid, working_side=working_side)


#: Bundled solved configurations (files `data/<name lower>_support.yaml`).
BUNDLED_CONFIGURATIONS = ("T1", "T2", "T3")


def bundled_configuration_path(name: str = "T1") -> Path:
    """Path of a bundled solved support configuration (T1 by default)."""
    if name not in BUNDLED_CONFIGURATIONS:
        raise UnknownNameError("bundled support configuration", name, BUNDLED_CONFIGURATIONS)
    return Path(str(resources.files("shs_runtime.trso").joinpath(f"data/{name.lower()}_support.yaml")))


def load_bundled_configuration(name: str = "T1", *, working_side: Side | None = None) -> SupportConfiguration:
    """Load a bundled solved support configuration (T1, T2, T3; all for the right working hand).

    Raises:
        ConfigError: an unknown name, or `working_side` differs from the configuration's.
    """
    return SupportConfiguration.load(bundled_configuration_path(name), working_side=working_side)


# ---------------------------------------------------------------------------------------
def _f(v: float) -> float:
    return float(v)


def _l(a: Any) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


def _a(v: tuple[float, ...]) -> FloatArray:
    return np.array(v, dtype=float)


def _sample(s: SampleFile) -> SupportSample:
    d = s.diagnostics
    return SupportSample(
        index=s.index,
        target_position=_a(s.target_position),
        target_normal=_a(s.target_normal),
        target_force=s.target_force,
        q_working=_a(s.q_working),
        support_normal_force=s.support_normal_force,
        posture=_a(s.posture),
        palm_position=_a(s.palm_position),
        diagnostics=SampleDiagnostics(
            hand_position_error=d.hand_position_error,
            hand_angle_error_deg=d.hand_angle_error_deg,
            zmp=_a(d.zmp),
            zmp_margin=d.zmp_margin,
            residual_wrench=_a(d.residual_wrench),
            ground_normal_force=d.ground_normal_force,
            friction_ground=d.friction_ground,
            friction_support=d.friction_support,
            support_force=_a(d.support_force),
            com=_a(d.com),
            torque_utilisation=d.torque_utilisation,
            torque_joint=d.torque_joint,
        ),
    )


def _sample_dict(s: SupportSample) -> dict[str, Any]:
    d = s.diagnostics
    return {
        "index": s.index,
        "target_position": _l(s.target_position),
        "target_normal": _l(s.target_normal),
        "target_force": _f(s.target_force),
        "q_working": _l(s.q_working),
        "support_normal_force": _f(s.support_normal_force),
        "posture": _l(s.posture),
        "palm_position": _l(s.palm_position),
        "diagnostics": {
            "hand_position_error": _f(d.hand_position_error),
            "hand_angle_error_deg": _f(d.hand_angle_error_deg),
            "zmp": _l(d.zmp),
            "zmp_margin": _f(d.zmp_margin),
            "residual_wrench": _l(d.residual_wrench),
            "ground_normal_force": _f(d.ground_normal_force),
            "friction_ground": _f(d.friction_ground),
            "friction_support": _f(d.friction_support),
            "support_force": _l(d.support_force),
            "com": _l(d.com),
            "torque_utilisation": _f(d.torque_utilisation),
            "torque_joint": d.torque_joint,
        },
    }
