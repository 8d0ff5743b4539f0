"""What the dashboard draws of the robot and its world, and the kinematics that places it.

The robot is placed as the WBKR places it on the G1, from joint encoders and the IMU only
(`RobotKinematics.base_from_feet`: IMU attitude, both soles flat, their midpoint at the origin),
then shifted by an `offset` into the world: in the sim the truth channel's base position gives it
(the estimate and the truth then agree to the millimetre while both feet are down, and a fall is
drawn where it happened); without a truth the offset is the run's foot midpoint when the run's
metadata gives one, else zero. The surfaces are the sim scene's (`hal.sim.scene` defaults unless
the run says otherwise): on the robot they are a reference, not a measurement, and are labelled so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from hal.robot.description import SIDES, RobotDescription, Side, quat_to_matrix
from hal.robot.pinocchio_model import RobotKinematics
from hal.sim.scene import SceneConfig, SurfaceConfig
from policies.bracing import TIP_FRAME, add_tip_frames

FloatArray = NDArray[np.float64]

FOOT_BODY = "{side}_ankle_roll_link"
"""The body carrying each foot's sole capsules and sole site."""


def matrix_to_quat_xyzw(R: FloatArray) -> FloatArray:
    """Unit quaternion (x, y, z, w), Rerun's order, of a rotation matrix."""
    return np.asarray(pin.Quaternion(np.asarray(R, dtype=float)).coeffs(), dtype=float).copy()


def wxyz_to_xyzw(q: FloatArray) -> FloatArray:
    w, x, y, z = (float(v) for v in q)
    return np.array([x, y, z, w])


@dataclass(frozen=True)
class Primitive:
    """A collision primitive of a link, in the link frame (MuJoCo's size convention)."""

    link: str
    name: str
    kind: Literal["sphere", "capsule", "box", "cylinder"]
    size: FloatArray
    """sphere: r; capsule/cylinder: r, half-length; box: half-sizes [m]."""
    pos: FloatArray
    """Centre in the link frame [m]."""
    quat_wxyz: FloatArray


@dataclass(frozen=True)
class Panel:
    """A scene panel as a box: what `hal.sim.scene.add_surface` builds."""

    name: str
    center: FloatArray
    """Box centre, world [m] (the contact face is `thickness / 2` in front of it)."""
    half_sizes: FloatArray
    """Half extents along the panel's (u, v, normal) axes [m]."""
    quat_xyzw: FloatArray
    face_center: FloatArray
    """Centre of the contact face [m]."""
    normal: FloatArray
    """Outward unit normal of the contact face."""
    corners: FloatArray
    """(4, 3) corners of the contact face [m]."""


def panel(name: str, cfg: SurfaceConfig) -> Panel:
    R = cfg.frame()
    n = R[:, 2]
    face = np.asarray(cfg.center, dtype=float)
    hu, hv = cfg.size[0] / 2, cfg.size[1] / 2
    corners = np.array(
        [face + su * hu * R[:, 0] + sv * hv * R[:, 1] for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )
    return Panel(
        name=name,
        center=face - n * cfg.thickness / 2,
        half_sizes=np.array([hu, hv, cfg.thickness / 2]),
        quat_xyzw=matrix_to_quat_xyzw(R),
        face_center=face,
        normal=n.copy(),
        corners=corners,
    )


@dataclass
class Pose:
    """The robot at one state, in the dashboard's world frame (see the module docstring)."""

    link_pos: FloatArray
    """(n_links, 3) link origins [m]."""
    link_quat_xyzw: FloatArray
    """(n_links, 4) link orientations."""
    com: FloatArray
    """Whole-body centre of mass [m]."""
    soles: dict[Side, FloatArray]
    """Per foot, the sole capsules' end points (k, 3) [m]: the support polygon's corners."""
    tip: dict[Side, FloatArray]
    """Per hand, the centre of the hand capsule's distal cap [m] (`policies.bracing.TIP_FRAME`)."""
    hand_R: dict[Side, FloatArray]
    """Per hand, world_R_hand: the wrist F/T sensor's frame (the `{side}_wrist_ft` site)."""
    pelvis_yaw: float
    """Heading of the pelvis [rad]."""
    feet_mid: FloatArray
    """Mean of the two sole sites [m] (the origin of {H} at activation)."""


@dataclass
class DisplayModel:
    """The G1 for display: link names, collision primitives, optional meshes, and FK."""

    desc: RobotDescription
    mesh_dir: Path | None = None
    kin: RobotKinematics = field(init=False)
    links: tuple[str, ...] = field(init=False)
    primitives: tuple[Primitive, ...] = field(init=False)
    meshes: dict[str, Path] = field(init=False)
    tip_radius: dict[Side, float] = field(init=False)

    def __post_init__(self) -> None:
        self.kin = RobotKinematics.build(self.desc)
        tips = add_tip_frames(self.kin)
        self.tip_radius = {s: tips[s].radius for s in SIDES}
        self.links = tuple(b.name for b in self.desc.bodies)
        self.primitives = tuple(
            Primitive(link=b.name, name=g.name, kind=g.type, size=g.size, pos=g.pos, quat_wxyz=g.quat_wxyz)
            for b in self.desc.bodies
            for g in b.geoms
        )
        self.meshes = {}
        if self.mesh_dir is not None:
            from hal.robot.mujoco_model import find_visual_meshes  # the sim's naming rule: <body>.stl|.obj

            self.meshes = find_visual_meshes(self.desc, self.mesh_dir)
        k = self.kin
        self._link_fids = np.array([k.frame_id(n) for n in self.links])
        self._tip_fid = {s: k.frame_id(TIP_FRAME.format(side=s)) for s in SIDES}
        self._hand_fid = {s: k.frame_id(f"{s}_wrist_ft") for s in SIDES}
        self._foot_fid = {s: k.frame_id(FOOT_BODY.format(side=s)) for s in SIDES}
        self._sole_local = {s: self._sole_points(FOOT_BODY.format(side=s)) for s in SIDES}

    def _sole_points(self, body: str) -> FloatArray:
        pts = []
        for g in self.desc.body(body).geoms:
            if g.type == "capsule":
                axis = quat_to_matrix(g.quat_wxyz)[:, 2] * g.size[1]
                pts += [g.pos + axis, g.pos - axis]
            elif g.type == "sphere":
                pts.append(g.pos)
        return np.array(pts, dtype=float).reshape(-1, 3)

    def pose(self, q: FloatArray, imu_quat_wxyz: FloatArray, offset: FloatArray) -> Pose:
        """FK of joints `q` [rad] with the IMU attitude, shifted by `offset` [m] into the world."""
        k = self.kin
        qp = k.base_from_feet(np.asarray(q, dtype=float), np.asarray(imu_quat_wxyz, dtype=float))
        qp[0:3] += offset
        k.forward(qp)
        com = np.asarray(pin.centerOfMass(k.model, k.data, qp, False), dtype=float).copy()
        oMf = k.data.oMf
        n = len(self.links)
        pos = np.empty((n, 3))
        quat = np.empty((n, 4))
        for i, fid in enumerate(self._link_fids):
            M = oMf[int(fid)]
            pos[i] = M.translation
            quat[i] = pin.Quaternion(M.rotation).coeffs()
        soles = {}
        for s in SIDES:
            M = oMf[self._foot_fid[s]]
            soles[s] = self._sole_local[s] @ M.rotation.T + M.translation
        R_pel = oMf[int(self._link_fids[0])].rotation
        left, right = k.sole_frame_ids
        return Pose(
            link_pos=pos,
            link_quat_xyzw=quat,
            com=com,
            soles=soles,
            tip={s: oMf[self._tip_fid[s]].translation.copy() for s in SIDES},
            hand_R={s: oMf[self._hand_fid[s]].rotation.copy() for s in SIDES},
            pelvis_yaw=float(np.arctan2(R_pel[1, 0], R_pel[0, 0])),
            feet_mid=0.5 * (oMf[left].translation + oMf[right].translation),
        )

    def pelvis_from_feet(self, q: FloatArray, imu_quat_wxyz: FloatArray) -> FloatArray:
        """Pelvis position [m] with the soles' midpoint at the origin (the estimate, before the offset)."""
        return np.asarray(self.kin.base_from_feet(np.asarray(q, dtype=float), np.asarray(imu_quat_wxyz))[0:3]).copy()


def scene_panels(scene: SceneConfig) -> list[Panel]:
    """The task and support panels of a sim scene (the enabled ones; a panel the scene does not
    have, `sim.scene.task_surface: null`, is not drawn)."""
    out = []
    for name, cfg in (("task", scene.task_surface), ("support", scene.support_surface)):
        if cfg is not None and cfg.enabled:
            out.append(panel(name, cfg))
    return out


def convex_hull_2d(points: FloatArray) -> FloatArray:
    """Closed counter-clockwise convex hull (m + 1, 2) of the x, y of `points` (n, >= 2)."""
    xy = np.asarray(points, dtype=float)[:, :2]
    hull = ConvexHull(xy)
    ring = xy[hull.vertices]  # counter-clockwise in 2-D
    return np.vstack([ring, ring[:1]])
