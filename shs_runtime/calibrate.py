"""Running the surface probe on a backend, and turning what it measured into a calibration.

`calibrate(backend, probe)` runs the probe as the ACTIVE controller of a `Runner` (same
supervisor, PD layer and e-stops as any run) until it is done or aborted, and returns the
`Calibration` outcome: the `SurfaceCalibration` to store (None when anything went wrong), the
probe's result and the run summary. `shs-calibrate`, the sim main job and the experiments
call it. In the sim, a scene without a panel the probe is to touch is refused first
(`check_scene`), before anything moves.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from calibration.surfaces import Stance, SurfaceCalibration, utc_now
from hal.backend import Backend
from policies.probe import ProbeConfig, ProbeResult, ProbeStatus, SurfaceProbe, Which
from shs_runtime.runner import Runner, RunnerConfig, RunSummary

if TYPE_CHECKING:
    from hal.sim.backend import SimConfig
    from hal.sim.scene import SceneConfig
from shs_runtime.sinks import Sink, TickRecord

#: Runner time budget beyond the probe's own plan [s] (ramp, hold, slack).
SLACK_S = 20.0


@dataclass
class Calibration:
    """The outcome of one calibration run."""

    result: ProbeResult
    summary: RunSummary
    calibration: SurfaceCalibration | None = None
    """What to store; None when the probe aborted, a fit failed or the run faulted."""
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.calibration is not None


def plan_duration(probe: SurfaceProbe, runner: RunnerConfig) -> float:
    """Longest run time the probe may need [s] (every touch searching its whole range)."""
    c = probe.cfg
    search = (c.start_gap + c.search_beyond) / c.approach_speed
    move = max(c.t_move, 2.5 * max(c.task.pattern_m, c.support.pattern_m) / c.move_speed)  # the longest move
    retract = (c.start_gap + 0.01 + c.search_beyond) / c.retract_speed
    per_touch = move + c.tare + c.settle_timeout + search + c.dwell + retract
    touches = 2 * probe.touches_per_surface - 2  # every point between the centre touches retried once
    per_surface = 2 * c.t_posture + touches * per_touch
    cooling = c.cool_timeout * (len(probe.plans) - 1)
    return runner.ramp_duration + runner.hold_duration + len(probe.plans) * per_surface + cooling + SLACK_S


def check_scene(scene: SceneConfig, surfaces: Iterable[Which], *, source: str | None = None) -> None:
    """Refuse a sim scene without a panel the probe is to touch (`--surface task|support|both`).

    Raises:
        ConfigError: naming `sim.scene.task_surface` (or `support_surface`), found null.
    """
    from hal.sim.scene import PANEL_OF

    for which in surfaces:
        scene.require(PANEL_OF[which], f"the calibration touches it (--surface {which})", source=source)


def calibrate(
    backend: Backend,
    probe: SurfaceProbe,
    *,
    runner_config: RunnerConfig | None = None,
    sinks: list[Sink] | None = None,
    inline_sinks: list[Sink] | None = None,
    on_status: Callable[[ProbeStatus], None] | None = None,
    robot_id: str = "g1",
    backend_name: str = "sim",
    sim_placement: tuple[tuple[float, float], float] | None = None,
    runner_hook: Callable[[Runner], None] | None = None,
    handle_signals: bool = False,
) -> Calibration:
    """Run the probe until it is done (or aborted, or the run faults) and build the calibration.

    Args:
        on_status: called from the runner's thread at every control tick with the probe's status.
        sim_placement: ((x, y), yaw) of the sim's configured placement, stored in the stance.
        runner_hook: called with the runner before it runs (e-stops, operator abort wiring).
        handle_signals: let the runner turn SIGINT / SIGTERM into damping (a CLI's main thread).

    Raises:
        ConfigError: on the sim, its scene lacks a panel the probe is to touch (`check_scene`).
    """
    scene = _sim_scene(backend)
    if scene is not None:
        check_scene(scene, (plan.which for plan in probe.plans))
    rc = runner_config or RunnerConfig()
    watch = ProbeWatch(probe, on_status)
    runner = Runner(
        backend,
        controller=probe,
        config=rc,
        working_side=probe.working_side,
        sinks=list(sinks or []),
        inline_sinks=[watch, *(inline_sinks or [])],
    )
    watch.runner = runner
    if runner_hook is not None:
        runner_hook(runner)
    summary = runner.run(plan_duration(probe, rc), handle_signals=handle_signals)
    result = probe.result
    problems = list(result.problems)
    if not result.done and result.aborted is None:
        problems.append("the run ended before the probe finished" + (f": {summary.error}" if summary.error else ""))
    if summary.faults:
        problems += [f"safety: {f['watchdog']} -> {f['level']}: {f['reason']}" for f in summary.faults[:3]]
    if summary.fell:
        problems.append("the robot fell")
    derate = float(summary.safety.get("derate_applied_min", 1.0))
    if result.aborted is not None and derate < 1.0:
        # The supervisor's thermal derate softens the working arm: it sags and slips off a surface.
        problems.append(f"the safety supervisor derated the working arm to {derate:.2f} (hot motors: "
                        f"{probe.hottest_name} at {probe.hottest_c:.0f} C); let the robot cool and calibrate again")
    cal = None
    if result.ok and not problems:
        cal = to_calibration(result, probe, robot_id=robot_id, backend_name=backend_name, sim_placement=sim_placement)
    return Calibration(result=result, summary=summary, calibration=cal, problems=problems)


def _sim_scene(backend: Backend) -> SceneConfig | None:
    """The scene of the sim behind `backend` (itself, or wrapped as `WithWrench` wraps it); None
    on any other backend. The sim is imported only when the backend says it is simulated."""
    if not backend.capabilities.is_simulated:
        return None
    from hal.sim.backend import SimBackend

    inner = getattr(backend, "inner", backend)
    return inner.config.scene if isinstance(inner, SimBackend) else None


class ProbeWatch:
    """Inline sink: reports the probe's status every tick and ends the run once it is done."""

    def __init__(self, probe: SurfaceProbe, on_status: Callable[[ProbeStatus], None] | None) -> None:
        self.probe = probe
        self.on_status = on_status
        self.runner: Runner | None = None
        self._last: ProbeStatus | None = None

    def publish(self, record: TickRecord) -> None:
        del record
        status = self.probe.status
        if self.on_status is not None and status is not self._last:
            self._last = status
            self.on_status(status)
        if self.probe.result.done and self.runner is not None:
            self.runner.request_stop()

    def close(self) -> None:
        pass


def to_calibration(
    result: ProbeResult,
    probe: SurfaceProbe,
    *,
    robot_id: str,
    backend_name: str,
    sim_placement: tuple[tuple[float, float], float] | None = None,
) -> SurfaceCalibration:
    """The stored form of a successful probe result."""
    fits = {k: s.fit for k, s in result.surfaces.items()}
    support = fits.get("support")
    task = fits.get("task")
    assert result.stance is not None
    stance: Stance = result.stance
    if sim_placement is not None:
        stance = dataclasses.replace(stance, sim_base_xy=sim_placement[0], sim_yaw_rad=sim_placement[1])
    return SurfaceCalibration(
        support_surface=support.plane if support is not None else None,
        task_surface=task.plane if task is not None else None,
        method="touch",
        created_utc=utc_now(),
        robot_id=robot_id,
        backend=backend_name,  # type: ignore[arg-type]
        working_side=probe.working_side,
        stance=stance,
    )


def expected_surfaces(
    nominal: SurfaceCalibration,
    *,
    task_centre_H: tuple[float, float, float] | None = None,
    support_centre_H: tuple[float, float, float] | None = None,
    base: ProbeConfig | None = None,
) -> ProbeConfig:
    """A probe configuration expecting the surfaces of `nominal` (e.g. a region's nominal
    geometry seen from a stance), touching around the given centres ({H}, projected onto
    the planes); the rest of `base` (default `ProbeConfig()`) is kept."""
    cfg = base or ProbeConfig()
    out = {}
    for which, centre in (("task", task_centre_H), ("support", support_centre_H)):
        plane = nominal.task_surface if which == "task" else nominal.support_surface
        exp = cfg.expected(which)  # type: ignore[arg-type]
        if plane is not None:
            exp = dataclasses.replace(exp, normal_H=plane.normal_H, distance_m=plane.distance_m,
                                      centre_H=centre if centre is not None else exp.centre_H)
        out[which] = exp
    return dataclasses.replace(cfg, task=out["task"], support=out["support"])


def sim_calibration(
    sim_config: SimConfig,
    *,
    surfaces: tuple[Which, ...] = ("task", "support"),
    probe_config: ProbeConfig | None = None,
    runner_config: RunnerConfig | None = None,
    on_status: Callable[[ProbeStatus], None] | None = None,
) -> Calibration:
    """Calibrate in a lockstep sim episode of its own, placed as `sim_config` places the robot
    (a run with the same placement latches the same {H}); the sim's surfaces are whatever
    `sim_config` says: the probe is told only `probe_config`'s expected geometry."""
    from hal.sim.backend import SimBackend  # the sim is loaded only when asked for

    cfg = dataclasses.replace(sim_config, realtime=False)
    check_scene(cfg.scene, surfaces)
    backend = SimBackend(cfg)
    probe = SurfaceProbe(surfaces, probe_config, working_side=cfg.scene.working_side)
    return calibrate(backend, probe, runner_config=runner_config, on_status=on_status, robot_id="sim",
                     backend_name="sim", sim_placement=(cfg.initial_base_xy, cfg.initial_yaw))
