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
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from hal.errors import ConfigError, ShsError, UnknownNameError

FloatArray = NDArray[np.float64]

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


class InvalidSupportConfigurationError(ShsError):
    """A support configuration that failed validation was loaded without `allow_invalid`."""


@dataclass(frozen=True, kw_only=True)
class Violation:
    """One violated requirement of a solve."""

    term: str
    """What is violated (e.g. "work_position", "zmp", "solver")."""
    samples: tuple[int, ...]
    """Offending sample indices (empty for shared terms)."""
    message: str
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
    """How the solve went."""

    status: Literal["success", "failed"]
    message: str
    """SLSQP's exit message."""
    exit_mode: int
    """SLSQP exit mode (0: converged; 8: line-search limit at a stationary point; 9: iteration limit)."""
    iterations: int
    """SLSQP iterations."""
    warm_start_iterations: int
    """Levenberg-Marquardt warm-start iterations (0 without warm start)."""
    evaluations: int
    """Objective/gradient evaluations over both stages."""
    time_s: float
    """Wall time of the whole solve [s]."""
    objective: float
    terms: dict[str, float]
    """Value of every objective term."""
    gradients: Literal["analytic", "finite-difference"] = "analytic"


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
    def from_dict(cls, data: Any, source: str = "<dict>", *, allow_invalid: bool = False) -> SupportConfiguration:
        """Parse plain data; raises `ConfigError` naming the key on a malformed file.

        Raises:
            InvalidSupportConfigurationError: the file records a failed or invalid solve and
                `allow_invalid` is False.
        """
        r = _Reader(data, source)
        fmt = r.get("format", str)
        if fmt != SUPPORT_FORMAT:
            raise ConfigError(
                "not a support-configuration file", source=source, key="format", expected=SUPPORT_FORMAT, found=fmt
            )
        version = r.get("version", int)
        if version != SUPPORT_VERSION:
            raise ConfigError(
                "unsupported version", source=source, key="version", expected=SUPPORT_VERSION, found=version
            )
        status = r.get("status", str)
        valid = r.get("valid", bool)
        violations = tuple(
            Violation(
                term=str(v["term"]),
                samples=tuple(int(i) for i in v.get("samples", [])),
                message=str(v.get("message", "")),
            )
            for v in r.get("violations", list)
        )
        if (status != "success" or not valid) and not allow_invalid:
            detail = "; ".join(f"{v.term}: {v.message}" for v in violations) or "no details recorded"
            raise InvalidSupportConfigurationError(
                f"{source}: records a failed TRSO solve (status {status}, valid {valid}): {detail}"
            )
        joint_names = tuple(r.get("joint_names", list))
        if len(joint_names) != 29:
            raise ConfigError("expected the 29 joint names", source=source, key="joint_names", found=len(joint_names))
        xs = r.get("x_s", dict)
        missing = [n for n in X_S_NAMES if n not in xs]
        if missing:
            raise ConfigError("missing x_s entries", source=source, key=f"x_s.{missing[0]}")
        hand = r.sub("hand")
        sup = r.sub("support_hand")
        sol = r.sub("solver")
        samples = []
        for i, raw in enumerate(r.get("samples", list)):
            sr = _Reader(raw, source, f"samples[{i}].")
            dg = sr.sub("diagnostics")
            samples.append(
                SupportSample(
                    index=sr.get("index", int),
                    target_position=sr.vec("target_position", 3),
                    target_normal=sr.vec("target_normal", 3),
                    target_force=sr.get("target_force", float),
                    q_working=sr.vec("q_working", 7),
                    support_normal_force=sr.get("support_normal_force", float),
                    posture=sr.vec("posture", 29),
                    palm_position=sr.vec("palm_position", 3),
                    diagnostics=SampleDiagnostics(
                        hand_position_error=dg.get("hand_position_error", float),
                        hand_angle_error_deg=dg.get("hand_angle_error_deg", float),
                        zmp=dg.vec("zmp", 2),
                        zmp_margin=dg.get("zmp_margin", float),
                        residual_wrench=dg.vec("residual_wrench", 6),
                        ground_normal_force=dg.get("ground_normal_force", float),
                        friction_ground=dg.get("friction_ground", float),
                        friction_support=dg.get("friction_support", float),
                        support_force=dg.vec("support_force", 3),
                        com=dg.vec("com", 3),
                        torque_utilisation=dg.get("torque_utilisation", float),
                        torque_joint=dg.get("torque_joint", str),
                    ),
                )
            )
        if not samples:
            raise ConfigError("no samples", source=source, key="samples")
        region = r.sub("region")
        base = r.sub("base")
        return cls(
            region_name=region.get("name", str),
            region_file=region.get("file", str),
            region_sha256=region.get("sha256", str),
            robot=r.get("robot", str),
            working_side=_side(r.get("working_side", str), source),
            joint_names=joint_names,
            x_s=np.array([float(xs[n]) for n in X_S_NAMES]),
            base_position=base.vec("position", 3),
            base_quat_wxyz=base.vec("quat_wxyz", 4),
            k_star=r.vec("k_star", 18),
            contact_offset=hand.vec("contact_offset", 3),
            palm_axis=hand.vec("palm_axis", 3),
            support=SupportHandDiagnostics(
                contact_point=sup.vec("contact_point", 3),
                palm_position=sup.vec("palm_position", 3),
                plane_distance=sup.get("plane_distance", float),
                region_margin=sup.get("region_margin", float),
                angle_error_deg=sup.get("angle_error_deg", float),
            ),
            samples=tuple(samples),
            solver=SolverInfo(
                status="success" if sol.get("status", str) == "success" else "failed",
                message=sol.get("message", str),
                exit_mode=sol.get("exit_mode", int),
                iterations=sol.get("iterations", int),
                warm_start_iterations=sol.get("warm_start_iterations", int),
                evaluations=sol.get("evaluations", int),
                time_s=sol.get("time_s", float),
                objective=sol.get("objective", float),
                terms={str(k): float(v) for k, v in sol.get("terms", dict).items()},
                gradients="finite-difference" if sol.get("gradients", str) == "finite-difference" else "analytic",
            ),
            valid=bool(valid),
            violations=violations,
            settings=dict(r.get("settings", dict)),
        )

    @classmethod
    def load(cls, path: str | Path, *, allow_invalid: bool = False) -> SupportConfiguration:
        """Load a support-configuration file.

        Raises:
            ConfigError: unreadable or malformed file (naming the key).
            InvalidSupportConfigurationError: a failed solve, unless `allow_invalid`.
        """
        src = str(path)
        try:
            data = yaml.safe_load(Path(path).read_text())
        except OSError as exc:
            raise ConfigError(f"cannot read support configuration: {exc.strerror}", source=src) from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"invalid YAML: {exc}", source=src) from exc
        return cls.from_dict(data, source=src, allow_invalid=allow_invalid)


#: Bundled solved configurations (files `data/<name lower>_support.yaml`).
BUNDLED_CONFIGURATIONS = ("T1", "T2", "T3")


def bundled_configuration_path(name: str = "T1") -> Path:
    """Path of a bundled solved support configuration (T1 by default)."""
    if name not in BUNDLED_CONFIGURATIONS:
        raise UnknownNameError("bundled support configuration", name, BUNDLED_CONFIGURATIONS)
    return Path(str(resources.files("shs_runtime.trso").joinpath(f"data/{name.lower()}_support.yaml")))


def load_bundled_configuration(name: str = "T1") -> SupportConfiguration:
    """Load a bundled solved support configuration (T1, T2, T3)."""
    return SupportConfiguration.load(bundled_configuration_path(name))


# ---------------------------------------------------------------------------------------
def _f(v: float) -> float:
    return float(v)


def _l(a: Any) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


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


def _side(v: str, source: str) -> Literal["left", "right"]:
    if v == "left":
        return "left"
    if v == "right":
        return "right"
    raise ConfigError("invalid choice", source=source, key="working_side", expected="left or right", found=v)


class _Reader:
    """Typed access to a mapping with errors naming the dotted key."""

    def __init__(self, data: Any, source: str, prefix: str = "") -> None:
        if not isinstance(data, dict):
            raise ConfigError(
                "expected a mapping", source=source, key=prefix.rstrip(".") or None, found=type(data).__name__
            )
        self.data, self.source, self.prefix = data, source, prefix

    def get(self, key: str, tp: type) -> Any:
        if key not in self.data:
            raise ConfigError("missing required key", source=self.source, key=self.prefix + key)
        v = self.data[key]
        if tp is float and isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
        if tp is int and isinstance(v, int) and not isinstance(v, bool):
            return v
        if tp in (str, bool, list, dict) and isinstance(v, tp):
            return v
        raise ConfigError(f"expected {tp.__name__}", source=self.source, key=self.prefix + key, found=v)

    def sub(self, key: str) -> _Reader:
        return _Reader(self.get(key, dict), self.source, f"{self.prefix}{key}.")

    def vec(self, key: str, n: int) -> FloatArray:
        v = self.get(key, list)
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise ConfigError(
                "bad vector", source=self.source, key=self.prefix + key, expected=f"{n} finite numbers", found=v
            )
        return a
