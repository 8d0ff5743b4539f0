"""Simulation ground truth, for evaluation and tests only.

Nothing here ever reaches a controller through `RobotState`: evaluation code asks the sim
backend for a `SimTruth` explicitly, so privileged data cannot leak into a policy by accident.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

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


class HandTruth(NamedTuple):
    """The hands' part of `SimTruth` (the same numbers): what an evaluation of the working hand's
    force needs at the control rate, without the rest."""

    hand_force: dict[str, FloatArray]
    """Contact force of any surface on each hand [N]."""
    hand_contact: dict[str, str | None]
    """Which surface each hand touches (task_surface, support_surface) or None."""


class TruthProbe:
    """Computes `SimTruth` from a MuJoCo model/data pair (ids resolved once).

    The contacts that count (a foot on the floor, a hand on a surface) are picked with lookup
    tables by geom id; each one's force comes from `mj_contactForce` and is turned into the world
    frame as `frame.T @ f`, written out term by term (the frame's rows are the contact normal and
    tangents). On a few contacts plain floats cost a fraction of numpy's per-call overhead; the
    arithmetic is the same IEEE double operations in the same order.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        g = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self.floor = g(FLOOR)
        # The panels the model has: an absent one (`sim.scene.task_surface: null`) has no geom.
        self.surfaces = {gid: n for n in (TASK_SURFACE, SUPPORT_SURFACE) if (gid := g(n)) >= 0}
        self.body_side: dict[int, tuple[str, str]] = {}
        for side in ("left", "right"):
            for part, body in (("foot", f"{side}_ankle_roll_link"), ("hand", f"{side}_hand_link")):
                self.body_side[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)] = (part, side)
        s = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self.foot_site = {side: s(f"{side}_foot") for side in ("left", "right")}
        self.palm_site = {side: s(f"{side}_palm") for side in ("left", "right")}
        self._f6 = np.zeros(6)
        # By geom id: is it the floor or a surface, and the (part, side) of the robot body it is on.
        self._is_env = [gid == self.floor or gid in self.surfaces for gid in range(model.ngeom)]
        self._part_side = [self.body_side.get(int(model.geom_bodyid[gid])) for gid in range(model.ngeom)]

    def measure(self, data: mujoco.MjData) -> SimTruth:
        foot, hand, hand_contact, cop_x, cop_y, fz_total = self._contacts(data, feet=True)
        zmp = np.array([cop_x, cop_y]) / fz_total if fz_total > 1e-6 else None
        xpos, xmat = data.site_xpos, data.site_xmat
        tilt = {}
        for side, i in self.foot_site.items():
            c = float(xmat[i, 8])
            tilt[side] = float(np.arccos(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)))
        return SimTruth(
            time=float(data.time),
            base_pos=data.qpos[0:3].copy(),
            base_quat=data.qpos[3:7].copy(),
            base_lin_vel=data.qvel[0:3].copy(),
            com=data.subtree_com[1].copy(),
            foot_force={k: np.array(v) for k, v in foot.items()},
            foot_pos={s: xpos[i].copy() for s, i in self.foot_site.items()},
            foot_tilt=tilt,
            hand_force={k: np.array(v) for k, v in hand.items()},
            hand_contact=hand_contact,
            zmp=zmp,
            palm_pos={s: xpos[i].copy() for s, i in self.palm_site.items()},
        )

    def measure_hands(self, data: mujoco.MjData) -> HandTruth:
        """`measure(data)`'s hand force and contact only (the feet's contacts are skipped)."""
        _, hand, hand_contact, _, _, _ = self._contacts(data, feet=False)
        return HandTruth({k: np.array(v) for k, v in hand.items()}, hand_contact)

    def _contacts(
        self, data: mujoco.MjData, *, feet: bool
    ) -> tuple[dict[str, list[float]], dict[str, list[float]], dict[str, str | None], float, float, float]:
        """Sums over the contacts that count: (foot forces, hand forces, hand contacts, the
        centre of pressure's numerator x and y, the total normal force); feet=False skips the
        feet (their sums stay zero; each hand's sums do not depend on them)."""
        m = self.model
        foot = {"left": [0.0, 0.0, 0.0], "right": [0.0, 0.0, 0.0]}
        hand = {"left": [0.0, 0.0, 0.0], "right": [0.0, 0.0, 0.0]}
        hand_contact: dict[str, str | None] = {"left": None, "right": None}
        cop_x = cop_y = fz_total = 0.0
        if data.ncon:
            con = data.contact
            is_env, part_side, floor, f6 = self._is_env, self._part_side, self.floor, self._f6
            frames: list[list[float]] = []
            pos: list[list[float]] = []
            for i, (g1, g2) in enumerate(con.geom.tolist()):
                if is_env[g1]:
                    env, rob = g1, g2
                elif is_env[g2]:
                    env, rob = g2, g1
                else:
                    continue
                ps = part_side[rob]
                if ps is None or (ps[0] == "foot") != (env == floor):
                    continue  # only a foot on the floor and a hand on a surface count
                if not feet and ps[0] == "foot":
                    continue
                if not frames:
                    frames, pos = con.frame.tolist(), con.pos.tolist()
                mujoco.mj_contactForce(m, data, i, f6)
                f0, f1, f2 = f6[:3].tolist()
                fr = frames[i]
                # f_world = frame.T @ f: the force on geom2 from geom1, world frame.
                fx = fr[0] * f0 + fr[3] * f1 + fr[6] * f2
                fy = fr[1] * f0 + fr[4] * f1 + fr[7] * f2
                fz = fr[2] * f0 + fr[5] * f1 + fr[8] * f2
                if rob != g2:
                    fx, fy, fz = -fx, -fy, -fz
                part, side = ps
                acc = foot[side] if part == "foot" else hand[side]
                acc[0] += fx
                acc[1] += fy
                acc[2] += fz
                if part == "foot":
                    px, py = pos[i][:2]
                    cop_x += px * fz
                    cop_y += py * fz
                    fz_total += fz
                else:
                    hand_contact[side] = self.surfaces[env]
        return foot, hand, hand_contact, cop_x, cop_y, fz_total
