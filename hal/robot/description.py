"""The G1 29-DoF robot description, loaded from the one robot data file.

`g1_29dof.json` (a copy of the model facts: kinematic tree, inertials, joint axes and ranges,
collision primitives, sites, actuator classes) is the single source of truth. The MuJoCo model
(`mujoco_model.py`) and the Pinocchio model (`pinocchio_model.py`) are both built from the
`RobotDescription` defined here, so the two can never disagree about the robot.

One change is made on load: each hand is split off its wrist-yaw link into a rigid, massless
child body (`left_hand_link`, `right_hand_link`) so a 6-axis force/torque sensor can sit
between wrist and hand (the paper mounts an ATI Axia80 there). The wrist-yaw link keeps the
full inertial, so masses, CoM and every original body pose are unchanged.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, UnknownNameError
from hal.schema import check_plain, parse_json, read_text

Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")

#: Hand body split off each wrist-yaw link, in the wrist-yaw frame [m]: the F/T flange.
HAND_FLANGE_OFFSET_M = np.array([0.06, 0.0, 0.0])

NUM_JOINTS = 29


@dataclass(frozen=True, kw_only=True)
class Inertial:
    """Mass properties of a body."""

    mass: float
    """Mass [kg]."""
    pos: NDArray[np.float64]
    """Centre of mass in the body frame [m]."""
    quat_wxyz: NDArray[np.float64]
    """Orientation of the principal axes in the body frame (w, x, y, z)."""
    diaginertia: NDArray[np.float64]
    """Principal moments of inertia about the CoM [kg m^2]."""

    def inertia_matrix(self) -> NDArray[np.float64]:
        """Rotational inertia about the CoM, expressed in the body frame [kg m^2]."""
        R = quat_to_matrix(self.quat_wxyz)
        return np.asarray(R @ np.diag(self.diaginertia) @ R.T)


@dataclass(frozen=True, kw_only=True)
class Geom:
    """A collision primitive attached to a body."""

    name: str
    type: Literal["sphere", "capsule", "box", "cylinder"]
    size: NDArray[np.float64]
    """MuJoCo size convention [m] (sphere: r; capsule/cylinder: r, half-length; box: half-sizes)."""
    pos: NDArray[np.float64]
    quat_wxyz: NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Site:
    """A named frame on a body (feet soles, palms, IMUs, the wrist F/T flange)."""

    name: str
    pos: NDArray[np.float64]
    """Position in the body frame [m]."""
    quat_wxyz: NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Joint:
    """A hinge joint between a body and its parent."""

    name: str
    axis: NDArray[np.float64]
    """Unit rotation axis in the body frame."""
    range: tuple[float, float]
    """Position limits [rad]."""


@dataclass(frozen=True, kw_only=True)
class Body:
    """A rigid body of the kinematic tree."""

    name: str
    parent: str
    """Parent body name, or "world" for the floating base."""
    pos: NDArray[np.float64]
    """Body origin in the parent frame [m] (for the base: the nominal initial position)."""
    quat_wxyz: NDArray[np.float64]
    inertial: Inertial | None
    """None for massless rigid attachments (the hand bodies)."""
    joint: Joint | None
    """None for the floating base and for rigid attachments."""
    floating: bool = False
    geoms: tuple[Geom, ...] = ()
    sites: tuple[Site, ...] = ()


@dataclass(frozen=True, kw_only=True)
class MotorClass:
    """A Unitree motor type."""

    name: str
    effort_nm: float
    """Peak torque of one motor [Nm]."""
    velocity_rad_s: float
    reflected_inertia_kgm2: float


@dataclass(frozen=True, kw_only=True)
class Actuator:
    """The drive of one joint, in Unitree motor index order."""

    motor_index: int
    joint: str
    motor_class: str
    motors_in_parallel: int
    armature_kgm2: float
    """Reflected rotor inertia seen by the joint [kg m^2]."""
    effort_limit_nm: float
    """Joint torque limit [Nm]."""
    velocity_limit_rad_s: float
    reference_kp: float
    """Reference stiffness [Nm/rad]: armature * (2 pi 10 Hz)^2."""
    reference_kd: float
    """Reference damping [Nm s/rad]: 2 * 2.0 * armature * (2 pi 10 Hz)."""


@dataclass(frozen=True, kw_only=True)
class RobotDescription:
    """Everything the runtime knows about the robot, in Unitree motor order where indexed."""

    name: str
    source: str
    bodies: tuple[Body, ...]
    actuators: tuple[Actuator, ...]
    motor_classes: dict[str, MotorClass]
    keyframes: dict[str, dict[str, Any]] = field(default_factory=dict)
    total_mass_kg: float = 0.0

    # -- lookups --------------------------------------------------------------------------
    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """The 29 joint names in Unitree motor index order."""
        return tuple(a.joint for a in self.actuators)

    @cached_property
    def _joint_index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.joint_names)}

    def joint_index(self, name: str) -> int:
        """Motor index of a joint; raises `UnknownNameError` listing valid names."""
        try:
            return self._joint_index[name]
        except KeyError:
            raise UnknownNameError("joint", name, self.joint_names) from None

    def joint_indices(self, names: list[str] | tuple[str, ...]) -> NDArray[np.intp]:
        return np.array([self.joint_index(n) for n in names], dtype=np.intp)

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise UnknownNameError("body", name, [b.name for b in self.bodies])

    @cached_property
    def joints(self) -> dict[str, Joint]:
        return {b.joint.name: b.joint for b in self.bodies if b.joint is not None}

    # -- per-joint arrays in motor order --------------------------------------------------
    @cached_property
    def q_lower(self) -> NDArray[np.float64]:
        """Lower position limits [rad], motor order."""
        return np.array([self.joints[n].range[0] for n in self.joint_names])

    @cached_property
    def q_upper(self) -> NDArray[np.float64]:
        """Upper position limits [rad], motor order."""
        return np.array([self.joints[n].range[1] for n in self.joint_names])

    @cached_property
    def effort_limit(self) -> NDArray[np.float64]:
        """Torque limits [Nm], motor order."""
        return np.array([a.effort_limit_nm for a in self.actuators])

    @cached_property
    def velocity_limit(self) -> NDArray[np.float64]:
        """Velocity limits [rad/s], motor order."""
        return np.array([a.velocity_limit_rad_s for a in self.actuators])

    @cached_property
    def armature(self) -> NDArray[np.float64]:
        return np.array([a.armature_kgm2 for a in self.actuators])

    @cached_property
    def reference_kp(self) -> NDArray[np.float64]:
        return np.array([a.reference_kp for a in self.actuators])

    @cached_property
    def reference_kd(self) -> NDArray[np.float64]:
        return np.array([a.reference_kd for a in self.actuators])

    def keyframe_q(self, name: str = "knees_bent_stand") -> NDArray[np.float64]:
        """Joint positions [rad] of a keyframe, motor order (joints it omits are 0)."""
        if name not in self.keyframes:
            raise UnknownNameError("keyframe", name, self.keyframes)
        q = np.zeros(NUM_JOINTS)
        for joint, value in self.keyframes[name]["joint_pos"].items():
            q[self.joint_index(joint)] = value
        return q

    # -- named groups ---------------------------------------------------------------------
    def arm_joints(self, side: Side) -> tuple[str, ...]:
        """The 7 joints of one arm, shoulder to wrist, in motor order."""
        return tuple(n for n in self.joint_names if n.startswith(f"{side}_") and _is_arm(n))

    def leg_joints(self, side: Side) -> tuple[str, ...]:
        return tuple(n for n in self.joint_names if n.startswith(f"{side}_") and not _is_arm(n))

    def waist_joints(self) -> tuple[str, ...]:
        return tuple(n for n in self.joint_names if n.startswith("waist_"))


def _is_arm(joint: str) -> bool:
    return any(k in joint for k in ("shoulder", "elbow", "wrist"))


def other_side(side: Side) -> Side:
    return "left" if side == "right" else "right"


def quat_to_matrix(q_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------
def _vec(raw: dict[str, Any], key: str, n: int, where: str) -> NDArray[np.float64]:
    value = raw.get(key)
    arr = np.asarray(value, dtype=float) if value is not None else None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError("bad vector", source=where, key=key, expected=f"{n} finite numbers", found=value)
    return arr


def _parse_body(raw: dict[str, Any], src: str) -> Body:
    where = f"{src}: body '{raw.get('name')}'"
    inertial = None
    if "inertial" in raw:
        ri = raw["inertial"]
        inertial = Inertial(
            mass=float(ri["mass"]),
            pos=_vec(ri, "pos", 3, where),
            quat_wxyz=_vec(ri, "quat_wxyz", 4, where),
            diaginertia=_vec(ri, "diaginertia", 3, where),
        )
    joint = None
    floating = False
    for rj in raw.get("joints", []):
        if rj["type"] == "free":
            floating = True
        elif rj["type"] == "hinge":
            if np.linalg.norm(np.asarray(rj.get("pos", [0, 0, 0]))) > 0:
                raise ConfigError("hinge joints must sit at the body origin", source=where, key="pos")
            joint = Joint(name=rj["name"], axis=_vec(rj, "axis", 3, where), range=tuple(rj["range"]))
        else:
            raise ConfigError(
                "unsupported joint type", source=where, key="type", expected="hinge|free", found=rj["type"]
            )
    geoms = tuple(
        Geom(
            name=g["name"],
            type=g["type"],
            size=np.asarray(g["size"], dtype=float),
            pos=_vec(g, "pos", 3, where),
            quat_wxyz=_vec(g, "quat_wxyz", 4, where),
        )
        for g in raw.get("collision_geoms", [])
    )
    sites = tuple(
        Site(name=s["name"], pos=_vec(s, "pos", 3, where), quat_wxyz=_vec(s, "quat_wxyz", 4, where))
        for s in raw.get("sites", [])
    )
    return Body(
        name=raw["name"],
        parent=raw["parent"],
        pos=_vec(raw, "pos", 3, where),
        quat_wxyz=_vec(raw, "quat_wxyz", 4, where),
        inertial=inertial,
        joint=joint,
        floating=floating,
        geoms=geoms,
        sites=sites,
    )


def _split_hands(bodies: list[Body]) -> list[Body]:
    """Move each hand's geom and palm site onto a massless child body behind an F/T flange."""
    out: list[Body] = []
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    for body in bodies:
        side = body.name.split("_")[0]
        if body.name != f"{side}_wrist_yaw_link":
            out.append(body)
            continue
        hand_geoms = tuple(
            Geom(name=g.name, type=g.type, size=g.size, pos=g.pos - HAND_FLANGE_OFFSET_M, quat_wxyz=g.quat_wxyz)
            for g in body.geoms
            if "hand" in g.name
        )
        palm_sites = [
            Site(name=s.name, pos=s.pos - HAND_FLANGE_OFFSET_M, quat_wxyz=s.quat_wxyz)
            for s in body.sites
            if "palm" in s.name
        ]
        hand_sites = (*palm_sites, Site(name=f"{side}_wrist_ft", pos=np.zeros(3), quat_wxyz=identity))
        out.append(
            Body(
                name=body.name,
                parent=body.parent,
                pos=body.pos,
                quat_wxyz=body.quat_wxyz,
                inertial=body.inertial,
                joint=body.joint,
                geoms=tuple(g for g in body.geoms if "hand" not in g.name),
                sites=tuple(s for s in body.sites if "palm" not in s.name),
            )
        )
        out.append(
            Body(
                name=f"{side}_hand_link",
                parent=body.name,
                pos=HAND_FLANGE_OFFSET_M.copy(),
                quat_wxyz=identity.copy(),
                inertial=None,
                joint=None,
                geoms=hand_geoms,
                sites=hand_sites,
            )
        )
    return out


def load_description(path: str | Path | None = None) -> RobotDescription:
    """Load the robot description (default: the bundled G1 29-DoF data file).

    The file is read by `hal.schema` (a regular UTF-8 file of bounded size, strict JSON: NaN,
    Infinity, duplicate keys and deep nesting refused).

    Raises:
        ConfigError: the file is unreadable or not strict JSON, is missing a key or holds a
            malformed value (named).
    """
    if path is None:
        file: str | Path = Path(str(resources.files("hal.robot").joinpath("data/g1_29dof.json")))
        src = "hal/robot/data/g1_29dof.json"
    else:
        file, src = path, str(path)
    raw = check_plain(parse_json(read_text(file, what="robot description"), src), src)
    if not isinstance(raw, dict):
        raise ConfigError("expected a JSON object", source=src, found=type(raw).__name__)
    for key in ("robot", "bodies", "actuators"):
        if key not in raw:
            raise ConfigError("missing key", source=src, key=key)
    try:
        return _parse_description(raw, src)
    except KeyError as exc:
        raise ConfigError("missing key", source=src, key=str(exc.args[0])) from exc
    except (TypeError, ValueError, AttributeError, IndexError) as exc:
        raise ConfigError(f"malformed robot description: {' '.join(str(exc).split())[:200]}", source=src) from exc


def _parse_description(raw: dict[str, Any], src: str) -> RobotDescription:
    bodies = _split_hands([_parse_body(b, src) for b in raw["bodies"]])
    classes = {
        name: MotorClass(
            name=name,
            effort_nm=float(mc["effort_nm"]),
            velocity_rad_s=float(mc["velocity_rad_s"]),
            reflected_inertia_kgm2=float(mc["reflected_inertia_kgm2"]),
        )
        for name, mc in raw["actuators"]["motor_classes"].items()
    }
    acts = sorted(
        (
            Actuator(
                motor_index=int(a["motor_index"]),
                joint=a["name"],
                motor_class=a["motor_class"],
                motors_in_parallel=int(a["motors_in_parallel"]),
                armature_kgm2=float(a["armature_kgm2"]),
                effort_limit_nm=float(a["effort_limit_nm"]),
                velocity_limit_rad_s=float(a["velocity_limit_rad_s"]),
                reference_kp=float(a["reference_kp"]),
                reference_kd=float(a["reference_kd"]),
            )
            for a in raw["actuators"]["joints"]
        ),
        key=lambda a: a.motor_index,
    )
    if [a.motor_index for a in acts] != list(range(NUM_JOINTS)):
        raise ConfigError(
            "motor indices must be 0..28 without gaps",
            source=src,
            key="actuators.joints[].motor_index",
            expected="0..28",
            found=[a.motor_index for a in acts],
        )
    hinge_names = {b.joint.name for b in bodies if b.joint is not None}
    for a in acts:
        if a.joint not in hinge_names:
            raise UnknownNameError("joint", a.joint, sorted(hinge_names), source=src, key="actuators.joints[].name")
    return RobotDescription(
        name=raw["robot"],
        source=raw.get("source", ""),
        bodies=tuple(bodies),
        actuators=tuple(acts),
        motor_classes=classes,
        keyframes=raw.get("keyframes", {}),
        total_mass_kg=float(raw.get("total_mass_kg", 0.0)),
    )


@functools.cache
def default_description() -> RobotDescription:
    """The bundled G1 description, loaded once per process (it is immutable)."""
    return load_description()
