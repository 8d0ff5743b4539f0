"""E-stop inputs: the keyboard of `shs-run` and a Zenoh control message (off by default).

Both only call `EStop.trigger(source)` from their own thread; the supervisor latches damping at
the next PD tick, and only an operator reset releases it. (The G1 remote's buttons arrive in
`LowState.wireless_remote`; its e-stop is `hal.g1.remote.RemoteEStop`, attached with
`G1Backend.attach_estop(estop.trigger)`, which calls `trigger` from the backend's receive thread.)
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TextIO

from hal.errors import ConfigError
from hal.schema import MaxLen, check_declared, require
from hal.zenoh_config import EndpointList, check_endpoints, probe_listen, session_config
from safety.supervisor import EStop

DEFAULT_ESTOP_ENDPOINT = "tcp/127.0.0.1:7448"
"""Where the Zenoh e-stop listens unless told otherwise: this machine only (the telemetry is on 7447)."""
MAX_SESSIONS = 8
"""Most nodes connected to the e-stop session at once."""


@dataclass(frozen=True, kw_only=True)
class ZenohEStopConfig:
    """The Zenoh e-stop subscriber: any sample on `key` engages the e-stop.

    Only nodes that reach the session through its configured endpoints can send it anything:
    it listens on `listen`, connects to `connect` and nothing else (no multicast scouting, no
    gossip; `hal.zenoh_config.session_config`). Whoever can reach one of those endpoints can
    e-stop the robot, by design (a false e-stop damps the robot; a refused one could hurt).
    """

    enabled: bool = False
    """Off by default: the runtime opens no network session unless asked to."""
    key: Annotated[str, MaxLen(256)] = "shs/control/estop"
    """Key expression to subscribe to: one key, no wildcards."""
    mode: Literal["peer", "client"] = "peer"
    """peer: listens on `listen` (and connects to `connect`); client: connects to `connect` only
    (e.g. a router whose access control then decides who may e-stop)."""
    connect: EndpointList = ()
    """Endpoints to connect to, e.g. tcp/192.168.123.10:7447 (none by default)."""
    listen: EndpointList = (DEFAULT_ESTOP_ENDPOINT,)
    """Endpoints to listen on (default: loopback only). Name the robot's own address on the
    operators' network, e.g. tcp/192.168.123.164:7448, for an e-stop sent from another machine."""

    def session_config(self) -> dict[str, Any]:
        """The session's Zenoh configuration: listens on `listen` only, connects to `connect` only,
        no scouting, no gossip, no admin space (`hal.zenoh_config`)."""
        return session_config(mode=self.mode, listen=self.listen, connect=self.connect, max_sessions=MAX_SESSIONS)

    def validate(self, source: str) -> None:
        check_declared(self, source)  # also built from command-line flags (`shs-run --zenoh-connect`)
        require(
            bool(self.key.strip("/")), "must be a non-empty key expression", source=source, key="key", found=self.key
        )
        chunks = self.key.split("/")
        require(
            all(chunks) and not any(c in self.key for c in "*$#?") and not self.key.isspace(),
            "must be one key (no wildcards, no empty chunks, no '$', '#', '?')",
            source=source,
            key="key",
            expected="e.g. shs/control/estop",
            found=self.key,
        )
        check_endpoints(self.connect, source=source, key="connect")
        check_endpoints(self.listen, source=source, key="listen")
        if self.mode == "client":
            require(not self.listen, "a Zenoh client does not listen", source=source, key="listen",
                    expected="[] with mode client", found=list(self.listen))
        require(
            bool(self.listen or self.connect),
            "the Zenoh e-stop needs an endpoint to listen on or connect to",
            source=source,
            key="listen",
            expected=f"e.g. [{DEFAULT_ESTOP_ENDPOINT}]",
            found=[],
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

    The session is `hal.zenoh_config.session_config`: it listens only on `config.listen`,
    connects only to `config.connect`, never scouts and declares nothing but this one
    subscriber. Any payload stops the robot (an e-stop is never refused for its content).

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

    def start(self, *, source: str = "argument", keys: Mapping[str, str] | None = None) -> None:
        """Open the session and subscribe.

        Args:
            source: where the configuration came from (for errors).
            keys: how to name the config fields `listen` / `connect` in an error (e.g. the flag).

        Raises:
            ConfigError: an endpoint can not be used (port in use, not an address of this
                machine, refused by Zenoh), naming the key.
        """
        import zenoh

        c = self.config
        c.validate(source)
        names = {"listen": "listen", "connect": "connect", **(keys or {})}
        listen = check_endpoints(c.listen, source=source, key=names["listen"])
        for i, ep in enumerate(listen):
            probe_listen(ep, source=source, key=f"{names['listen']}[{i}]")
        try:
            self._session = zenoh.open(zenoh.Config.from_json5(json.dumps(c.session_config())))
        except zenoh.ZError as exc:
            raise ConfigError(
                f"cannot open the Zenoh e-stop session: {str(exc).split(' at ')[0]}",
                source=source,
                key=names["listen"] if c.listen else names["connect"],
            ) from None
        self._subscriber = self._session.declare_subscriber(c.key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        self.received += 1
        if self.estop.engaged:  # latched already: a flood must not grow the latch's source list
            return
        source = f"zenoh {self.config.key}"
        try:  # the payload only names the source; whatever it holds, the robot stops
            text = bytes(sample.payload.to_bytes()[:80]).decode("utf-8", "replace")
            if text:
                source += f": {text}" if text.isprintable() else ": <binary>"
        finally:
            self.estop.trigger(source)

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
        if self._session is not None:
            self._session.close()
            self._session = None
