"""Tables (CSV + JSON), plots (PNG: Fig. 5a, 5b, 6) and the markdown report of `shs-eval`.

Every experiment run writes ``<exp>_<controller>.json`` (trial rows) and ``.csv`` into the
output directory; `write_report` reads whatever is there, so the report always shows all
controllers evaluated so far, beside the paper's numbers.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hal.errors import ConfigError
from hal.schema import parse_json, read_text
from hal.sim.scene import SceneConfig
from shs_runtime.eval import metrics as mt
from shs_runtime.eval import stats as st
from shs_runtime.eval.experiments import TrialData, save_npz

DEFAULT_TASK_FRICTION = SceneConfig().require("task_surface", "the report's default friction is its").friction
"""The scene's task-surface friction: the Exp. 2 table shows trials at it, the sweep the others."""

#: Paper Table II (hardware, T1): force level -> (Generic e_f, SHS e_f, Generic e_tan, SHS e_tan) [N, cm].
PAPER_TABLE2 = {
    10: (4.6, 3.3, 3.2, 3.3),
    25: (7.9, 3.3, 3.3, 3.1),
    40: (9.4, 4.8, 3.8, 2.7),
    55: (13.1, 9.2, 5.1, 3.6),
    70: (21.9, 19.0, 6.3, 5.7),
}
#: Paper Experiment 1 (hardware): usable force per position [N].
PAPER_EXP1 = {
    "SHS": {"C": 60, "UL": 60, "UR": 60, "LL": 40, "LR": 40},
    "Generic": "40-50 N",
    "Modular": "usable only at 10 N (LR); never > 13.5 N for 1 s",
}


def _rows(results: list[TrialData]) -> list[dict[str, Any]]:
    rows = []
    for d in results:
        s = d.spec
        row: dict[str, Any] = {
            "experiment": s.experiment,
            "controller": s.controller,
            "region": s.region,
            "position": s.position,
            "force": s.force,
            "trial": s.trial,
            "seed": s.seed,
            # The nominal task-surface friction (before the per-trial randomisation): the
            # friction sweep groups by it; tables without it predate the sweep.
            "task_friction": DEFAULT_TASK_FRICTION if s.task_friction is None else s.task_friction,
            "wall_time_s": round(d.wall_time_s, 2),
            "sim_time_s": round(d.sim_time_s, 2),
        }
        for k, v in d.metrics.items():
            row[k] = v
        rows.append(row)
    return rows


def write_tables(results: list[TrialData], out: Path, name: str, save_traces: bool = True) -> None:
    """``<name>.json`` and ``<name>.csv`` (one row per trial), and the traces as NPZ."""
    out.mkdir(parents=True, exist_ok=True)
    rows = _rows(results)
    (out / f"{name}.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    keys = sorted({k for r in rows for k in r})
    with (out / f"{name}.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, list) else v) for k, v in r.items()})
    if save_traces:
        tr = out / "traces"
        tr.mkdir(exist_ok=True)
        for d in results:
            save_npz(d, tr / (d.spec.key.replace("/", "_") + ".npz"))


#: What every trial row of a result table must hold, per experiment (what the summaries read):
#: key -> kind ("str", "bool", "finite" number, "number" (NaN: not measured), "finite list",
#: "bool list"). Other keys (more metrics) are free-form.
ROW_SCHEMA: dict[str, dict[str, str]] = {
    "exp1": {
        "controller": "str",
        "position": "str",
        "fell": "bool",
        "levels": "finite list",
        "sustained": "bool list",
        "max_sustained_1s": "finite",
    },
    "exp2": {
        "controller": "str",
        "region": "str",
        "force": "finite",
        "fell": "bool",
        "success": "bool",
        "e_f": "number",
        "e_tan": "number",
        "wobble": "number",
        "shoulder_rms_speed": "number",
        "hold_ratio": "number",
        "contact_fraction": "number",
        "mean_force": "number",
    },
}
ROW_SCHEMA["transfer"] = ROW_SCHEMA["exp2"]
MAX_ROWS = 10_000
"""Most rows of one table."""


_KINDS = {
    "str": "a string",
    "bool": "true or false",
    "finite": "a finite number",
    "number": "a finite number, or NaN (not measured)",
    "finite list": "a list of finite numbers",
    "bool list": "a list of true/false",
}


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _kind_ok(kind: str, v: Any) -> bool:
    if kind == "str":
        return isinstance(v, str) and len(v) <= 256
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "finite":
        return _is_number(v) and math.isfinite(v)
    if kind == "number":
        return _is_number(v) and not math.isinf(v)
    if kind == "finite list":
        return isinstance(v, list) and len(v) <= 1000 and all(_is_number(x) and math.isfinite(x) for x in v)
    if kind == "bool list":
        return isinstance(v, list) and len(v) <= 1000 and all(isinstance(x, bool) for x in v)
    raise ValueError(kind)


def load_table(path: Path) -> list[dict[str, Any]]:
    """One result table (``<exp>_<controller>.json``, written by `write_tables`).

    Read through `hal.schema.read_text` (a regular UTF-8 file of bounded size) and parsed
    by `hal.schema.parse_json` (duplicate keys and deep nesting refused). Unlike a configuration,
    a table may hold NaN: it records a metric that could not be measured (e.g. no contact in
    the window); Infinity is refused. Every row must hold what the report reads (`ROW_SCHEMA`).

    Raises:
        ConfigError: unreadable or malformed table, or a row without a key the report needs
            or with a value of the wrong kind (naming the file and the row's key, `[i].key`).
    """
    src = str(path)
    rows = parse_json(read_text(path, what="result table"), src)
    if not isinstance(rows, list):
        raise ConfigError("expected a list of trial rows", source=src, found=type(rows).__name__)
    if len(rows) > MAX_ROWS:
        raise ConfigError("too many rows", source=src, expected=f"at most {MAX_ROWS}", found=len(rows))
    for i, r in enumerate(rows):
        if not isinstance(r, dict):
            raise ConfigError("expected a trial row (a mapping)", source=src, key=f"[{i}]", found=r)
        exp = r.get("experiment")
        if exp not in ROW_SCHEMA:
            raise ConfigError(
                "unknown experiment",
                source=src,
                key=f"[{i}].experiment",
                expected=f"one of {sorted(ROW_SCHEMA)}",
                found=exp,
            )
        for k, kind in ROW_SCHEMA[exp].items():
            if k not in r:
                raise ConfigError("missing key", source=src, key=f"[{i}].{k}")
            if not _kind_ok(kind, r[k]):
                raise ConfigError("wrong value", source=src, key=f"[{i}].{k}", expected=_KINDS[kind], found=r[k])
        if exp == "exp1" and len(r["sustained"]) != len(r["levels"]):
            raise ConfigError(
                "one verdict per level",
                source=src,
                key=f"[{i}].sustained",
                expected=f"{len(r['levels'])} values",
                found=f"{len(r['sustained'])} values",
            )
    return rows


def load_rows(out: Path, label: str | None = None) -> list[dict[str, Any]]:
    """Every trial row of every result table in `out`; with a `label`, each row's controller
    becomes ``"<controller> (<label>)"`` (a baseline's rows beside the new ones)."""
    rows: list[dict[str, Any]] = []
    for p in sorted(out.glob("exp*_*.json")) + sorted(out.glob("transfer_*.json")):
        rows += load_table(p)
    if label is not None:
        for r in rows:
            r["controller"] = f"{r['controller']} ({label})"
            r["baseline"] = True
    return rows


def _at_default_friction(r: dict[str, Any]) -> bool:
    """A trial at the scene's task friction (or from a table older than the sweep)."""
    mu = r.get("task_friction")
    return mu is None or (_is_number(mu) and abs(float(mu) - DEFAULT_TASK_FRICTION) < 1e-9)


def friction_sweep(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Exp. 2 (T1) by nominal task friction: ``"<controller> mu <mu>"`` -> force -> summary,
    for every controller measured at more than one friction (baselines left out)."""
    tagged = [r for r in rows if r["experiment"] == "exp2" and _is_number(r.get("task_friction"))
              and not r.get("baseline")]
    mus: dict[str, set[float]] = {}
    for r in tagged:
        mus.setdefault(r["controller"], set()).add(float(r["task_friction"]))
    swept = [
        {**r, "controller": f"{r['controller']} mu {float(r['task_friction']):g}"}
        for r in tagged
        if len(mus[r["controller"]]) > 1
    ]
    by = exp2_summary(swept)
    return {k: v.get("T1", {}) for k, v in sorted(by.items(), key=lambda kv: kv[0])}


def exp1_summary(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """controller -> position -> usable levels, contiguous range, max 1-s sustained force."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        if r["experiment"] != "exp1":
            continue
        out.setdefault(r["controller"], {}).setdefault(r["position"], []).append(r)
    summary: dict[str, dict[str, Any]] = {}
    for c, by_pos in out.items():
        summary[c] = {}
        for p, trials in by_pos.items():
            levels = trials[0]["levels"]
            sus = np.array([t["sustained"] for t in trials], dtype=bool)
            usable = mt.usable_levels(sus, min_trials=min(2, len(trials)))
            summary[c][p] = {
                "levels": levels,
                "usable": [bool(u) for u in usable],
                "contiguous_usable_n": mt.contiguous_usable(levels, usable),
                "max_sustained_1s_n": float(np.max([t["max_sustained_1s"] for t in trials])),
                "trials": len(trials),
                "falls": int(sum(bool(t["fell"]) for t in trials)),
                "failed": int(sum(bool(t.get("failed", False)) for t in trials)),
            }
    return summary


def exp2_summary(rows: list[dict[str, Any]], experiment: str = "exp2") -> dict[str, dict[str, dict[str, Any]]]:
    """controller -> region -> force -> mean/SD of e_f, e_tan, wobble, speed, hold, success."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    groups: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in rows:
        if r["experiment"] == experiment:
            groups.setdefault((r["controller"], r["region"], float(r["force"])), []).append(r)
    for (c, reg, f), trials in sorted(groups.items()):
        ent: dict[str, Any] = {
            "n": len(trials),
            "falls": int(sum(bool(t["fell"]) for t in trials)),
            "failed": int(sum(bool(t.get("failed", False)) for t in trials)),
        }
        for k in ("e_f", "e_tan", "wobble", "shoulder_rms_speed", "hold_ratio", "contact_fraction", "mean_force"):
            v = np.array([t[k] for t in trials], dtype=float)
            ent[k] = {
                "mean": float(np.nanmean(v)) if np.any(np.isfinite(v)) else float("nan"),
                "sd": float(np.nanstd(v, ddof=1)) if np.sum(np.isfinite(v)) > 1 else float("nan"),
                "values": [float(x) for x in v],
            }
        ent["success_rate"] = float(np.mean([bool(t["success"]) for t in trials]))
        out.setdefault(c, {}).setdefault(reg, {})[f"{f:g}"] = ent
    return out


def _finite(rows: list[dict[str, Any]], key: str, scale: float = 1.0, absolute: bool = True) -> list[float]:
    out = []
    for r in rows:
        v = r.get(key)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            out.append(scale * (abs(v) if absolute else v))
    return out


def calibration_summary(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per "<experiment>/<controller>", the surface calibrations of its trials (rows with
    ``calibrated``): how many, how many failed (and why), and per surface the largest distance
    error (|plane offset| at the touched patch, `cal_*_patch_err_m`) and its median [mm], the
    largest d-hat error (at the {H} origin) [mm], normal error [deg], peak contact force [N] and
    calibration time (sim) [s]."""
    out: dict[str, dict[str, Any]] = {}
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("calibrated"):
            groups.setdefault(f"{r['experiment']}/{r['controller']}", []).append(r)
    for k, trials in sorted(groups.items()):
        ent: dict[str, Any] = {
            "trials": len(trials),
            "failed": int(sum(bool(t.get("failed", False)) for t in trials)),
            "failures": sorted({str(t.get("failure", "")) for t in trials if t.get("failed")}),
        }
        for w in ("task", "support"):
            d = _finite(trials, f"cal_{w}_patch_err_m", 1000.0)
            if not d:
                continue
            dh = _finite(trials, f"cal_{w}_d_err_m", 1000.0)
            n = _finite(trials, f"cal_{w}_normal_err_deg")
            f = _finite(trials, f"cal_{w}_peak_force_n")
            ts = _finite(trials, f"cal_{w}_time_s")
            ent[w] = {
                "distance_err_max_mm": max(d),
                "distance_err_median_mm": float(np.median(d)),
                "d_hat_err_max_mm": max(dh) if dh else float("nan"),
                "normal_err_max_deg": max(n) if n else float("nan"),
                "peak_force_max_n": max(f) if f else float("nan"),
                "time_max_s": max(ts) if ts else float("nan"),
            }
        out[k] = ent
    return out


def generic_vs_shs(ex2: dict[str, dict[str, dict[str, Any]]], region: str = "T1") -> dict[str, dict[str, Any]]:
    """Per force: Mann-Whitney p and Hedges' g (positive: Generic error greater) for e_f, e_tan,
    wobble; paired Wilcoxon p and paired-bootstrap 95% CI of (Generic - SHS), paired by trial."""
    if "bracing" not in ex2 or "generic" not in ex2:
        return {}
    a, b = ex2["generic"].get(region, {}), ex2["bracing"].get(region, {})
    out: dict[str, dict[str, Any]] = {}
    for f in sorted(set(a) & set(b), key=float):
        out[f] = {}
        for k in ("e_f", "e_tan", "wobble"):
            g = np.array(a[f][k]["values"])
            s = np.array(b[f][k]["values"])
            ok = np.isfinite(g) & np.isfinite(s) if g.size == s.size else None
            ci = (
                st.bootstrap_ci(g[ok], s[ok], paired=True)
                if ok is not None and ok.sum() > 0
                else st.Interval(float("nan"), float("nan"), float("nan"))
            )
            out[f][k] = {
                "hedges_g": st.hedges_g(g[np.isfinite(g)], s[np.isfinite(s)]),
                "mann_whitney_p": st.mann_whitney(g[np.isfinite(g)], s[np.isfinite(s)]),
                "wilcoxon_p": st.paired_wilcoxon(g[ok], s[ok]) if ok is not None else float("nan"),
                "diff_ci95": [ci.estimate, ci.low, ci.high],
            }
    return out


# ---------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------
def plot_exp1(summary: dict[str, dict[str, Any]], path: Path) -> None:
    """Fig. 5a: contiguous usable ranges (bars) and max 1-s sustained forces (open markers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = ["C", "UL", "UR", "LL", "LR"]
    ctrls = list(summary)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    w = 0.8 / max(len(ctrls), 1)
    for i, c in enumerate(ctrls):
        x = np.arange(len(pos)) + (i - (len(ctrls) - 1) / 2) * w
        u = [summary[c].get(p, {}).get("contiguous_usable_n") or 0 for p in pos]
        m = [summary[c].get(p, {}).get("max_sustained_1s_n", np.nan) for p in pos]
        ax.bar(x, u, width=w * 0.9, label=f"{c} usable")
        ax.plot(x, m, "o", mfc="none", color="k")
    ax.plot([], [], "o", mfc="none", color="k", label="max 1-s sustained")
    ax.set_xticks(np.arange(len(pos)), pos)
    ax.set_ylabel("normal force [N]")
    ax.set_title("Experiment 1: force capability in T1 (sim)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_exp2(ex2: dict[str, dict[str, dict[str, Any]]], path: Path, region: str = "T1") -> None:
    """Fig. 5b: e_f and e_tan (mean +- SD) vs target force, with the paper's SHS/Generic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.3))
    for c, regs in ex2.items():
        d = regs.get(region, {})
        fs = sorted(d, key=float)
        x = [float(f) for f in fs]
        for ax, k, sc in ((axes[0], "e_f", 1.0), (axes[1], "e_tan", 100.0)):
            ax.errorbar(
                x,
                [sc * d[f][k]["mean"] for f in fs],
                yerr=[sc * (d[f][k]["sd"] or 0) for f in fs],
                marker="o",
                capsize=3,
                label=f"{c} (sim)",
            )
    fp = sorted(PAPER_TABLE2)
    axes[0].plot(fp, [PAPER_TABLE2[f][1] for f in fp], "k--", label="paper SHS (hw)")
    axes[0].plot(fp, [PAPER_TABLE2[f][0] for f in fp], "k:", label="paper Generic (hw)")
    axes[1].plot(fp, [PAPER_TABLE2[f][3] for f in fp], "k--")
    axes[1].plot(fp, [PAPER_TABLE2[f][2] for f in fp], "k:")
    axes[0].set_ylabel("normal-force RMS error [N]")
    axes[1].set_ylabel("tangential RMS error [cm]")
    for ax in axes:
        ax.set_xlabel("target force [N]")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Experiment 2: tracking errors in {region}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_traces(results: list[TrialData], path: Path, force: float = 55.0) -> None:
    """Fig. 6: figure-eight traces at `force` (one panel per controller), coloured by force."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = {}
    for d in results:
        if d.spec.experiment == "exp2" and abs(d.spec.force - force) < 1e-6 and d.spec.controller not in sel:
            sel[d.spec.controller] = d
    if not sel:
        return
    fig, axes = plt.subplots(1, len(sel), figsize=(4 * len(sel), 3.6), squeeze=False)
    for ax, (c, d) in zip(axes[0], sel.items(), strict=True):
        m = d.in_window(d.windows[0])
        n = d.normal_H
        u = np.cross([0.0, 0.0, 1.0], n)
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        ax.plot(d.p_target[m] @ u * 100, d.p_target[m] @ v * 100, "k-", lw=1)
        sc = ax.scatter(
            d.p_hand[m] @ u * 100,
            d.p_hand[m] @ v * 100,
            c=d.force[m],
            s=3,
            cmap="viridis",
            vmin=0,
            vmax=max(2 * force, 1),
        )
        ax.set_title(f"{c} at {force:g} N")
        ax.set_aspect("equal")
        ax.set_xlabel("u [cm]")
        ax.set_ylabel("v [cm]")
        fig.colorbar(sc, ax=ax, label="measured force [N]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------
# markdown
# ---------------------------------------------------------------------------------------
def _fmt(v: float, scale: float = 1.0, nd: int = 1) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{scale * v:.{nd}f}"


def write_report(
    out: Path, wall: dict[str, float] | None = None, baseline: Path | None = None, baseline_label: str | None = None
) -> Path:
    """Render ``report.md`` (and the summary JSON/plots) from every result table in `out`.

    `baseline`: another results directory whose tables are shown beside, each controller as
    ``"<controller> (<baseline_label>)"`` (default label: the directory's name)."""
    rows = load_rows(out)
    if baseline is not None:
        rows += load_rows(baseline, baseline_label or baseline.name)
    nominal = [r for r in rows if _at_default_friction(r)]
    e1 = exp1_summary(nominal)
    e2 = exp2_summary(nominal, "exp2")
    tr = exp2_summary(nominal, "transfer")
    sweep = friction_sweep(rows)
    cmp = generic_vs_shs(e2)
    cal = calibration_summary(rows)
    (out / "summary.json").write_text(
        json.dumps(
            {"exp1": e1, "exp2": e2, "transfer": tr, "friction_sweep": sweep, "generic_vs_shs": cmp,
             "calibration": cal},
            indent=1,
            default=float,
        )
        + "\n"
    )
    if e1:
        plot_exp1(e1, out / "fig5a_exp1_capability.png")
    if e2:
        plot_exp2(e2, out / "fig5b_exp2_errors.png")
    L = [
        "# SHS in simulation: experiment report",
        "",
        "Measured in the MuJoCo sim (lockstep). Measured normal force: sim-truth contact force of the task",
        "surface on the working hand (the evaluation F/T role); positions by FK from encoders + IMU in {H}.",
        "Paper numbers are the hardware results (Sec. V).",
        "",
    ]
    if e1:
        L += [
            "## Experiment 1: force capability at fixed positions (T1)",
            "",
            "Contiguous usable force (sustained in >= 2 of 3 trials; mean in [level, next level), "
            "std <= max(2 N, 0.15 mean)); in brackets the maximum one-second sustained force.",
            "",
            "| controller | C | UL | UR | LL | LR | falls |",
            "|---|---|---|---|---|---|---|",
        ]
        for c, by in e1.items():
            cells = []
            for p in ("C", "UL", "UR", "LL", "LR"):
                if p in by:
                    u = by[p]["contiguous_usable_n"]
                    cells.append(f"{'none' if u is None else f'{u:g} N'} ({by[p]['max_sustained_1s_n']:.1f})")
                else:
                    cells.append("-")
            falls = sum(by[p]["falls"] for p in by)
            failed = sum(by[p].get("failed", 0) for p in by)
            L.append(
                f"| {c} (sim) | "
                + " | ".join(cells)
                + f" | {falls}"
                + (f" ({failed} not run)" if failed else "")
                + " |"
            )
        ps = PAPER_EXP1["SHS"]
        assert isinstance(ps, dict)
        L.append("| paper SHS (hw) | " + " | ".join(f"{ps[p]} N" for p in ("C", "UL", "UR", "LL", "LR")) + " | |")
        L += [
            f"| paper Generic (hw) | {PAPER_EXP1['Generic']} | | | | | |",
            f"| paper Modular (hw) | {PAPER_EXP1['Modular']} | | | | | |",
            "",
        ]
    if e2:
        L += [
            "## Experiment 2: figure-eight tracking in T1 (Table II)",
            "",
            "e_f [N] and e_tan [cm], mean (SD) over trials; paper hardware values beside.",
            "",
            "| force | "
            + " | ".join(f"{c} e_f" for c in e2)
            + " | paper Generic e_f | paper SHS e_f | "
            + " | ".join(f"{c} e_tan" for c in e2)
            + " | paper Generic e_tan | paper SHS e_tan | "
            + " | ".join(f"{c} hold/succ/falls" for c in e2)
            + " |",
            "|" + "---|" * (1 + 3 * len(e2) + 4),
        ]
        forces = sorted({f for c in e2 for f in e2[c].get("T1", {})}, key=float)
        for f in forces:
            pt = PAPER_TABLE2.get(int(float(f)), (np.nan,) * 4)
            ef = [e2[c].get("T1", {}).get(f) for c in e2]
            L.append(
                f"| {f} | "
                + " | ".join("-" if e is None else f"{_fmt(e['e_f']['mean'])} ({_fmt(e['e_f']['sd'])})" for e in ef)
                + f" | {pt[0]} | {pt[1]} | "
                + " | ".join(
                    "-" if e is None else f"{_fmt(e['e_tan']['mean'], 100)} ({_fmt(e['e_tan']['sd'], 100)})" for e in ef
                )
                + f" | {pt[2]} | {pt[3]} | "
                + " | ".join(
                    "-" if e is None else f"{_fmt(e['hold_ratio']['mean'], 1, 2)}/{e['success_rate']:.2f}/{e['falls']}"
                    for e in ef
                )
                + " |"
            )
        L.append("")
        if cmp:
            L += [
                "### Generic vs SHS (T1)",
                "",
                "Hedges' g > 0: Generic error greater; Mann-Whitney two-sided unadjusted; paired Wilcoxon and",
                "paired-bootstrap 95% CI of (Generic - SHS), paired by trial seed.",
                "",
                "| force | metric | g | MW p | Wilcoxon p | diff [95% CI] |",
                "|---|---|---|---|---|---|",
            ]
            for f, by in cmp.items():
                for k, s in by.items():
                    sc = 100.0 if k in ("e_tan", "wobble") else 1.0
                    d = s["diff_ci95"]
                    L.append(
                        f"| {f} | {k} | {_fmt(s['hedges_g'], 1, 2)} | {_fmt(s['mann_whitney_p'], 1, 3)} | "
                        f"{_fmt(s['wilcoxon_p'], 1, 3)} | {_fmt(d[0], sc, 2)} "
                        f"[{_fmt(d[1], sc, 2)}, {_fmt(d[2], sc, 2)}] |"
                    )
            L.append("")
        L += [
            "Shoulder wobble [cm] and RMS speed [m/s] (mean over trials):",
            "",
            "| force | " + " | ".join(f"{c} wobble | {c} speed" for c in e2) + " |",
            "|" + "---|" * (1 + 2 * len(e2)),
        ]
        for f in forces:
            cells = []
            for c in e2:
                e = e2[c].get("T1", {}).get(f)
                cells += (
                    ["-", "-"]
                    if e is None
                    else [_fmt(e["wobble"]["mean"], 100, 2), _fmt(e["shoulder_rms_speed"]["mean"], 1, 3)]
                )
            L.append(f"| {f} | " + " | ".join(cells) + " |")
        L.append("")
    if sweep:
        L += [
            "## Friction sweep: Exp. 2 (T1) by task-surface friction",
            "",
            "The task surface's nominal friction coefficient (`shs-eval exp2 --task-friction MU`; each trial",
            "randomises it x U(0.75, 1.25)); the controllers keep their own friction model. e_f [N] / e_tan",
            "[cm] / falls, mean over trials; - where every trial fell.",
            "",
            "| force | " + " | ".join(sweep) + " | paper SHS (hw) |",
            "|" + "---|" * (2 + len(sweep)),
        ]
        for f in sorted({f for by in sweep.values() for f in by}, key=float):
            cells = []
            for by in sweep.values():
                e = by.get(f)
                cells.append(
                    "-" if e is None
                    else f"{_fmt(e['e_f']['mean'])} / {_fmt(e['e_tan']['mean'], 100)} / {e['falls']} of {e['n']}"
                )
            pt = PAPER_TABLE2.get(int(float(f)), (np.nan,) * 4)
            L.append(f"| {f} | " + " | ".join(cells) + f" | {pt[1]} / {pt[3]} |")
        L.append("")
    if tr:
        L += [
            "## Transfer (T2: +5 cm lateral, T3: +5 cm vertical)",
            "",
            "| controller | region | force | e_f [N] | e_tan [cm] | hold | falls |",
            "|---|---|---|---|---|---|---|",
        ]
        for c, regs in tr.items():
            for reg, by in regs.items():
                for f, e in sorted(by.items(), key=lambda kv: float(kv[0])):
                    L.append(
                        f"| {c} | {reg} | {f} | {_fmt(e['e_f']['mean'])} | {_fmt(e['e_tan']['mean'], 100)} | "
                        f"{_fmt(e['hold_ratio']['mean'], 1, 2)} | {e['falls']} |"
                    )
        L += ["", "Paper (hw): over 10-55 N, e_f 5.2-6.2 N and e_tan 2.8-3.4 cm across T1-T3.", ""]
    if cal:
        L += [
            "## Surface calibration before the trials",
            "",
            "Each trial's surfaces measured by the probe on the trial's placement (told only the nominal",
            "geometry), against the sim truth: largest distance error at the touched patch [mm] (median),",
            "largest normal error [deg], largest contact force [N], longest time per surface (sim) [s].",
            "A failed calibration",
            "fails its trial (not run: counted as no level sustained, no success).",
            "",
            "| trials | calibrated | failed | task d err | task normal | support d err | support normal "
            "| peak force | time/surface |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for k, ent in cal.items():
            t, s_ = ent.get("task", {}), ent.get("support", {})

            def _d(e: dict[str, Any]) -> str:
                if not e:
                    return "-"
                return f"{_fmt(e['distance_err_max_mm'], 1, 2)} ({_fmt(e['distance_err_median_mm'], 1, 2)})"

            force = max([e["peak_force_max_n"] for e in (t, s_) if e] or [float("nan")])
            tmax = max([e["time_max_s"] for e in (t, s_) if e] or [float("nan")])
            nt = _fmt(t.get("normal_err_max_deg", np.nan), 1, 2)
            ns = _fmt(s_.get("normal_err_max_deg", np.nan), 1, 2)
            L.append(
                f"| {k} | {ent['trials']} | {ent['failed']} | {_d(t)} | {nt} | {_d(s_)} | {ns} "
                f"| {_fmt(force)} | {_fmt(tmax)} |"
            )
        fails = [(k, f) for k, ent in cal.items() for f in ent["failures"]]
        if fails:
            L += ["", "Failed calibrations:", ""] + [f"- {k}: {f}" for k, f in fails]
        L.append("")
    if wall:
        L += ["## Wall time", ""] + [f"- {k}: {v:.0f} s" for k, v in wall.items()] + [""]
    L += ["Plots: `fig5a_exp1_capability.png`, `fig5b_exp2_errors.png`, `fig6_traces_55N.png`.", ""]
    path = out / "report.md"
    path.write_text("\n".join(L))
    return path
