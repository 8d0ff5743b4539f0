"""Where the dashboard's `(channel, message)` stream comes from: a recording, or live Zenoh.

- `McapRecording`: a recording of `shs-run --record` (docs/recording.md), read front to back by
  `hal.replay.recording.MessageStream`, so a recording cut short by a crash is read up to its
  last complete record (and said so). Its run metadata and configuration say the working side,
  the backend and, for the sim, the scene and where the robot stood.
- `ZenohSubscription`: subscribes `shs/<robot_id>/**` on the endpoint given, as a Zenoh peer that
  listens on nothing (multicast scouting off) and declares no publisher: it can not affect the
  robot. Zenoh's callback only appends the payload to a bounded queue (dropping the
  oldest when full, counted); the dashboard's own thread decodes and logs.
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hal.errors import ConfigError
from hal.record.schema import CHANNELS, loads
from hal.replay.recording import MessageStream, RecordingHeader, read_header
from hal.zenoh_config import parse_endpoint, session_config

Message = tuple[str, dict[str, Any]]
"""One record message: (channel name, decoded message)."""


class McapRecording:
    """A recording (`shs-run --record`), read once in file order through `hal.replay.recording`.

    The header (run metadata and configuration) is read when the object is made, so a file that
    is not an SHS recording is refused before any viewer starts.

    Raises:
        ConfigError: the file is missing, not an MCAP file, or not an SHS recording of this
            schema (naming the file and the key).
    """

    def __init__(self, path: Path) -> None:
        if not path.exists():
            raise ConfigError("recording does not exist", source=str(path), key="--recording")
        if not path.is_file():
            raise ConfigError("recording is not a regular file", source=str(path), key="--recording")
        self.path = path
        self.header: RecordingHeader = read_header(path)
        self.malformed = 0
        """Messages that did not decode."""
        self.truncated: str | None = None
        """Why reading stopped before the end of the file (a killed run), if it did."""

    def messages(self) -> Iterator[Message]:
        """The record's messages in file order (the order they were written)."""
        stream = MessageStream(self.path)
        for channel, _tick, _log_time, data in stream:
            try:
                yield channel, loads(data, source=f"{self.path}:{channel}")
            except ConfigError:
                self.malformed += 1
        if not stream.stop.complete:
            self.truncated = stream.stop.reason


def check_robot_id(robot_id: str) -> str:
    """A robot id for `shs/<robot_id>/**`: one key chunk without wildcards, or "*".

    Raises:
        ConfigError: naming `--robot-id`.
    """
    bad = not robot_id or "/" in robot_id or any(c in robot_id for c in "?#$") or (robot_id != "*" and "*" in robot_id)
    if bad or len(robot_id) > 128:
        raise ConfigError(
            "bad robot id",
            source="argument",
            key="--robot-id",
            expected="a name without '/', '*', '?', '#' or '$' (or '*' for any)",
            found=robot_id,
        )
    return robot_id


class ZenohSubscription:
    """Live record messages from `shs/<robot_id>/**` (a subscriber only, see the module docstring).

    Args:
        endpoint: where the runtime's telemetry listens, `tcp/<host>:<port>` (e.g. tcp/127.0.0.1:7447).
        robot_id: the robot's id, or "*" for the first robot heard (later ones are ignored).
        maxlen: queue bound; older payloads are dropped (counted in `dropped`) when full.
    """

    def __init__(self, endpoint: str, robot_id: str = "*", maxlen: int = 20_000) -> None:
        self.endpoint = str(parse_endpoint(endpoint, key="--connect"))
        self.robot_id = check_robot_id(robot_id)
        self.key = f"shs/{robot_id}/**"
        self._queue: collections.deque[tuple[str, bytes, float]] = collections.deque()
        self._maxlen = maxlen
        self._cv = threading.Condition()
        self.received = 0
        self.dropped = 0
        self.ignored = 0
        """Messages of another robot id, or of an unknown channel."""
        self.malformed = 0
        self.heard: str | None = None
        """The robot id the messages come from (the first one heard with robot_id "*")."""
        self._session: Any = None
        self._subscriber: Any = None

    def open(self) -> None:
        """Open the Zenoh session and declare the subscriber (never a publisher).

        Raises:
            ConfigError: the session could not be opened (the endpoint is named).
        """
        import zenoh

        # The runtime's locked-down session (no scouting, no gossip, no admin space), as a peer
        # that listens on nothing: unlike a client it opens while the runtime is not up yet and
        # keeps retrying the endpoint in the background (and after the runtime restarts).
        zc = zenoh.Config.from_json5(json.dumps(session_config(mode="peer", connect=[self.endpoint], max_sessions=2)))
        zc.insert_json5("connect/timeout_ms", "500")
        zc.insert_json5(
            "connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2})
        )
        zc.insert_json5("connect/exit_on_failure", "false")
        try:
            self._session = zenoh.open(zc)
            self._subscriber = self._session.declare_subscriber(self.key, self._on_sample)
        except zenoh.ZError as exc:
            raise ConfigError(f"cannot open the Zenoh session: {exc}", source=self.endpoint, key="--connect") from exc

    def _on_sample(self, sample: Any) -> None:
        # Zenoh's thread: copy the payload out and return; never block, never decode here.
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.time())
        with self._cv:
            if len(self._queue) >= self._maxlen:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            self.received += 1
            self._cv.notify()

    def get(self, timeout: float) -> tuple[Message, float] | None:
        """The next message and its receive time [s since the epoch], or None after `timeout` [s]."""
        deadline = time.monotonic() + timeout
        while True:
            with self._cv:
                while not self._queue:
                    left = deadline - time.monotonic()
                    if (left <= 0 or not self._cv.wait(left)) and not self._queue:
                        return None
                key, payload, wall = self._queue.popleft()
            msg = self._decode(key, payload)
            if msg is not None:
                return msg, wall

    def _decode(self, key: str, payload: bytes) -> Message | None:
        parts = key.split("/")
        if len(parts) != 3 or parts[0] != "shs" or parts[2] not in CHANNELS:
            self.ignored += 1
            return None
        rid, channel = parts[1], parts[2]
        if self.heard is None:
            self.heard = rid
        elif rid != self.heard:
            self.ignored += 1
            return None
        try:
            return channel, loads(payload, source=key)
        except ConfigError:
            self.malformed += 1
            return None

    @property
    def pending(self) -> int:
        return len(self._queue)

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
        if self._session is not None:
            self._session.close()
            self._session = None
