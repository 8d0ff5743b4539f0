"""The base-velocity command over Zenoh: a joystick or planner node on the robot's own computer.

Off by default. When enabled, one Zenoh session listens on loopback endpoints only (this is,
beside the e-stop, the only input from outside the runtime that acts on the robot, so it never
leaves this machine: a non-loopback endpoint is refused) and subscribes to one key. A sample is
JSON, ``{"vx": 0.4, "vy": 0.0, "wz": 0.1}`` [m/s, m/s, rad/s] or ``[0.4, 0.0, 0.1]``; anything
else, or a value beyond `max`, is dropped and counted. With no valid sample for `timeout_s`
(wall time) the command is zero: a lost link makes a locomotion policy stand, not walk on.

    shs-run --backend sim --policy P --config run.yaml   # run.yaml: velocity_zenoh: {enabled: true}
    # another process on this machine, in a Zenoh session connected to tcp/127.0.0.1:7449:
    session.put("shs/control/velocity", '{"vx": 0.4, "vy": 0, "wz": 0}')
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np

from hal.errors import ConfigError
from hal.schema import MaxLen, Range, require
from hal.zenoh_config import EndpointList, check_endpoints, probe_listen, session_config
from policies.controller import TaskCommand

DEFAULT_VELOCITY_ENDPOINT = "tcp/127.0.0.1:7449"
MAX_PAYLOAD = 256
"""Largest sample read [bytes] (a command is ~40)."""


@dataclass(frozen=True, kw_only=True)
class ZenohVelocityConfig:
    """The Zenoh base-velocity command input."""

    enabled: bool = False
    """Off by default: the runtime opens no network session unless asked to."""
    key: Annotated[str, MaxLen(256)] = "shs/control/velocity"
    """Key expression to subscribe to: one key, no wildcards."""
    listen: EndpointList = (DEFAULT_VELOCITY_ENDPOINT,)
    """Loopback endpoints to listen on (others are refused)."""
    timeout_s: Annotated[float, Range(0.05, 10.0)] = 0.5
    """With no valid sample for this long (wall time) the command is zero [s]."""
    max: tuple[
        Annotated[float, Range(0.0, 3.0)], Annotated[float, Range(0.0, 3.0)], Annotated[float, Range(0.0, 3.0)]
    ] = (1.0, 0.5, 1.0)
    """Largest |vx| [m/s], |vy| [m/s], |wz| [rad/s] accepted; a sample beyond is dropped."""

    def validate(self, source: str) -> None:
        chunks = self.key.split("/")
        require(
            bool(self.key.strip("/")) and all(chunks) and not any(c in self.key for c in "*$#?"),
            "must be one key (no wildcards, no empty chunks, no '$', '#', '?')",
            source=source,
            key="key",
            expected="e.g. shs/control/velocity",
            found=self.key,
        )
        eps = check_endpoints(self.listen, source=source, key="listen")
        require(
            bool(eps),
            "needs an endpoint to listen on",
            source=source,
            key="listen",
            expected=f"e.g. [{DEFAULT_VELOCITY_ENDPOINT}]",
            found=[],
        )
        for i, ep in enumerate(eps):
            require(
                ep.is_loopback,
                "the velocity command is taken from this machine only",
                source=source,
                key=f"listen[{i}]",
                expected="a loopback endpoint, e.g. tcp/127.0.0.1:7449",
                found=str(ep),
            )


class ZenohVelocity:
    """Subscribes to the velocity key; `task(t)` is the latest valid command (zero when stale).

    Args:
        config: the key, endpoints, timeout and limits (validated).
        clock: wall time [s] (tests).
    """

    def __init__(self, config: ZenohVelocityConfig, clock: Any = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        self.received = 0
        self.rejected = 0
        self.last_rejection = ""
        self._latest: tuple[float, np.ndarray] | None = None  # (wall time, v): replaced whole, never mutated
        self._lock = threading.Lock()
        self._session: Any = None
        self._subscriber: Any = None
        self._zero = np.zeros(3)
        self._zero.setflags(write=False)
        self._max = np.array(config.max, dtype=float)

    def start(self, *, source: str = "velocity_zenoh") -> None:
        """Open the session on the loopback endpoints and subscribe.

        Raises:
            ConfigError: an endpoint can not be used (not loopback, port in use), naming the key.
        """
        import zenoh

        c = self.config
        c.validate(source)
        for i, ep in enumerate(check_endpoints(c.listen, source=source, key="listen")):
            probe_listen(ep, source=source, key=f"listen[{i}]")
        try:
            self._session = zenoh.open(
                zenoh.Config.from_json5(
                    json.dumps(session_config(mode="peer", listen=c.listen, connect=(), max_sessions=4))
                )
            )
        except zenoh.ZError as exc:
            raise ConfigError(
                f"cannot open the Zenoh velocity session: {str(exc).split(' at ')[0]}", source=source, key="listen"
            ) from None
        self._subscriber = self._session.declare_subscriber(c.key, self._on_sample)

    def accept(self, payload: bytes) -> bool:
        """Take one sample's payload; False (counted, the reason kept) when it is refused."""
        self.received += 1
        v = self._parse(payload)
        if isinstance(v, str):
            self.rejected += 1
            self.last_rejection = v
            return False
        v.setflags(write=False)
        with self._lock:
            self._latest = (float(self.clock()), v)
        return True

    def _parse(self, payload: bytes) -> np.ndarray | str:
        if len(payload) > MAX_PAYLOAD:
            return f"payload of {len(payload)} bytes (at most {MAX_PAYLOAD})"
        try:
            data = json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            return "not JSON"
        if isinstance(data, dict):
            if set(data) - {"vx", "vy", "wz"}:
                return f"unknown keys {sorted(set(data) - {'vx', 'vy', 'wz'})}"
            vals = [data.get(k, 0.0) for k in ("vx", "vy", "wz")]
        elif isinstance(data, list) and len(data) == 3:
            vals = data
        else:
            return 'expected {"vx": .., "vy": .., "wz": ..} or [vx, vy, wz]'
        if not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in vals):
            return "expected three finite numbers"
        v = np.array(vals, dtype=float)
        if np.any(np.abs(v) > self._max):
            return f"beyond the limits {list(self.config.max)}: {list(v)}"
        return v

    def _on_sample(self, sample: Any) -> None:
        self.accept(bytes(sample.payload.to_bytes()))

    def velocity(self) -> np.ndarray:
        """The command now: the latest valid sample, or zero when there is none or it is stale."""
        with self._lock:
            latest = self._latest
        if latest is None or self.clock() - latest[0] > self.config.timeout_s:
            return self._zero
        return latest[1]

    def task(self, t: float) -> TaskCommand:
        """A `shs_runtime.runner.TaskFn`: the command as a `TaskCommand`."""
        return TaskCommand(t=t, base_velocity=self.velocity())

    def stats(self) -> dict[str, Any]:
        return {
            "key": self.config.key,
            "received": self.received,
            "rejected": self.rejected,
            "last_rejection": self.last_rejection,
        }

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
        if self._session is not None:
            self._session.close()
            self._session = None
