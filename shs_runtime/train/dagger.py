"""DAgger rounds: collect, aggregate, refit (warm start), validate; then export the chosen round.

Round 0 is driven by the teacher; round r >= 1 by ``beta_r a_T + (1 - beta_r) a_S`` with the
student of round r - 1 (`TrainConfig.betas`: 0.5, then 0: the student alone), the teacher
labelling every tick in shadow. After each round: fit on everything collected so far (input
and action normalisers fixed from round 0, so the warm start stays valid), a checkpoint, a
bundle of the round, and validation trials driven by the student alone (figure-eights on T1
through `shs_runtime.eval.experiments.run_trial`, the experiments' own code, seeds disjoint
from the experiments'). The bundle shipped is the round with the best validation score
(e_f / 10 N + e_tan / 1 cm, a fall counts as infinite; the later round on a tie), as the paper
selects its checkpoint by a normalised position-force error.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import shutil
import time
from collections.abc import Sequence
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from tqdm import tqdm

from policies.braced_policy import TAKES_OVER_BRACED
from shs_runtime.eval import metrics as mt
from shs_runtime.eval.executors import LocalExecutor
from shs_runtime.tasks import EXP1_LEVELS, POSITIONS
from shs_runtime.train.collect import PHASES, EpisodeResult, EpisodeSpec, run_episode
from shs_runtime.train.export import (
    git_commit,
    sha256_file,
    teacher_provenance,
    untrained_bundle,
    write_student_bundle,
)
from shs_runtime.train.model import Normalisers, Student
from shs_runtime.train.regions import T1, RegionSource, generate_regions

LOG_FILE = "training_log.json"
PLOT_FILE = "training_log.png"
MAX_BUNDLE_BYTES = 5 * 1024 * 1024


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """What `shs-train` runs (defaults: the full training, sized for <= 90 min on the shared 2 cores:
    ~75 min measured per round in run 1, docs/training.md)."""

    out: Path
    """The bundle directory written at the end (with `training_log.json` beside the bundle files)."""
    work: Path
    """Data, checkpoints, per-round bundles, generated regions."""
    jobs: int = 2
    """Parallel sim processes."""
    seed: int = 0
    rounds: int = 7
    episodes: tuple[int, ...] = (140, 80)
    """Episodes of round 0, then of every later round (the last value repeats)."""
    betas: tuple[float, ...] = (1.0, 0.5, 0.2, 0.0)
    """Teacher share of the executed action per round (the last value repeats)."""
    regions: int = 40
    """Generated task regions (T1 moved and resized), solved by TRSO; 0: T1 only."""
    t1_share: float = 0.5
    """Share of episodes on T1 (the rest on the generated regions)."""
    task_time: tuple[float, float] = (12.0, 20.0)
    """Commanded part of an episode [s]."""
    epochs: tuple[int, ...] = (60, 20)
    """Epochs of the fit after round 0, then after every later round."""
    fit_minutes: float = 4.0
    """Longest fit per round [min]."""
    batch: int = 1024
    lr: float = 1e-3
    student_data_weight: int = 1
    """How many times each sample of a student-driven round (beta 0) counts in the fit."""
    phase_weight: tuple[tuple[str, int], ...] = (("reach", 4), ("press", 4))
    """How many times a sample of these teacher phases counts in the fit: moving to a target and
    pressing onto the surface are ~2 % of the ticks and were run 5's worst fit (0.07 against
    0.003 in track), which is where it failed Experiment 1's corners."""
    val_forces: tuple[float, ...] = (25.0, 40.0)
    """Validation figure-eights on T1 [N] (student alone), one trial each."""
    val_cycles: int = 2
    """Cycles per validation trial (the first is skipped by the metric)."""
    val_positions: tuple[str, ...] = ("LL", "UR")
    """Validation force staircases (Experiment 1, levels 0-80 N) at these positions of T1."""
    check_seconds: float = 3.0
    """`shs-policy check` time in ACTIVE for the exported bundle [s]."""
    resume: bool = False
    """Continue the training in `work` (its rounds, data and last checkpoint) up to `rounds`."""
    quick: bool = False
    """The pipeline test: no validation trials, no plot."""
    progress: bool = True

    @staticmethod
    def quick_config(out: Path, work: Path, *, jobs: int = 1, seed: int = 0) -> TrainConfig:
        """Tiny data (2 short teacher episodes on T1), one round, one epoch, export, 2 s check."""
        return TrainConfig(out=out, work=work, jobs=jobs, seed=seed, rounds=1, episodes=(2,), regions=0,
                           t1_share=1.0, task_time=(2.0, 3.0), epochs=(1,), fit_minutes=1.0, batch=512,
                           val_forces=(), val_positions=(), check_seconds=2.0, quick=True)

    def per_round(self, values: Sequence[Any], r: int) -> Any:
        return values[min(r, len(values) - 1)]


@dataclass
class RoundLog:
    """One round, as `training_log.json` records it."""

    round: int
    beta: float
    episodes: int
    samples: int
    samples_total: int
    teacher_falls: int
    """Episodes that fell with beta 1 (kept up to `FALL_DROP_S` before the fall, as every fall)."""
    falls: int
    """Episodes that fell (any beta)."""
    mean_gap: float
    """Mean |a_S - a_T| over the round's ticks [action units]."""
    collect_wall_s: float
    episode_wall_s_mean: float
    episode_sim_s_mean: float
    data_file: str
    data_sha256: str
    fit: dict[str, Any] = field(default_factory=dict)
    validation: list[dict[str, Any]] = field(default_factory=list)
    score: float = math.inf
    bundle: str = ""


def _say(cfg: TrainConfig, msg: str) -> None:
    if cfg.progress:
        tqdm.write(f"shs-train: {msg}")


def episode_specs(cfg: TrainConfig, r: int, bundle: Path, sources: Sequence[RegionSource]) -> list[EpisodeSpec]:
    """The episodes of round `r` (regions drawn from the seed: T1 with `t1_share`)."""
    rng = np.random.default_rng([cfg.seed, r])
    n = int(cfg.per_round(cfg.episodes, r))
    out = []
    for i in range(n):
        use_t1 = not sources or rng.random() < cfg.t1_share
        src = T1 if use_t1 else sources[int(rng.integers(len(sources)))]
        out.append(EpisodeSpec(index=i, seed=int(cfg.seed * 1_000_003 + r * 10_007 + i), region=src,
                               bundle=str(bundle), beta=float(cfg.per_round(cfg.betas, r)), task_time=cfg.task_time))
    return out


def collect(cfg: TrainConfig, specs: list[EpisodeSpec], desc: str) -> list[EpisodeResult]:
    """Run the episodes on `cfg.jobs` processes with a progress bar (results in spec order)."""
    done: dict[int, EpisodeResult] = {}
    ex = LocalExecutor(cfg.jobs)
    with (tqdm(total=len(specs), desc=desc, unit="ep", disable=not cfg.progress) as bar,
          closing(ex.map_unordered(run_episode, specs)) as results):
        falls = 0
        for i, res in results:
            done[i] = res
            falls += res.fell
            bar.set_postfix(falls=falls, samples=sum(len(d.obs) for d in done.values()))
            bar.update()
    return [done[i] for i in range(len(specs))]


def validation_trials(cfg: TrainConfig, controller: str, bundle: Path | None) -> list[dict[str, Any]]:
    """Figure-eights on T1 at `cfg.val_forces` and force staircases at `cfg.val_positions` (one
    trial each, nominal calibration, seeds 97_000 + force / 98_000 + position: not the
    experiments' seeds), through the experiments' `run_trial`."""
    from shs_runtime.eval.experiments import TrialSpec, run_many

    b = None if bundle is None else str(bundle)
    specs = [TrialSpec(experiment="exp2", controller=controller, force=f, seed=97_000 + int(f), bundle=b,
                       cycles=cfg.val_cycles, calibrate=False) for f in cfg.val_forces]
    specs += [TrialSpec(experiment="exp1", controller=controller, position=p, seed=98_000 + POSITIONS.index(p),
                        bundle=b, calibrate=False) for p in cfg.val_positions]
    if not specs:
        return []
    rows = []
    for d in run_many(specs, jobs=cfg.jobs, progress=cfg.progress):
        m = d.metrics
        if d.spec.experiment == "exp1":
            sustained = [bool(x) for x in m["sustained"]]
            usable = mt.contiguous_usable(m["levels"], np.array(sustained))
            rows.append({"experiment": "exp1", "position": d.spec.position, "usable": usable,
                         "sustained": sustained, "fell": bool(m["fell"]), "final_mode": m["final_mode"],
                         "faults": m["faults"], "first_fault_s": m["first_fault_s"],
                         "active_s": float(d.t[-1] - d.t[0]) if d.t.size else 0.0})
            continue
        rows.append({"experiment": "exp2", "force": d.spec.force, "e_f": _num(m["e_f"]), "e_tan": _num(m["e_tan"]),
                     "mean_force": _num(m["mean_force"]), "contact_fraction": _num(m["contact_fraction"]),
                     "fell": bool(m["fell"]), "final_mode": m["final_mode"], "faults": m["faults"],
                     "first_fault_s": m["first_fault_s"],
                     "active_s": float(d.t[-1] - d.t[0]) if d.t.size else 0.0})
    return rows


def describe(v: dict[str, Any]) -> str:
    """One validation row, short: `25 N e_f 3.6 N e_tan 0.7 cm` or `LL usable 60 N`."""
    fell = " FELL" if v["fell"] else ""
    if v.get("experiment") == "exp1":
        return f"{v['position']} usable {'none' if v['usable'] is None else format(v['usable'], 'g') + ' N'}{fell}"
    e_f = "-" if v["e_f"] is None else f"{v['e_f']:.1f}"
    e_tan = "-" if v["e_tan"] is None else f"{100 * v['e_tan']:.1f}"
    return f"{v['force']:g} N e_f {e_f} N e_tan {e_tan} cm{fell}"


def _stood(x: RoundLog) -> float:
    """Mean time the round's student was in ACTIVE in its validation trials [s] (-1: none run)."""
    return float(np.mean([v.get("active_s", 0.0) for v in x.validation])) if x.validation else -1.0


def _num(x: Any) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


USABLE_TOP = EXP1_LEVELS[-1]
"""Experiment 1's top level [N]: a staircase's score term is its shortfall below this."""


def score(rows: list[dict[str, Any]]) -> float:
    """Averaged over the trials: a figure-eight's e_f / 10 N + e_tan / 1 cm (a fall or a missing
    value: inf), a staircase's shortfall of usable force below 80 N / 10 N (a fall there ends
    the usable range: the teacher, too, falls at the top levels)."""
    if not rows:
        return math.inf
    s = 0.0
    for r in rows:
        if r.get("experiment") == "exp1":
            s += (USABLE_TOP - (r["usable"] if r["usable"] is not None else -10.0)) / 10.0
            continue
        if r["fell"] or r["e_f"] is None or r["e_tan"] is None:
            return math.inf
        s += r["e_f"] / 10.0 + r["e_tan"] / 0.01
    return s / len(rows)


FALL_DROP_S = 0.5
"""The last this of an episode that fell is dropped [s]: the robot is past saving, and the
teacher's labels there (phases flipping tick by tick on a tipping body) are noise to the fit."""


def _before_fall(x: EpisodeResult) -> EpisodeResult:
    if not x.fell:
        return x
    n = max(0, len(x.obs) - round(FALL_DROP_S / 0.02))
    return dataclasses.replace(x, obs=x.obs[:n], labels=x.labels[:n], phase=x.phase[:n])


Round = tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64], NDArray[np.int8]]
"""One round's data: observations, labels, episode ids, teacher phases (as `_save_round` writes them)."""


def _save_round(path: Path, results: list[EpisodeResult], r: int) -> Round:
    # A teacher's fall comes at a level beyond what it can hold (the staircases go to 80 N): what
    # it did before is still the demonstration, at the corners as well.
    keep = [y for y in (_before_fall(x) for x in results) if len(y.obs)]
    obs = np.concatenate([x.obs for x in keep]) if keep else np.zeros((0, 143), np.float32)
    lab = np.concatenate([x.labels for x in keep]) if keep else np.zeros((0, 29), np.float32)
    ep = np.concatenate([np.full(len(x.obs), r * 100_000 + x.spec.index, np.int64) for x in keep]) if keep \
        else np.zeros(0, np.int64)
    phase = np.concatenate([x.phase for x in keep]) if keep else np.zeros(0, np.int8)
    np.savez(path, obs=obs, labels=lab, episode=ep, phase=phase)
    return obs, lab, ep, phase


def fit_repeats(phase: NDArray[np.int8], round_weight: int,
                phase_weight: Sequence[tuple[str, int]]) -> NDArray[np.int64]:
    """How many times each sample counts in the fit: the round's weight, times its phase's."""
    k = np.full(len(phase), round_weight, np.int64)
    for name, w in phase_weight:
        k[phase == PHASES.index(name)] *= w
    return k


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Run every round, export the chosen bundle into `cfg.out`; the training log (also written
    to `cfg.out / LOG_FILE` and, after every round, to the work directory)."""
    t_start = time.perf_counter()
    torch.set_num_threads(max(1, cfg.jobs))
    for d in ("data", "checkpoints", "bundles", "regions"):
        (cfg.work / d).mkdir(parents=True, exist_ok=True)
    log: dict[str, Any] = {
        "format": "shs-train-log/1",
        "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "commit": git_commit(),
        "torch": str(torch.__version__),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
        "teacher": teacher_provenance(),
        "phases": list(PHASES),
        "rounds": [],
    }

    sources: list[RegionSource] = []
    if cfg.regions > 0:
        w0 = time.perf_counter()
        sources = generate_regions(cfg.regions, cfg.work / "regions", cfg.seed, cfg.jobs, cfg.progress)
        log["regions"] = {"generated": cfg.regions, "solved": len(sources), "names": [s.name for s in sources],
                          "wall_s": time.perf_counter() - w0}
        _say(cfg, f"{len(sources)} of {cfg.regions} generated regions solved by TRSO")

    resuming = cfg.resume and (cfg.work / LOG_FILE).is_file()
    if cfg.val_forces and not resuming:
        _say(cfg, "teacher validation trials")
        w0 = time.perf_counter()
        log["teacher_validation"] = validation_trials(cfg, "bracing", None)
        log["teacher_validation_wall_s"] = time.perf_counter() - w0
        log["teacher_score"] = score(log["teacher_validation"])

    bundle = untrained_bundle(cfg.work / "bundles" / "untrained", seed=cfg.seed)
    data: list[Round] = []
    student: Student | None = None
    rounds: list[RoundLog] = []
    if cfg.resume and (cfg.work / LOG_FILE).is_file():
        # Continue a training: its rounds, data and last checkpoint, then the rounds still to run.
        old = json.loads((cfg.work / LOG_FILE).read_text())
        rounds = [RoundLog(**x) for x in old["rounds"]][: cfg.rounds]
        for x in rounds:
            z = np.load(x.data_file)
            data.append((z["obs"], z["labels"], z["episode"], z["phase"]))
        if rounds:
            student = Student.from_state_dict(torch.load(cfg.work / "checkpoints" / f"round_{rounds[-1].round}.pt"))
            bundle = Path(rounds[-1].bundle)
        log["resumed_from_round"] = len(rounds)
        log["teacher_validation"] = old.get("teacher_validation", log.get("teacher_validation"))
        log["teacher_score"] = old.get("teacher_score", log.get("teacher_score"))
        log["regions"] = old.get("regions", log.get("regions"))
        _say(cfg, f"resuming after round {len(rounds) - 1}")
    for r in range(len(rounds), cfg.rounds):
        specs = episode_specs(cfg, r, bundle, sources)
        w0 = time.perf_counter()
        results = collect(cfg, specs, f"round {r} (beta {specs[0].beta:g})")
        wall = time.perf_counter() - w0
        data_path = cfg.work / "data" / f"round_{r}.npz"
        data.append(_save_round(data_path, results, r))
        obs, lab = data[-1][0], data[-1][1]
        rl = RoundLog(
            round=r, beta=specs[0].beta, episodes=len(results), samples=len(obs),
            samples_total=sum(len(d[0]) for d in data),
            teacher_falls=sum(x.fell for x in results if x.spec.beta >= 1.0),
            falls=sum(x.fell for x in results),
            mean_gap=float(np.mean([x.gap for x in results])),
            collect_wall_s=wall,
            episode_wall_s_mean=float(np.mean([x.wall_s for x in results])),
            episode_sim_s_mean=float(np.mean([x.sim_s for x in results])),
            data_file=str(data_path), data_sha256=sha256_file(data_path),
        )
        rl.fit["episodes_fell"] = [{"index": x.spec.index, "region": x.spec.region.name, "faults": x.faults}
                                   for x in results if x.fell][:20]
        _say(cfg, f"round {r}: {rl.samples} samples ({rl.samples_total} in all), {rl.falls} falls, "
                  f"student-teacher gap {rl.mean_gap:.3f}, collection {wall:.0f} s")

        # The student's own states (beta 0 rounds) are few (its episodes end at its falls) and
        # are where it fails: each counts `student_data_weight` times; rare phases count more.
        reps = [cfg.student_data_weight if x.beta <= 0.0 else 1 for x in rounds] + [
            cfg.student_data_weight if specs[0].beta <= 0.0 else 1]
        reps = reps[len(reps) - len(data):]
        counts = [fit_repeats(d[3], k, cfg.phase_weight) for d, k in zip(data, reps, strict=True)]
        all_obs = np.concatenate([np.repeat(d[0], c, axis=0) for d, c in zip(data, counts, strict=True)])
        all_lab = np.concatenate([np.repeat(d[1], c, axis=0) for d, c in zip(data, counts, strict=True)])
        all_ep = np.concatenate([np.repeat(d[2], c) for d, c in zip(data, counts, strict=True)])
        if student is None:
            student = Student(Normalisers.from_data(obs, lab), seed=cfg.seed)
        held = (all_ep * 2654435761 % 100) < 5  # ~5 % of the episodes, by episode
        if held.all() or not held.any():
            held = np.zeros(len(all_ep), bool)
        epochs = int(cfg.per_round(cfg.epochs, r))
        bar = tqdm(total=epochs, desc=f"fit {r}", unit="epoch", disable=not cfg.progress)

        def tick(ep_done: int, loss: float, bar: Any = bar) -> None:
            bar.set_postfix(loss=f"{loss:.4f}")
            bar.update()

        fr = student.fit(all_obs[~held], all_lab[~held], (all_obs[held], all_lab[held]) if held.any() else None,
                         epochs=epochs, max_seconds=60.0 * cfg.fit_minutes, lr=cfg.lr, batch=cfg.batch,
                         progress=tick)
        bar.close()
        rl.fit.update({"epochs": fr.epochs, "steps": fr.steps, "train_loss": fr.train_loss, "val_loss": fr.val_loss,
                       "val_loss_actor": fr.val_loss_actor, "wall_s": fr.wall_s, "train_samples": int((~held).sum()),
                       "val_samples": int(held.sum())})
        torch.save(student.state_dict(), cfg.work / "checkpoints" / f"round_{r}.pt")
        bundle = write_student_bundle(cfg.work / "bundles" / f"round_{r}", student.layers(), student.normalizers(),
                                      provenance={"tool": "shs_runtime.train", "round": r,
                                                  "takes_over": TAKES_OVER_BRACED})
        rl.bundle = str(bundle)
        if cfg.val_forces:
            w0 = time.perf_counter()
            rl.validation = validation_trials(cfg, "policy", bundle)
            rl.fit["validation_wall_s"] = time.perf_counter() - w0
            rl.score = score(rl.validation)
            _say(cfg, f"round {r} validation: " + ", ".join(describe(v) for v in rl.validation))
        rounds.append(rl)
        log["rounds"] = [dataclasses.asdict(x) for x in rounds]
        (cfg.work / LOG_FILE).write_text(json.dumps(log, indent=1, default=_json_default))

    assert student is not None
    if any(math.isfinite(x.score) for x in rounds):
        best = min(reversed(rounds), key=lambda x: x.score)
    else:  # every round's student fell: the one that stood longest in its validation trials
        best = max(reversed(rounds), key=_stood)
    log["chosen_round"] = best.round
    log["wall_s"] = time.perf_counter() - t_start
    final = Student.from_state_dict(torch.load(cfg.work / "checkpoints" / f"round_{best.round}.pt"))
    provenance = {
        "tool": "shs-train (shs_runtime.train)",
        "method": "DAgger imitation of the bracing controller",
        "teacher": teacher_provenance(),
        "commit": log["commit"],
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "seed": cfg.seed,
        "rounds": cfg.rounds,
        "chosen_round": best.round,
        "episodes": [x.episodes for x in rounds],
        "samples": sum(x.samples for x in rounds[: best.round + 1]),
        "data_sha256": {Path(x.data_file).name: x.data_sha256 for x in rounds[: best.round + 1]},
        "round_val_loss": [x.fit["val_loss"][-1] if x.fit.get("val_loss") else None for x in rounds],
        "validation": best.validation,
        "torch": str(torch.__version__),
        "trained": True,
        "takes_over": TAKES_OVER_BRACED,
        "quick": cfg.quick,
    }
    if cfg.out.exists():
        shutil.rmtree(cfg.out)
    provenance = json.loads(json.dumps(provenance, default=_json_default))  # plain data for the YAML manifest
    write_student_bundle(cfg.out, final.layers(), final.normalizers(), provenance=provenance)
    size = sum(p.stat().st_size for p in cfg.out.iterdir() if p.is_file())
    log["bundle_bytes"] = size
    if size > MAX_BUNDLE_BYTES:
        log["bundle_size_problem"] = f"{size} bytes > {MAX_BUNDLE_BYTES}"

    from shs_runtime.cli.policy import CheckConfig, run_check

    chk = run_check(CheckConfig(bundle=cfg.out, seconds=cfg.check_seconds, seed=cfg.seed))
    log["check"] = {k: chk[k] for k in ("ok", "problems", "policy_ticks", "active_s", "non_finite_actions",
                                         "action_abs_max", "latency_us")}
    log["check"]["fell"] = chk["run"]["fell"]
    log["wall_s"] = time.perf_counter() - t_start
    log["finished_utc"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    text = json.dumps(log, indent=1, default=_json_default)
    (cfg.out / LOG_FILE).write_text(text)
    (cfg.work / LOG_FILE).write_text(text)
    if not cfg.quick:
        plot_log(log, cfg.out / PLOT_FILE)
    return log


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def plot_log(log: dict[str, Any], path: Path) -> None:
    """Losses per epoch over the rounds, the validation e_f and the staircase levels held per round (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4))
    k = 0
    for r in log["rounds"]:
        tl, vl = r["fit"].get("train_loss", []), r["fit"].get("val_loss", [])
        xs = np.arange(k, k + len(tl))
        a1.plot(xs, tl, "C0", label="train" if k == 0 else None)
        if vl:
            a1.plot(xs[: len(vl)], vl, "C1", label="held-out episodes" if k == 0 else None)
        k += len(tl)
    a1.set_yscale("log")
    a1.set_xlabel("epoch (all rounds)")
    a1.set_ylabel("standardised action MSE")
    a1.legend()
    for j, f in enumerate(log["config"]["val_forces"]):
        ef = [next((v["e_f"] for v in r["validation"] if v.get("force") == f), None) for r in log["rounds"]]
        a2.plot(range(len(ef)), [np.nan if v is None else v for v in ef], "o-", color=f"C{j}", label=f"student {f:g} N")
        tv = next((v["e_f"] for v in log.get("teacher_validation", []) if v.get("force") == f), None)
        if tv is not None:
            a2.axhline(tv, color=f"C{j}", ls="--", label=f"teacher {f:g} N")
    a2.set_xlabel("round")
    a2.set_ylabel("validation e_f [N]")
    a2.legend(fontsize=8)
    for j, pos in enumerate(log["config"].get("val_positions", [])):
        # levels held, not the contiguous range: a student failing only at 0 N would show nothing
        def held(rows: list[dict[str, Any]], pos: str = pos) -> float:
            v = next((v for v in rows if v.get("position") == pos), None)
            return np.nan if v is None else float(sum(v["sustained"]))

        a3.plot(range(len(log["rounds"])), [held(r["validation"]) for r in log["rounds"]], "o-", color=f"C{j}",
                label=f"student {pos}")
        tv = held(log.get("teacher_validation", []))
        if np.isfinite(tv):
            a3.axhline(tv, color=f"C{j}", ls="--", label=f"teacher {pos}")
    a3.set_xlabel("round")
    a3.set_ylabel("validation staircase: levels sustained (of 9)")
    a3.set_ylim(-0.5, 9.5)
    if log["config"].get("val_positions"):
        a3.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
