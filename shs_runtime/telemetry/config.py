"""The `telemetry:` section of the run configuration (no Zenoh import: read even when it is off)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Any

from hal.schema import MaxLen, Range, check_declared, require
from hal.zenoh_config import EndpointList, check_endpoints, session_config

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the telemetry listens unless the operator names another endpoint: this machine only."""
ROBOT_ID_MAX = 64
TX_QUEUE_BATCHES = 16
"""Batches each subscriber's link may queue before a publisher drops (Zenoh's default 2 loses
messages as soon as a subscriber stalls for two sends; 16 is Zenoh's maximum)."""
_ROBOT_ID = re.compile(r"[A-Za-z0-9_-]+")


@dataclass(frozen=True, kw_only=True)
class TelemetryConfig:
    """Live telemetry on Zenoh (`shs-run --telemetry`): every channel of `hal.record.schema` under
    `shs/<robot_id>/<channel>`, published from a worker thread (`shs_runtime.sinks.AsyncSink`).

    The session only publishes: it declares no subscriber or queryable, so nothing received on
    it acts on the robot (the e-stop has its own session, `estop.zenoh`).
    """

    enabled: bool = False
    """Off by default: no Zenoh session (Zenoh is not even imported) unless asked for."""
    robot_id: Annotated[str, MaxLen(ROBOT_ID_MAX)] = "g1"
    """The `<robot_id>` of the key expressions: letters, digits, '_' and '-' only."""
    endpoints: EndpointList = (DEFAULT_ENDPOINT,)
    """Endpoints the telemetry session listens on, `tcp/<host>:<port>` (default: loopback only;
    subscribers connect here). Another one only when the operator names it."""
    connect: EndpointList = ()
    """Endpoints to connect to as well (e.g. a Zenoh router); none by default."""
    state_every_ticks: Annotated[int, Range(1, 200)] = 1
    """Publish `state` every this many PD ticks (1: 200 Hz) [ticks]."""
    command_every_ticks: Annotated[int, Range(1, 200)] = 1
    """Publish `command` every this many PD ticks (1: 200 Hz) [ticks]. The other channels go
    out at their own rates (control 50 Hz, safety on change and 10 Hz, timing and truth 10 Hz)."""
    max_sessions: Annotated[int, Range(1, 64)] = 8
    """Most subscribers (Zenoh sessions) connected at once."""
    express: bool = False
    """Send every message in a batch of its own. Off: Zenoh batches messages only under
    back-pressure, so a subscriber that stalls for a moment gets them late instead of losing them
    (express lost messages and had the higher p99 latency on a busy 2-core machine)."""
    queue_records: Annotated[int, Range(10, 20_000)] = 400
    """Records the loop may queue for the publisher thread before it drops the oldest (400: 2 s
    at 200 Hz) [records]."""

    @property
    def key_prefix(self) -> str:
        """`shs/<robot_id>`: subscribe to `shs/<robot_id>/**` for everything."""
        return f"shs/{self.robot_id}"

    def session_config(self) -> dict[str, Any]:
        """The session's Zenoh configuration: a peer listening on `endpoints` only, connecting to
        `connect` only, no scouting, no gossip, no admin space (`hal.zenoh_config`)."""
        doc = session_config(mode="peer", listen=self.endpoints, connect=self.connect, max_sessions=self.max_sessions)
        doc["transport"]["link"] = {"tx": {"queue": {"size": {"data": TX_QUEUE_BATCHES}}}}
        return doc

    def validate(self, source: str) -> None:
        check_declared(self, source)  # also built from command-line flags (`shs-run --telemetry-endpoint`)
        require(
            bool(_ROBOT_ID.fullmatch(self.robot_id)),
            "must be letters, digits, '_' or '-' (it is one chunk of a key expression)",
            source=source,
            key="robot_id",
            expected="e.g. g1 or g1-lab-2",
            found=self.robot_id,
        )
        check_endpoints(self.endpoints, source=source, key="endpoints")
        check_endpoints(self.connect, source=source, key="connect")
        require(
            bool(self.endpoints or self.connect),
            "telemetry needs an endpoint to listen on (or to connect to)",
            source=source,
            key="endpoints",
            expected=f"e.g. [{DEFAULT_ENDPOINT}]",
            found=[],
        )
