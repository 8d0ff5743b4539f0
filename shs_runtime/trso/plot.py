"""Diagnostics of a support configuration: a text table and a PNG (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from shs_runtime.trso.support import SupportConfiguration

FloatArray = NDArray[np.float64]

#: Body frames drawn as the stick figure of the side view (chains from the feet up).
_LEGS = tuple(
    (f"{s}_foot", f"{s}_ankle_roll_link", f"{s}_knee_link", f"{s}_hip_pitch_link", "pelvis") for s in ("left", "right")
)
_ARMS = tuple(
    (
        "torso_link",
        f"{s}_shoulder_pitch_link",
        f"{s}_elbow_link",
        f"{s}_wrist_roll_link",
        f"{s}_palm",
        f"{s}_hand_contact",
    )
    for s in ("left", "right")
)
_CHAINS: tuple[tuple[str, ...], ...] = (*_LEGS, ("pelvis", "torso_link"), *_ARMS)


def diagnostics_table(cfg: SupportConfiguration) -> str:
    """Fixed-width table of the per-sample diagnostics, with a header and a summary."""
    lines = [
        f"region {cfg.region_name} ({cfg.region_file}, sha256 {cfg.region_sha256[:12]}), "
        f"working hand {cfg.working_side}",
        f"status {cfg.status.upper()}  valid {cfg.valid}  solver: {cfg.solver.message} "
        f"(exit {cfg.solver.exit_mode}; {cfg.solver.warm_start_iterations} LM + {cfg.solver.iterations} SLSQP "
        f"iterations, {cfg.solver.time_s:.2f} s, objective {cfg.solver.objective:.3f})",
        "x_s: b = ({:+.3f}, {:+.3f}) m, q_ankle {:+.3f}, q_pelvis {:+.3f}, "
        "q_waist ({:+.3f}, {:+.3f}, {:+.3f}) rad".format(*cfg.x_s[:7]),
        f"supporting hand at {np.round(cfg.support.contact_point, 3).tolist()} m: "
        f"{cfg.support.plane_distance * 1e3:+.1f} mm off the plane, {cfg.support.region_margin * 1e3:.0f} mm inside "
        f"the admissible rectangle, palm angle {cfg.support.angle_error_deg:.1f} deg",
        "",
        "  i   y [m]   z [m]  f* [N]  fs,n [N] |fs,t| [N]  hand [mm]  palm [deg]  ZMP margin [mm]  "
        "mu_g use  mu_s use  torque use (joint)",
    ]
    for s in cfg.samples:
        d = s.diagnostics
        lines.append(
            f"{s.index:3d} {s.target_position[1]:+7.3f} {s.target_position[2]:7.3f} {s.target_force:7.1f} "
            f"{s.support_normal_force:9.1f} {_tangential(s.support_normal_force, d.support_force):10.1f} "
            f"{d.hand_position_error * 1e3:10.2f} {d.hand_angle_error_deg:11.2f} {d.zmp_margin * 1e3:16.1f} "
            f"{d.friction_ground:9.2f} {d.friction_support:9.2f}  {d.torque_utilisation:5.2f} ({d.torque_joint})"
        )
    dg = [s.diagnostics for s in cfg.samples]
    lines += [
        "",
        f"max hand error {max(d.hand_position_error for d in dg) * 1e3:.2f} mm, max palm angle "
        f"{max(d.hand_angle_error_deg for d in dg):.2f} deg, "
        f"min ZMP margin {min(d.zmp_margin for d in dg) * 1e3:.1f} mm, "
        f"max ground friction use {max(d.friction_ground for d in dg):.2f}, max torque use "
        f"{max(d.torque_utilisation for d in dg):.2f}",
        "k* = [" + ", ".join(f"{v:+.3f}" for v in cfg.k_star) + "] m",
    ]
    if cfg.violations:
        lines.append("VIOLATIONS:")
        lines += [f"  {v.term}: {v.message}; samples {list(v.samples)}" for v in cfg.violations]
    return "\n".join(lines)


def _tangential(f_n: float, f: FloatArray) -> float:
    """|f_t| of a support force f = f_n n_S + f_t with f_t in the plane [N]."""
    return float(np.sqrt(max(float(f @ f) - f_n * f_n, 0.0)))


def _rect(ax: object, x0: float, x1: float, y0: float, y1: float, **kw: object) -> None:
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], **kw)  # type: ignore[attr-defined]


def plot_configuration(cfg: SupportConfiguration, path: str | Path, region_file: str | Path | None = None) -> Path:
    """Write a PNG: top view (foot rectangle, CoM and ZMP projections, support point), surface
    view (task and support regions, samples, hand points) and a side view of the posture.

    Args:
        cfg: the configuration.
        path: output PNG.
        region_file: the region file, to draw the rectangles (default: `cfg.region_file`
            when it exists).

    Raises:
        ConfigError: `region_file` was given and can not be loaded (a recorded region file
            that no longer exists is passed over).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shs_runtime.trso.model import SupportModel
    from shs_runtime.trso.regions import TaskRegion, load_region

    region: TaskRegion | None = None
    if region_file is not None:
        region = load_region(region_file)
    elif Path(cfg.region_file).is_file():
        region = load_region(cfg.region_file)
    model = SupportModel(working_side=cfg.working_side)
    forces = np.array([s.target_force for s in cfg.samples])
    cmap = plt.get_cmap("viridis")
    norm = matplotlib.colors.Normalize(vmin=float(forces.min()), vmax=max(float(forces.max()), 1e-6))
    fig, axes = plt.subplots(1, 3, figsize=(17, 6))
    p0 = cfg.foot_midpoint

    # (a) top view
    ax = axes[0]
    if region is not None:
        r = region.foot_rectangle
        _rect(
            ax,
            p0[0] + r[0, 0],
            p0[0] + r[0, 1],
            p0[1] + r[1, 0],
            p0[1] + r[1, 1],
            color="k",
            lw=1.5,
            label="foot rectangle",
        )
        for rect, c, lab in ((region.task, "tab:blue", "task region"), (region.support, "tab:green", "support region")):
            cs = rect.corners()
            ax.plot(
                [cs[:, 0].min(), cs[:, 0].max()], [cs[:, 1].min(), cs[:, 1].max()], color=c, lw=4, alpha=0.6, label=lab
            )
    com = np.array([s.diagnostics.com for s in cfg.samples])
    zmp = np.array([s.diagnostics.zmp for s in cfg.samples])
    ax.scatter(com[:, 0], com[:, 1], c=forces, cmap=cmap, norm=norm, marker="o", s=25, label="CoM projection")
    ax.scatter(zmp[:, 0], zmp[:, 1], c=forces, cmap=cmap, norm=norm, marker="x", s=30, label="ZMP")
    ax.plot(p0[0], p0[1], "k+", ms=12, label="foot midpoint p0")
    sp = cfg.support.contact_point
    ax.plot(sp[0], sp[1], "s", color="tab:green", ms=9, label="support point")
    for s in cfg.samples:
        ax.plot(s.target_position[0], s.target_position[1], ".", color="tab:blue", ms=5)
    ax.set_xlabel("x [m] (forward)")
    ax.set_ylabel("y [m] (left)")
    ax.set_title("top view")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")

    # (b) the surfaces seen from the robot: -y to the right, z up
    ax = axes[1]
    if region is not None:
        for rect, c, lab in ((region.task, "tab:blue", "task region"), (region.support, "tab:green", "support region")):
            cs = np.vstack([rect.corners(), rect.corners()[:1]])
            ax.plot(-cs[:, 1], cs[:, 2], color=c, lw=1.5, label=lab)
    tp = np.array([s.target_position for s in cfg.samples])
    hp = np.array([s.palm_position for s in cfg.samples])  # behind the contact point, along the palm axis
    sc = ax.scatter(-tp[:, 1], tp[:, 2], c=forces, cmap=cmap, norm=norm, s=60, marker="o", label="task samples (f*)")
    ax.scatter(-hp[:, 1], hp[:, 2], c="tab:orange", s=10, marker=".", label="working palm sites")
    ax.plot(-sp[1], sp[2], "s", color="tab:green", ms=9, label="support point")
    ax.set_xlabel("-y [m] (robot's right)")
    ax.set_ylabel("z [m]")
    ax.set_title("task and support surfaces (seen from the robot)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.colorbar(sc, ax=ax, label="target force f* [N]", shrink=0.8)

    # (c) side view of the reference sample
    ax = axes[2]
    ref = cfg.reference_sample()
    q = model.kin.pin_q(ref.posture, cfg.base_position, cfg.base_quat_wxyz)
    model.kin.forward(q)
    for chain in _CHAINS:
        pts = np.array([model.kin.frame_pose(n).translation for n in chain])
        colour = (
            "tab:green"
            if model.support_side in chain[-1]
            else ("tab:blue" if model.working_side in chain[-1] else "0.3")
        )
        ax.plot(pts[:, 0], pts[:, 2], "-o", color=colour, ms=3, lw=2)
    cm = ref.diagnostics.com
    ax.plot(cm[0], cm[2], "o", color="tab:red", ms=8, label="CoM")
    ax.plot([cm[0], cm[0]], [0, cm[2]], ":", color="tab:red")
    ax.plot(ref.diagnostics.zmp[0], 0.0, "x", color="tab:red", ms=10, mew=2, label="ZMP")
    if region is not None:
        r = region.foot_rectangle
        ax.plot([p0[0] + r[0, 0], p0[0] + r[0, 1]], [0, 0], "k", lw=4, label="foot rectangle")
        for rect, col in ((region.task, "tab:blue"), (region.support, "tab:green")):
            cs = rect.corners()
            ax.plot([cs[:, 0].mean()] * 2, [cs[:, 2].min(), cs[:, 2].max()], color=col, lw=5, alpha=0.5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(
        f"side view, sample {ref.index} (f* = {ref.target_force:.0f} N, fs,n = {ref.support_normal_force:.0f} N)"
    )
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    status = "OK" if cfg.valid else "INVALID"
    fig.suptitle(f"{cfg.region_name}: {status} - solver {cfg.solver.message} ({cfg.solver.time_s:.2f} s)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
