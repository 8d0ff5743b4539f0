"""The SHS MuJoCo scene: the G1, a floor, a rigid vertical task surface, a support surface,
IMU and wrist force/torque sensors, and the solver options.

Either panel may be absent (`task_surface: null`, `support_surface: null`): an empty floor for
a locomotion policy. What needs a panel asks for it with `SceneConfig.require`, which refuses
with one `ConfigError` naming the key, before anything moves.

World frame: x forward (towards the surfaces), y left, z up; the robot starts with its foot
midpoint at the origin facing +x. Surface normals point out of the surface, towards the robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Final, Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, UnknownNameError
from hal.robot.description import RobotDescription, Side
from hal.robot.mujoco_model import ENV_CONAFFINITY, ENV_CONTYPE, build_robot_spec
from hal.schema import Range, require

Vec3 = tuple[float, float, float]
WorldCoord = Annotated[float, Range(-100.0, 100.0)]
"""A world coordinate [m]."""
Direction = Annotated[float, Range(-1.0, 1.0)]
"""A component of a direction (a unit vector, or near one)."""
Length = Annotated[float, Range(0.0, 10.0, lo_open=True)]
"""An extent of a panel [m]."""
Friction = Annotated[float, Range(0.0, 5.0)]
"""A MuJoCo sliding friction coefficient."""
Unit = Annotated[float, Range(0.0, 1.0)]
"""A MuJoCo impedance dmin/dmax/midpoint, or the width [m]."""
TimeConstant = Annotated[float, Range(0.0, 1.0, lo_open=True)]
"""A contact time constant [s]."""
DampingRatio = Annotated[float, Range(0.0, 10.0, lo_open=True)]
ImpPower = Annotated[float, Range(1.0, 10.0)]


@dataclass(frozen=True, kw_only=True)
class SurfaceConfig:
    """A rigid planar panel (a thin box) the robot can touch."""

    enabled: bool = True
    """False removes the panel from the scene."""
    center: tuple[WorldCoord, WorldCoord, WorldCoord]
    """Centre of the contact face, world frame [m]."""
    normal: tuple[Direction, Direction, Direction]
    """Outward unit normal of the contact face (towards the robot)."""
    size: tuple[Length, Length]
    """Extent of the face [m]: (width along the horizontal in-plane axis, height)."""
    thickness: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.05
    """Panel thickness behind the face [m]."""
    friction: Friction = 0.8
    """Sliding friction coefficient against the hands."""

    def validate(self, source: str) -> None:
        n = np.asarray(self.normal)
        require(
            bool(np.linalg.norm(n) > 0.5),
            "normal must be a non-zero vector",
            source=source,
            key="normal",
            found=self.normal,
        )

    def unit_normal(self) -> NDArray[np.float64]:
        n = np.asarray(self.normal, dtype=float)
        return n / np.linalg.norm(n)

    def frame(self) -> NDArray[np.float64]:
        """world_R_surface: columns (in-plane horizontal-ish axis, in-plane second axis, normal)."""
        n = self.unit_normal()
        ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(ref, n)
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        return np.column_stack([u, v, n])


def _default_task_surface() -> SurfaceConfig:
    # A wall panel in front of the robot, to the working (right) side. Friction 0.3: a hard
    # polymer hand cap on a rigid panel, the value the paper's 70 N figure-eight implies for the
    # 5 Nm wrist motors (docs/experiments.md, "Task-surface friction").
    return SurfaceConfig(center=(0.50, -0.20, 1.00), normal=(-1.0, 0.0, 0.0), size=(0.60, 1.00), friction=0.3)


def _default_support_surface() -> SurfaceConfig:
    # A separate panel for the supporting (left) hand, coplanar with the task surface.
    return SurfaceConfig(center=(0.50, 0.35, 1.00), normal=(-1.0, 0.0, 0.0), size=(0.40, 1.00), friction=0.8)


@dataclass(frozen=True, kw_only=True)
class ContactConfig:
    """Contact model parameters (MuJoCo)."""

    ground_friction: Annotated[float, Range(0.0, 5.0, lo_open=True)] = 1.0
    """Foot-floor sliding friction coefficient."""
    solref: tuple[TimeConstant, DampingRatio] = (0.01, 1.0)
    """Contact stiffness/damping as (time constant [s], damping ratio) (MuJoCo's negative
    direct stiffness/damping form is not accepted)."""
    solimp: tuple[Unit, Unit, Unit, Unit, ImpPower] = (0.95, 0.99, 0.001, 0.5, 2.0)
    """Impedance (dmin, dmax, width [m], midpoint, power), as MuJoCo's `solimp`."""
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    """Elliptic: the pyramidal cone lets loaded feet creep several mm/s."""
    impratio: Annotated[float, Range(1.0, 1000.0)] = 100.0
    """Frictional-to-normal impedance ratio; high values stop creep under load."""
    foot_contacts: Literal["edges", "all"] = "edges"
    """Which sole capsules touch the floor. "edges": the two outer long capsules, i.e. four
    contact points at the corners of the sole (the hull loses 8 mm per side at the toe); "all":
    all seven (14 contacts per foot). On a flat rigid floor the inner capsules carry no
    information and cost more than half the physics time."""


@dataclass(frozen=True, kw_only=True)
class SolverConfig:
    """MuJoCo's constraint solver and integrator (`mjOption`), as scene configuration."""

    integrator: Literal["implicitfast", "implicit", "euler", "rk4"] = "implicitfast"
    tolerance: Annotated[float, Range(0.0, 1e-2)] = 1e-6
    """Solver convergence tolerance (MuJoCo's default is 1e-8; 1e-6 is ~10% faster, but lets a
    loaded foot creep: issue 13 measures it)."""
    iterations: Annotated[int, Range(1, 1000)] = 100
    """Main solver iterations (MuJoCo's default)."""
    ls_iterations: Annotated[int, Range(1, 1000)] = 50
    """Line-search iterations (MuJoCo's default)."""
    noslip_iterations: Annotated[int, Range(0, 1000)] = 0
    """Noslip post-processing iterations (0: off, MuJoCo's default): removes residual slip of
    frictional contacts at extra cost."""


TASK_SURFACE: Final = "task_surface"
SUPPORT_SURFACE: Final = "support_surface"
FLOOR = "floor"
Panel = Literal["task_surface", "support_surface"]
"""The name of a panel: its `SceneConfig` field, MuJoCo body and geom."""
PANELS: tuple[Panel, Panel] = (TASK_SURFACE, SUPPORT_SURFACE)
PANEL_OF: dict[str, Panel] = {"task": TASK_SURFACE, "support": SUPPORT_SURFACE}
"""The panel of a surface as the calibration and the probe name it ("task", "support")."""


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """Everything in the world that is not the robot."""

    task_surface: SurfaceConfig | None = field(default_factory=_default_task_surface)
    """The panel the working hand pushes on; None: no task panel in the scene."""
    support_surface: SurfaceConfig | None = field(default_factory=_default_support_surface)
    """The panel the supporting hand braces on; None: no support panel in the scene."""
    contact: ContactConfig = field(default_factory=ContactConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    working_side: Side = "right"
    """The hand carrying the F/T sensor and doing the task; the other one braces."""
    timestep: Annotated[float, Range(0.0, 0.005, lo_open=True)] = 0.001
    """Physics step [s] (the PD law is evaluated at every step, like a motor driver)."""
    mesh_dir: str | None = None
    """Optional directory of visual meshes named `<body>.stl|.obj` (visual only)."""

    def panel(self, which: Panel) -> SurfaceConfig | None:
        """The panel `which` ("task_surface" or "support_surface"), None when the scene has none."""
        if which == TASK_SURFACE:
            return self.task_surface
        if which == SUPPORT_SURFACE:
            return self.support_surface
        raise UnknownNameError("panel", str(which), PANELS, key="which")

    def panels(self) -> dict[Panel, SurfaceConfig]:
        """The panels the scene has, by name (an absent one is left out)."""
        out: dict[Panel, SurfaceConfig] = {}
        for which in PANELS:
            s = self.panel(which)
            if s is not None:
                out[which] = s
        return out

    def require(self, which: Panel, why: str, *, source: str | None = None) -> SurfaceConfig:
        """The panel `which`, for something that can not run without it.

        Args:
            which: "task_surface" or "support_surface".
            why: what needs it, as a clause ("the bracing main job presses on it").
            source: the file the scene came from, when known.

        Raises:
            ConfigError: the scene has no such panel (`null` in YAML); names the key
                `sim.scene.<which>`, what needs it and what was found.
        """
        s = self.panel(which)
        if s is None:
            name = which.replace("_", " ")
            raise ConfigError(
                f"the sim scene has no {name}",
                source=source,
                key=f"sim.scene.{which}",
                expected=f"a {name}: {why}",
                found="null",
            )
        return s


def add_surface(spec: mujoco.MjSpec, name: str, cfg: SurfaceConfig) -> None:
    """Add a panel as a static body so it can be moved (`body_pos`) or disabled at run time."""
    R = cfg.frame()
    n = R[:, 2]
    centre = np.asarray(cfg.center, dtype=float) - n * cfg.thickness / 2
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.flatten())
    body = spec.worldbody.add_body(name=name, pos=centre, quat=quat)
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[cfg.size[0] / 2, cfg.size[1] / 2, cfg.thickness / 2],
        friction=[cfg.friction, 0.005, 0.0001],
        contype=ENV_CONTYPE if cfg.enabled else 0,
        conaffinity=ENV_CONAFFINITY if cfg.enabled else 0,
        rgba=[0.55, 0.6, 0.75, 1.0] if cfg.enabled else [0.55, 0.6, 0.75, 0.0],
    )


INTEGRATORS = {
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}


def build_scene(desc: RobotDescription, cfg: SceneConfig) -> mujoco.MjSpec:
    """Robot + world + sensors as one MjSpec."""
    spec = build_robot_spec(desc, mesh_dir=cfg.mesh_dir)
    spec.option.timestep = cfg.timestep
    spec.option.gravity = [0.0, 0.0, -9.81]
    c = cfg.contact
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if c.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.impratio = c.impratio
    sv = cfg.solver
    spec.option.integrator = INTEGRATORS[sv.integrator]
    spec.option.tolerance = sv.tolerance
    spec.option.iterations = sv.iterations
    spec.option.ls_iterations = sv.ls_iterations
    spec.option.noslip_iterations = sv.noslip_iterations
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    # Contact parameters for every robot geom (the env side mixes in the same values).
    for geom in spec.geoms:
        geom.solref = list(c.solref)
        geom.solimp = list(c.solimp)
        geom.friction = [c.ground_friction, 0.005, 0.0001]
    if c.foot_contacts == "edges":
        for geom in spec.geoms:
            if any(f"_foot{k}_collision" in geom.name for k in (1, 3, 4, 5, 7)):
                geom.contype = 0
    spec.worldbody.add_geom(
        name=FLOOR,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        friction=[c.ground_friction, 0.005, 0.0001],
        solref=list(c.solref),
        solimp=list(c.solimp),
        contype=ENV_CONTYPE,
        conaffinity=ENV_CONAFFINITY,
        rgba=[0.3, 0.33, 0.36, 1.0],
    )
    for which, panel in cfg.panels().items():  # an absent panel has no body at all
        add_surface(spec, which, panel)
    # Friction between a hand and a panel is the panel's (MuJoCo takes the max of the pair,
    # so hands get a low coefficient and panels carry theirs).
    for side in ("left", "right"):
        for geom in spec.geoms:
            if geom.name == f"{side}_hand_collision":
                geom.friction = [0.1, 0.005, 0.0001]
    spec.worldbody.add_light(
        name="sun", pos=[0, 0, 3.0], dir=[0, 0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    spec.worldbody.add_camera(name="side", pos=[0.3, -2.2, 1.2], xyaxes=[1, 0, 0, 0, 0.3, 1])

    spec.add_sensor(
        name="imu_quat",
        type=mujoco.mjtSensor.mjSENS_FRAMEQUAT,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="imu_in_pelvis",
    )
    spec.add_sensor(
        name="imu_gyro", type=mujoco.mjtSensor.mjSENS_GYRO, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu_in_pelvis"
    )
    spec.add_sensor(
        name="imu_acc",
        type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="imu_in_pelvis",
    )
    ft_site = f"{cfg.working_side}_wrist_ft"
    spec.add_sensor(
        name="wrist_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=ft_site
    )
    spec.add_sensor(
        name="wrist_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=ft_site
    )
    return spec
