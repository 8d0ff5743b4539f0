"""Record messages -> Rerun entities: `DashboardLogger`, the same for every source.

Every message is logged on the timelines `tick` (the runner's PD tick) and `time` (runner time
[s]); live sources add `wall` (receive time). What is logged, and how often:

| entity                         | from                                  | rate                        |
|--------------------------------|---------------------------------------|-----------------------------|
| `world/robot/<link>`           | FK of `state.q` + IMU (`model.py`)    | `render_hz` (30 Hz)         |
| `world/surfaces/*`             | the sim scene (static)                | once                        |
| `world/forces`, `world/markers`, `world/support_polygon` | state, control, truth | `render_hz`   |
| `top/polygon`, `top/points` (feet, support polygon; CoM, hands, ZMP; x forward = up) | FK, truth | `render_hz` |
| `plots/force/*` target, measured, sim truth [N] | control, state.wrench, truth | every message             |
| `plots/hand_error` [m]         | FK tip vs control.task.p_hand_H       | control (50 Hz)             |
| `plots/torque/utilisation`     | abs(tau_est) / effort limit per joint | every `plot_every` states   |
| `plots/torque/rho`             | the paper's rho_r per arm (instantaneous, and over the safety window) | same |
| `plots/temperature/*` [deg C]  | state.temperature; predicted winding (safety.thermal) | 10 Hz          |
| `plots/safety/*`, `events`     | safety level, derate, events (markers + text log) | every message     |
| `plots/timing/*`               | timing.compute_us, overruns           | 10 Hz                       |
| `status`                       | a one-line summary, or STREAM STOPPED | 2 Hz                        |

Scalars and link transforms are buffered and sent as columns (`rr.send_columns`), `flush()`
at least every `flush_s` of wall time: one call per entity per flush instead of one per value.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.record.schema import CHANNELS, decode_state
from hal.robot.description import SIDES, Side, other_side, quat_to_matrix
from hal.sim.scene import SceneConfig
from policies.wbkr import rot_z
from safety.config import SafetyConfig
from safety.supervisor import Level
from safety.thermal import WindingPredictor
from safety.watchdogs import TorqueUtilisation
from shs_runtime.dashboard.model import DisplayModel, Pose, convex_hull_2d, scene_panels, wxyz_to_xyzw

FloatArray = NDArray[np.float64]

LEVELS: tuple[str, ...] = tuple(level.name.lower() for level in Level)
"""Safety level names in severity order; the plotted level is the index (ok 0 ... passive 5)."""
PD_PERIOD_S = 0.005
"""The runner's PD period [s] (the record's `tick` counts these)."""

_GREY = (120, 128, 145)
_PANEL = (120, 140, 200, 110)
_MEASURED = (230, 80, 60)
_TARGET = (60, 200, 90)
_SUPPORT = (70, 140, 240)
_TRUTH = (200, 160, 60)
_COM = (250, 200, 40)
_ZMP = (230, 60, 60)


@dataclass(frozen=True, kw_only=True)
class LoggerConfig:
    """How the dashboard logs."""

    working_side: Side = "right"
    """The hand doing the task (the F/T sensor's side); the other one braces."""
    render_hz: float = 30.0
    """3D scene and top view: at most this many frames per second of run time."""
    plot_every: int = 4
    """Per-joint utilisation and rho_r: every this many state messages (4: 50 Hz at 200 Hz; each plotted
    point costs the viewer a little on every frame)."""
    temperature_every_ticks: int = 20
    """Temperatures (and the predicted winding temperature): every this many PD ticks (10 Hz)."""
    status_hz: float = 2.0
    """Status line updates per second (run time offline, wall time live)."""
    flush_s: float = 0.5
    """Send buffered columns at least this often [s of wall time]: the live latency it adds (each
    flush is one chunk per entity; see `DashboardConfig.batch_s`)."""
    flush_rows: int = 2000
    """... or when this many rows are buffered."""
    force_scale_m_per_n: float = 0.01
    """Arrow length per newton [m/N] (25 N -> 0.25 m)."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """The surfaces drawn (the sim's default scene unless the run says otherwise)."""
    scene_label: str = "default sim scene"
    """Said next to the surfaces: where their geometry comes from."""
    offset: tuple[float, float, float] | None = None
    """World position of the feet midpoint when there is no sim truth [m] (None: the origin)."""
    wall_timeline: bool = False
    """Also log the receive time on a `wall` timeline (live)."""
    source: str = ""
    """What the data comes from, for the status line."""


class _Columns:
    """Rows of one entity, sent with `rr.send_columns` at `flush`."""

    def __init__(self, entity: str, width: int, to_columns: Callable[[FloatArray], Any]) -> None:
        self.entity = entity
        self.width = width
        self.to_columns = to_columns
        self.ticks: list[int] = []
        self.times: list[float] = []
        self.walls: list[float] = []
        self.rows: list[Any] = []

    def add(self, tick: int, t: float, wall: float, row: Any) -> None:
        self.ticks.append(tick)
        self.times.append(t)
        self.walls.append(wall)
        self.rows.append(row)

    def flush(self, rec: rr.RecordingStream, wall_timeline: bool) -> int:
        n = len(self.ticks)
        if n == 0:
            return 0
        indexes = [rr.TimeColumn("tick", sequence=self.ticks), rr.TimeColumn("time", duration=self.times)]
        if wall_timeline:
            indexes.append(rr.TimeColumn("wall", timestamp=self.walls))
        rec.send_columns(self.entity, indexes=indexes, columns=self.to_columns(np.asarray(self.rows, dtype=float)))
        self.ticks, self.times, self.walls, self.rows = [], [], [], []
        return n


def _scalars(width: int) -> Callable[[FloatArray], Any]:
    if width == 1:
        return lambda a: rr.Scalars.columns(scalars=a.reshape(-1))
    return lambda a: rr.Scalars.columns(scalars=a.reshape(-1)).partition([width] * len(a))


def _transforms(a: FloatArray) -> Any:
    return rr.Transform3D.columns(translation=a[:, 0:3], quaternion=a[:, 3:7])


@dataclass
class _Latest:
    """The most recent values the 3D scene and the derived plots need."""

    pose: Pose | None = None
    state_tick: int = -1
    force_world: FloatArray | None = None
    """Load on the working hand, world [N] (-: what the hand exerts)."""
    task: Mapping[str, Any] | None = None
    target_world: FloatArray | None = None
    normal_world: FloatArray | None = None
    truth: Mapping[str, Any] | None = None
    offset: FloatArray = field(default_factory=lambda: np.zeros(3))
    yaw_H: float | None = None
    mode: str = ""
    level: str = ""
    derate: float = 1.0


class DashboardLogger:
    """Turns record messages into Rerun entities on `rec` (see the module docstring).

    Args:
        rec: the recording stream (its sinks decide where the data goes).
        model: the robot for display (geometry, FK).
        config: rates, the working side, the scene.
    """

    def __init__(self, rec: rr.RecordingStream, model: DisplayModel, config: LoggerConfig | None = None) -> None:
        self.rec = rec
        self.model = model
        self.cfg = cfg = config or LoggerConfig()
        self.working: Side = cfg.working_side
        self.supporting: Side = other_side(cfg.working_side)
        desc = model.desc
        self._inv_effort = 1.0 / desc.effort_limit
        self._arm_idx = {s: desc.joint_indices(desc.arm_joints(s)) for s in SIDES}
        safety = SafetyConfig()
        self._util = TorqueUtilisation(safety, desc, PD_PERIOD_S)
        self._predictor = WindingPredictor(desc, safety.thermal, PD_PERIOD_S * 4)
        self._panels = {p.name: p for p in scene_panels(cfg.scene)}
        self._scene_label = cfg.scene_label
        self._latest = _Latest()
        if cfg.offset is not None:
            self._latest.offset = np.asarray(cfg.offset, dtype=float)
        self._render_dt = 1.0 / cfg.render_hz
        self._last_render_t = -math.inf
        self._last_status = -math.inf
        self._last_flush = time.monotonic()
        self._states = 0
        self._columns: dict[str, _Columns] = {}
        self._buffered = 0
        self.counts: dict[str, int] = {c: 0 for c in CHANNELS}
        self.malformed = 0
        self.unknown = 0
        self.frames = 0
        """3D frames rendered."""
        self.last_error = ""
        self._stopped = False
        self._tick = 0
        self._t = 0.0
        self._wall = 0.0
        self._handlers: dict[str, Callable[[Mapping[str, Any]], None]] = {
            "state": self._on_state,
            "command": self._on_command,
            "control": self._on_control,
            "safety": self._on_safety,
            "timing": self._on_timing,
            "truth": self._on_truth,
        }

    # -- static content ---------------------------------------------------------------------
    def log_static(self) -> None:
        """Robot geometry, surfaces and the plots' series names and styles (once)."""
        rec, m = self.rec, self.model
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for link in m.links:
            prims = [p for p in m.primitives if p.link == link]
            caps = [p for p in prims if p.kind == "capsule"]
            if link in m.meshes:
                rec.log(f"world/robot/{link}/mesh", rr.Asset3D(path=m.meshes[link]), static=True)
                continue
            if caps:
                R = [quat_to_matrix(p.quat_wxyz) for p in caps]
                rec.log(
                    f"world/robot/{link}/collision/capsules",
                    rr.Capsules3D(
                        lengths=[2 * p.size[1] for p in caps],
                        radii=[p.size[0] for p in caps],
                        translations=[p.pos - Ri[:, 2] * p.size[1] for p, Ri in zip(caps, R, strict=True)],
                        quaternions=[wxyz_to_xyzw(p.quat_wxyz) for p in caps],
                        colors=[_GREY],
                    ),
                    static=True,
                )
            spheres = [p for p in prims if p.kind == "sphere"]
            if spheres:
                rec.log(
                    f"world/robot/{link}/collision/spheres",
                    rr.Ellipsoids3D(
                        half_sizes=[[p.size[0]] * 3 for p in spheres],
                        centers=[p.pos for p in spheres],
                        colors=[_GREY],
                        fill_mode="solid",
                    ),
                    static=True,
                )
            boxes = [p for p in prims if p.kind == "box"]
            if boxes:
                rec.log(
                    f"world/robot/{link}/collision/boxes",
                    rr.Boxes3D(
                        half_sizes=[p.size[:3] for p in boxes],
                        centers=[p.pos for p in boxes],
                        quaternions=[wxyz_to_xyzw(p.quat_wxyz) for p in boxes],
                        colors=[_GREY],
                        fill_mode="solid",
                    ),
                    static=True,
                )
            cyls = [p for p in prims if p.kind == "cylinder"]
            if cyls:
                rec.log(
                    f"world/robot/{link}/collision/cylinders",
                    rr.Cylinders3D(
                        lengths=[2 * p.size[1] for p in cyls],
                        radii=[p.size[0] for p in cyls],
                        centers=[p.pos for p in cyls],
                        quaternions=[wxyz_to_xyzw(p.quat_wxyz) for p in cyls],
                        colors=[_GREY],
                        fill_mode="solid",
                    ),
                    static=True,
                )
        for name, p in self._panels.items():
            rec.log(
                f"world/surfaces/{name}",
                rr.Boxes3D(
                    half_sizes=[p.half_sizes],
                    centers=[p.center],
                    quaternions=[p.quat_xyzw],
                    colors=[_PANEL],
                    fill_mode="solid",
                    labels=[f"{name} surface"],
                    show_labels=False,
                ),
                static=True,
            )
            rec.log(
                f"top/surfaces/{name}",
                rr.LineStrips2D(
                    [_top(p.corners)],
                    colors=[_PANEL[:3]],
                    radii=[0.006],
                    labels=[f"{name} surface"],
                    show_labels=False,
                    draw_order=1.0,
                ),
                static=True,
            )
        w, s = self.working, self.supporting
        names = m.desc.joint_names
        series = {
            "plots/force/target": ("target f*", _TARGET),
            "plots/force/measured": (f"measured (F/T, {w} wrist)", _MEASURED),
            "plots/force/truth": ("sim truth (working hand)", _TRUTH),
            "plots/force/support": (f"support force ({s} hand, sim truth)", _SUPPORT),
            "plots/timing/compute_us": ("loop compute [us]", _MEASURED),
            "plots/timing/overruns": ("overruns", _TARGET),
            "plots/safety/derate": ("derate", _TARGET),
        }
        for entity, (label, color) in series.items():
            rec.log(entity, rr.SeriesLines(names=[label], colors=[color]), static=True)
        rec.log(
            "plots/safety/level",
            rr.SeriesLines(
                names=["level (0 ok, 1 warn, 2 derate, 3 soft stop, 4 damp, 5 passive)"],
                colors=[_MEASURED],
                interpolation_mode="StepAfter",
            ),
            static=True,
        )
        rec.log(
            "plots/safety/events",
            rr.SeriesPoints(names=["event"], markers=["Diamond"], marker_sizes=[6.0]),
            static=True,
        )
        rec.log("plots/hand_error", rr.SeriesLines(names=["|e|", "tangential", "normal"]), static=True)
        rec.log(
            "plots/torque/utilisation", rr.SeriesLines(names=[n.removesuffix("_joint") for n in names]), static=True
        )
        rec.log(
            "plots/torque/rho",
            rr.SeriesLines(
                names=[f"rho_w ({w})", f"rho_s ({s})", f"rho_w ({w}, safety window)", f"rho_s ({s}, safety window)"],
                colors=[_MEASURED, _SUPPORT, (250, 170, 150), (160, 200, 250)],
            ),
            static=True,
        )
        short = [n.removesuffix("_joint") for n in names]
        rec.log("plots/temperature/winding", rr.SeriesLines(names=[f"{n} winding" for n in short]), static=True)
        rec.log("plots/temperature/casing", rr.SeriesLines(names=[f"{n} casing" for n in short]), static=True)
        rec.log("plots/temperature/predicted", rr.SeriesLines(names=[f"{n} predicted" for n in short]), static=True)
        rec.log(
            "plots/temperature/hottest",
            rr.SeriesLines(
                names=["hottest winding", "hottest casing", "hottest predicted winding (30 s)"],
                colors=[_MEASURED, _TRUTH, (200, 90, 220)],
            ),
            static=True,
        )
        self._status(force=True)

    # -- messages ----------------------------------------------------------------------------
    def handle(self, channel: str, msg: Mapping[str, Any], wall: float | None = None) -> None:
        """Log one record message; a malformed one is counted and skipped, never raised."""
        handler = self._handlers.get(channel)
        if handler is None:
            self.unknown += 1
            return
        try:
            self._tick = int(msg["tick"])
            self._t = float(msg["t"])
            self._wall = time.time() if wall is None else wall
            handler(msg)
        except (ConfigError, KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            self.malformed += 1
            self.last_error = f"{channel} tick {msg.get('tick', '?')}: {type(exc).__name__}: {exc}"[:200]
            if self.malformed in (1, 10, 100) or self.malformed % 1000 == 0:
                self._text(
                    "events", f"malformed {channel} message ({self.malformed} so far): {self.last_error}", "WARN"
                )
            return
        self.counts[channel] += 1
        if self._stopped:
            self._stopped = False
            self._text("events", "stream resumed", "INFO")
            self._status(force=True)
        self._maybe_flush()

    def _set_time(self) -> None:
        rec = self.rec
        rec.set_time("tick", sequence=self._tick)
        rec.set_time("time", duration=self._t)
        if self.cfg.wall_timeline:
            rec.set_time("wall", timestamp=self._wall)

    def _add(
        self, entity: str, row: Any, width: int = 1, to_columns: Callable[[FloatArray], Any] | None = None
    ) -> None:
        col = self._columns.get(entity)
        if col is None:
            col = self._columns[entity] = _Columns(entity, width, to_columns or _scalars(width))
        col.add(self._tick, self._t, self._wall, row)
        self._buffered += 1

    def _text(self, entity: str, text: str, level: str) -> None:
        self._set_time()
        self.rec.log(entity, rr.TextLog(text, level=level))

    def _on_state(self, msg: Mapping[str, Any]) -> None:
        state = decode_state(msg, source="state")
        lt = self._latest
        self._states += 1
        pose = self.model.pose(state.q, state.imu_quat, lt.offset)
        lt.pose, lt.state_tick = pose, self._tick
        if lt.yaw_H is None:
            lt.yaw_H = pose.pelvis_yaw
        w = self.working
        if state.wrench is not None:
            F = pose.hand_R[w] @ state.wrench.force
            lt.force_world = F
            n = self._normal()
            self._add("plots/force/measured", float(F @ n))
        else:
            lt.force_world = None
        self._util.check(state, None, self._tick)
        if self._states % self.cfg.plot_every == 0:
            u = np.abs(state.tau_est) * self._inv_effort
            self._add("plots/torque/utilisation", u, width=u.size)
            rho = [math.sqrt(float(np.mean(u[self._arm_idx[s]] ** 4))) for s in (w, self.supporting)]
            rho += [self._util.rho[w], self._util.rho[self.supporting]]
            self._add("plots/torque/rho", rho, width=4)
        if self._tick % 4 == 0:
            self._predictor.update(state.tau_est, state.temperature[:, 1])
        if self._tick % self.cfg.temperature_every_ticks == 0:
            temp = state.temperature
            self._add("plots/temperature/winding", temp[:, 1], width=temp.shape[0])
            self._add("plots/temperature/casing", temp[:, 0], width=temp.shape[0])
            hottest = [float(temp[:, 1].max()), float(temp[:, 0].max()), math.nan]
            if self._predictor.estimate is not None:
                pred = self._predictor.predicted()
                self._add("plots/temperature/predicted", pred, width=pred.size)
                hottest[2] = float(pred.max())
            self._add("plots/temperature/hottest", hottest, width=3)
        if self._t - self._last_render_t >= self._render_dt - 1e-9 or self._t < self._last_render_t:
            self._last_render_t = self._t
            self._render(pose)
        self._status()

    def _on_command(self, msg: Mapping[str, Any]) -> None:
        self._mode(str(msg["mode"]))

    def _mode(self, mode: str) -> None:
        lt = self._latest
        if mode == lt.mode:
            return
        if mode == "active" and lt.pose is not None:
            lt.yaw_H = lt.pose.pelvis_yaw  # {H} is fixed at task activation
        if lt.mode:
            self._text("events", f"mode {lt.mode} -> {mode}", "INFO")
        lt.mode = mode

    def _normal(self) -> FloatArray:
        lt = self._latest
        if lt.normal_world is not None:
            return lt.normal_world
        task = self._panels.get("task")
        return task.normal if task is not None else np.array([-1.0, 0.0, 0.0])

    def _on_control(self, msg: Mapping[str, Any]) -> None:
        lt = self._latest
        task = msg.get("task")
        if not task or task.get("p_hand_H") is None:
            lt.task, lt.target_world = None, None
            return
        lt.task = task
        self._add("plots/force/target", float(task.get("force", 0.0)))
        pose = lt.pose
        if pose is None or lt.yaw_H is None:
            return
        R_H = rot_z(lt.yaw_H)
        n_H = task.get("normal_H")
        if n_H is not None:
            n = R_H @ np.asarray(n_H, dtype=float)
            lt.normal_world = n / np.linalg.norm(n)
        n = self._normal()
        target = pose.feet_mid + R_H @ np.asarray(task["p_hand_H"], dtype=float)
        lt.target_world = target
        hand = pose.tip[self.working] - self.model.tip_radius[self.working] * n
        e = hand - target
        e_n = float(e @ n)
        self._add("plots/hand_error", [float(np.linalg.norm(e)), float(np.linalg.norm(e - e_n * n)), e_n], width=3)

    def _on_safety(self, msg: Mapping[str, Any]) -> None:
        lt = self._latest
        level = str(msg["level"])
        self._mode(str(msg["mode"]))
        lt.level, lt.derate = level, float(msg["derate"])
        self._add("plots/safety/level", float(LEVELS.index(level)) if level in LEVELS else math.nan)
        self._add("plots/safety/derate", lt.derate)
        for ev in msg.get("events") or ():
            new = str(ev.get("level", ""))
            self._add("plots/safety/events", float(LEVELS.index(new)) if new in LEVELS else math.nan)
            severity = "INFO" if new == "ok" else "WARN" if new in ("warn", "derate") else "ERROR"
            text = (
                f"{ev.get('watchdog', '?')}: {ev.get('previous', '?')} -> {new}"
                f" ({ev.get('reason') or 'cleared'}) -> {ev.get('reaction', '?')}"
            )
            self._text("events", text, severity)

    def _on_timing(self, msg: Mapping[str, Any]) -> None:
        self._add("plots/timing/compute_us", float(msg["compute_us"]))
        if msg.get("overruns") is not None:
            self._add("plots/timing/overruns", float(msg["overruns"]))

    def _on_truth(self, msg: Mapping[str, Any]) -> None:
        lt = self._latest
        if lt.truth is None and self._scene_label.startswith("default"):
            self._scene_label = "default sim scene (a sim run: truth present)"
        lt.truth = msg
        if lt.pose is not None:
            # The estimate puts the soles' midpoint at the origin; the truth says where it is.
            est = lt.pose.link_pos[0] - lt.offset
            lt.offset = np.asarray(msg["base_pos"], dtype=float) - est
        hf = msg.get("hand_force") or {}
        if self.working in hf:
            self._add("plots/force/truth", float(np.asarray(hf[self.working], dtype=float) @ self._normal()))
        support = self._panels.get("support")
        if self.supporting in hf and support is not None:
            self._add("plots/force/support", float(np.asarray(hf[self.supporting], dtype=float) @ support.normal))

    # -- the 3D scene and the top view ---------------------------------------------------------
    def _render(self, pose: Pose) -> None:
        """One 3D frame: link transforms (buffered), then one entity per kind of marker (few
        entities per frame: each is a chunk per batch for the viewer to ingest)."""
        self.frames += 1
        m, lt, rec = self.model, self._latest, self.rec
        for i, link in enumerate(m.links):
            row = np.concatenate([pose.link_pos[i], pose.link_quat_xyzw[i]])
            self._add(f"world/robot/{link}", row, width=7, to_columns=_transforms)
        self._set_time()
        scale = self.cfg.force_scale_m_per_n
        w, s = self.working, self.supporting
        n = self._normal()
        origins, vectors, colors, labels = [], [], [], []

        def arrow(end: FloatArray, v: FloatArray, color: tuple[int, ...], label: str) -> None:
            origins.append(end - v)  # the arrow ends at the contact: the push on the surface
            vectors.append(v)
            colors.append(color)
            labels.append(label)

        if lt.force_world is not None:
            contact = pose.tip[w] - m.tip_radius[w] * n
            arrow(contact, -lt.force_world * scale, _MEASURED, f"f {float(lt.force_world @ n):.1f} N")
        if lt.task is not None and lt.target_world is not None:
            f = float(lt.task.get("force", 0.0))
            arrow(lt.target_world, -n * f * scale, _TARGET, f"f* {f:.1f} N")
        truth = lt.truth or {}
        support = self._panels.get("support")
        hf = truth.get("hand_force") or {}
        if s in hf and support is not None and np.any(np.asarray(hf[s]) != 0):
            F = np.asarray(hf[s], dtype=float)
            arrow(
                pose.tip[s] - m.tip_radius[s] * support.normal,
                -F * scale,
                _SUPPORT,
                f"support {float(F @ support.normal):.1f} N (truth)",
            )
        if origins:
            rec.log(
                "world/forces",
                rr.Arrows3D(origins=origins, vectors=vectors, colors=colors, radii=[0.008], labels=labels),
            )
        else:
            rec.log("world/forces", rr.Clear(recursive=False))
        com = pose.com
        zmp = truth.get("zmp")
        z = None if zmp is None or len(zmp) < 2 else np.array([float(zmp[0]), float(zmp[1]), 0.0])
        pts = [com, np.array([com[0], com[1], 0.0])]
        pcol, prad = [_COM, _COM], [0.02, 0.012]
        if z is not None:
            pts.append(z)
            pcol.append(_ZMP)
            prad.append(0.015)
        if lt.task is not None and lt.target_world is not None:
            pts.append(lt.target_world)
            pcol.append(_TARGET)
            prad.append(0.015)
        rec.log("world/markers", rr.Points3D(pts, colors=pcol, radii=prad))
        hulls = [convex_hull_2d(pose.soles[side]) for side in SIDES]
        poly = convex_hull_2d(np.vstack([pose.soles["left"], pose.soles["right"]]))
        rec.log(
            "world/support_polygon",
            rr.LineStrips3D([np.column_stack([poly, np.zeros(len(poly))])], colors=[_COM], radii=[0.003]),
        )
        rec.log(
            "top/polygon",
            rr.LineStrips2D(
                [_top(h) for h in hulls] + [_top(poly)],
                colors=[_GREY, _GREY, _COM],
                radii=[0.002, 0.002, 0.003],
                labels=["left foot", "right foot", "support polygon"],
                show_labels=False,
                draw_order=3.0,
            ),
        )
        top = [com] + [pose.tip[side] for side in SIDES] + ([z] if z is not None else [])
        tcol = [_COM] + [_MEASURED if side == w else _SUPPORT for side in SIDES] + ([_ZMP] if z is not None else [])
        tlab = ["CoM"] + [f"{side} hand" for side in SIDES] + (["ZMP (sim truth)"] if z is not None else [])
        rec.log(
            "top/points",
            rr.Points2D(
                _top(np.array(top)), colors=tcol, radii=[0.012], labels=tlab, show_labels=False, draw_order=5.0
            ),
        )

    # -- status, banner, flushing ---------------------------------------------------------------
    def _status(self, *, force: bool = False) -> None:
        now = self._t if not self.cfg.wall_timeline else time.monotonic()
        if not force and now - self._last_status < 1.0 / self.cfg.status_hz:
            return
        self._last_status = now
        lt = self._latest
        src = f" - {self.cfg.source}" if self.cfg.source else ""
        if lt.state_tick < 0:
            text = f"**Waiting for data**{src}"
        else:
            level = lt.level or "?"
            flag = "" if level in ("ok", "?") else " **(!)**"
            text = (
                f"**{lt.mode or '?'}** · safety **{level}**{flag} · derate {lt.derate:.2f} · t = {self._t:.2f} s"
                f" (tick {self._tick}){src} · {sum(self.counts.values())} messages"
                + (f", {self.malformed} malformed" if self.malformed else "")
                + f" · surfaces: {self._scene_label}"
            )
        self._set_time()
        self.rec.log("status", rr.TextDocument(text, media_type="text/markdown"))

    def stream_stopped(self, silent_s: float, wall: float | None = None) -> None:
        """Show the STREAM STOPPED banner (live: no message for `silent_s` [s]); idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self.flush()
        self._wall = time.time() if wall is None else wall
        self._set_time()
        stamp = time.strftime("%H:%M:%S", time.localtime(self._wall - silent_s))
        self.rec.log(
            "status",
            rr.TextDocument(
                f"# STREAM STOPPED since {stamp}\n"
                f"last tick {self._tick}, t = {self._t:.2f} s{' - ' + self.cfg.source if self.cfg.source else ''}:"
                " what is shown is the last data received.",
                media_type="text/markdown",
            ),
        )
        self.rec.log("events", rr.TextLog(f"STREAM STOPPED: no message for {silent_s:.1f} s", level="ERROR"))
        self.rec.flush(timeout_sec=1.0)  # now, not at the next batch

    @property
    def stopped(self) -> bool:
        return self._stopped

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if self._buffered >= self.cfg.flush_rows or now - self._last_flush >= self.cfg.flush_s:
            self.flush()

    def flush(self) -> int:
        """Send every buffered column; returns the rows sent."""
        self._last_flush = time.monotonic()
        self._buffered = 0
        return sum(c.flush(self.rec, self.cfg.wall_timeline) for c in self._columns.values())

    def close(self) -> None:
        self.flush()
        self._status(force=True)


def _top(points: FloatArray) -> FloatArray:
    """World x, y -> top-view image coordinates (u, v) = (-y, -x): forward is up, left is left."""
    p = np.asarray(points, dtype=float)
    return np.column_stack([-p[:, 1], -p[:, 0]])
