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
from hal.sim.scene import Panel, SceneConfig, build_scene
from hal.sim.thermal import MotorThermalModel, ThermalConfig
from hal.sim.truth import HandTruth, SimTruth, TruthProbe
from hal.types import JointCommand, RobotState, Wrench, frozen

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


_Q, _DQ, _TAU = slice(0, NUM_JOINTS), slice(NUM_JOINTS, 2 * NUM_JOINTS), slice(2 * NUM_JOINTS, 3 * NUM_JOINTS)
_TEMP = slice(3 * NUM_JOINTS, 5 * NUM_JOINTS)
_SENS = slice(5 * NUM_JOINTS, 5 * NUM_JOINTS + 16)
_STATE_FLOATS = 5 * NUM_JOINTS + 16
"""`_measure`'s buffer: q, dq, tau_est, temperature (29 x 2), then the sensors (quat 4, gyro 3,
acc 3, wrist force 3, wrist torque 3), in `SimBackend._s_all` order."""


def _as_slice(idx: NDArray[np.int64]) -> slice | NDArray[np.int64]:
    """A contiguous ascending index range as a slice (a view and a copy, not a gather)."""
    if len(idx) and bool(np.all(np.diff(idx) == 1)):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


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
        self._gain_bytes = (b"", b"")
        """`_gains` as bytes: equal bytes are equal gains (a cheap first comparison)."""
        self._enable: NDArray[np.bool_] | None = None
        self._all_enabled = False
        """Whether `_enable` (the last command's enable array, immutable) enables every motor."""
        self._applied: JointCommand | None = None
        self._tick_ms = 0
        self._n_ticks = 0
        self._n_sub = round(self.config.pd_period / self.config.scene.timestep)
        self._tick_step_ms = round(self.config.pd_period * 1000)
        self._thermal_on = self.config.thermal.enabled
        nz = self.config.noise
        self._noisy = bool(nz.q or nz.dq or nz.gyro or nz.acc or nz.wrench_force)
        self._ctrl_buf = (np.empty(NUM_JOINTS), np.empty(NUM_JOINTS))
        self._truth: tuple[int, SimTruth] | None = None
        """The last truth measured and the `_n_ticks` it is of (physics has not moved since)."""
        self._hand_truth: tuple[int, HandTruth] | None = None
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
            # Several evaluation sinks may ask within one tick: measure once per physics tick.
            cached = self._truth
            if cached is not None and cached[0] == self._n_ticks:
                return cached[1]
            truth = self._probe.measure(self.data)
            self._truth = (self._n_ticks, truth)
            return truth

    @property
    def hand_truth(self) -> HandTruth:
        """`truth`'s hand force and contact (the same numbers), measured without the rest: for an
        evaluation that needs only the hands at the control rate; never for control."""
        assert self.data is not None
        with self._lock:
            cached = self._truth
            if cached is not None and cached[0] == self._n_ticks:
                return HandTruth(cached[1].hand_force, cached[1].hand_contact)
            hands = self._hand_truth
            if hands is not None and hands[0] == self._n_ticks:
                return hands[1]
            measured = self._probe.measure_hands(self.data)
            self._hand_truth = (self._n_ticks, measured)
            return measured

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
        self._truth = self._hand_truth = None
        self._history.clear()
        self.thermal.reset()
        self.faults.on_tick(0)
        state = self._measure()
        self.faults.record(0, state)
        for _ in range(self._history.maxlen or 1):
            self._history.append(state)

    def set_surface_enabled(self, which: Panel, enabled: bool) -> None:
        """Remove or restore a surface (fault injection: the support disappears).

        Raises:
            ConfigError: the scene has no such panel (`sim.scene.<which>: null`).
        """
        assert self.model is not None
        g = self._panel_ids(which, "set_surface_enabled removes or restores it")[0]
        with self._lock:
            self.model.geom_contype[g] = 0
            self.model.geom_conaffinity[g] = 1 if enabled else 0
            self.model.geom_rgba[g, 3] = 1.0 if enabled else 0.15

    def move_surface(self, which: Panel, delta: FloatArray) -> None:
        """Translate a surface by `delta` [m], world frame.

        Raises:
            ConfigError: the scene has no such panel (`sim.scene.<which>: null`).
        """
        assert self.model is not None
        body = self._panel_ids(which, "move_surface moves it")[1]
        with self._lock:
            self.model.body_pos[body] += np.asarray(delta, dtype=float)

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
    def _panel_ids(self, which: Panel, why: str) -> tuple[int, int]:
        """(geom id, body id) of a panel of the scene; refuses one the scene does not have."""
        ids = self._surface_ids.get(which)
        if ids is None:
            self.config.scene.require(which, why)  # raises: the scene has no such panel (or no such name)
            raise BackendError(f"sim: panel {which} is not in the model")
        return ids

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
        sl = lambda adr, n: np.arange(adr, adr + n)  # noqa: E731
        # One gather of every sensor a state reads: quat 0:4, gyro 4:7, acc 7:10, force 10:13, torque 13:16.
        s_all = np.concatenate(
            [sl(self._s_quat, 4), sl(self._s_gyro, 3), sl(self._s_acc, 3), sl(self._s_force, 3), sl(self._s_torque, 3)]
        )
        self._s_all = _as_slice(s_all)
        self._q_src, self._dq_src = _as_slice(self._qadr), _as_slice(self._dadr)
        """Where a state's values are in qpos, qvel, sensordata: slices where contiguous (they are)."""
        self._foot_sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_foot") for s in ("left", "right")]
        self._foot_geoms = [
            g
            for g in range(m.ngeom)
            if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").endswith("_collision")
            and "foot" in (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "")
        ]
        self._surface_ids: dict[str, tuple[int, int]] = {
            n: (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n), mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n))
            for n in self.config.scene.panels()
        }
        """(geom id, body id) of each panel the scene has (an absent one has neither)."""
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
            self._set_gains(kp, kd)
            d.ctrl[:] = 0.0
            return
        en = cmd.enable
        if en is not self._enable:  # commands share their enable array: judge it once
            self._enable, self._all_enabled = en, bool(en.all())
        if self._all_enabled:
            # np.where(en, x, 0) is x itself: the same numbers without the selects.
            kp, kd = cmd.kp, cmd.kd
            self._set_gains(kp, kd)
            a, b = self._ctrl_buf
            np.multiply(kp, cmd.q, out=a)
            np.multiply(kd, cmd.dq, out=b)
            a += b
            np.add(a, cmd.tau_ff, out=d.ctrl)
            return
        kp = np.where(en, cmd.kp, 0.0)
        kd = np.where(en, cmd.kd, 0.0)
        ctrl = np.where(en, kp * cmd.q + kd * cmd.dq + cmd.tau_ff, 0.0)
        self._set_gains(kp, kd)
        d.ctrl[:] = ctrl

    def _set_gains(self, kp: FloatArray, kd: FloatArray) -> None:
        """Write the PD gains into the model when they differ (by value) from the last ones."""
        g = self._gains
        if kp is g[0] and kd is g[1]:
            return
        kb, db = kp.tobytes(), kd.tobytes()
        if kb == self._gain_bytes[0] and db == self._gain_bytes[1]:
            return
        if not (np.array_equal(kp, g[0]) and np.array_equal(kd, g[1])):  # e.g. -0.0 == 0.0
            assert self.model is not None
            set_pd_gains(self.model, kp, kd)
            self._gains = (kp, kd)
            self._gain_bytes = (kb, db)

    def _physics_tick(self) -> None:
        with self._lock:
            self._apply_command()
            mujoco.mj_step(self.model, self.data, nstep=self._n_sub)
            self._tick_ms += self._tick_step_ms
            self._n_ticks += 1
            if self._thermal_on:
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
        if self._noisy:
            return self._measure_noisy()
        # One fresh buffer per state, filled in place, then frozen: the state's fields are its
        # slices (taken as they are by RobotState, no copies). Layout: `_STATE_FLOATS`.
        buf = np.empty(_STATE_FLOATS)
        buf[_Q] = d.qpos[self._q_src]
        buf[_DQ] = d.qvel[self._dq_src]
        buf[_TAU] = d.actuator_force
        temp = buf[_TEMP].reshape(NUM_JOINTS, 2)
        if self.config.thermal.quantise:
            np.rint(self.thermal.temperature, out=temp)
        else:
            temp[:] = self.thermal.temperature
        sens = buf[_SENS]
        sens[:] = d.sensordata[self._s_all]
        # MuJoCo's force sensor reports the force of the child (hand) side on the parent;
        # negate it so the wrench is the external load on the hand, in the sensor frame.
        ft = sens[10:16]
        np.negative(ft, out=ft)
        buf.setflags(write=False)
        stamp = float(d.time) if not self.config.realtime else time.monotonic()
        s = _SENS.start
        return RobotState(
            stamp=stamp,
            tick=self._tick_ms,
            q=buf[_Q],
            dq=buf[_DQ],
            tau_est=buf[_TAU],
            temperature=buf[_TEMP].reshape(NUM_JOINTS, 2),
            imu_quat=buf[s : s + 4],
            imu_gyro=buf[s + 4 : s + 7],
            imu_acc=buf[s + 7 : s + 10],
            wrench=Wrench(stamp=stamp, force=buf[s + 10 : s + 13], torque=buf[s + 13 : s + 16]),
        )

    def _measure_noisy(self) -> RobotState:
        """`_measure` with sensor noise (seeded: the same draws in the same order as ever)."""
        m, d = self.model, self.data
        assert m is not None and d is not None
        nz, r = self.config.noise, self._rng
        q = d.qpos[self._qadr] + r.normal(0.0, nz.q, NUM_JOINTS)
        dq = d.qvel[self._dadr] + r.normal(0.0, nz.dq, NUM_JOINTS)
        sens = d.sensordata[self._s_all].copy()
        sens[4:7] += r.normal(0.0, nz.gyro, 3)
        sens[7:10] += r.normal(0.0, nz.acc, 3)
        sens[10:13] += r.normal(0.0, nz.wrench_force, 3)
        ft = sens[10:16]
        np.negative(ft, out=ft)
        frozen(sens)
        stamp = float(d.time) if not self.config.realtime else time.monotonic()
        temp = self.thermal.reading(self.config.thermal.quantise)
        return RobotState(
            stamp=stamp,
            tick=self._tick_ms,
            q=frozen(q),
            dq=frozen(dq),
            tau_est=frozen(d.actuator_force.copy()),
            temperature=frozen(temp),
            imu_quat=sens[0:4],
            imu_gyro=sens[4:7],
            imu_acc=sens[7:10],
            wrench=Wrench(stamp=stamp, force=sens[10:13], torque=sens[13:16]),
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
