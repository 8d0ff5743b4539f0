"""The SHS-143 actor observation (paper Sec. III-D), as a data table and a builder.

    o_t = [u_t (omega_b, g_b, q - q0, dq), a_{t-1}, c_w (p*_w - p*_pel, f*_w), n_S, d_hat,
           k*, k_t, v_w,sh]                                                     (143)

`SHS143` is the layout: one `ObsSlice` (name, size, offset, unit, source) per named slice,
in order. The tests check it and `shs-policy inspect` prints it; a bundle's manifest names
the layout and may list its slices, which must match this table exactly.

`ObservationBuilder` fills one preallocated (143,) buffer per control tick: nothing is
allocated on the hot path except Pinocchio's small temporaries. It is the reference
implementation of the table: the controller builds o_t through the bundle's policy spec
(`policies.bundle_spec`, the terms of `policies.terms`), and a test holds the two equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.robot.description import NUM_JOINTS
from hal.types import RobotState
from policies.wbkr import K_STAR_PARTS, K_STAR_SIZE, K_T_PARTS, K_T_SIZE, HeadingFrame, Wbkr

FloatArray = NDArray[np.float64]

LAYOUT_NAME = "shs-143"
OBS_SIZE = 143


@dataclass(frozen=True, kw_only=True)
class ObsSlice:
    """One named slice of the observation vector."""

    name: str
    size: int
    offset: int
    """Index of the first element in o_t."""
    unit: str
    symbol: str
    """Symbol in the paper (Sec. III-D)."""
    source: str
    """Where the runtime takes the values from, and in which frame and order."""

    @property
    def stop(self) -> int:
        return self.offset + self.size

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "size": self.size,
            "offset": self.offset,
            "unit": self.unit,
            "symbol": self.symbol,
            "source": self.source,
        }


def _s(name: str, size: int, offset: int, unit: str, symbol: str, source: str) -> ObsSlice:  # noqa: PLR0917
    return ObsSlice(name=name, size=size, offset=offset, unit=unit, symbol=symbol, source=source)


#: The SHS-143 layout, in order. Offsets are written out (not computed) so the tests can
#: check the table itself: contiguous, no gaps, 143 in total.
SHS143: tuple[ObsSlice, ...] = (
    _s("base_ang_vel", 3, 0, "rad/s", "omega_b",
       "IMU gyro, pelvis frame"),
    _s("projected_gravity", 3, 3, "1", "g_b",
       "IMU orientation: world_R_pelvis^T (0, 0, -1), pelvis frame"),
    _s("joint_pos_rel", 29, 6, "rad", "q - q0",
       "encoders minus the bundle's q0, in manifest observation.joint_names order"),
    _s("joint_vel", 29, 35, "rad/s", "dq",
       "encoder velocities, in manifest observation.joint_names order"),
    _s("prev_action", 29, 64, "action", "a_{t-1}",
       "previous combined action [a_w, a_b] after clipping, in manifest order "
       "actors.arm.joint_names then actors.body.joint_names; 0 at activation"),
    _s("hand_target_rel_pelvis", 3, 93, "m", "p*_w - p*_pel",
       "task command p_hand_H minus the task-conditioned pelvis reference s* "
       "(the support configuration's foot midpoint is the {H} origin), {H}"),
    _s("hand_target_force", 1, 96, "N", "f*_w",
       "task command target normal force (pushing is positive)"),
    _s("support_normal", 3, 97, "1", "n_S",
       "calibrated support-surface outward unit normal, {H}"),
    _s("surface_distance", 1, 100, "m", "d_hat",
       "calibrated distance from the {H} origin to the support-surface plane"),
    _s("k_star", 18, 101, "m", "k*",
       "WBKR reference of the support configuration: " + ", ".join(K_STAR_PARTS) + "; {H}"),
    _s("k_t", 21, 119, "m", "k_t",
       "measured WBKR (encoders + IMU, pelvis placed from the feet): "
       + ", ".join(K_T_PARTS) + "; {H}"),
    _s("working_shoulder_vel", 3, 140, "m/s", "v_w,sh",
       "working-shoulder velocity relative to the pelvis, {H}"),
)  # fmt: skip

SLICES: dict[str, ObsSlice] = {s.name: s for s in SHS143}


def layout_table(layout: tuple[ObsSlice, ...] = SHS143) -> list[dict[str, Any]]:
    """The layout as plain data (for JSON and the manifest)."""
    return [s.as_dict() for s in layout]


def layout_signature(layout: tuple[ObsSlice, ...] = SHS143) -> list[tuple[str, int]]:
    """(name, size) per slice: what a bundle must agree on."""
    return [(s.name, s.size) for s in layout]


def format_layout(layout: tuple[ObsSlice, ...] = SHS143) -> str:
    """The layout as a text table."""
    rows = [f"{'offset':>6}  {'size':>4}  {'name':<24} {'unit':<7} {'symbol':<15} source"]
    rows += [
        f"{s.offset:>6}  {s.size:>4}  {s.name:<24} {s.unit:<7} {s.symbol:<15} {s.source}"
        for s in layout
    ]
    rows.append(f"{'total':>6}  {sum(s.size for s in layout):>4}")
    return "\n".join(rows)


class ObservationBuilder:
    """Builds o_t into one preallocated buffer.

    Per task activation call `activate` (heading frame and the constant slices: n_S, d_hat,
    k*); per control tick call `build`.

    Args:
        wbkr: WBKR evaluator (its working side is the bundle's).
        obs_joint_idx: motor index of each joint in the policy's observation order (29,).
        q0_obs: default posture in the policy's observation order [rad] (29,).
    """

    def __init__(self, wbkr: Wbkr, obs_joint_idx: NDArray[np.intp], q0_obs: FloatArray) -> None:
        if obs_joint_idx.shape != (NUM_JOINTS,) or q0_obs.shape != (NUM_JOINTS,):
            raise ValueError("obs_joint_idx and q0_obs must have 29 entries")
        self.wbkr = wbkr
        self.obs_joint_idx = np.asarray(obs_joint_idx, dtype=np.intp)
        self.q0_obs = np.array(q0_obs, dtype=float)
        self.obs = np.zeros(OBS_SIZE)
        """The observation buffer o_t (143,), rewritten in place by `build`."""
        v = {s.name: self.obs[s.offset : s.stop] for s in SHS143}
        self._ang_vel = v["base_ang_vel"]
        self._grav = v["projected_gravity"]
        self._qrel = v["joint_pos_rel"]
        self._dq = v["joint_vel"]
        self._prev = v["prev_action"]
        self._cw = v["hand_target_rel_pelvis"]
        self._fw = v["hand_target_force"]
        self._n = v["support_normal"]
        self._d = v["surface_distance"]
        self._kstar = v["k_star"]
        self._kt = v["k_t"]
        self._vsh = v["working_shoulder_vel"]
        self.views = v
        """Named views into `obs`."""
        self.heading = HeadingFrame()
        self._R = np.eye(3)
        self.pelvis_ref_H = np.zeros(3)
        """Task-conditioned pelvis reference p*_pel in {H} [m] (= s*)."""

    def activate(
        self,
        heading: HeadingFrame,
        k_star: FloatArray,
        n_S_H: FloatArray,
        d_hat: float,
        pelvis_ref_H: FloatArray | None = None,
    ) -> None:
        """Fix {H} and the task-activation slices.

        Args:
            heading: {H} latched at activation.
            k_star: WBKR reference (18,) [m].
            n_S_H: support-surface unit normal in {H}.
            d_hat: calibrated surface distance [m].
            pelvis_ref_H: p*_pel in {H} [m]; default s* (k_star[:3]).
        """
        k = np.asarray(k_star, dtype=float)
        n = np.asarray(n_S_H, dtype=float)
        if k.shape != (K_STAR_SIZE,) or not np.all(np.isfinite(k)):
            raise ValueError(f"k_star: expected {K_STAR_SIZE} finite values, found {k.shape}")
        if n.shape != (3,) or not math.isclose(float(np.linalg.norm(n)), 1.0, abs_tol=1e-3):
            raise ValueError(f"n_S_H: expected a unit 3-vector, found {n}")
        if not math.isfinite(d_hat):
            raise ValueError(f"d_hat: expected a finite distance, found {d_hat}")
        self.heading = heading
        self._kstar[:] = k
        self._n[:] = n
        self._d[0] = d_hat
        self.pelvis_ref_H[:] = k[:3] if pelvis_ref_H is None else pelvis_ref_H
        self._prev[:] = 0.0

    def build(
        self,
        state: RobotState,
        p_hand_H: FloatArray,
        force: float,
        prev_action: NDArray[np.floating[Any]],
    ) -> FloatArray:
        """Fill and return `obs` (143,) for this tick.

        Args:
            state: the latest robot state.
            p_hand_H: target working-hand position in {H} [m].
            force: target normal force [N].
            prev_action: a_{t-1} = [a_w, a_b] (29,).
        """
        w = self.wbkr
        R = w.pelvis_rotation(state.imu_quat, self._R)
        gyro = state.imu_gyro
        if w.imu_is_pelvis:
            self._ang_vel[:] = gyro
        else:
            np.matmul(w.pelvis_R_imu, gyro, out=self._ang_vel)
        np.negative(R[2], out=self._grav)  # R^T (0, 0, -1) = -(third row of R)
        idx = self.obs_joint_idx
        state.q.take(idx, out=self._qrel)  # the method: np.take's dispatch costs ~1.5 us
        self._qrel -= self.q0_obs
        state.dq.take(idx, out=self._dq)
        self._prev[:] = prev_action
        np.subtract(p_hand_H, self.pelvis_ref_H, out=self._cw)
        self._fw[0] = force
        w.measured(state.q, state.imu_quat, self.heading, self._kt, dq=state.dq, gyro=gyro,
                   out_v_w_sh=self._vsh, world_R_pelvis=R)
        return self.obs

    def slice(self, name: str) -> FloatArray:
        """A named view into the current observation."""
        return self.views[name]


__all__ = [
    "K_T_SIZE",
    "LAYOUT_NAME",
    "OBS_SIZE",
    "SHS143",
    "SLICES",
    "ObsSlice",
    "ObservationBuilder",
    "format_layout",
    "layout_signature",
    "layout_table",
]
