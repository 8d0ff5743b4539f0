"""A sim bridge: the MuJoCo G1 (`hal.sim`) in real time, behind the robot's DDS topics.

    shs-sim-bridge --network-interface lo --domain-id 1

It publishes `rt/lowstate` every sim tick (500 Hz by default) with a valid CRC and the sim's
`mode_machine` (0 unless told otherwise), and applies the newest valid `rt/lowcmd` (CRC checked,
PR mode) through `SimBackend.write`. Until the first command arrives the physics is frozen at
the initial pose (the robot hanging in its gantry; `--start passive` lets it fall instead), while
the tick keeps advancing. This is what the G1 backend's hardware-in-the-loop tests talk to.

`--onboard` emulates the robot's onboard locomotion controller for `rt/arm_sdk` rehearsals
(`OnboardEmulator`): from the first tick it stands the robot up from its initial pose with the
project's standing controller (the runner's RAMP then HOLD law) and keeps it standing; the
waist and arm targets received on `rt/arm_sdk` are blended with its own by the weight in
`motor_cmd[29].q` (`blend`); `rt/lowcmd` is ignored and counted, as on a robot whose motion
service is running. It prints `ready` once the robot stands.

`--ft-port N` also serves the sim's working-wrist F/T sensor as an ATI Net F/T / Axia80 on
127.0.0.1 (`hal.ft.emulator.RdtServer`, RDT over UDP on port N, its configuration page over HTTP
on `--ft-http-port`; 0 = a free port): every sim tick sets the emulated load to the sim's
`state.wrench` (force and torque in the `<side>_wrist_ft` site frame, as `SimBackend` reports
them), so `hal.ft.NetFtSensor` with the default (identity) mounting and `hal.ft.WithWrench`
reproduce the sim's `Wrench` within the counts' resolution (1e-6 N, 1e-6 Nm). The ports bound are
printed before `ready` as `ft: rdt_port P http_port Q` (`BridgeProcess.ft_port`, `.ft_http_port`).

Test control on stdin, one command a line: `remote BUTTON...` (press those buttons; `remote`
alone releases), `corrupt N` (the next N frames carry a wrong CRC; -1 forever, 0 stops),
`rogue` (create a second rt/lowcmd writer now; `rogue arm_sdk`: an rt/arm_sdk writer),
`weights` (print `weights {json}`: every rt/arm_sdk weight received, in order), `matched`
(print `matched {json}`: how many writers each command reader, `lowcmd` and `arm_sdk`, has
matched; until discovery matched a writer, its frames are dropped), `latency`
(print `latency {json}`: state published -> tagged rt/lowcmd received, since the previous
`latency`, by `hal.g1.latency.LatencyProbe`; the first one starts the probe), `quit`. It
prints `ready` once its DDS entities exist (`--onboard`: once the robot stands), and its counts
on exit (`--onboard`: also `bridge: arm_sdk {json}`, the weight statistics).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import queue
import select
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import IO, Annotated, Literal

import numpy as np

from hal.errors import ShsError
from hal.ft.emulator import RdtServer, RdtServerConfig
from hal.g1.arm_sdk import WEIGHT_SLOT, arm_sdk_reader, arm_sdk_writer, clamp_weight, upper_body_joints, weight_steps
from hal.g1.config import G1Config
from hal.g1.crc import message_crc
from hal.g1.latency import LatencyProbe
from hal.g1.messages import LOWCMD, LOWCMD_DTYPE, LOWSTATE
from hal.g1.remote import encode_remote
from hal.g1.transport import (
    Participant,
    Reader,
    Writer,
    delete,
    lowcmd_reader,
    lowcmd_writer,
    lowstate_writer,
    matched_writers,
    participant,
    take_raw,
    write_raw,
)
from hal.mathutil import smoothstep
from hal.robot.description import NUM_JOINTS, RobotDescription, Side, default_description
from hal.robot.pinocchio_model import RobotKinematics
from hal.robot.statics import solve_standing_statics
from hal.schema import MaxLen, Range, arg_type, check_declared
from hal.sim.backend import SimBackend, SimConfig, WorldXY
from hal.types import JointCommand, RobotState
from policies.hold import HoldController, flat_standing_q, standing_feedforward

ONBOARD_SETTLE_S = 0.5
"""`onboard`: after the stand-up ramp, settle this long before `ready` [s]."""


@dataclass(frozen=True, kw_only=True)
class BridgeConfig:
    """The bridge's DDS side and its sim."""

    domain_id: Annotated[int, Range(0, 232)] = 1
    """DDS domain (the Unitree MuJoCo convention is 1)."""
    network_interface: Annotated[str, MaxLen(64)] | None = "lo"
    mode_machine: Annotated[int, Range(0, 255)] = 0
    """Robot type reported in LowState (a uint8; 0: simulator; 5 pretends to be the 29-DoF rev 1.0)."""
    period: Annotated[float, Range(0.0, 0.05, lo_open=True)] = 0.002
    """Sim tick and LowState period [s] (0.002 = 500 Hz, as the robot)."""
    start: Literal["freeze", "passive"] = "freeze"
    """Before the first command: freeze the physics at the initial pose, or let it run unpowered."""
    initial_pose: Literal["stand", "arms_down"] = "arms_down"
    rogue_lowcmd_writer: bool = False
    """Also create an rt/lowcmd writer here (tests: a second commander must be refused)."""
    duration: Annotated[float, Range(0.0, 86_400.0, lo_open=True)] | None = None
    """Stop after this long [s] (None: until `quit`, EOF on stdin or a signal)."""
    onboard: bool = False
    """Emulate the onboard locomotion controller: stand the robot, blend rt/arm_sdk, ignore rt/lowcmd."""
    onboard_ramp_s: Annotated[float, Range(0.1, 30.0)] = 2.0
    """`onboard`: stand up from the initial pose over this long [s] (then `ready`)."""
    rogue_arm_sdk_writer: bool = False
    """Also create an rt/arm_sdk writer here (tests: a second arm commander must be refused)."""
    base_xy: tuple[WorldXY, WorldXY] = (0.0, 0.0)
    """Foot midpoint at start, world frame [m] (the sim's `initial_base_xy`)."""
    yaw: Annotated[float, Range(-math.pi, math.pi)] = 0.0
    """Heading at start [rad]."""
    ft_port: Annotated[int, Range(0, 65535)] | None = None
    """Serve the sim's wrist F/T as an RDT sensor on 127.0.0.1 at this UDP port (0: a free one;
    None: no F/T server)."""
    ft_http_port: Annotated[int, Range(0, 65535)] = 0
    """The F/T server's configuration page (counts per unit) on this TCP port (0: a free one)."""


@dataclass
class BridgeStats:
    frames_published: int = 0
    commands_applied: int = 0
    commands_bad_crc: int = 0
    commands_rejected: int = 0
    """Commands with mode_pr != 0 or a malformed sample."""
    late_ticks: int = 0
    """Ticks that started later than one period behind schedule."""
    lowcmd_ignored: int = 0
    """`onboard`: valid rt/lowcmd frames not applied (the onboard controller has the motors)."""
    arm_sdk_frames: int = 0
    """`onboard`: valid rt/arm_sdk frames received (each one's weight is in `Bridge.weights`)."""
    arm_sdk_rejected: int = 0
    """`onboard`: rt/arm_sdk frames dropped: bad CRC, mode_pr != 0, malformed, non-finite weight."""
    extra: dict[str, int] = field(default_factory=dict)


def lowstate_from(state: RobotState, *, tick: int, mode_machine: int, remote: bytes) -> np.ndarray:
    """A sim state -> LowState in the C layout (CRC not set)."""
    a = np.zeros(1, dtype=LOWSTATE.dtype)
    m = a[0]
    m["mode_machine"] = mode_machine
    m["tick"] = tick
    imu = m["imu_state"]
    w, x, y, z = (float(v) for v in state.imu_quat)
    imu["quaternion"] = state.imu_quat
    imu["gyroscope"] = state.imu_gyro
    imu["accelerometer"] = state.imu_acc
    imu["rpy"] = (
        math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
        math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
        math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
    )
    ms = m["motor_state"]
    n = NUM_JOINTS
    ms["mode"][:n] = 1
    ms["q"][:n] = state.q
    ms["dq"][:n] = state.dq
    ms["tau_est"][:n] = state.tau_est
    ms["temperature"][:n] = np.round(state.temperature)
    ms["motorstate"][:n] = state.motor_error
    m["wireless_remote"] = np.frombuffer(remote, dtype=np.uint8)
    return a


def command_from(msg: np.void) -> JointCommand:
    """LowCmd (C layout) -> `JointCommand` for the sim."""
    mc = msg["motor_cmd"]
    n = NUM_JOINTS
    return JointCommand(
        q=mc["q"][:n], dq=mc["dq"][:n], kp=mc["kp"][:n], kd=mc["kd"][:n], tau_ff=mc["tau"][:n],
        enable=mc["mode"][:n] != 0,
    )  # fmt: skip


def blend(own: JointCommand, sdk: JointCommand, weight: float, joints: np.ndarray) -> JointCommand:
    """The onboard controller's `own` command with `sdk`'s targets for `joints`, blended by `weight`.

    The blend is torque-wise: for every joint of `joints` whose arm_sdk slot is enabled, the
    PD law of the result equals ``w tau_sdk + (1 - w) tau_own`` (kp and kd are blended, the
    targets weighted by their gains: kp q* = w kp_s q_s + (1 - w) kp_o q_o; the feedforward
    is blended), so a weight ramp is a ramp of torque, whatever the two sides' gains. Other
    joints (the legs, disabled arm_sdk slots) keep `own`. How the robot blends is not
    documented; this is the emulation's choice (docs/g1_backend.md).
    """
    w = float(weight)
    sel = joints[sdk.enable[joints]]
    if w <= 0.0 or sel.size == 0:
        return own
    q, dq, kp, kd, tau = (np.array(a) for a in (own.q, own.dq, own.kp, own.kd, own.tau_ff))
    kp_b = w * sdk.kp[sel] + (1.0 - w) * own.kp[sel]
    kd_b = w * sdk.kd[sel] + (1.0 - w) * own.kd[sel]
    q_lin = w * sdk.q[sel] + (1.0 - w) * own.q[sel]
    dq_lin = w * sdk.dq[sel] + (1.0 - w) * own.dq[sel]
    with np.errstate(divide="ignore", invalid="ignore"):
        q_w = (w * sdk.kp[sel] * sdk.q[sel] + (1.0 - w) * own.kp[sel] * own.q[sel]) / kp_b
        dq_w = (w * sdk.kd[sel] * sdk.dq[sel] + (1.0 - w) * own.kd[sel] * own.dq[sel]) / kd_b
    q[sel] = np.where(kp_b > 0, q_w, q_lin)
    dq[sel] = np.where(kd_b > 0, dq_w, dq_lin)
    kp[sel], kd[sel] = kp_b, kd_b
    tau[sel] = w * sdk.tau_ff[sel] + (1.0 - w) * own.tau_ff[sel]
    return JointCommand(q=q, dq=dq, kp=kp, kd=kd, tau_ff=tau, enable=own.enable)


class OnboardEmulator:
    """Stands in for the G1's onboard locomotion controller behind rt/arm_sdk (`--onboard`).

    Its own command is the project's standing controller, as the runner applies it: RAMP from
    the initial pose to the hold pose over `ramp_s` (pose and standing feedforward blended in
    by a smoothstep), then HOLD (`HoldController`: the knees-bent stand, stiff legs and ankles).
    The standing feedforward is recomputed every `ff_period` [s] at the hold pose's legs with
    the *measured* waist and arms, so the legs carry the upper body wherever arm_sdk puts it
    (the real controller balances actively; this one only knows statics: it balances the load
    the wrist F/T measures on the hand, as a controller that feels the push through its feet
    would, and it never steps). The waist and arms are blended with
    the newest rt/arm_sdk frame by its weight (`blend`).

    Args:
        q0: the initial joint positions [rad] (the ramp starts there).
        ramp_s: stand-up time [s].
        ff_period: feedforward update period [s].
    """

    def __init__(
        self,
        q0: np.ndarray,
        *,
        ramp_s: float = 2.0,
        ff_period: float = 0.02,
        working_side: Side = "right",
        desc: RobotDescription | None = None,
    ) -> None:
        self.desc = desc or default_description()
        self.hold = HoldController(self.desc)
        self.kin = RobotKinematics.build(self.desc)
        self.joints = upper_body_joints(self.desc)
        self.q0 = np.array(q0, dtype=float)
        self.ramp_s = ramp_s
        self.ff_period = ff_period
        self._ft_frame = f"{working_side}_wrist_ft"
        self._ft_id = self.kin.frame_id(self._ft_frame)
        self._ff = standing_feedforward(self.kin, self.hold.pose)
        self._ff_t = -math.inf
        self._own: JointCommand | None = None
        self._key: tuple[JointCommand, JointCommand | None, float] | None = None
        self._out: JointCommand | None = None

    def standing(self, t: float) -> bool:
        """True once the stand-up ramp is over at time `t` [s]."""
        return t >= self.ramp_s

    def command(self, t: float, state: RobotState, sdk: tuple[JointCommand, float] | None) -> JointCommand:
        """The command applied at time `t` [s] since start, given the newest arm_sdk (command, weight)."""
        if t - self._ff_t >= self.ff_period:
            self._ff_t = t
            q_mix = np.array(self.hold.pose)
            q_mix[self.joints] = state.q[self.joints]
            if state.wrench is None:
                self._ff = standing_feedforward(self.kin, q_mix)
            else:  # balance the hand's measured load as the robot's own controller would
                q_pin = flat_standing_q(self.kin, q_mix)
                self.kin.forward(q_pin)
                f = self.kin.data.oMf[self._ft_id].rotation @ np.asarray(state.wrench.force)
                self._ff = solve_standing_statics(self.kin, q_pin, {self._ft_frame: f}).tau
            self._own = None
        a = smoothstep(t / self.ramp_s)
        if self._own is None or a < 1.0:
            q_d = self.q0 + a * (self.hold.pose - self.q0)
            z = np.zeros(NUM_JOINTS)
            self._own = JointCommand(q=q_d, dq=z, kp=self.hold.kp, kd=self.hold.kd, tau_ff=a * self._ff)
        sdk_cmd, weight = (None, 0.0) if sdk is None else sdk
        k = self._key
        if self._out is None or k is None or k[0] is not self._own or k[1] is not sdk_cmd or k[2] != weight:
            self._key = (self._own, sdk_cmd, weight)
            self._out = self._own if sdk_cmd is None else blend(self._own, sdk_cmd, weight, self.joints)
        return self._out  # the same object while nothing changed: the sim keeps its gains


def weight_summary(weights: Sequence[float]) -> dict[str, float | int | None]:
    """Statistics of the rt/arm_sdk weights received, in order (the `bridge: arm_sdk` line)."""
    w = np.asarray(weights, dtype=float)
    if w.size == 0:
        return {"frames": 0, "first": None, "last": None, "max": None, "max_step": None}
    d = np.diff(w)
    return {
        "frames": int(w.size),
        "first": float(w[0]),
        "last": float(w[-1]),
        "max": float(w.max()),
        "max_step": weight_steps(w),
        "max_step_up": float(d.max()) if d.size else 0.0,
        "max_step_down": float(-d.min()) if d.size else 0.0,
    }


class Bridge:
    """Runs the sim in real time and serves it on DDS (single thread: `run`)."""

    def __init__(self, config: BridgeConfig, control: IO[str] | None = None) -> None:
        self.config = config
        self.control = control
        self.stats = BridgeStats()
        self._remote = bytes(40)
        self._corrupt = 0
        self._stop = threading.Event()
        self._rogue: Writer | None = None
        self._rogue_sdk: Writer | None = None
        self._p: Participant | None = None
        self._readers: dict[str, Reader] = {}
        """The command readers by topic kind (`lowcmd`, `arm_sdk`), for the `matched` control."""
        self._latency: LatencyProbe | None = None
        """Started by the `latency` control: round trips of tagged commands."""
        self._sdk: tuple[JointCommand, float] | None = None
        """`onboard`: the newest valid rt/arm_sdk (command, weight)."""
        self.weights: list[float] = []
        """`onboard`: the weight of every valid rt/arm_sdk frame received, in order."""
        self.ft: RdtServer | None = None
        """`ft_port`: the emulated wrist F/T sensor, fed the sim's wrench every tick."""

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> BridgeStats:
        cfg = self.config
        sim = SimBackend(
            SimConfig(
                pd_period=cfg.period, initial_pose=cfg.initial_pose, initial_base_xy=cfg.base_xy, initial_yaw=cfg.yaw
            )
        )
        sim.open()
        try:
            sim.activate()
            if cfg.ft_port is not None:
                self.ft = RdtServer(RdtServerConfig(port=cfg.ft_port, http_port=cfg.ft_http_port)).start()
                serve_wrench(self.ft, sim.read())
                print(f"ft: rdt_port {self.ft.port} http_port {self.ft.http_port}", flush=True)
            return self._serve(sim)
        finally:
            if self.ft is not None:
                self.ft.stop()
            sim.close()

    def _serve(self, sim: SimBackend) -> BridgeStats:
        cfg = self.config
        p = participant(G1Config(domain_id=cfg.domain_id, network_interface=cfg.network_interface))
        writer = lowstate_writer(p)
        reader = lowcmd_reader(p, 4)
        self._p = p
        self._rogue = _rogue_writer(p) if cfg.rogue_lowcmd_writer else None
        self._rogue_sdk = arm_sdk_writer(p, max_blocking_s=0.1) if cfg.rogue_arm_sdk_writer else None
        onboard = (
            OnboardEmulator(sim.read().q, ramp_s=cfg.onboard_ramp_s, working_side=sim.config.scene.working_side)
            if cfg.onboard
            else None
        )
        sdk_reader = arm_sdk_reader(p) if cfg.onboard else None
        self._readers = {"lowcmd": reader} | ({"arm_sdk": sdk_reader} if sdk_reader is not None else {})
        lines: queue.Queue[str] = queue.Queue()
        if self.control is not None:
            threading.Thread(target=_read_lines, args=(self.control, lines), name="bridge-stdin", daemon=True).start()
        ready = onboard is None
        if ready:
            print("ready", flush=True)
        period_ms = round(cfg.period * 1000)
        tick = 0
        n = 0
        started = cfg.start == "passive" or onboard is not None
        t_end = math.inf if cfg.duration is None else time.perf_counter() + cfg.duration
        next_t = time.perf_counter()
        try:
            while not self._stop.is_set() and time.perf_counter() < t_end:
                while not lines.empty():
                    self._control(lines.get_nowait())
                cmd = self._take_command(reader)
                if cmd is not None and onboard is None:
                    sim.write(cmd)
                    self.stats.commands_applied += 1
                    started = True
                elif cmd is not None:
                    self.stats.lowcmd_ignored += 1  # the onboard controller has the motors
                if onboard is not None and sdk_reader is not None:
                    self._take_arm_sdk(sdk_reader)
                    t = n * cfg.period
                    sim.write(onboard.command(t, sim.read(), self._sdk))
                    if not ready and onboard.standing(t - ONBOARD_SETTLE_S):
                        ready = True
                        print("ready", flush=True)
                n += 1
                if started:
                    sim.advance(cfg.period)
                tick += period_ms
                state = sim.read()
                if self.ft is not None:
                    serve_wrench(self.ft, state)
                msg = lowstate_from(state, tick=tick, mode_machine=cfg.mode_machine, remote=self._remote)
                crc = message_crc(msg.view(np.uint8))
                if self._corrupt:
                    crc ^= 0x1
                    self._corrupt -= 1 if self._corrupt > 0 else 0
                msg[0]["crc"] = crc
                write_raw(writer, LOWSTATE.encode(msg))
                if self._latency is not None:
                    self._latency.published(tick)
                self.stats.frames_published += 1
                next_t += cfg.period
                delay = next_t - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -cfg.period:
                    self.stats.late_ticks += 1
                    if delay < -0.1:
                        next_t = time.perf_counter()  # far behind: resynchronise, don't sprint
        finally:
            if self._latency is not None:
                self._latency.close()
            delete(self._rogue)
            delete(self._rogue_sdk)
            delete(sdk_reader)
            delete(reader)
            delete(writer)
        return self.stats

    def _take_command(self, reader: Reader) -> JointCommand | None:
        newest = None
        for data in take_raw(reader, 8):
            try:
                c = LOWCMD.decode_c(data)
            except ValueError:
                self.stats.commands_rejected += 1
                continue
            msg = c.view(LOWCMD_DTYPE)[0]
            if int(msg["crc"]) != message_crc(c):
                self.stats.commands_bad_crc += 1  # the robot drops these
                continue
            if int(msg["mode_pr"]) != 0:
                self.stats.commands_rejected += 1
                continue
            newest = msg
        if newest is None:
            return None
        return command_from(newest)

    def _take_arm_sdk(self, reader: Reader) -> None:
        """Take every rt/arm_sdk frame: record each valid one's weight, keep the newest."""
        for data in take_raw(reader, 64):
            try:
                c = LOWCMD.decode_c(data)
            except ValueError:
                self.stats.arm_sdk_rejected += 1
                continue
            msg = c.view(LOWCMD_DTYPE)[0]
            if int(msg["crc"]) != message_crc(c) or int(msg["mode_pr"]) != 0:
                self.stats.arm_sdk_rejected += 1
                continue
            weight = clamp_weight(float(msg["motor_cmd"]["q"][WEIGHT_SLOT]))
            cmd = command_from(msg)
            if weight is None or not cmd.is_finite():
                self.stats.arm_sdk_rejected += 1
                continue
            self.stats.arm_sdk_frames += 1
            self.weights.append(weight)
            self._sdk = (cmd, weight)

    def _control(self, line: str) -> None:
        words = line.split()
        if not words:
            return
        if words[0] == "quit":
            self._stop.set()
        elif words[0] == "remote":
            self._remote = encode_remote(words[1:])
        elif words[0] == "rogue" and words[1:] == ["arm_sdk"]:
            if self._rogue_sdk is None and self._p is not None:
                self._rogue_sdk = arm_sdk_writer(self._p, max_blocking_s=0.1)
        elif words[0] == "rogue":
            if self._rogue is None and self._p is not None:
                self._rogue = _rogue_writer(self._p)
        elif words[0] == "latency":
            if self._latency is None and self._p is not None:
                self._latency = LatencyProbe(self._p)
            report = self._latency.report() if self._latency is not None else {}
            print("latency " + json.dumps(report), flush=True)
        elif words[0] == "weights":
            print("weights " + json.dumps([round(w, 7) for w in self.weights]), flush=True)
        elif words[0] == "matched":
            counts = {kind: len(matched_writers(r)) for kind, r in self._readers.items()}
            print("matched " + json.dumps(counts), flush=True)
        elif words[0] == "corrupt" and len(words) == 2:
            self._corrupt = int(words[1])
        else:
            print(f"bridge: unknown control '{line.strip()}'", file=sys.stderr, flush=True)


def serve_wrench(server: RdtServer, state: RobotState) -> None:
    """Set the emulated sensor's load to the sim's wrist wrench (same frame: the model's
    `<side>_wrist_ft` site, which a `NetFtSensor` with the identity mounting reports in)."""
    if state.wrench is not None:
        server.set_wrench(state.wrench.force, state.wrench.torque)


def _rogue_writer(p: Participant) -> Writer:
    """A second rt/lowcmd writer with Cyclone's default writer QoS (reliable, 100 ms, keep last 1)."""
    return lowcmd_writer(p, max_blocking_s=0.1)


def _read_lines(stream: IO[str], out: queue.Queue[str]) -> None:
    for line in stream:
        out.put(line)
    out.put("quit")  # EOF: whoever started us is gone


# -- running it as a subprocess (tests, tools) ---------------------------------------------------
def loopback_test_domain() -> int:
    """A DDS domain for this test run (SHS_G1_TEST_DOMAIN, else derived from the process id),
    away from 0 (robots) and 1 (the Unitree sim convention), so concurrent runs do not talk."""
    env = os.environ.get("SHS_G1_TEST_DOMAIN")
    return int(env) if env else 20 + os.getpid() % 200


class BridgeProcess:
    """`python -m shs_runtime.bridge` in a subprocess; a context manager that always stops it.

    Args:
        domain_id: DDS domain.
        args: further bridge arguments (e.g. ["--mode-machine", "5"]).
        network_interface: interface (loopback by default).
        ready_timeout: how long to wait for the bridge's `ready` [s].
    """

    def __init__(
        self,
        domain_id: int,
        args: Sequence[str] = (),
        *,
        network_interface: str = "lo",
        ready_timeout: float = 60.0,
    ) -> None:
        self.cmd = [
            sys.executable, "-m", "shs_runtime.bridge", "--domain-id", str(domain_id),
            "--network-interface", network_interface, *args,
        ]  # fmt: skip
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen[str] | None = None
        self.output: list[str] = []
        self.ft_port: int | None = None
        """With `--ft-port`: the F/T server's RDT UDP port (read from the bridge's `ft:` line)."""
        self.ft_http_port: int | None = None
        """With `--ft-port`: the F/T server's configuration page port."""

    def __enter__(self) -> BridgeProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        assert self.proc.stdout is not None
        deadline = time.monotonic() + self.ready_timeout
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.5)
            if r:
                line = self.proc.stdout.readline()
                if not line:
                    break
                self.output.append(line.rstrip())
                if line.startswith("ft: "):
                    words = line.split()
                    self.ft_port, self.ft_http_port = int(words[2]), int(words[4])
                if line.strip() == "ready":
                    return
            elif self.proc.poll() is not None:
                break
        self.stop()
        raise ShsError(f"sim bridge did not start: {self.cmd}\n" + "\n".join(self.output[-20:]))

    def send(self, line: str) -> None:
        """One control line (see the module docstring)."""
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def query(self, line: str, prefix: str, timeout: float = 10.0) -> str:
        """Send a control line and return the rest of the first output line starting with `prefix`
        (e.g. `query("weights", "weights ")`); earlier lines go to `output`.

        Raises:
            ShsError: no such line within `timeout` [s], or the bridge ended.
        """
        assert self.proc is not None and self.proc.stdout is not None
        self.send(line)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if not r:
                continue
            out = self.proc.stdout.readline()
            if not out:
                break
            if out.startswith(prefix):
                return out[len(prefix) :].rstrip("\n")
            self.output.append(out.rstrip())
        raise ShsError(f"sim bridge: no '{prefix.strip()}' answer to '{line}'\n" + "\n".join(self.output[-20:]))

    def stop(self, timeout: float = 10.0) -> int | None:
        """Ask it to quit, then terminate, then kill; returns its exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.stdout is None or proc.stdout.closed:
            return proc.returncode  # stopped already
        if proc.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self.send("quit")
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        if proc.stdout is not None:
            self.output += [ln.rstrip() for ln in proc.stdout.read().splitlines()]
            proc.stdout.close()
        if proc.stdin is not None:
            with contextlib.suppress(BrokenPipeError, OSError):
                proc.stdin.close()
        return proc.returncode


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shs-sim-bridge", description=__doc__.split("\n\n")[0])
    p.add_argument("--domain-id", type=arg_type(BridgeConfig, "domain_id"), default=1, help="DDS domain (default 1)")
    p.add_argument("--network-interface", default="lo", help="interface (default lo)")
    p.add_argument(
        "--mode-machine",
        type=arg_type(BridgeConfig, "mode_machine"),
        default=0,
        help="robot type reported in LowState (default 0: sim)",
    )
    p.add_argument("--rate", type=float, default=500.0, help="LowState rate = sim tick rate [Hz] (default 500)")
    p.add_argument("--start", choices=("freeze", "passive"), default="freeze", help="before the first command")
    p.add_argument("--initial-pose", choices=("stand", "arms_down"), default="arms_down")
    p.add_argument("--rogue-lowcmd-writer", action="store_true", help="also write rt/lowcmd (tests)")
    p.add_argument("--duration", type=arg_type(BridgeConfig, "duration"), help="stop after this long [s]")
    p.add_argument(
        "--onboard",
        action="store_true",
        help="emulate the onboard locomotion controller: stand the robot, blend rt/arm_sdk by its weight",
    )
    p.add_argument(
        "--onboard-ramp",
        type=arg_type(BridgeConfig, "onboard_ramp_s"),
        default=2.0,
        help="--onboard: stand-up time [s] (default 2)",
    )
    p.add_argument("--rogue-arm-sdk-writer", action="store_true", help="also write rt/arm_sdk (tests)")
    p.add_argument(
        "--base-xy",
        type=float,
        nargs=2,
        metavar=("X", "Y"),
        default=(0.0, 0.0),
        help="foot midpoint at start, world [m] (default 0 0)",
    )
    p.add_argument("--yaw", type=arg_type(BridgeConfig, "yaw"), default=0.0, help="heading at start [rad]")
    p.add_argument(
        "--ft-port",
        type=arg_type(BridgeConfig, "ft_port"),
        metavar="N",
        help="serve the sim's wrist F/T as an RDT sensor on 127.0.0.1:N (UDP; 0: a free port)",
    )
    p.add_argument(
        "--ft-http-port",
        type=arg_type(BridgeConfig, "ft_http_port"),
        default=0,
        metavar="M",
        help="--ft-port: the sensor's configuration page on 127.0.0.1:M (default 0: a free port)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    period_ms = 1000.0 / a.rate if math.isfinite(a.rate) and a.rate > 0 else math.nan
    if not (1 <= period_ms <= 50 and abs(period_ms - round(period_ms)) < 1e-9):  # the sim ticks in whole ms
        parser.error(
            f"argument --rate: expected 20..1000 Hz with a whole-millisecond period (500, 250, 200...), "
            f"found {a.rate:g}"
        )
    cfg = BridgeConfig(
        domain_id=a.domain_id, network_interface=a.network_interface, mode_machine=a.mode_machine,
        period=1.0 / a.rate, start=a.start, initial_pose=a.initial_pose,
        rogue_lowcmd_writer=a.rogue_lowcmd_writer, duration=a.duration, onboard=a.onboard,
        onboard_ramp_s=a.onboard_ramp, rogue_arm_sdk_writer=a.rogue_arm_sdk_writer,
        base_xy=(a.base_xy[0], a.base_xy[1]), yaw=a.yaw, ft_port=a.ft_port, ft_http_port=a.ft_http_port,
    )  # fmt: skip
    try:
        cfg_check(cfg)
    except ShsError as exc:
        parser.error(str(exc))
    bridge = Bridge(cfg, control=sys.stdin)
    import signal

    signal.signal(signal.SIGTERM, lambda *_: bridge.stop())
    try:
        stats = bridge.run()
    except ShsError as exc:
        print(f"bridge: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    print(f"bridge: {stats}", flush=True)
    if cfg.onboard:
        print("bridge: arm_sdk " + json.dumps(weight_summary(bridge.weights)), flush=True)
    return 0


def cfg_check(cfg: BridgeConfig) -> None:
    """Check the declared ranges (flags like --base-xy bypass `arg_type`).

    Raises:
        ConfigError: a value out of range, naming the key.
    """
    check_declared(cfg, "shs-sim-bridge")


if __name__ == "__main__":
    sys.exit(main())
