"""Task commands for the dual-policy controller, and its setup from a calibration or a known scene.

Until task regions and trajectories exist (their own issue), `shs-run --controller policy`
and `shs-policy check` give the working hand one static target on the task surface with a
target force. The surfaces come from a measured calibration (`policy_for_calibration`: the
support surface's n_S and d_hat, the target on the calibrated task plane) or, in the sim only,
from the scene geometry seen from the start pose (`policy_for_scene`: a `method: nominal`
calibration; `SceneSurfaces.from_scene` refuses a scene without a panel). Everything here is
plain numbers: no simulator import (the scene's type is imported for type checking only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
from numpy.typing import NDArray

from calibration.surfaces import SurfaceCalibration, SurfacePlane
from hal.errors import ConfigError
from hal.robot.description import RobotDescription
from hal.schema import Range, check_declared
from policies.bundle import PolicyBundle, load_bundle
from policies.controller import TaskCommand
from policies.dual_policy import DualPolicyConfig, DualPolicyController, SupportReference
from policies.wbkr import HeadingFrame

if TYPE_CHECKING:
    from hal.sim.scene import SceneConfig

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
WorldCoord = Annotated[float, Range(-100.0, 100.0)]
"""A world coordinate [m]."""
HCoord = Annotated[float, Range(-5.0, 5.0)]
"""A coordinate in {H} [m] (the hands reach within a few metres of the {H} origin)."""
Direction = Annotated[float, Range(-1.0, 1.0)]
"""A component of a unit vector."""
HandForce = Annotated[float, Range(0.0, 500.0)]
"""A target working-hand normal force [N]."""


@dataclass(frozen=True, kw_only=True)
class StaticHandTask:
    """A constant working-hand position-force command in {H} (a callable ``task(t)``)."""

    p_hand_H: tuple[HCoord, HCoord, HCoord]
    """Target working-hand position in {H} [m]."""
    force: HandForce = 15.0
    """Target normal force on the task surface [N]."""
    normal_H: tuple[Direction, Direction, Direction] = (-1.0, 0.0, 0.0)
    """Task-surface outward unit normal in {H}."""
    _p: FloatArray = field(init=False, repr=False, compare=False)
    _n: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_p", np.array(self.p_hand_H, dtype=float))
        object.__setattr__(self, "_n", np.array(self.normal_H, dtype=float))

    def __call__(self, t: float) -> TaskCommand:
        return TaskCommand(t=t, p_hand_H=self._p, force=self.force, normal_H=self._n)


def start_heading(start_xy: tuple[float, float], start_yaw: float) -> HeadingFrame:
    """{H} the runtime will latch for a robot standing at `start_xy` facing `start_yaw` [rad]."""
    return HeadingFrame(yaw=start_yaw, origin=np.array([start_xy[0], start_xy[1], 0.0]))


DEFAULT_TASK_CENTRE_H: Vec3 = (0.65, -0.168, 1.0)
"""Where a right-handed task is pushed when a calibration carries no contact points (a nominal
file): T1's task-surface centre seen from T1's stance, {H} [m] (mirrored in y for the left hand)."""


def surface_plane(center_world: Vec3, normal_world: Vec3, heading: HeadingFrame) -> SurfacePlane | None:
    """A nominal plane in {H} (no evidence); None when the {H} origin is behind it."""
    n = np.asarray(normal_world, dtype=float)
    n = n / np.linalg.norm(n)
    d = float(n @ (heading.origin - np.asarray(center_world, dtype=float)))
    if d <= 0:
        return None
    n_H = heading.vector_to_H(n)
    return SurfacePlane(normal_H=(float(n_H[0]), float(n_H[1]), float(n_H[2])), distance_m=d)


def surface_calibration(
    center_world: Vec3,
    normal_world: Vec3,
    heading: HeadingFrame,
    *,
    task: tuple[Vec3, Vec3] | None = None,
    working_side: str = "right",
) -> SurfaceCalibration:
    """A nominal calibration (`method: nominal`) of known geometry: n_S in {H} and d_hat, the
    distance from the {H} origin to the support plane along its normal; with `task` ((centre,
    normal), world) the task plane too, when the origin is in front of it."""
    support = surface_plane(center_world, normal_world, heading)
    if support is None:
        n = np.asarray(normal_world, dtype=float)
        d = float(n @ (heading.origin - np.asarray(center_world, dtype=float))) / float(np.linalg.norm(n))
        raise ConfigError("the robot is behind the support surface", key="support_surface",
                          expected="the {H} origin on the normal's side", found=d)
    task_plane = surface_plane(task[0], task[1], heading) if task is not None else None
    return SurfaceCalibration(support_surface=support, task_surface=task_plane, method="nominal",
                              working_side="left" if working_side == "left" else "right")


def calibrated_target(
    calibration: SurfaceCalibration, *, force: float, working_side: str = "right", centre_H: Vec3 | None = None
) -> StaticHandTask:
    """A static target on the calibrated task plane, pushing along its normal with `force` [N].

    The point is the centre of the measured contact points (the probe touches around where the
    task is), or, for a plane without points, `centre_H` (default `DEFAULT_TASK_CENTRE_H`,
    mirrored for the left hand), each projected onto the plane.

    Raises:
        ConfigError: the calibration has no task surface.
    """
    plane = calibration.task_surface
    if plane is None:
        raise ConfigError("the policy task pushes on a task surface; this calibration has none",
                          key="task_surface", expected="a task surface", found="absent")
    if plane.points_H:
        c = np.mean(np.asarray(plane.points_H, dtype=float), axis=0)
    else:
        x, y, z = centre_H or DEFAULT_TASK_CENTRE_H
        c = np.array([x, -y if centre_H is None and working_side == "left" else y, z])
    n = plane.n
    p = c - plane.gap(c) * n
    return StaticHandTask(
        p_hand_H=(float(p[0]), float(p[1]), float(p[2])),
        force=force,
        normal_H=(float(n[0]), float(n[1]), float(n[2])),
    )


def surface_target(
    center_world: Vec3, normal_world: Vec3, heading: HeadingFrame, force: float
) -> StaticHandTask:
    """A static target at the task-surface centre, in {H}, pushing with `force` [N]."""
    p = heading.point_to_H(np.asarray(center_world, dtype=float))
    n = heading.vector_to_H(np.asarray(normal_world, dtype=float) / np.linalg.norm(normal_world))
    return StaticHandTask(
        p_hand_H=(float(p[0]), float(p[1]), float(p[2])),
        force=force,
        normal_H=(float(n[0]), float(n[1]), float(n[2])),
    )


@dataclass(frozen=True, kw_only=True)
class SceneSurfaces:
    """The two panels and the start pose, world frame (from the sim scene or a site survey)."""

    task_center: tuple[WorldCoord, WorldCoord, WorldCoord]
    task_normal: tuple[Direction, Direction, Direction]
    support_center: tuple[WorldCoord, WorldCoord, WorldCoord]
    support_normal: tuple[Direction, Direction, Direction]
    start_xy: tuple[WorldCoord, WorldCoord] = (0.0, 0.0)
    """Foot midpoint at start [m]."""
    start_yaw: Annotated[float, Range(-math.pi, math.pi)] = 0.0
    """Heading at start [rad]."""
    force: HandForce = 15.0
    """Target working-hand force [N]."""

    def validate(self, source: str) -> None:
        check_declared(self, source)  # built in code (from the sim scene or a site survey)

    @classmethod
    def from_scene(
        cls,
        scene: SceneConfig,
        *,
        start_xy: tuple[float, float] = (0.0, 0.0),
        start_yaw: float = 0.0,
        force: float = 15.0,
        who: str = "the policy task",
    ) -> SceneSurfaces:
        """The two panels of a sim scene (`hal.sim.scene.SceneConfig`) and the start pose.

        Args:
            who: what needs the panels, for the refusal ("the policy task").

        Raises:
            ConfigError: the scene has no task or no support panel (`sim.scene.task_surface:
                null`), naming the key, before anything is loaded or moves.
        """
        task = scene.require("task_surface", f"{who} presses on it")
        support = scene.require("support_surface", f"{who} braces on it (n_S and d_hat)")
        return cls(
            task_center=task.center, task_normal=task.normal,
            support_center=support.center, support_normal=support.normal,
            start_xy=start_xy, start_yaw=start_yaw, force=force,
        )  # fmt: skip


def check_runtime_match(
    bundle: PolicyBundle, *, working_side: str, control_dt: float, pd_period: float
) -> None:
    """Refuse a bundle whose working side or rates differ from the runtime's (before motion)."""
    m = bundle.manifest
    src = bundle.contract_source
    if working_side != m.working_side:
        raise ConfigError("bundle working side differs from the scene's", source=src,
                          key="working_side", expected=working_side, found=m.working_side)
    if not math.isclose(1.0 / control_dt, m.rates.policy_hz, rel_tol=1e-6):
        raise ConfigError("runner control rate differs from the bundle's policy rate", source=src,
                          key="rates.policy_hz", expected=round(1.0 / control_dt, 6),
                          found=m.rates.policy_hz)
    if not math.isclose(1.0 / pd_period, m.rates.pd_hz, rel_tol=1e-6):
        raise ConfigError("runner PD rate differs from the bundle's", source=src,
                          key="rates.pd_hz", expected=round(1.0 / pd_period, 6), found=m.rates.pd_hz)


def policy_for_scene(
    bundle_dir: str | Path,
    scene: SceneSurfaces,
    *,
    working_side: str,
    control_dt: float,
    pd_period: float,
    support: SupportReference | None = None,
    desc: RobotDescription | None = None,
) -> tuple[DualPolicyController, StaticHandTask]:
    """Load a bundle and build the controller and a static surface task for a known scene
    (from a sim scene: `SceneSurfaces.from_scene`, which refuses one without both panels).

    Raises:
        BundleError: the bundle is refused (names file, key, expected vs found).
        ConfigError: the bundle does not match the runtime (side, rates) or the scene.
    """
    bundle = load_bundle(bundle_dir, desc)
    check_runtime_match(bundle, working_side=working_side, control_dt=control_dt, pd_period=pd_period)
    heading = start_heading(scene.start_xy, scene.start_yaw)
    calibration = surface_calibration(scene.support_center, scene.support_normal, heading,
                                      task=(scene.task_center, scene.task_normal), working_side=working_side)
    task = surface_target(scene.task_center, scene.task_normal, heading, scene.force)
    config = DualPolicyConfig(calibration=calibration, support=support or SupportReference())
    return DualPolicyController(bundle, config, desc), task


def policy_for_calibration(
    bundle_dir: str | Path,
    calibration: SurfaceCalibration,
    *,
    working_side: str,
    control_dt: float,
    pd_period: float,
    support: SupportReference | None = None,
    force: float = 15.0,
    desc: RobotDescription | None = None,
) -> tuple[DualPolicyController, StaticHandTask]:
    """Load a bundle and build the controller told `calibration` (n_S, d_hat of its support
    surface) and a static task on its task plane (`calibrated_target`, `force` [N]).

    The calibration is taken as given: check it first (`calibration.surfaces.check_calibration`,
    with the task surface required; and `check_stance` at activation).

    Raises:
        BundleError: the bundle is refused (names file, key, expected vs found).
        ConfigError: the bundle does not match the runtime (side, rates); no task surface.
    """
    bundle = load_bundle(bundle_dir, desc)
    check_runtime_match(bundle, working_side=working_side, control_dt=control_dt, pd_period=pd_period)
    task = calibrated_target(calibration, force=force, working_side=working_side)
    config = DualPolicyConfig(calibration=calibration, support=support or SupportReference())
    return DualPolicyController(bundle, config, desc), task
