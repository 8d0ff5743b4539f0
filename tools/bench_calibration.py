"""Benchmark the surface calibration (issue 11): accuracy of `SurfaceProbe` + plane fit against
the sim truth over randomised surface placements.

    .venv/bin/python tools/bench_calibration.py [--placements 20] [--seed 0] [--jobs 2]
        [--controller bracing|modular] [--no-perturb] [--json out.json]

Per placement k (seeded by --seed and k): the task and support panels are each moved by
U(-3, 3) cm along their normal and U(-3, 3) cm along each in-plane axis, and tilted about
their centre by U(-5, 5) deg about the vertical and U(-5, 5) deg about the horizontal in-plane
axis (`SceneConfig.task_surface/support_surface` centre and normal); sensor noise is on
(`NoiseConfig(q=5e-4, dq=0.02, gyro=0.005, acc=0.05, wrench_force=0.5)`, as the experiments'
trials); the robot is placed at the controller's stance +-5 mm, heading +-0.01 rad. The probe
is told only the nominal geometry (`experiments.probe_config`). `--no-perturb` keeps the panels
nominal (the experiments' trial conditions).

A placement whose panel the robot's initial pose already touches (possible with the Modular
stance, 0.33 m from the task panel) is not a placement the scene can have: it is listed as not
counted. Reported per surface over the successful calibrations: the distance error, i.e. the measured
plane's offset from the true one along the normal at the touched patch, where the hands act
(p50/p95/max [mm]; target p95 <= 3 mm), and beside it the error of d-hat itself (at the {H}
origin, ~1.1 m from the patch: a normal error of 0.1 deg alone moves it ~2 mm); the normal error
(p50/p95/max [deg]; target p95 <= 1.5 deg); the largest contact force (the probe's own estimate,
and the sim-truth force on the probing hand; target <= 15 N, over every placement); the time per
surface (sim time = robot time; target < 60 s) and the failures with their reasons. A failed
calibration counts against the targets: it is listed, and the verdict line says so.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

TARGETS = {"distance_p95_mm": 3.0, "normal_p95_deg": 1.5, "peak_force_max_n": 15.0, "time_max_s": 60.0}
NOISE = {"q": 5e-4, "dq": 0.02, "gyro": 0.005, "acc": 0.05, "wrench_force": 0.5}


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit `axis` by `angle` [rad] (Rodrigues)."""
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def perturbed_surface(s: Any, rng: np.random.Generator, move: float = 0.03, tilt_deg: float = 5.0) -> tuple[Any, dict]:
    """A panel moved +-`move` along its normal and in-plane, tilted +-`tilt_deg` about the vertical
    and the horizontal in-plane axis (about its centre)."""
    R = s.frame()
    u, v, n = R[:, 0], R[:, 1], R[:, 2]
    a_n, a_u, a_v = (float(x) for x in rng.uniform(-move, move, 3))
    yaw, pitch = (float(x) for x in np.radians(rng.uniform(-tilt_deg, tilt_deg, 2)))
    n_new = _rot(np.array([0.0, 0.0, 1.0]), yaw) @ _rot(u, pitch) @ n
    c_new = np.asarray(s.center, dtype=float) + a_n * n + a_u * u + a_v * v
    out = dataclasses.replace(
        s, center=tuple(float(x) for x in c_new), normal=tuple(float(x) for x in n_new / np.linalg.norm(n_new))
    )
    return out, {
        "along_normal_m": a_n,
        "in_plane_m": [a_u, a_v],
        "tilt_vertical_deg": np.degrees(yaw),
        "tilt_horizontal_deg": np.degrees(pitch),
    }


def placement(k: int, seed: int, controller: str, perturb: bool) -> tuple[Any, dict]:
    """The SimConfig of placement `k` and what was randomised."""
    from hal.sim.backend import NoiseConfig, SimConfig
    from hal.sim.scene import SceneConfig
    from shs_runtime.eval.experiments import stance_foot

    rng = np.random.default_rng([seed, k])
    scene = SceneConfig()
    meta: dict[str, Any] = {"k": k}
    if perturb:
        ts, mt_ = perturbed_surface(scene.require("task_surface", "the calibration benchmark perturbs it"), rng)
        ss, ms_ = perturbed_surface(scene.require("support_surface", "the calibration benchmark perturbs it"), rng)
        scene = dataclasses.replace(scene, task_surface=ts, support_surface=ss)
        meta["task"], meta["support"] = mt_, ms_
    foot = stance_foot(controller, "T1")
    dxy = rng.uniform(-0.005, 0.005, 2)
    yaw = float(rng.uniform(-0.01, 0.01))
    meta["placement"] = {"dxy_m": [float(dxy[0]), float(dxy[1])], "yaw_rad": yaw}
    cfg = SimConfig(
        scene=scene,
        noise=NoiseConfig(**NOISE),
        initial_base_xy=(foot[0] + float(dxy[0]), foot[1] + float(dxy[1])),
        initial_yaw=yaw,
        seed=1000 * seed + k,
    )
    return cfg, meta


class HandTruth:
    """Inline sink: the largest sim-truth contact force on each hand, per surface touched."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.peak = {"left": 0.0, "right": 0.0}
        self.other: set[str] = set()
        self.at_spawn: list[str] = []
        """Hands already touching a panel at the first tick: the panel was placed through the
        robot's initial pose (a placement the scene cannot have, not a probe failure)."""

    def publish(self, record: Any) -> None:
        tr = self.backend.truth
        for side in ("left", "right"):
            f = float(np.linalg.norm(tr.hand_force[side]))
            if record.tick == 0 and tr.hand_contact[side] is not None:
                self.at_spawn.append(f"{side} hand in {tr.hand_contact[side]} at spawn ({f:.0f} N)")
            if tr.hand_contact[side] is not None:
                self.peak[side] = max(self.peak[side], f)
                if tr.hand_contact[side] != ("task_surface" if side == "right" else "support_surface"):
                    self.other.add(f"{side} hand on {tr.hand_contact[side]}")

    def close(self) -> None:
        pass


def run_one(job: tuple[int, int, str, bool]) -> dict[str, Any]:
    """Calibrate placement `k` and compare with the truth."""
    k, seed, controller, perturb = job
    from hal.sim.backend import SimBackend
    from policies.probe import SurfaceProbe
    from shs_runtime.calibrate import calibrate
    from shs_runtime.eval.experiments import CALIBRATED_SURFACES, calibration_metrics, probe_config

    cfg, meta = placement(k, seed, controller, perturb)
    surfaces = CALIBRATED_SURFACES[controller] if controller == "modular" else ("task", "support")
    w0 = time.perf_counter()
    backend = SimBackend(cfg)
    probe = SurfaceProbe(surfaces, probe_config(controller, "T1"), working_side=cfg.scene.working_side)
    truth = HandTruth(backend)
    out = calibrate(
        backend,
        probe,
        inline_sinks=[truth],
        robot_id="sim",
        backend_name="sim",
        sim_placement=(cfg.initial_base_xy, cfg.initial_yaw),
    )
    m = calibration_metrics(out, cfg, surfaces)
    m["wall_s"] = time.perf_counter() - w0
    m["truth_peak_force_n"] = {"task": truth.peak["right"], "support": truth.peak["left"]}
    m["truth_other_contacts"] = sorted(truth.other)
    m["invalid_placement"] = truth.at_spawn
    m["derate_min"] = float(out.summary.safety.get("derate_applied_min", 1.0))
    m["touches"] = {
        w: [
            {
                "point": t.point,
                "centre_H": [round(float(x), 4) for x in t.centre_H],
                "force_n": round(t.force_n, 2),
                "peak_force_n": round(t.peak_force_n, 2),
                "travel_m": round(t.travel_m, 4),
                "source": t.source,
            }
            for t in s.touches
        ]
        for w, s in out.result.surfaces.items()
    }
    m["retries"] = {w: list(s.retries) for w, s in out.result.surfaces.items()}
    m["aborted"] = out.result.aborted
    m["fit_problems"] = {w: list(s.fit.problems) for w, s in out.result.surfaces.items() if s.fit is not None}
    m["meta"] = meta
    return m


def _pct(v: list[float]) -> dict[str, float]:
    a = np.asarray(v, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"p50": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
        "n": int(a.size),
    }


def summarise(rows: list[dict[str, Any]], surfaces: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {"placements": len(rows), "surfaces": {}}
    out["invalid"] = [{"k": r["meta"]["k"], "why": r["invalid_placement"]} for r in rows if r.get("invalid_placement")]
    rows = [r for r in rows if not r.get("invalid_placement")]
    ok = [r for r in rows if r["cal_ok"]]
    out["ok"] = len(ok)
    out["failures"] = [{"k": r["meta"]["k"], "problems": r["cal_problems"]} for r in rows if not r["cal_ok"]]
    for w in surfaces:
        s = {
            "distance_err_mm": _pct([1000 * abs(r[f"cal_{w}_d_err_m"]) for r in ok]),
            "patch_err_mm": _pct([1000 * abs(r[f"cal_{w}_patch_err_m"]) for r in ok]),
            "normal_err_deg": _pct([r[f"cal_{w}_normal_err_deg"] for r in ok]),
            "fit_rms_mm": _pct([1000 * r[f"cal_{w}_rms_m"] for r in ok]),
            # forces and times over every placement that reached the surface (failed ones too)
            "peak_force_est_max_n": float(np.nanmax([r[f"cal_{w}_peak_force_n"] for r in rows])),
            "peak_force_truth_max_n": float(max(r["truth_peak_force_n"][w] for r in rows)),
            "time_max_s": float(np.nanmax([r[f"cal_{w}_time_s"] for r in ok])) if ok else float("nan"),
        }
        out["surfaces"][w] = s
    out["wall_max_s"] = float(max(r["wall_s"] for r in rows))
    # placements in which the supervisor's thermal derate softened the working arm
    out["derated"] = [r["meta"]["k"] for r in rows if r.get("derate_min", 1.0) < 1.0]
    sv = out["surfaces"].values()
    out["verdict"] = {
        "distance (patch and d-hat)": all(
            max(s["patch_err_mm"]["p95"], s["distance_err_mm"]["p95"]) <= TARGETS["distance_p95_mm"] for s in sv
        ),
        "normal": all(s["normal_err_deg"]["p95"] <= TARGETS["normal_p95_deg"] for s in sv),
        "peak force (truth)": all(s["peak_force_truth_max_n"] <= TARGETS["peak_force_max_n"] for s in sv),
        "time": all(s["time_max_s"] < TARGETS["time_max_s"] for s in sv),
        "no failures": not out["failures"],
    }
    return out


def table(summary: dict[str, Any]) -> str:
    L = [
        f"placements {summary['placements']} ({len(summary['invalid'])} not counted), calibrated {summary['ok']}, "
        f"failed {len(summary['failures'])}",
        "",
        "| surface | distance err (patch) p50/p95/max [mm] | d-hat err (origin) p50/p95/max [mm] "
        "| normal err p50/p95/max [deg] | peak force max est/truth [N] | time/surface max [s] |",
        "|---|---|---|---|---|---|",
    ]
    for w, s in summary["surfaces"].items():
        d, p, n = s["distance_err_mm"], s["patch_err_mm"], s["normal_err_deg"]
        L.append(
            f"| {w} | {p['p50']:.2f} / {p['p95']:.2f} / {p['max']:.2f} | {d['p50']:.2f} / {d['p95']:.2f} / "
            f"{d['max']:.2f} | {n['p50']:.2f} / {n['p95']:.2f} / {n['max']:.2f} | {s['peak_force_est_max_n']:.1f} / "
            f"{s['peak_force_truth_max_n']:.1f} | {s['time_max_s']:.1f} |"
        )
    L.append("")
    L.append(
        f"targets: distance p95 <= {TARGETS['distance_p95_mm']} mm, normal p95 <= {TARGETS['normal_p95_deg']} deg, "
        f"peak force <= {TARGETS['peak_force_max_n']} N, time per surface < {TARGETS['time_max_s']} s, no failures"
    )
    L += [f"  {k}: {'met' if ok else 'MISSED'}" for k, ok in summary["verdict"].items()]
    for f in summary["failures"]:
        L.append(f"  failed: placement {f['k']}: {'; '.join(f['problems'])}")
    if summary.get("derated"):
        L.append(f"  the supervisor derated the working arm in placements {summary['derated']}")
    for r in summary.get("invalid", []):
        L.append(f"  not counted: placement {r['k']}: {'; '.join(r['why'])} (the panel was placed through the robot)")
    for r in summary.get("retried", []):
        L.append(f"  retried nearer the centre: placement {r['k']} {r['surface']}: {r['why']}")
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--placements", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="parallel sim processes")
    ap.add_argument(
        "--controller",
        choices=("bracing", "modular"),
        default="bracing",
        help="whose stance (and nominal geometry) to calibrate from",
    )
    ap.add_argument("--no-perturb", action="store_true", help="keep the panels at their nominal place")
    ap.add_argument("--json", type=Path, help="write the per-placement rows and the summary here")
    args = ap.parse_args(argv)
    jobs = [(k, args.seed, args.controller, not args.no_perturb) for k in range(args.placements)]
    w0 = time.perf_counter()
    if args.jobs <= 1:
        rows = [run_one(j) for j in jobs]
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=mp.get_context("spawn")) as ex:
            rows = list(ex.map(run_one, jobs))
    wall = time.perf_counter() - w0
    surfaces = ("task",) if args.controller == "modular" else ("task", "support")
    summary = summarise(rows, surfaces)
    summary["retried"] = [{"k": k, "surface": w, "why": why} for k, r in enumerate(rows)
                          for w, whys in r.get("retries", {}).items() for why in whys]
    summary["wall_s"] = wall
    summary["command"] = " ".join(sys.argv)
    summary["loadavg"] = Path("/proc/loadavg").read_text().strip() if Path("/proc/loadavg").exists() else ""
    print(table(summary))
    print(f"\nwall {wall:.0f} s ({summary['wall_max_s']:.1f} s max per placement), load average {summary['loadavg']}")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
