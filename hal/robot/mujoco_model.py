"""Build the G1 as a `mujoco.MjSpec` from the robot description.

The robot spec holds bodies, joints (with armature and limits), collision primitives, sites
and one PD actuator per joint. The scene (floor, surfaces, sensors, solver options) is added
by `hal.sim.scene`; this module only knows the robot.

The PD law lives in MuJoCo itself so it is evaluated at every physics substep, like a motor
driver: a general actuator with gain 1 and affine bias (0, -kp, -kd) produces
`tau = ctrl - kp q - kd dq`; writing `ctrl = kp q* + kd dq* + tau_ff` gives
`tau = kp (q* - q) + kd (dq* - dq) + tau_ff`, clamped to the effort limit by `forcerange`.
The bias gains are updated when the command's gains change (`set_pd_gains`).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.robot.description import RobotDescription

_GEOM_TYPES = {
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
}

#: Collision bits: robot geoms collide with the environment, not with each other.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 0
ENV_CONTYPE, ENV_CONAFFINITY = 0, 1


def actuator_name(joint: str) -> str:
    return joint.removesuffix("_joint") + "_motor"


MESH_SUFFIXES = (".stl", ".STL", ".obj", ".OBJ")


def find_visual_meshes(desc: RobotDescription, mesh_dir: Path) -> dict[str, Path]:
    """Map body name -> mesh file `<body name>.stl|.obj` found in `mesh_dir`.

    Raises:
        ConfigError: the directory does not exist or holds no mesh for any body.
    """
    if not mesh_dir.is_dir():
        raise ConfigError("mesh directory does not exist", source=str(mesh_dir), key="mesh_dir")
    found: dict[str, Path] = {}
    for body in desc.bodies:
        for suffix in MESH_SUFFIXES:
            path = mesh_dir / f"{body.name}{suffix}"
            if path.is_file():
                found[body.name] = path
                break
    if not found:
        raise ConfigError(
            "no visual mesh found for any body",
            source=str(mesh_dir),
            key="mesh_dir",
            expected=f"files named <body>.stl or <body>.obj, e.g. {desc.bodies[0].name}.stl",
        )
    return found


def build_robot_spec(
    desc: RobotDescription,
    *,
    base_name: str = "floating_base_joint",
    mesh_dir: str | Path | None = None,
) -> mujoco.MjSpec:
    """Return an MjSpec containing only the robot (no floor, no options beyond defaults).

    Args:
        desc: the robot description.
        base_name: name of the free joint.
        mesh_dir: optional directory of visual meshes named after the bodies (e.g. the
            G1 meshes a user has). They are visual only: no collision, no inertia; bodies
            without a mesh keep their collision primitives as visuals.
    """
    spec = mujoco.MjSpec()
    spec.modelname = desc.name
    spec.compiler.degree = False  # joint ranges are in radians
    # Keep the inertials exactly as given: no inference from geoms, no inertia balancing.
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.balanceinertia = False
    spec.compiler.boundmass = 0.0
    spec.compiler.boundinertia = 0.0

    meshes = find_visual_meshes(desc, Path(mesh_dir)) if mesh_dir is not None else {}
    handles: dict[str, mujoco.MjsBody] = {"world": spec.worldbody}
    for body in desc.bodies:
        parent = handles[body.parent]
        b = parent.add_body(name=body.name, pos=body.pos, quat=body.quat_wxyz)
        if body.inertial is not None:
            b.explicitinertial = True
            b.mass = body.inertial.mass
            b.ipos = body.inertial.pos
            b.iquat = body.inertial.quat_wxyz
            b.inertia = body.inertial.diaginertia
        else:
            # Rigid massless attachment (hand behind the F/T flange).
            b.explicitinertial = True
            b.mass = 0.0
            b.inertia = np.zeros(3)
        if body.floating:
            b.add_freejoint(name=base_name)
        elif body.joint is not None:
            act = next(a for a in desc.actuators if a.joint == body.joint.name)
            b.add_joint(
                name=body.joint.name,
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=body.joint.axis,
                range=body.joint.range,
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                armature=act.armature_kgm2,
            )
        for g in body.geoms:
            size = np.zeros(3)
            size[: len(g.size)] = g.size
            b.add_geom(
                name=g.name,
                type=_GEOM_TYPES[g.type],
                size=size,
                pos=g.pos,
                quat=g.quat_wxyz,
                contype=ROBOT_CONTYPE,
                conaffinity=ROBOT_CONAFFINITY,
                rgba=[0.7, 0.7, 0.75, 1.0],
            )
        for s in body.sites:
            b.add_site(name=s.name, pos=s.pos, quat=s.quat_wxyz, size=[0.01, 0, 0])
        if body.name in meshes:
            spec.add_mesh(name=f"{body.name}_visual", file=str(meshes[body.name].resolve()))
            b.add_geom(
                name=f"{body.name}_visual",
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"{body.name}_visual",
                contype=0,
                conaffinity=0,
                group=2,
                density=0.0,
                rgba=[0.8, 0.8, 0.82, 1.0],
            )
        handles[body.name] = b

    for act in desc.actuators:
        a = spec.add_actuator(name=actuator_name(act.joint), target=act.joint)
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        gain = np.zeros(10)
        gain[0] = 1.0
        a.gainprm = gain
        bias = np.zeros(10)
        bias[1] = -act.reference_kp
        bias[2] = -act.reference_kd
        a.biasprm = bias
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-act.effort_limit_nm, act.effort_limit_nm]
    return spec


def set_pd_gains(model: mujoco.MjModel, kp: NDArray[np.float64], kd: NDArray[np.float64]) -> None:
    """Set the per-actuator PD gains (actuator order = motor order)."""
    model.actuator_biasprm[:, 1] = -kp
    model.actuator_biasprm[:, 2] = -kd
