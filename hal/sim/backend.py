"""The MuJoCo simulation backend.

Two timing modes, chosen by `SimConfig.realtime`:
- lockstep (default): physics advances only in `advance(dt)`, which the runner's `SimClock`
  calls once per PD tick: deterministic and as fast as the CPU allows;
- real time: a physics thread advances in wall-clock time and publishes a state every PD
  period; `read` returns the latest sample without blocking, as the G1 backend does.

The PD law runs inside MuJoCo (see `hal.robot.mujoco_model`) at every physics step.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Annotated, Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

from hal.backend import Capabilities, Lifecycle
from hal.errors import BackendError
from hal.robot.description import NUM_JOINTS, RobotDescription, default_description
from hal.robot.mujoco_model import set_pd_gains
from hal.schema import MaxLen, Range, require
from hal.sim.faults import FaultInjector
from hal.sim.scene import SUPPORT_SURFACE, TASK_SURFACE, SceneConfig, build_scene
from hal.sim.thermal import MotorThermalModel, ThermalConfig
from hal.sim.truth import SimTruth, TruthProbe
from hal.types import JointCommand, RobotState, Wrench

FloatArray = NDArray[np.float64]
WorldXY = Annotated[float, Range(-100.0, 100.0)]
"""A horizontal world coordinate [m]."""
JointOffset = Annotated[float, Range(-math.pi, math.pi)]
"""A joint angle offset [rad]."""


@dataclass(frozen=True, kw_only=True)
class NoiseConfig:
    """Gaussian sensor noise (standard deviations); zero by default."""

    q: Annotated[float, Range(0.0, 0.1)] = 0.0
    """Joint position noise [rad]."""
    dq: Annotated[float, Range(0.0, 10.0)] = 0.0
    """Joint velocity noise [rad/s]."""
    gyro: Annotated[float, Range(0.0, 5.0)] = 0.0
    """IMU rate noise [rad/s]."""
    acc: Annotated[float, Range(0.0, 50.0)] = 0.0
    """IMU accelerometer noise [m/s^2]."""
    wrench_force: Annotated[float, Range(0.0, 100.0)] = 0.0
    """F/T force noise [N]."""


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Configuration of the sim backend."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    latency_ticks: Annotated[int, Range(0, 200)] = 0
    """State latency in PD ticks (a read returns the state this many ticks old; at most 1 s at 200 Hz)."""
    realtime: bool = False
    """Advance physics in wall-clock time in a thread instead of lockstep."""
    pd_period: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.005
    """PD tick [s]; in real-time mode, the state publication period."""
    initial_pose: Literal["stand", "arms_down"] = "arms_down"
    """Initial joints: the default stand, or legs bent with arms hanging (the runner ramps)."""
    initial_base_xy: tuple[WorldXY, WorldXY] = (0.0, 0.0)
    """Foot midpoint at start, world frame [m]."""
    initial_yaw: Annotated[float, Range(-math.pi, math.pi)] = 0.0
    """Heading at start [rad]."""
    initial_pitch: Annotated[float, Range(-math.pi / 2, math.pi / 2)] = 0.0
    """Pelvis pitch at start [rad] (tests: a tilted start must be refused)."""
    initial_joint_offset: Annotated[tuple[JointOffset, ...], MaxLen(NUM_JOINTS)] = ()
    """Optional per-joint offsets added to the initial pose [rad] (29 values, motor order)."""
    ambient_temperature: Annotated[float, Range(-40.0, 80.0)] = 30.0
    """Ambient temperature [deg C]: motors start here and the thermal model cools towards it
    (up to 80: hot-ambient drills make every casing warn)."""
    thermal: ThermalConfig = field(default_factory=ThermalConfig)
    """Motor thermal model (casing and winding temperature per joint)."""
    seed: Annotated[int, Range(0, 2**32 - 1)] = 0
    """Seed of the noise generator."""

    def validate(self, source: str) -> None:
        n_sub = self.pd_period / self.scene.timestep
        require(
            abs(n_sub - round(n_sub)) < 1e-9,
            "pd_period must be a whole number of physics steps",
            source=source,
            key="pd_period",
            expected=f"a multiple of scene.timestep={self.scene.timestep}",
            found=self.pd_period,
        )
        require(
            len(self.initial_joint_offset) in (0, NUM_JOINTS),
            "must have 29 values or be empty",
            source=source,
            key="initial_joint_offset",
            found=len(self.initial_joint_offset),
        )


def initial_joint_positions(desc: RobotDescription, cfg: SimConfig) -> FloatArray:
    q = desc.keyframe_q("knees_bent_stand")
    if cfg.initial_pose == "arms_down":
        for side in ("left", "right"):
            q[desc.joint_indices(desc.arm_joints(side))] = 0.0
    if cfg.initial_joint_offset:
        q = q + np.asarray(cfg.initial_joint_offset)
    return np.clip(q, desc.q_lower, desc.q_upper)


class SimBackend:
    """MuJoCo G1 in the SHS scene behind the `Backend` protocol."""

    def __init__(self, config: SimConfig | None = None, desc: RobotDescription | None = None) -> None:
        self.config = config or SimConfig()
        self.desc = desc or default_description()
        self._lifecycle = Lifecycle.UNCONFIGURED
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._lock = threading.RLock()  # re-entrant: fault injection calls the setters mid-tick
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._rng = np.random.default_rng(self.config.seed)
        self._history: collections.deque[RobotState] = collections.deque(maxlen=self.config.latency_ticks + 1)
        self._cmd: JointCommand | None = None
        self._gains = (np.full(NUM_JOINTS, np.nan), np.full(NUM_JOINTS, np.nan))
        self._applied: JointCommand | None = None
        self._tick_ms = 0
        self._n_ticks = 0
        self._n_sub = round(self.config.pd_period / self.config.scene.timestep)
        self.thermal = MotorThermalModel(
            self.desc, self.config.thermal, self.config.ambient_temperature, self.config.pd_period
        )
        """Motor thermal model; tests may set or heat motors through `faults` or directly."""
        self.faults = FaultInjector(self)
        """Fault injection (see `hal.sim.faults`); nothing is scheduled by default."""
        self._caps = Capabilities(
            name="sim", has_wrench=True, is_simulated=True, supports_lockstep=not self.config.realtime
        )

    # -- protocol ------------------------------------------------------------------------
    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    @property
    def physics_lock(self) -> threading.RLock:
        """Held while physics steps or the model changes: hold it to read `model`/`data` from another thread."""
        return self._lock

    def open(self) -> None:
        if self._lifecycle is not Lifecycle.UNCONFIGURED:
            raise BackendError(f"sim: open() in state {self._lifecycle.value}; expected unconfigured")
        spec = build_scene(self.desc, self.config.scene)
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._resolve_ids()
        self.reset()
        self._lifecycle = Lifecycle.INACTIVE
        if self.config.realtime:
            self._stop.clear()
            self._thread = threading.Thread(target=self._realtime_loop, name="sim-physics", daemon=True)
            self._thread.start()

    def activate(self) -> None:
        self._require(Lifecycle.INACTIVE, "activate")
        self._lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE
            with self._lock:
                self._cmd = None

    def read(self) -> RobotState:
        if self._lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.CLOSED):
            raise BackendError(f"sim: read() in state {self._lifecycle.value}; open() first")
        with self._lock:
            return self.faults.deliver(self._history[0], self._n_ticks)

    def write(self, command: JointCommand) -> None:
        if self._lifecycle is not Lifecycle.ACTIVE:
            raise BackendError(f"sim: write() refused in state {self._lifecycle.value}; activate() first")
        with self._lock:
            self._cmd = command

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._lifecycle = Lifecycle.CLOSED

    def advance(self, dt: float) -> None:
        """Lockstep: advance physics by `dt` [s] (a whole number of PD periods)."""
        if self.config.realtime:
            raise BackendError("sim: advance() is not available in real-time mode")
        if self._lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.CLOSED):
            raise BackendError(f"sim: advance() in state {self._lifecycle.value}")
        n_ticks = round(dt / self.config.pd_period)
        for _ in range(max(n_ticks, 1)):
            self._physics_tick()

    # -- sim-only API (evaluation, tests, fault injection) ---------------------------------
    @property
    def truth(self) -> SimTruth:
        """Ground truth now; for evaluation only, never for control."""
        assert self.data is not None
        with self._lock:
            return self._probe.measure(self.data)

    @property
    def time(self) -> float:
        return float(self.data.time) if self.data is not None else 0.0

    @property
    def pd_tick(self) -> int:
        """PD ticks advanced since `reset` (= the runner's tick in lockstep)."""
        return self._n_ticks

    def desc_joint(self, joint: int | str) -> int:
        """Motor index of a joint given by index or name."""
        if isinstance(joint, str):
            return self.desc.joint_index(joint)
        if not 0 <= joint < NUM_JOINTS:
            raise BackendError(f"sim: joint index {joint} out of range 0..{NUM_JOINTS - 1}")
        return joint

    def reset(self) -> None:
        """Put the robot back in its initial pose on the floor, at rest."""
        assert self.model is not None and self.data is not None
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q = initial_joint_positions(self.desc, self.config)
        yaw = self.config.initial_yaw
        quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        d.qpos[self._qadr] = q
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        d.qpos[0:3] = 0.0
        mujoco.mj_kinematics(m, d)
        # Orient the base so the left sole is flat and faces `yaw` (the pose's legs may not
        # be exactly flat-footed: the default stand tilts the soles by 6 mrad).
        base_R_sole = d.site_xmat[self._foot_sites[0]].reshape(3, 3)
        world_R_sole = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        flat = np.zeros(4)
        mujoco.mju_mat2Quat(flat, (world_R_sole @ base_R_sole.T).flatten())
        # Only a small levelling: a far-off (perturbed) pose keeps the base upright instead.
        d.qpos[3:7] = flat if base_R_sole[2, 2] > np.cos(0.1) else quat
        if self.config.initial_pitch:
            # Pitch about the heading's y axis: world_R_base <- R_heading R_y(p) R_heading^T world_R_base.
            p, h = self.config.initial_pitch, np.zeros(4)
            mujoco.mju_mulQuat(h, quat, np.array([np.cos(p / 2), 0.0, np.sin(p / 2), 0.0]))
            mujoco.mju_mulQuat(h, h, quat * np.array([1.0, -1.0, -1.0, -1.0]))
            mujoco.mju_mulQuat(h, h, d.qpos[3:7].copy())
            d.qpos[3:7] = h
        mujoco.mj_kinematics(m, d)
        # Place the foot midpoint at the requested xy and the lowest foot point on the floor.
        foot_mid = 0.5 * (d.site_xpos[self._foot_sites[0]] + d.site_xpos[self._foot_sites[1]])
        lowest = min(
            d.geom_xpos[g][2] - m.geom_size[g][0] for g in self._foot_geoms
        )
        x0, y0 = self.config.initial_base_xy
        d.qpos[0:3] = [x0 - foot_mid[0], y0 - foot_mid[1], -lowest]
        mujoco.mj_forward(m, d)
        self._tick_ms = 0
        self._n_ticks = 0
        self._cmd = None
        self._applied = None  # mj_resetData zeroed ctrl: re-apply the next command
        self._history.clear()
        self.thermal.reset()
        self.faults.on_tick(0)
        state = self._measure()
        self.faults.record(0, state)
        for _ in range(self._history.maxlen or 1):
            self._history.append(state)

    def set_surface_enabled(self, which: Literal["task_surface", "support_surface"], enabled: bool) -> None:
        """Remove or restore a surface (fault injection: the support disappears)."""
        assert self.model is not None
        g = self._surface_geom[which]
        with self._lock:
            self.model.geom_contype[g] = 0
            self.model.geom_conaffinity[g] = 1 if enabled else 0
            self.model.geom_rgba[g, 3] = 1.0 if enabled else 0.15

    def move_surface(self, which: Literal["task_surface", "support_surface"], delta: FloatArray) -> None:
        """Translate a surface by `delta` [m], world frame."""
        assert self.model is not None
        with self._lock:
            self.model.body_pos[self._surface_body[which]] += np.asarray(delta, dtype=float)

    def apply_external_force(self, body: str, force: FloatArray, torque: FloatArray | None = None) -> None:
        """Apply a persistent external wrench at a body's CoM (world frame; zero clears it)."""
        assert self.model is not None and self.data is not None
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
        if bid < 0:
            raise BackendError(f"sim: unknown body '{body}'")
        with self._lock:
            self.data.xfrc_applied[bid, :3] = force
            self.data.xfrc_applied[bid, 3:] = 0.0 if torque is None else torque

    # -- internals ----------------------------------------------------------------------
    def _require(self, state: Lifecycle, action: str) -> None:
        if self._lifecycle is not state:
            raise BackendError(f"sim: {action}() in state {self._lifecycle.value}; expected {state.value}")

    def _resolve_ids(self) -> None:
        m = self.model
        assert m is not None
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.desc.joint_names]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jid])
        self._dadr = np.array([m.jnt_dofadr[j] for j in jid])
        aid = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n.removesuffix("_joint") + "_motor")
            for n in self.desc.joint_names
        ]
        if aid != list(range(NUM_JOINTS)):
            raise BackendError("sim: actuators are not in motor order")
        sens = lambda n: (m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, n)])  # noqa: E731
        self._s_quat, self._s_gyro, self._s_acc = sens("imu_quat"), sens("imu_gyro"), sens("imu_acc")
        self._s_force, self._s_torque = sens("wrist_force"), sens("wrist_torque")
        self._foot_sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_foot") for s in ("left", "right")]
        self._foot_geoms = [
            g
            for g in range(m.ngeom)
            if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").endswith("_collision")
            and "foot" in (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "")
        ]
        self._surface_geom = {
            n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (TASK_SURFACE, SUPPORT_SURFACE)
        }
        self._surface_body = {
            n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in (TASK_SURFACE, SUPPORT_SURFACE)
        }
        self._probe = TruthProbe(m)

    def _apply_command(self) -> None:
        m, d = self.model, self.data
        assert m is not None and d is not None
        cmd = self._cmd
        if cmd is not None and cmd is self._applied:
            return  # the same (immutable) command as last tick: gains and ctrl are in place
        self._applied = cmd
        if cmd is None:
            # No command: motors unpowered (zero torque), as a G1 in passive mode.
            kp = kd = np.zeros(NUM_JOINTS)
            ctrl = np.zeros(NUM_JOINTS)
        else:
            en = cmd.enable
            kp = np.where(en, cmd.kp, 0.0)
            kd = np.where(en, cmd.kd, 0.0)
            ctrl = np.where(en, kp * cmd.q + kd * cmd.dq + cmd.tau_ff, 0.0)
        if not (np.array_equal(kp, self._gains[0]) and np.array_equal(kd, self._gains[1])):
            set_pd_gains(m, kp, kd)
            self._gains = (kp, kd)
        d.ctrl[:] = ctrl

    def _physics_tick(self) -> None:
        with self._lock:
            self._apply_command()
            mujoco.mj_step(self.model, self.data, nstep=self._n_sub)
            self._tick_ms += round(self.config.pd_period * 1000)
            self._n_ticks += 1
            if self.config.thermal.enabled:
                assert self.data is not None
                self.thermal.step(self.data.actuator_force)
            if self.faults.scheduled:
                self.faults.on_tick(self._n_ticks)
            state = self._measure()
            self.faults.record(self._n_ticks, state)
            self._history.append(state)

    def _measure(self) -> RobotState:
        m, d = self.model, self.data
        assert m is not None and d is not None
        sd = d.sensordata
        nz = self.config.noise
        q = d.qpos[self._qadr]
        dq = d.qvel[self._dadr]
        gyro = sd[self._s_gyro : self._s_gyro + 3]
        acc = sd[self._s_acc : self._s_acc + 3]
        force = sd[self._s_force : self._s_force + 3]
        if nz.q or nz.dq or nz.gyro or nz.acc or nz.wrench_force:
            r = self._rng
            q = q + r.normal(0.0, nz.q, NUM_JOINTS)
            dq = dq + r.normal(0.0, nz.dq, NUM_JOINTS)
            gyro = gyro + r.normal(0.0, nz.gyro, 3)
            acc = acc + r.normal(0.0, nz.acc, 3)
            force = force + r.normal(0.0, nz.wrench_force, 3)
        stamp = float(d.time) if not self.config.realtime else time.monotonic()
        temp = self.thermal.reading(self.config.thermal.quantise)
        # MuJoCo's force sensor reports the force of the child (hand) side on the parent;
        # negate it so the wrench is the external load on the hand, in the sensor frame.
        wrench = Wrench(stamp=stamp, force=-force, torque=-sd[self._s_torque : self._s_torque + 3])
        return RobotState(
            stamp=stamp,
            tick=self._tick_ms,
            q=q,
            dq=dq,
            tau_est=d.actuator_force,
            temperature=temp,
            imu_quat=sd[self._s_quat : self._s_quat + 4],
            imu_gyro=gyro,
            imu_acc=acc,
            wrench=wrench,
        )

    def _realtime_loop(self) -> None:
        period = self.config.pd_period
        next_t = time.perf_counter()
        while not self._stop.is_set():
            self._physics_tick()
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                next_t = time.perf_counter()  # fell far behind: resynchronise, don't sprint
