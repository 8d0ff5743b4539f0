"""E-stop inputs: the keyboard of `shs-run` and a Zenoh control message (off by default).

Both only call `EStop.trigger(source)` from their own thread; the supervisor latches damping at
the next PD tick, and only an operator reset releases it. (The G1 remote's buttons arrive in
`LowState.wireless_remote`; its e-stop is `hal.g1.remote.RemoteEStop`, attached with
`G1Backend.attach_estop(estop.trigger)`, which calls `trigger` from the backend's receive thread.)
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TextIO

from hal.schema import MaxLen, check_declared, require
from safety.supervisor import EStop

Endpoint = Annotated[str, MaxLen(256)]
"""A Zenoh endpoint, e.g. tcp/192.168.123.10:7447."""
MAX_ENDPOINTS = 16
"""Most endpoints a Zenoh session is given to connect to or listen on."""


@dataclass(frozen=True, kw_only=True)
class ZenohEStopConfig:
    """The Zenoh e-stop subscriber: any sample on `key` engages the e-stop."""

    enabled: bool = False
    """Off by default: the runtime opens no network session unless asked to."""
    key: Annotated[str, MaxLen(256)] = "shs/control/estop"
    """Key expression to subscribe to."""
    mode: Literal["peer", "client"] = "peer"
    connect: Annotated[tuple[Endpoint, ...], MaxLen(MAX_ENDPOINTS)] = ()
    """Endpoints to connect to, e.g. tcp/192.168.123.10:7447."""
    listen: Annotated[tuple[Endpoint, ...], MaxLen(MAX_ENDPOINTS)] = ()
    """Endpoints to listen on, e.g. tcp/0.0.0.0:7447."""
    multicast_scouting: bool = True
    """Discover peers by UDP multicast (disable for loopback tests and locked-down networks)."""

    def validate(self, source: str) -> None:
        check_declared(self, source)  # also built from command-line flags (`shs-run --zenoh-connect`)
        require(
            bool(self.key.strip("/")), "must be a non-empty key expression", source=source, key="key", found=self.key
        )


@dataclass(frozen=True, kw_only=True)
class EStopConfig:
    """E-stop inputs of `shs-run`."""

    keyboard: bool = True
    """Read the terminal (only when stdin is a tty): Enter, space or 'e' + Enter -> e-stop."""
    zenoh: ZenohEStopConfig = field(default_factory=ZenohEStopConfig)


class KeyboardEStop:
    """Reads lines from a terminal on a daemon thread.

    'r' + Enter requests an operator reset, 'q' + Enter ends the run (through damping); any
    other line (Enter, space, 'e') is an e-stop: when in doubt, stop.

    Args:
        estop: the latch to trigger.
        stream: where lines come from (stdin).
        on_reset: called for 'r'.
        on_quit: called for 'q'.
        require_tty: do nothing unless `stream` is a terminal (no e-stop from a pipe or a file).
    """

    def __init__(
        self,
        estop: EStop,
        *,
        stream: TextIO | None = None,
        on_reset: Callable[[], None] | None = None,
        on_quit: Callable[[], None] | None = None,
        require_tty: bool = True,
    ) -> None:
        self.estop = estop
        self.stream = stream if stream is not None else sys.stdin
        self.on_reset = on_reset
        self.on_quit = on_quit
        self.require_tty = require_tty
        self._thread: threading.Thread | None = None
        self._stopped = threading.Event()

    def start(self) -> bool:
        """Start reading; False (and nothing started) when the stream is not a terminal."""
        if self.require_tty and not (hasattr(self.stream, "isatty") and self.stream.isatty()):
            return False
        self._thread = threading.Thread(target=self._read, name="estop-keyboard", daemon=True)
        self._thread.start()
        return True

    def _read(self) -> None:
        while not self._stopped.is_set():
            line = self.stream.readline()
            if not line or self._stopped.is_set():  # EOF, or stopped while blocked
                return
            key = line.strip().lower()
            if key == "r" and self.on_reset is not None:
                self.on_reset()
            elif key == "q" and self.on_quit is not None:
                self.on_quit()
            else:
                self.estop.trigger("keyboard")

    def stop(self) -> None:
        """Stop acting on input (a thread blocked in readline stays behind as a daemon)."""
        self._stopped.set()


class ZenohEStop:
    """Subscribes to the e-stop key; every sample engages the e-stop (payload logged in the source).

    Args:
        estop: the latch to trigger.
        config: session and key settings.
    """

    def __init__(self, estop: EStop, config: ZenohEStopConfig) -> None:
        self.estop = estop
        self.config = config
        self.received = 0
        self._session: Any = None
        self._subscriber: Any = None

    def start(self) -> None:
        import json

        import zenoh

        c = self.config
        zc = zenoh.Config()
        zc.insert_json5("mode", json.dumps(c.mode))
        zc.insert_json5("connect/endpoints", json.dumps(list(c.connect)))
        zc.insert_json5("listen/endpoints", json.dumps(list(c.listen)))
        zc.insert_json5("scouting/multicast/enabled", json.dumps(c.multicast_scouting))
        self._session = zenoh.open(zc)
        self._subscriber = self._session.declare_subscriber(c.key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        self.received += 1
        try:
            text = sample.payload.to_string()[:80]
        except (UnicodeDecodeError, AttributeError):  # a binary payload still stops the robot
            text = "<binary>"
        self.estop.trigger(f"zenoh {self.config.key}: {text}" if text else f"zenoh {self.config.key}")

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
        if self._session is not None:
            self._session.close()
            self._session = None
