"""Helpers of the telemetry tests: free loopback ports, subscriber sessions, a JSON Schema check.

Tests never use 7447 (or 7448): a robot or a developer's `shs-run --telemetry` may be running
on this machine. Each test takes a free port from the kernel (bind port 0 on 127.0.0.1).
"""

from __future__ import annotations

import collections
import json
import socket
import threading
import time
from typing import Any

import zenoh

from hal.zenoh_config import session_config


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def session(*, mode: str = "client", connect: tuple[str, ...] = (), listen: tuple[str, ...] = ()) -> zenoh.Session:
    """A test session with the same lock-down as the runtime's (no scouting, explicit endpoints)."""
    doc = session_config(mode=mode, listen=listen, connect=connect)  # type: ignore[arg-type]
    return zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))


class Collector:
    """Subscribes to `key` and keeps every sample: (channel, receive time [s, monotonic], message)."""

    def __init__(self, s: zenoh.Session, key: str) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, float, dict[str, Any]]] = []
        self.bad: list[str] = []
        self._sub = s.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        channel = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            msg = json.loads(bytes(sample.payload.to_bytes()))
        except ValueError as exc:
            self.bad.append(f"{sample.key_expr}: {exc}")
            return
        with self.lock:
            self.samples.append((channel, t, msg))

    def by_channel(self) -> dict[str, list[tuple[float, dict[str, Any]]]]:
        out: dict[str, list[tuple[float, dict[str, Any]]]] = collections.defaultdict(list)
        with self.lock:
            for channel, t, msg in self.samples:
                out[channel].append((t, msg))
        return dict(out)

    def close(self) -> None:
        self._sub.undeclare()


def wait_until(pred: Any, timeout: float, step: float = 0.01) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


_TYPES: dict[str, Any] = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "null": type(None),
    "integer": int,
    "number": (int, float),
}


def schema_errors(schema: dict[str, Any], value: Any, path: str = "$") -> list[str]:
    """What of `value` violates `schema` (the JSON Schema subset `hal.record.schema` uses:
    type, properties, required, items, minItems, maxItems, minimum)."""
    errors: list[str] = []
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        ok = any(
            isinstance(value, _TYPES[n]) and not (n in ("integer", "number") and isinstance(value, bool)) for n in names
        )
        if not ok:
            return [f"{path}: expected {names}, found {type(value).__name__}"]
    if isinstance(value, dict):
        errors += [f"{path}: missing {k!r}" for k in schema.get("required", []) if k not in value]
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                errors += schema_errors(sub, value[k], f"{path}.{k}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            errors.append(f"{path}: {len(value)} items < {schema['minItems']}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{path}: {len(value)} items > {schema['maxItems']}")
        if "items" in schema:
            for i, v in enumerate(value):
                errors += schema_errors(schema["items"], v, f"{path}[{i}]")
    if "minimum" in schema and isinstance(value, int | float) and value < schema["minimum"]:
        errors.append(f"{path}: {value} < {schema['minimum']}")
    return errors
