"""Support configurations for the experiments: TRSO's solved ones when bundled, otherwise a
small built-in design (an IK + CoM-lean least squares) so the controllers can run.

`support_reference(region, variant)` returns the `BracingReference` the bracing controller
uses and `surface_calibration(region, foot_midpoint)` the calibration it is told (nominal
geometry: the per-trial placement randomisation is then the calibration residual).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from calibration.surfaces import SurfaceCalibration, SurfacePlane
from hal.robot.description import NUM_JOINTS, default_description
from hal.robot.pinocchio_model import RobotKinematics
from policies.bracing import BracingReference, add_tip_frames, place_flat
from shs_runtime.trso.regions import TaskRegion, load_bundled_region

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class DesignTargets:
    """What the built-in design solves for."""

    lean: float = 0.21
    """CoM ahead of the foot midpoint [m]: sets the force range (about m g (lean + 0.07) / h)."""
    work_point_world: tuple[float, float, float]
    """Working-hand contact point (the region centre) [m]."""
    support_point_world: tuple[float, float, float]
    """Supporting-hand contact point (the support region centre) [m]."""
    normal: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    """Outward normal of both (coplanar) surfaces."""


def design_support_configuration(t: DesignTargets) -> tuple[FloatArray, tuple[float, float]]:
    """Joints (29, motor order) and foot midpoint (b_x, b_y) [m] of a braced posture.

    Symmetric legs (hip pitch, knee, ankle pitch), waist pitch, both arms and b_x are solved so
    both hand caps touch their points with the hands' x axes into the surfaces and the CoM is
    `lean` ahead of the feet. Used only when TRSO's solved configuration is not bundled.
    """
    desc = default_description()
    kin = RobotKinematics.build(desc)
    tips = add_tip_frames(kin)
    j = desc.joint_index
    q0 = desc.keyframe_q("knees_bent_stand")
    pairs = [(j(f"left_{n}"), j(f"right_{n}")) for n in ("hip_pitch_joint", "knee_joint", "ankle_pitch_joint")]
    waist = j("waist_pitch_joint")
    la, ra = desc.joint_indices(desc.arm_joints("left")), desc.joint_indices(desc.arm_joints("right"))
    n = np.asarray(t.normal, dtype=float)
    ps_goal = np.asarray(t.support_point_world) + tips["left"].radius * n
    pw_goal = np.asarray(t.work_point_world) + tips["right"].radius * n
    fl, fr = kin.frame_id("left_hand_tip"), kin.frame_id("right_hand_tip")

    def unpack(x: FloatArray) -> FloatArray:
        q = q0.copy()
        for k, (a, b) in enumerate(pairs):
            q[a] = q[b] = x[k]
        q[waist] = x[3]
        q[la] = x[4:11]
        q[ra] = x[11:18]
        return q

    x_nom = np.concatenate([[q0[a] for a, _ in pairs], [0.0], np.zeros(14), [0.0]])

    def residual(x: FloatArray) -> FloatArray:
        q = unpack(x)
        qp = place_flat(kin, q)
        off = np.array([x[18], 0.0, 0.0])
        ps = kin.data.oMf[fl]
        pw = kin.data.oMf[fr]
        c = kin.com(qp)
        return np.concatenate(
            [
                10.0 * (ps.translation + off - ps_goal),
                10.0 * (pw.translation + off - pw_goal),
                ps.rotation @ tips["left"].push_axis + n,
                pw.rotation @ tips["right"].push_axis + n,
                [10.0 * (c[0] - t.lean)],
                0.05 * (x[:18] - x_nom[:18]),
            ]
        )

    sel = [a for a, _ in pairs] + [waist] + list(la) + list(ra)
    lo = np.concatenate([desc.q_lower[sel] + 0.03, [-0.6]])
    hi = np.concatenate([desc.q_upper[sel] - 0.03, [0.4]])
    x0 = np.concatenate(
        [[-0.312, 0.669, -0.363, 0.0], [-1.2, 0.2, 0, 0.3, 0, 0, 0], [-1.2, -0.2, 0, 0.3, 0, 0, 0], [0.0]]
    )
    sol = least_squares(residual, np.clip(x0, lo + 1e-6, hi - 1e-6), bounds=(lo, hi), max_nfev=400)
    q = unpack(sol.x)
    assert q.shape == (NUM_JOINTS,)
    return q, (float(sol.x[18]), 0.0)


#: The built-in "Generic" design: a region centred like the training-set medoid would be
#: (chest height, straight ahead of the working shoulder), with a milder lean.
GENERIC_TARGETS = DesignTargets(lean=0.17, work_point_world=(0.50, -0.20, 1.00), support_point_world=(0.50, 0.35, 1.05))


@lru_cache(maxsize=8)
def _designed(t: DesignTargets) -> tuple[FloatArray, tuple[float, float]]:
    return design_support_configuration(t)


def region_targets(region: TaskRegion, lean: float = 0.21) -> DesignTargets:
    return DesignTargets(
        lean=lean,
        work_point_world=tuple(float(v) for v in region.task.centre),  # type: ignore[arg-type]
        support_point_world=tuple(float(v) for v in region.support.centre),  # type: ignore[arg-type]
        normal=tuple(float(v) for v in region.task.normal),  # type: ignore[arg-type]
    )


def trso_reference(region: TaskRegion) -> BracingReference | None:
    """The bundled TRSO support configuration of `region` as a `BracingReference`, or None
    when none is bundled (or it is marked invalid).

    Posture: the sample nearest the region centre at the lowest force (legs, waist and the
    supporting arm are shared by all samples; the working arm is re-solved online by IK).

    Raises:
        ConfigError: the bundled file is malformed, or solved for the other working side than
            `region`'s (never silently replaced by the built-in design).
    """
    from shs_runtime.trso.support import (
        BUNDLED_CONFIGURATIONS,
        InvalidSupportConfigurationError,
        load_bundled_configuration,
    )

    if region.name not in BUNDLED_CONFIGURATIONS:
        return None
    try:
        sc = load_bundled_configuration(region.name, working_side=region.working_side)
    except InvalidSupportConfigurationError:
        return None
    if not sc.valid:
        return None
    centre = np.asarray(region.task.centre, dtype=float)
    best = min(sc.samples, key=lambda smp: (float(np.linalg.norm(smp.target_position - centre)), smp.target_force))
    b = (float(sc.x_s[0]), float(sc.x_s[1]))
    off = np.array([b[0], b[1], 0.0])
    return BracingReference(
        name=f"{region.name} (TRSO)",
        q_support=np.asarray(best.posture, dtype=float),
        support_point_H=np.asarray(sc.support.contact_point, dtype=float) - off,
        foot_midpoint_world=b,
        k_star=np.asarray(sc.k_star, dtype=float),
    )


#: The bundled Generic (medoid) reference: `shs-trso generic` over a training-style set of 30
#: regions from `tools/generate_regions.py --count 30 --seed 0` (see docs/experiments.md).
GENERIC_FILE = Path(__file__).resolve().parents[1] / "trso" / "data" / "generic_support.yaml"


def generic_reference(foot_midpoint: tuple[float, float], path: Path | None = None) -> BracingReference | None:
    """The Generic reference (the training set's medoid) for a robot standing at `foot_midpoint`
    (the task's set-up), or None when no Generic file is bundled.

    The medoid's posture and its supporting-hand contact point relative to its own feet are
    used unchanged in the task's {H}: the controller projects that point onto the calibrated
    support plane, so only its in-plane position and the body posture come from the medoid.
    """
    from shs_runtime.trso.generic import GenericReference

    p = path or GENERIC_FILE
    if not p.is_file():
        return None
    g = GenericReference.load(p)
    return BracingReference(
        name=f"generic (medoid {g.medoid})",
        q_support=np.asarray(g.posture, dtype=float),
        support_point_H=np.asarray(g.support_point_H, dtype=float),
        foot_midpoint_world=foot_midpoint,
        k_star=np.asarray(g.k_star, dtype=float),
    )


#: Which support configurations `support_reference` uses: "trso" (bundled TRSO solutions,
#: and the bundled Generic medoid, falling back to the built-in design when a region has none;
#: the default) or "builtin" (the least-squares designs above, kept for comparison).
SUPPORT_SOURCE = {"value": "trso"}


def support_reference(region: TaskRegion, variant: str = "shs") -> BracingReference:
    """The support configuration of `region` ("shs") or the Generic one ("generic").

    The robot stands at the task-conditioned foot midpoint in both cases (the experimental
    set-up is the region's); the Generic variant brings its own body/supporting-arm posture and
    contact point, expressed in that {H}.
    """
    if SUPPORT_SOURCE["value"] == "trso":
        if variant == "shs":
            ref = trso_reference(region)
            if ref is not None:
                return ref
        elif variant == "generic":
            gen = generic_reference(support_reference(region, "shs").foot_midpoint_world)
            if gen is not None:
                return gen
    q_task, b_task = _designed(region_targets(region))
    if variant == "shs":
        q, b, sp = q_task, b_task, np.asarray(region.support.centre, dtype=float)
        name = region.name
    elif variant == "generic":
        q, b_gen = _designed(GENERIC_TARGETS)
        b = b_task
        # Its contact point relative to its own feet, moved into the region's {H}.
        sp = (
            np.asarray(GENERIC_TARGETS.support_point_world)
            - np.array([b_gen[0], b_gen[1], 0.0])
            + np.array([b_task[0], b_task[1], 0.0])
        )
        name = "generic"
    else:
        from hal.errors import UnknownNameError

        raise UnknownNameError("support variant", variant, ("shs", "generic"))
    return BracingReference(
        name=name,
        q_support=q,
        support_point_H=sp - np.array([b[0], b[1], 0.0]),
        foot_midpoint_world=b,
    )


def surface_calibration(region: TaskRegion, foot_midpoint: tuple[float, float]) -> SurfaceCalibration:
    """Nominal calibration in {H} for a robot at `foot_midpoint` (zero heading)."""
    off = np.array([foot_midpoint[0], foot_midpoint[1], 0.0])
    n_t = np.asarray(region.task.normal, dtype=float)
    n_s = np.asarray(region.support.normal, dtype=float)
    return SurfaceCalibration(
        task_surface=SurfacePlane(normal_H=_vec3(n_t), distance_m=float(-(n_t @ (region.task.centre - off)))),
        support_surface=SurfacePlane(normal_H=_vec3(n_s), distance_m=float(-(n_s @ (region.support.centre - off)))),
    )


def _vec3(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def bundled_region(name: str) -> TaskRegion:
    """T1 from TRSO's bundled regions; T2/T3 as T1 shifted 5 cm (the paper's transfer)."""
    try:
        return load_bundled_region(name)
    except Exception:
        if name not in ("T2", "T3"):
            raise
    from dataclasses import replace

    from shs_runtime.trso.regions import resolve

    t1 = load_bundled_region("T1")
    du = np.asarray(t1.task.u) * (0.05 if name == "T2" else 0.0) + np.asarray(t1.task.v) * (
        0.05 if name == "T3" else 0.0
    )
    c = tuple(float(v) for v in np.asarray(t1.spec.task_region.centre) + du)
    spec = replace(t1.spec, name=name, task_region=replace(t1.spec.task_region, centre=c))  # type: ignore[arg-type]
    return resolve(spec, f"{t1.source} shifted", t1.sha256)
