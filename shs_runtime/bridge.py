"""A sim bridge: the MuJoCo G1 (`hal.sim`) in real time, behind the robot's DDS topics.

    shs-sim-bridge --network-interface lo --domain-id 1

It publishes `rt/lowstate` every sim tick (500 Hz by default) with a valid CRC and the sim's
`mode_machine` (0 unless told otherwise), and applies the newest valid `rt/lowcmd` (CRC checked,
PR mode) through `SimBackend.write`. Until the first command arrives the physics is frozen at
the initial pose (the robot hanging in its gantry; `--start passive` lets it fall instead), while
the tick keeps advancing. This is what the G1 backend's hardware-in-the-loop tests talk to.

Test control on stdin, one command a line: `remote BUTTON...` (press those buttons; `remote`
alone releases), `corrupt N` (the next N frames carry a wrong CRC; -1 forever, 0 stops),
`rogue` (create a second rt/lowcmd writer now), `quit`. It prints `ready` once its DDS entities
exist, and its counts on exit.
"""

from __future__ import annotations

import argparse
import contextlib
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
from hal.g1.config import G1Config
from hal.g1.crc import message_crc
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
    participant,
    take_raw,
    write_raw,
)
from hal.robot.description import NUM_JOINTS
from hal.schema import MaxLen, Range, arg_type
from hal.sim.backend import SimBackend, SimConfig
from hal.types import JointCommand, RobotState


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


@dataclass
class BridgeStats:
    frames_published: int = 0
    commands_applied: int = 0
    commands_bad_crc: int = 0
    commands_rejected: int = 0
    """Commands with mode_pr != 0 or a malformed sample."""
    late_ticks: int = 0
    """Ticks that started later than one period behind schedule."""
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
        self._p: Participant | None = None

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> BridgeStats:
        cfg = self.config
        sim = SimBackend(SimConfig(pd_period=cfg.period, initial_pose=cfg.initial_pose))
        sim.open()
        sim.activate()
        p = participant(G1Config(domain_id=cfg.domain_id, network_interface=cfg.network_interface))
        writer = lowstate_writer(p)
        reader = lowcmd_reader(p, 4)
        self._p = p
        self._rogue = _rogue_writer(p) if cfg.rogue_lowcmd_writer else None
        lines: queue.Queue[str] = queue.Queue()
        if self.control is not None:
            threading.Thread(target=_read_lines, args=(self.control, lines), name="bridge-stdin", daemon=True).start()
        print("ready", flush=True)
        period_ms = round(cfg.period * 1000)
        tick = 0
        started = cfg.start == "passive"
        t_end = math.inf if cfg.duration is None else time.perf_counter() + cfg.duration
        next_t = time.perf_counter()
        try:
            while not self._stop.is_set() and time.perf_counter() < t_end:
                while not lines.empty():
                    self._control(lines.get_nowait())
                cmd = self._take_command(reader)
                if cmd is not None:
                    sim.write(cmd)
                    started = True
                if started:
                    sim.advance(cfg.period)
                tick += period_ms
                msg = lowstate_from(sim.read(), tick=tick, mode_machine=cfg.mode_machine, remote=self._remote)
                crc = message_crc(msg.view(np.uint8))
                if self._corrupt:
                    crc ^= 0x1
                    self._corrupt -= 1 if self._corrupt > 0 else 0
                msg[0]["crc"] = crc
                write_raw(writer, LOWSTATE.encode(msg))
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
            delete(self._rogue)
            delete(reader)
            delete(writer)
            sim.close()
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
        self.stats.commands_applied += 1
        return command_from(newest)

    def _control(self, line: str) -> None:
        words = line.split()
        if not words:
            return
        if words[0] == "quit":
            self._stop.set()
        elif words[0] == "remote":
            self._remote = encode_remote(words[1:])
        elif words[0] == "rogue":
            if self._rogue is None and self._p is not None:
                self._rogue = _rogue_writer(self._p)
        elif words[0] == "corrupt" and len(words) == 2:
            self._corrupt = int(words[1])
        else:
            print(f"bridge: unknown control '{line.strip()}'", file=sys.stderr, flush=True)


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
    p.add_argument("--mode-machine", type=arg_type(BridgeConfig, "mode_machine"), default=0,
                   help="robot type reported in LowState (default 0: sim)")
    p.add_argument("--rate", type=float, default=500.0, help="LowState rate = sim tick rate [Hz] (default 500)")
    p.add_argument("--start", choices=("freeze", "passive"), default="freeze", help="before the first command")
    p.add_argument("--initial-pose", choices=("stand", "arms_down"), default="arms_down")
    p.add_argument("--rogue-lowcmd-writer", action="store_true", help="also write rt/lowcmd (tests)")
    p.add_argument("--duration", type=arg_type(BridgeConfig, "duration"), help="stop after this long [s]")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    period_ms = 1000.0 / a.rate if math.isfinite(a.rate) and a.rate > 0 else math.nan
    if not (1 <= period_ms <= 50 and abs(period_ms - round(period_ms)) < 1e-9):  # the sim ticks in whole ms
        parser.error(f"argument --rate: expected 20..1000 Hz with a whole-millisecond period (500, 250, 200...), "
                     f"found {a.rate:g}")
    cfg = BridgeConfig(
        domain_id=a.domain_id, network_interface=a.network_interface, mode_machine=a.mode_machine,
        period=1.0 / a.rate, start=a.start, initial_pose=a.initial_pose,
        rogue_lowcmd_writer=a.rogue_lowcmd_writer, duration=a.duration,
    )  # fmt: skip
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
