"""The G1 backend: `rt/lowstate` in, `rt/lowcmd` out, over DDS.

A receive thread waits on `rt/lowstate` (~500 Hz), checks every frame's CRC and tick, keeps the
newest valid one and counts what it dropped; `read` converts the newest frame to a `RobotState`
(the same object again while nothing new arrived, which the runner's frame gate counts as no
new frame). `write` fills a LowCmd in the C layout (mode_pr PR, mode_machine copied from
LowState, per-motor enable), sets its CRC and publishes it.

`open` refuses to start, before any command, when no state arrives, when the robot type
(`mode_machine`) is not the configured one, or when another `rt/lowcmd` writer exists. A
writer that appears later makes `read` raise, so the runner damps and stops.

The arm_sdk path (`rt/arm_sdk`, upper body blended with the onboard locomotion controller) is
not implemented.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.util import duration

from hal.backend import Capabilities, Lifecycle
from hal.errors import BackendError
from hal.g1.config import G1Config, mode_machine_name
from hal.g1.crc import message_crc
from hal.g1.messages import LOWCMD, LOWSTATE, LOWSTATE_DTYPE
from hal.g1.remote import RemoteEStop, RemoteState, decode_remote
from hal.g1.transport import (
    LOWCMD_TOPIC,
    LOWSTATE_TOPIC,
    Participant,
    Reader,
    Writer,
    delete,
    lowcmd_writer,
    lowstate_reader,
    participant,
    take_raw,
    write_raw,
)
from hal.robot.description import NUM_JOINTS
from hal.types import JointCommand, RobotState

MODE_PR = 0
"""LowCmd.mode_pr: pitch/roll joint space for ankles and waist (the runtime's joint order)."""


class NoStateError(BackendError):
    """No valid rt/lowstate arrived in time."""


class ModeMachineError(BackendError):
    """The robot reports another type (`mode_machine`) than configured."""


class ForeignWriterError(BackendError):
    """Another rt/lowcmd writer exists: two programs would command the motors."""


@dataclass(frozen=True, slots=True)
class FrameCounts:
    """What the receive thread saw."""

    received: int
    accepted: int
    bad_crc: int
    """Frames whose CRC did not match (dropped)."""
    stale_tick: int
    """Frames whose tick did not advance: repeated or going backwards (dropped)."""
    malformed: int
    """Samples that could not be decoded (dropped)."""

    @property
    def dropped(self) -> int:
        return self.bad_crc + self.stale_tick + self.malformed

    def as_dict(self) -> dict[str, int]:
        return {
            "received": self.received,
            "accepted": self.accepted,
            "dropped": self.dropped,
            "bad_crc": self.bad_crc,
            "stale_tick": self.stale_tick,
            "malformed": self.malformed,
        }


class G1Backend:
    """The Unitree G1 (29-DoF) behind the `Backend` protocol.

    Args:
        config: domain, interface, expected robot type, timeouts.
    """

    def __init__(self, config: G1Config | None = None) -> None:
        self.config = cfg = config or G1Config()
        cfg.validate("g1")
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._caps = Capabilities(
            name="g1",
            has_wrench=cfg.has_wrench,
            is_simulated=cfg.expected_mode_machine == 0,
            supports_lockstep=False,
            reports_temperature=True,
            reports_battery=False,  # the BMS is not in LowState
        )
        self._p: Participant | None = None
        self._reader: Reader | None = None
        self._writer: Writer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._first = threading.Event()
        self._latest: tuple[np.void, float] | None = None
        """(frame in the C layout, monotonic receipt time [s]): swapped atomically by the thread."""
        self._converted: tuple[object, RobotState] | None = None
        self._last_tick = -1
        self._received = self._accepted = self._bad_crc = self._stale = self._malformed = 0
        self._remote_raw = bytes(40)
        self._remote_listeners: list[Callable[[RemoteState], None]] = []
        self._foreign: list[uuid.UUID] = []
        self._error: BackendError | None = None
        self._cmd = np.zeros(1, dtype=LOWCMD.dtype)
        self.remote: RemoteState = RemoteState(0)
        """Latest remote sample."""
        self.mode_machine: int | None = None
        """Robot type reported by LowState (None before the first frame)."""
        self.commands_sent = 0

    # -- protocol ------------------------------------------------------------------------
    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    def open(self) -> None:
        """Join DDS, wait for state, check the robot type and that nobody else commands it.

        Raises:
            NoStateError, ModeMachineError, ForeignWriterError: refused; nothing was sent.
        """
        if self._lifecycle is not Lifecycle.UNCONFIGURED:
            raise BackendError(f"g1: open() in state {self._lifecycle.value}; expected unconfigured")
        cfg = self.config
        try:
            p = self._p = participant(cfg)
            self._reader = lowstate_reader(p, 16)
            self._writer = lowcmd_writer(p)
            self._own_writer = self._writer.get_guid()
            self._stop.clear()
            self._thread = threading.Thread(target=self._receive, name="g1-lowstate", daemon=True)
            self._thread.start()
            if not self._first.wait(cfg.connect_timeout_s):
                raise NoStateError(
                    f"g1: no {LOWSTATE_TOPIC} received on {cfg.where} within {cfg.connect_timeout_s:g} s "
                    f"({self._counts_text()}); is the robot on, in debug mode and on this network? "
                    f"(keys 'g1.network_interface', 'g1.domain_id', 'g1.connect_timeout_s')"
                )
            mm = self.mode_machine
            if mm != cfg.expected_mode_machine:
                raise ModeMachineError(
                    f"g1: wrong robot type on {cfg.where}: key 'g1.expected_mode_machine' expects "
                    f"{mode_machine_name(cfg.expected_mode_machine)}, LowState reports "
                    f"{mode_machine_name(mm if mm is not None else -1)}; refusing to start"
                )
            time.sleep(cfg.discovery_wait_s)
            self._check_writers()
            if self._error is not None:
                raise self._error
        except BackendError:
            self._shutdown(Lifecycle.ERROR)
            raise
        self._lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        if self._lifecycle is not Lifecycle.INACTIVE:
            raise BackendError(f"g1: activate() in state {self._lifecycle.value}; expected inactive")
        self._raise_if_failed()
        self._lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE

    def read(self) -> RobotState:
        """The newest valid state (the same object while nothing new arrived).

        Raises:
            BackendError: not open, or another rt/lowcmd writer appeared.
        """
        if self._lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.CLOSED):
            raise BackendError(f"g1: read() in state {self._lifecycle.value}; open() first")
        self._raise_if_failed()
        latest = self._latest
        if latest is None:
            raise NoStateError(f"g1: no state received on {self.config.where}")
        conv = self._converted
        if conv is not None and conv[0] is latest:
            return conv[1]
        state = to_robot_state(*latest)
        self._converted = (latest, state)
        return state

    def write(self, command: JointCommand) -> None:
        """Publish `command` on rt/lowcmd (slots 29..34 disabled).

        Raises:
            BackendError: not ACTIVE, or a non-finite command (never sent).
        """
        if self._lifecycle is not Lifecycle.ACTIVE:
            raise BackendError(f"g1: write() refused in state {self._lifecycle.value}; activate() first")
        if not command.is_finite():
            raise BackendError("g1: refusing to send a non-finite command")
        assert self._writer is not None
        mm = self.mode_machine
        assert mm is not None
        msg = self._cmd[0]
        msg["mode_pr"] = MODE_PR
        msg["mode_machine"] = mm
        m = msg["motor_cmd"]
        m["mode"][:NUM_JOINTS] = command.enable
        m["q"][:NUM_JOINTS] = command.q
        m["dq"][:NUM_JOINTS] = command.dq
        m["tau"][:NUM_JOINTS] = command.tau_ff
        m["kp"][:NUM_JOINTS] = command.kp
        m["kd"][:NUM_JOINTS] = command.kd
        msg["crc"] = message_crc(self._cmd.view(np.uint8))
        write_raw(self._writer, LOWCMD.encode(self._cmd))
        self.commands_sent += 1

    def close(self) -> None:
        if self._lifecycle is not Lifecycle.CLOSED:
            self._shutdown(Lifecycle.CLOSED)

    # -- G1 specifics ----------------------------------------------------------------------
    @property
    def frames(self) -> FrameCounts:
        """Counts of received, accepted and dropped frames."""
        return FrameCounts(self._received, self._accepted, self._bad_crc, self._stale, self._malformed)

    def add_remote_listener(self, listener: Callable[[RemoteState], None]) -> None:
        """Call `listener(remote)` from the receive thread whenever the remote bytes change."""
        self._remote_listeners.append(listener)

    def attach_estop(self, trigger: Callable[[str], None]) -> RemoteEStop | None:
        """Engage `trigger` (e.g. `EStop.trigger`) on a press of `remote_estop_buttons`."""
        if not self.config.remote_estop_buttons:
            return None
        estop = RemoteEStop(trigger, self.config.remote_estop_buttons)
        self.add_remote_listener(estop)
        return estop

    def wait_for_state(self, timeout: float) -> bool:
        """True once a valid state arrived (within `timeout` [s])."""
        return self._first.wait(timeout)

    # -- internals -------------------------------------------------------------------------
    def _counts_text(self) -> str:
        c = self.frames
        return f"{c.received} frames received, {c.bad_crc} bad CRC, {c.malformed} malformed"

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise self._error

    def _check_writers(self) -> None:
        assert self._p is not None
        others = [(w, p) for w, p in self._p.lowcmd_writers() if w != self._own_writer]
        if others and self._error is None:
            where = ", ".join(
                f"writer {w} ({'this process' if p == self._p.guid else 'participant ' + str(p)})" for w, p in others
            )
            self._error = ForeignWriterError(
                f"g1: another {LOWCMD_TOPIC} writer on {self.config.where}: {where}; two programs must never "
                "command the motors at once: stop the other one (Unitree apps, another shs-run, a bridge client)"
            )

    def _receive(self) -> None:
        reader = self._reader
        assert reader is not None
        assert self._p is not None
        ws = WaitSet(self._p.dp)
        cond = ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        ws.attach(cond)
        period = self.config.writer_check_period_s
        next_check = time.monotonic() + period
        try:
            while not self._stop.is_set():
                ws.wait(duration(milliseconds=20))
                for data in take_raw(reader, 16):
                    self._on_sample(data)
                now = time.monotonic()
                if now >= next_check and self._first.is_set():
                    next_check = now + period
                    self._check_writers()
        finally:
            ws.detach(cond)
            delete(cond)
            delete(ws)

    def _on_sample(self, data: bytes) -> None:
        stamp = time.monotonic()
        self._received += 1
        try:
            c = LOWSTATE.decode_c(data)
        except ValueError:
            self._malformed += 1
            return
        msg = c.view(LOWSTATE_DTYPE)[0]
        if int(msg["crc"]) != message_crc(c):
            self._bad_crc += 1
            return
        tick = int(msg["tick"])
        if tick <= self._last_tick:
            self._stale += 1
            return
        mm = int(msg["mode_machine"])
        if self._first.is_set() and mm != self.mode_machine and self._error is None:
            self._error = ModeMachineError(
                f"g1: the robot type changed on {self.config.where}: LowState reported "
                f"{mode_machine_name(self.mode_machine or 0)}, now {mode_machine_name(mm)}"
            )
            return
        self._last_tick = tick
        self._accepted += 1
        self.mode_machine = mm
        self._latest = (msg, stamp)
        self._first.set()
        raw = bytes(msg["wireless_remote"])
        if raw != self._remote_raw:
            self._remote_raw = raw
            self.remote = remote = decode_remote(raw)
            for listener in self._remote_listeners:
                listener(remote)

    def _shutdown(self, final: Lifecycle) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        delete(self._writer)
        delete(self._reader)
        self._writer = self._reader = None
        self._lifecycle = final


def to_robot_state(msg: np.void, stamp: float) -> RobotState:
    """A LowState frame (C layout) -> `RobotState` (motor order 0..28, SI units)."""
    ms = msg["motor_state"]
    imu = msg["imu_state"]
    n = NUM_JOINTS
    return RobotState(
        stamp=stamp,
        tick=int(msg["tick"]),
        q=ms["q"][:n],
        dq=ms["dq"][:n],
        tau_est=ms["tau_est"][:n],
        temperature=ms["temperature"][:n],
        imu_quat=imu["quaternion"],
        imu_gyro=imu["gyroscope"],
        imu_acc=imu["accelerometer"],
        motor_error=ms["motorstate"][:n],
    )
