"""The dual-policy controller (paper Sec. III-D): pi_w and pi_b on one shared observation.

Each 50 Hz tick::

    o_t   = observation(state, task command, a_{t-1})          built once, shared
    a_w   = pi_w(normalise_w(o_t))   a_b = pi_b(normalise_b(o_t))   synchronous
    a_t   = clip([a_w, a_b])                                   fed back as a_{t-1}
    q*    = q0 + scale * a_t          mapped by joint name into motor order, PD-tracked

It is the bundle's policy spec (`policies.bundle_spec`: two networks reading the twelve
SHS-143 terms) run by `SpecPolicyController`, with the SHS task reference (k* from the support
configuration, n_S and d_hat from the calibration) set at construction. Both ONNX Runtime
sessions are single-threaded and IO-bound to preallocated float32 buffers, so the hot path
allocates nothing but Pinocchio's small temporaries and the returned `JointTargets`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numpy.typing import NDArray

from calibration.surfaces import SurfaceCalibration, SurfacePlane
from hal.robot.description import NUM_JOINTS, RobotDescription
from hal.schema import MaxLen, Range, require
from policies.bundle import PolicyBundle
from policies.bundle_spec import bundle_spec
from policies.spec_policy import SpecPolicyController, session_options
from policies.terms import TaskReference
from policies.wbkr import K_STAR_SIZE

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
JointAngle = Annotated[float, Range(-math.pi, math.pi)]
"""A joint position [rad] (the G1's joint ranges lie within [-pi, pi])."""
QuatComponent = Annotated[float, Range(-1.0, 1.0)]
KeypointCoord = Annotated[float, Range(-5.0, 5.0)]
"""A WBKR keypoint coordinate in {H} [m] (the robot is within a few metres of the {H} origin)."""


DEFAULT_SCENE_CALIBRATION = SurfaceCalibration(support_surface=SurfacePlane(normal_H=(-1.0, 0.0, 0.0), distance_m=0.5))
"""The default sim scene's support panel seen from the start pose (tests and the sim only)."""


@dataclass(frozen=True, kw_only=True)
class SupportReference:
    """Where k* comes from (until TRSO's support configurations are loaded).

    Either `k_star` directly, or a support configuration (joints + base attitude, both feet
    flat on the floor) whose WBKR is computed with {H} at its own pelvis yaw and foot midpoint.
    """

    joint_q: Annotated[tuple[JointAngle, ...], MaxLen(NUM_JOINTS)] = ()
    """Support configuration joints [rad], motor order (29); empty: the bundle's q0."""
    base_quat_wxyz: tuple[QuatComponent, QuatComponent, QuatComponent, QuatComponent] = (1.0, 0.0, 0.0, 0.0)
    """Pelvis attitude of the support configuration (e.g. a forward lean)."""
    k_star: Annotated[tuple[KeypointCoord, ...], MaxLen(K_STAR_SIZE)] = ()
    """k* (18) [m], {H}; overrides the configuration when given."""

    def validate(self, source: str) -> None:
        require(len(self.joint_q) in (0, NUM_JOINTS), "must have 29 values or be empty",
                source=source, key="joint_q", found=len(self.joint_q))
        require(len(self.k_star) in (0, K_STAR_SIZE), "must have 18 values or be empty",
                source=source, key="k_star", found=len(self.k_star))


@dataclass(frozen=True, kw_only=True)
class DualPolicyConfig:
    """Configuration of the dual-policy controller."""

    calibration: SurfaceCalibration = field(default_factory=lambda: DEFAULT_SCENE_CALIBRATION)
    """The surfaces the controller is told: the support surface's n_S and d_hat are the constant
    observation slices set at activation. A measured calibration (`shs-run --calibration`,
    `policies.task.policy_for_calibration`) or, in the sim, the scene's nominal geometry
    (`policies.task.policy_for_scene`); the default is the default sim scene's."""
    support: SupportReference = field(default_factory=SupportReference)


class DualPolicyController(SpecPolicyController):
    """The SHS dual-policy controller (implements `policies.controller.Controller`).

    Args:
        bundle: a bundle from `policies.bundle.load_bundle`.
        config: calibration and support reference.
        desc: robot description (must be the one the bundle was checked against).

    Raises:
        BundleError: the bundle cannot run (ONNX Runtime refuses a graph, warm-up NaN).
    """

    rate_key = "rates.policy_hz"

    def __init__(
        self,
        bundle: PolicyBundle,
        config: DualPolicyConfig | None = None,
        desc: RobotDescription | None = None,
    ) -> None:
        self.bundle = bundle
        self.config = config or DualPolicyConfig()
        super().__init__(bundle_spec(bundle, desc), desc=desc)
        self.k_star = self._k_star()
        cal = self.config.calibration.support
        self.set_task(TaskReference(k_star=self.k_star, support_normal_H=np.array(cal.n, dtype=float),
                                    surface_distance=float(cal.distance), pelvis_ref_H=self.k_star[:3].copy()))
        self.arm = self.by_name["arm"]
        """pi_w: its `input` is the normalised o_t it was fed."""
        self.body = self.by_name["body"]

    @property
    def name(self) -> str:
        return "policy"

    def hand_over(self) -> None:
        """None: an SHS bundle is activated from the runtime's hold, as its policies expect
        (the bracing task starts from the hold stance the support configuration is planned for)."""
        return None

    def _k_star(self) -> NDArray[np.float64]:
        sup = self.config.support
        if sup.k_star:
            return np.array(sup.k_star, dtype=float)
        q = np.array(sup.joint_q, dtype=float) if sup.joint_q else self.bundle.q0
        q_pin = self.kin.pin_q(q, np.zeros(3), np.array(sup.base_quat_wxyz, dtype=float))
        return self.wbkr.reference(q_pin)

    @property
    def observation(self) -> NDArray[np.float64]:
        """The last o_t (143,), before normalisation."""
        return self.inputs[0].obs

    @property
    def builder(self) -> _Slices:
        """Named views into o_t (the SHS-143 slice names)."""
        return _Slices(self.inputs[0].obs, self.inputs[0].views)


class _Slices:
    """o_t and its named slices (`policies.observation.SHS143` names)."""

    def __init__(self, obs: NDArray[np.float64], views: dict[str, NDArray[np.float64]]) -> None:
        self.obs = obs
        self._views = views

    def slice(self, name: str) -> NDArray[np.float64]:
        return self._views["last_action" if name == "prev_action" else name]


__all__ = ["DEFAULT_SCENE_CALIBRATION", "DualPolicyConfig", "DualPolicyController", "SupportReference",
           "session_options"]
