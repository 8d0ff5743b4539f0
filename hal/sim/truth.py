"""Simulation ground truth, for evaluation and tests only.

Nothing here ever reaches a controller through `RobotState`: evaluation code asks the sim
backend for a `SimTruth` explicitly, so privileged data cannot leak into a policy by accident.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from hal.sim.scene import FLOOR, SUPPORT_SURFACE, TASK_SURFACE

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SimTruth:
    """Privileged quantities at one instant (world frame, SI)."""

    time: float
    """Simulated time [s]."""
    base_pos: FloatArray
    """Pelvis origin [m]."""
    base_quat: FloatArray
    """Pelvis orientation (w, x, y, z)."""
    base_lin_vel: FloatArray
    """Pelvis linear velocity, world frame [m/s]."""
    com: FloatArray
    """Whole-body centre of mass [m]."""
    foot_force: dict[str, FloatArray]
    """Contact force of the floor on each foot ("left", "right") [N]."""
    foot_pos: dict[str, FloatArray]
    """Sole site position of each foot [m]."""
    foot_tilt: dict[str, float]
    """Angle between each sole's normal and world up [rad] (0 = flat)."""
    hand_force: dict[str, FloatArray]
    """Contact force of any surface on each hand [N]."""
    hand_contact: dict[str, str | None]
    """Which surface each hand touches (task_surface, support_surface) or None."""
    zmp: FloatArray | None
    """Centre of pressure of the floor reaction (x, y) [m]; None when airborne."""
    palm_pos: dict[str, FloatArray]
    """Palm site position of each hand [m]."""


class TruthProbe:
    """Computes `SimTruth` from a MuJoCo model/data pair (ids resolved once)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        g = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self.floor = g(FLOOR)
        self.surfaces = {g(TASK_SURFACE): TASK_SURFACE, g(SUPPORT_SURFACE): SUPPORT_SURFACE}
        self.body_side: dict[int, tuple[str, str]] = {}
        for side in ("left", "right"):
            for part, body in (("foot", f"{side}_ankle_roll_link"), ("hand", f"{side}_hand_link")):
                self.body_side[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)] = (part, side)
        s = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self.foot_site = {side: s(f"{side}_foot") for side in ("left", "right")}
        self.palm_site = {side: s(f"{side}_palm") for side in ("left", "right")}
        self._f6 = np.zeros(6)

    def measure(self, data: mujoco.MjData) -> SimTruth:
        m = self.model
        foot = {"left": np.zeros(3), "right": np.zeros(3)}
        hand = {"left": np.zeros(3), "right": np.zeros(3)}
        hand_contact: dict[str, str | None] = {"left": None, "right": None}
        cop_num = np.zeros(2)
        fz_total = 0.0
        for i in range(data.ncon):
            con = data.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            env, rob = (g1, g2) if g1 == self.floor or g1 in self.surfaces else (g2, g1)
            if env != self.floor and env not in self.surfaces:
                continue
            body = int(m.geom_bodyid[rob])
            mujoco.mj_contactForce(m, data, i, self._f6)
            frame = con.frame.reshape(3, 3)
            f_world = frame.T @ self._f6[:3]  # force on geom2 from geom1, world frame
            f_on_robot = f_world if rob == g2 else -f_world
            part_side = self.body_side.get(body)
            if part_side is None:
                continue
            part, side = part_side
            if part == "foot" and env == self.floor:
                foot[side] += f_on_robot
                cop_num += con.pos[:2] * f_on_robot[2]
                fz_total += f_on_robot[2]
            elif part == "hand" and env in self.surfaces:
                hand[side] += f_on_robot
                hand_contact[side] = self.surfaces[env]
        zmp = cop_num / fz_total if fz_total > 1e-6 else None
        return SimTruth(
            time=float(data.time),
            base_pos=data.qpos[0:3].copy(),
            base_quat=data.qpos[3:7].copy(),
            base_lin_vel=data.qvel[0:3].copy(),
            com=data.subtree_com[1].copy(),
            foot_force=foot,
            foot_pos={s: data.site_xpos[i].copy() for s, i in self.foot_site.items()},
            foot_tilt={
                s: float(np.arccos(np.clip(data.site_xmat[i][8], -1.0, 1.0))) for s, i in self.foot_site.items()
            },
            hand_force=hand,
            hand_contact=hand_contact,
            zmp=zmp,
            palm_pos={s: data.site_xpos[i].copy() for s, i in self.palm_site.items()},
        )
