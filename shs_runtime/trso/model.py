"""The TRSO kinematic parametrisation: support configuration x_s and working arm -> whole body.

The paper's 14-D support configuration

    x_s = [b_x, b_y, q_ankle, q_pelvis, q_waist (yaw, roll, pitch), q_s (7)]

does not name the leg joints; they follow from it (see docs/trso.md for the derivation):

- Both legs are identical and move in the sagittal plane: hip roll = hip yaw = ankle roll = 0,
  so the feet keep the fixed lateral spacing of the model (soles at y = +-0.1185 m in the
  pelvis frame) and stay parallel to the pelvis heading (yaw 0: the robot faces +x).
- ankle pitch = q_ankle (both legs): it leans the whole leg about the ankle.
- knee = `knee_angle` (a fixed bend, the `knees_bent_stand` keyframe value by default).
- The pelvis pitch in the world is q_pelvis (positive = forward lean); the feet are flat when
  the pitch angles along the leg sum to zero, so hip pitch = -q_pelvis - knee - q_ankle (the
  fixed +-10 deg offsets of the thigh link cancel along the chain).
- The base (pelvis) orientation is a pure pitch R_y(q_pelvis); its position puts the midpoint
  of the two sole sites at p0 = [b_x, b_y, 0], both soles flat on the ground z = 0.

The waist and supporting-arm joints are copied from x_s, the working-arm joints from x_i.

Derivatives: every quantity is differentiated with Pinocchio's frame and centre-of-mass
Jacobians mapped through `D = dv/dx` (nv x 21 for [x_s, q_w]), where v is Pinocchio's tangent
vector (base linear velocity in the pelvis frame, base angular velocity, joint rates). The
base-linear block of D follows from keeping the sole midpoint at p0:
J_mid v = dp0  =>  v_lin = J_mid,lin^-1 (dp0 - J_mid,ang w - J_mid,joints dq).

Hand contact points: each hand touches a surface at the extreme point of its collision
capsule along its palm-normal axis a (default `push_axis`: from the wrist-yaw joint through
the far cap of the capsule, ~7.6 deg off the hand's +x axis; the G1 rubber hand pushes
end-on, so the force passes through the wrist and the 5 Nm wrist motors carry little of it).
A Pinocchio frame `{side}_hand_contact` is added at that point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hal.robot.description import NUM_JOINTS, RobotDescription, default_description, quat_to_matrix
from hal.robot.pinocchio_model import RobotKinematics
from policies.wbkr import Wbkr

FloatArray = NDArray[np.float64]
Side = Literal["left", "right"]

#: Names of the 14 support-configuration variables, in x_s order.
XS_NAMES: tuple[str, ...] = (
    "b_x",
    "b_y",
    "q_ankle",
    "q_pelvis",
    "q_waist_yaw",
    "q_waist_roll",
    "q_waist_pitch",
    "q_s0",
    "q_s1",
    "q_s2",
    "q_s3",
    "q_s4",
    "q_s5",
    "q_s6",
)
NXS = 14
NQW = 7
#: Local variables of one sample: [x_s (14), q_w (7), f_s,n (1)].
NLOCAL = NXS + NQW + 1

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def push_axis(desc: RobotDescription, side: Side) -> FloatArray:
    """Default palm-normal axis of a hand, in its hand frame: from the wrist-yaw joint through
    the centre of the far cap of the hand capsule.

    A contact force along this line passes through the wrist-yaw axis, so the 5 Nm wrist
    motors carry the least of it (the G1 rubber hand pushes end-on, knuckles first). For the
    G1 it is about 7.6 deg off the hand's +x axis, towards the body midline.
    """
    body = desc.body(f"{side}_hand_link")
    caps = [g for g in body.geoms if g.type == "capsule"]
    if not caps:
        return np.array([1.0, 0.0, 0.0])
    g = caps[0]
    axis = quat_to_matrix(g.quat_wxyz)[:, 2]
    ends = [g.pos + sgn * g.size[1] * axis for sgn in (-1.0, 1.0)]
    end = max(ends, key=lambda e: float(e[0]))
    a = end + body.pos  # the wrist-yaw joint is at -body.pos in the hand frame
    return np.asarray(a / np.linalg.norm(a))


def palm_axes(desc: RobotDescription, palm_axis: tuple[float, float, float] | None) -> dict[str, FloatArray]:
    """Palm-normal axis per hand: `push_axis` by default, else `palm_axis` for the right hand
    and its mirror image (x, -y, z) for the left."""
    if palm_axis is None:
        return {side: push_axis(desc, side) for side in ("left", "right")}
    a = np.asarray(palm_axis, dtype=float) / np.linalg.norm(palm_axis)
    return {"right": a, "left": a * np.array([1.0, -1.0, 1.0])}


def hand_contact_offset(desc: RobotDescription, side: Side, palm_axis: FloatArray) -> FloatArray:
    """Contact point of a hand in its palm-site frame [m]: the capsule's extreme point along `palm_axis`.

    Args:
        desc: robot description (the hand body carries one capsule collision geom).
        side: which hand.
        palm_axis: unit palm-normal axis in the hand frame (the direction the hand pushes).
    """
    body = desc.body(f"{side}_hand_link")
    palm = next(s for s in body.sites if s.name == f"{side}_palm")
    a = np.asarray(palm_axis, dtype=float) / np.linalg.norm(palm_axis)
    best = None
    for g in body.geoms:
        R = quat_to_matrix(g.quat_wxyz)
        if g.type == "capsule":
            ends = [g.pos + s * g.size[1] * R[:, 2] for s in (-1.0, 1.0)]
            radius = float(g.size[0])
        elif g.type == "sphere":
            ends = [g.pos]
            radius = float(g.size[0])
        else:
            continue
        for e in ends:
            p = e + radius * a
            if best is None or a @ p > a @ best:
                best = p
    if best is None:
        best = np.zeros(3)
    R_palm = quat_to_matrix(palm.quat_wxyz)
    return np.asarray(R_palm.T @ (best - palm.pos))


@dataclass(frozen=True, kw_only=True)
class SharedKinematics:
    """Everything that depends on x_s only (one evaluation per objective call)."""

    q_pin: FloatArray
    """Pinocchio configuration with the nominal working arm."""
    D: FloatArray
    """dv/d[x_s, q_w] (nv, 21)."""
    p_s: FloatArray
    """Supporting-hand contact point, world [m]."""
    J_ps: FloatArray
    """dp_s/dx_s (3, 14)."""
    n_s: FloatArray
    """Supporting palm normal R_s a (unit, world)."""
    J_ns: FloatArray
    """dn_s/dx_s (3, 14)."""
    foot_mid: FloatArray
    """Midpoint of the two sole sites, world [m] (= p0 by construction)."""


@dataclass(frozen=True, kw_only=True)
class SampleKinematics:
    """Per-sample quantities for N working-arm postures (stacked)."""

    com: FloatArray
    """Whole-body CoM (N, 3) [m]."""
    J_com: FloatArray
    """dCoM/d[x_s, q_w] (N, 3, 21)."""
    p_w: FloatArray
    """Working-hand contact point (N, 3) [m]."""
    J_pw: FloatArray
    """(N, 3, 21)."""
    n_w: FloatArray
    """Working palm normal R_w a (N, 3)."""
    J_nw: FloatArray
    """(N, 3, 21)."""


class SupportModel:
    """Maps (x_s, q_w) to Pinocchio configurations and differentiates FK quantities.

    Not thread-safe (one Pinocchio data); build one per process.

    Args:
        working_side: the task hand.
        palm_axis: palm-normal axis of the right hand in its hand frame (the left one is
            mirrored); None: `push_axis` of each hand.
        knee_angle: fixed knee bend of both legs [rad].
        desc: robot description (default: the bundled G1).
    """

    def __init__(
        self,
        *,
        working_side: Side = "right",
        palm_axis: tuple[float, float, float] | None = None,
        knee_angle: float | None = None,
        desc: RobotDescription | None = None,
    ) -> None:
        self.desc = desc or default_description()
        self.working_side: Side = working_side
        self.support_side: Side = "left" if working_side == "right" else "right"
        self.palm_axes = palm_axes(self.desc, palm_axis)
        kf = self.desc.keyframe_q("knees_bent_stand")
        self.knee_angle = float(kf[self.desc.joint_index("left_knee_joint")] if knee_angle is None else knee_angle)
        kin = RobotKinematics.build(self.desc)
        self.contact_offset: dict[str, FloatArray] = {}
        for side in ("left", "right"):
            off = hand_contact_offset(self.desc, side, self.palm_axes[side])
            self.contact_offset[side] = off
            pid = kin.model.getFrameId(f"{side}_palm")
            pf = kin.model.frames[pid]
            kin.model.addFrame(
                pin.Frame(
                    f"{side}_hand_contact",
                    pf.parentJoint,
                    pid,
                    pf.placement * pin.SE3(np.eye(3), off),
                    pin.FrameType.OP_FRAME,
                ),
                False,
            )
        kin.data = kin.model.createData()
        self.kin = kin
        self.model, self.data = kin.model, kin.data
        d = self.desc
        self.nv = self.model.nv
        idx = d.joint_index
        self.i_hip = np.array([idx("left_hip_pitch_joint"), idx("right_hip_pitch_joint")])
        self.i_knee = np.array([idx("left_knee_joint"), idx("right_knee_joint")])
        self.i_ankle = np.array([idx("left_ankle_pitch_joint"), idx("right_ankle_pitch_joint")])
        self.i_waist = d.joint_indices(d.waist_joints())
        self.i_support = d.joint_indices(d.arm_joints(self.support_side))
        self.i_working = d.joint_indices(d.arm_joints(working_side))
        iv = kin.idx_v
        self.iq = kin.idx_q
        self.v_hip, self.v_ankle = iv[self.i_hip], iv[self.i_ankle]
        self.v_waist, self.v_support, self.v_working = iv[self.i_waist], iv[self.i_support], iv[self.i_working]
        self.v_legs = iv[np.r_[0:12]]
        fid = self.model.getFrameId
        self.f_feet = (fid("left_foot"), fid("right_foot"))
        self.f_wc = fid(f"{working_side}_hand_contact")
        self.f_sc = fid(f"{self.support_side}_hand_contact")
        self.mass = float(pin.computeTotalMass(self.model))
        self._wbkr = Wbkr(kin, working_side)
        self.a_w = self.palm_axes[working_side]
        self.a_s = self.palm_axes[self.support_side]
        self._base_cache: tuple[bytes, FloatArray] | None = None

    def matches(
        self, working_side: Side, palm_axis: tuple[float, float, float] | None, knee_angle: float | None
    ) -> bool:
        """Whether this model was built for these settings (else build another)."""
        axes = palm_axes(self.desc, palm_axis)
        kf = self.desc.keyframe_q("knees_bent_stand")[self.desc.joint_index("left_knee_joint")]
        knee = float(kf if knee_angle is None else knee_angle)
        return (
            working_side == self.working_side
            and knee == self.knee_angle
            and all(np.allclose(axes[s], self.palm_axes[s]) for s in ("left", "right"))
        )

    # -- configuration --------------------------------------------------------------------
    @property
    def q_lower(self) -> FloatArray:
        return self.desc.q_lower

    @property
    def q_upper(self) -> FloatArray:
        return self.desc.q_upper

    def joint_q(self, x_s: FloatArray, q_w: FloatArray) -> FloatArray:
        """The 29 joint positions [rad] in motor order."""
        q = np.zeros(NUM_JOINTS)
        q_ankle, q_pelvis = x_s[2], x_s[3]
        q[self.i_knee] = self.knee_angle
        q[self.i_ankle] = q_ankle
        q[self.i_hip] = -q_pelvis - self.knee_angle - q_ankle
        q[self.i_waist] = x_s[4:7]
        q[self.i_support] = x_s[7:14]
        q[self.i_working] = q_w
        return q

    @staticmethod
    def base_quat_wxyz(q_pelvis: float) -> FloatArray:
        """Pelvis orientation: pitch `q_pelvis` about world y (w, x, y, z)."""
        return np.array([np.cos(q_pelvis / 2), 0.0, np.sin(q_pelvis / 2), 0.0])

    def _base_pos(self, x_s: FloatArray, joint_q: FloatArray) -> FloatArray:
        # Depends only on b, q_ankle, q_pelvis: cached on those.
        key = np.asarray(x_s[:4]).tobytes()
        if self._base_cache is not None and self._base_cache[0] == key:
            return self._base_cache[1]
        q = self.kin.pin_q(joint_q, np.zeros(3), self.base_quat_wxyz(float(x_s[3])))
        pin.forwardKinematics(self.model, self.data, q)
        mid = np.zeros(3)
        for f in self.f_feet:
            mid += 0.5 * pin.updateFramePlacement(self.model, self.data, f).translation
        pos = np.array([x_s[0], x_s[1], 0.0]) - mid
        self._base_cache = (key, pos)
        return pos

    def pin_q(self, x_s: FloatArray, q_w: FloatArray) -> FloatArray:
        """Pinocchio configuration of (x_s, q_w)."""
        jq = self.joint_q(x_s, q_w)
        return self.kin.pin_q(jq, self._base_pos(x_s, jq), self.base_quat_wxyz(float(x_s[3])))

    def base_pose(self, x_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pelvis position [m] and orientation (w, x, y, z), world frame."""
        jq = self.joint_q(x_s, np.zeros(NQW))
        return self._base_pos(x_s, jq).copy(), self.base_quat_wxyz(float(x_s[3]))

    # -- kinematics with derivatives ------------------------------------------------------
    def shared(self, x_s: FloatArray, q_w_nominal: FloatArray, jacobians: bool = True) -> SharedKinematics:
        """Quantities (and, unless `jacobians` is False, Jacobians) that depend on x_s only."""
        m, d = self.model, self.data
        q = self.pin_q(x_s, q_w_nominal)
        if not jacobians:
            pin.framesForwardKinematics(m, d, q)
            M = d.oMf[self.f_sc]
            z = np.zeros((3, NXS))
            return SharedKinematics(
                q_pin=q,
                D=np.zeros((self.nv, NXS + NQW)),
                p_s=M.translation.copy(),
                J_ps=z,
                n_s=M.rotation @ self.a_s,
                J_ns=z,
                foot_mid=0.5 * sum(d.oMf[f].translation for f in self.f_feet),
            )
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        J_mid = 0.5 * sum(pin.getFrameJacobian(m, d, f, _LWA)[:3] for f in self.f_feet)
        foot_mid = 0.5 * sum(d.oMf[f].translation for f in self.f_feet)
        D = np.zeros((self.nv, NXS + NQW))
        # joint-rate columns
        D[self.v_ankle, 2] = 1.0
        D[self.v_hip, 2] = -1.0
        D[self.v_hip, 3] = -1.0
        D[4, 3] = 1.0  # base angular velocity about the (pelvis = world) y axis
        D[self.v_waist, 4:7] = np.eye(3)
        D[self.v_support, 7:14] = np.eye(7)
        D[self.v_working, 14:21] = np.eye(7)
        # base linear velocity keeps the sole midpoint at p0
        rhs = np.zeros((3, NXS + NQW))
        rhs[0, 0] = rhs[1, 1] = 1.0
        rhs -= J_mid[:, 3:] @ D[3:]
        D[0:3] = np.linalg.solve(J_mid[:, 0:3], rhs)
        J = pin.getFrameJacobian(m, d, self.f_sc, _LWA)
        p_s = d.oMf[self.f_sc].translation.copy()
        n_s = d.oMf[self.f_sc].rotation @ self.a_s
        J_ps = J[:3] @ D[:, :NXS]
        J_ns = -skew(n_s) @ J[3:] @ D[:, :NXS]
        return SharedKinematics(q_pin=q, D=D, p_s=p_s, J_ps=J_ps, n_s=n_s, J_ns=J_ns, foot_mid=foot_mid)

    def samples(
        self, x_s: FloatArray, q_w: FloatArray, shared: SharedKinematics, jacobians: bool = True
    ) -> SampleKinematics:
        """CoM and working-hand quantities for each row of `q_w` (N, 7).

        Without `jacobians` the Jacobian fields are zero-size (N, 3, 0) arrays.
        """
        m, d = self.model, self.data
        n = q_w.shape[0]
        com = np.empty((n, 3))
        p_w = np.empty((n, 3))
        n_w = np.empty((n, 3))
        q = shared.q_pin.copy()
        iq = self.iq[self.i_working]
        if not jacobians:
            for i in range(n):
                q[iq] = q_w[i]
                com[i] = pin.centerOfMass(m, d, q, False)
                M = pin.updateFramePlacement(m, d, self.f_wc)
                p_w[i] = M.translation
                n_w[i] = M.rotation @ self.a_w
            z = np.zeros((n, 3, 0))
            return SampleKinematics(com=com, J_com=z, p_w=p_w, J_pw=z, n_w=n_w, J_nw=z)
        J_c = np.empty((n, 3, self.nv))
        J_w = np.empty((n, 6, self.nv))
        for i in range(n):
            q[iq] = q_w[i]
            pin.computeJointJacobians(m, d, q)
            J_c[i] = pin.jacobianCenterOfMass(m, d, False)
            com[i] = d.com[0]
            M = pin.updateFramePlacement(m, d, self.f_wc)
            p_w[i] = M.translation
            n_w[i] = M.rotation @ self.a_w
            J_w[i] = pin.getFrameJacobian(m, d, self.f_wc, _LWA)
        D = shared.D
        J_pw = J_w[:, :3] @ D
        J_nw = -skew_batch(n_w) @ (J_w[:, 3:] @ D)
        return SampleKinematics(com=com, J_com=J_c @ D, p_w=p_w, J_pw=J_pw, n_w=n_w, J_nw=J_nw)

    # -- plain FK (values only) -----------------------------------------------------------
    def keypoints(self, x_s: FloatArray, q_w: FloatArray) -> dict[str, FloatArray]:
        """World positions of the WBKR keypoint frames and hand points [m]."""
        m, d = self.model, self.data
        q = self.pin_q(x_s, q_w)
        pin.framesForwardKinematics(m, d, q)
        names = (
            "pelvis",
            "torso_link",
            f"{self.support_side}_shoulder_pitch_link",
            f"{self.working_side}_shoulder_pitch_link",
            f"{self.support_side}_elbow_link",
            f"{self.support_side}_palm",
            f"{self.working_side}_elbow_link",
            f"{self.working_side}_palm",
            "left_foot",
            "right_foot",
            f"{self.working_side}_hand_contact",
            f"{self.support_side}_hand_contact",
        )
        return {nm: d.oMf[m.getFrameId(nm)].translation.copy() for nm in names}

    def k_star(self, x_s: FloatArray, q_w: FloatArray) -> FloatArray:
        """The 18-D WBKR reference k* (`policies.wbkr`, {H} from the configuration itself:
        origin at the sole midpoint on the ground, pelvis yaw = 0 here) [m]."""
        return self._wbkr.reference(self.pin_q(x_s, q_w))

    def hand_poses(self, q_pin: FloatArray) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(contact point [m], palm normal) of both hands for a configuration."""
        m, d = self.model, self.data
        pin.framesForwardKinematics(m, d, q_pin)
        out = {}
        for side, f, a in (("working", self.f_wc, self.a_w), ("support", self.f_sc, self.a_s)):
            out[side] = (d.oMf[f].translation.copy(), d.oMf[f].rotation @ a)
        return out

    def com(self, q_pin: FloatArray) -> FloatArray:
        return np.asarray(pin.centerOfMass(self.model, self.data, q_pin, False)).copy()


def skew(a: FloatArray) -> FloatArray:
    """Cross-product matrix [a]x of a 3-vector: skew(a) @ b == cross(a, b)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def skew_batch(a: FloatArray) -> FloatArray:
    """Cross-product matrices of (N, 3) vectors, (N, 3, 3)."""
    out = np.zeros((a.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -a[:, 2], a[:, 1]
    out[:, 1, 0], out[:, 1, 2] = a[:, 2], -a[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -a[:, 1], a[:, 0]
    return out
