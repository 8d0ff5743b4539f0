"""A `TickRecord` as the channel messages of `hal.record.schema` (shared by telemetry and recording).

`RecordEncoder` keeps the little state the rates need (the 10 Hz channels, the safety
channel's change detection), so the Zenoh publisher and the MCAP writer each own one and give
the same messages for the same records.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

from hal.record.schema import encode_command, encode_state, encode_targets, encode_task, plain
from hal.sim.truth import SimTruth
from shs_runtime.sinks import ControlSample, TickRecord

SLOW_EVERY_TICKS = 20
"""The 10 Hz channels (timing, truth, the safety heartbeat) go out every this many PD ticks."""


class RecordEncoder:
    """Turns each `TickRecord` into `(channel, message)` pairs, in a fixed order."""

    def __init__(self, slow_every_ticks: int = SLOW_EVERY_TICKS) -> None:
        self.slow_every = slow_every_ticks
        self._last_safety: tuple[str, str, float] | None = None

    def encode(self, record: TickRecord, truth: SimTruth | None = None) -> Iterator[tuple[str, dict[str, Any]]]:
        tick, t = record.tick, record.t
        yield "state", encode_state(tick, t, record.state, record.frame_ok)
        if record.command is not None:
            yield "command", encode_command(tick, t, record.mode, record.command)
        if record.control is not None:
            yield "control", encode_control(tick, t, record.control, record.extras)
        slow = tick % self.slow_every == 0
        safety = (record.mode, record.safety_level, record.derate)
        if record.events or safety != self._last_safety or slow:
            self._last_safety = safety
            yield "safety", {
                "tick": tick,
                "t": t,
                "mode": record.mode,
                "level": record.safety_level,
                "derate": record.derate,
                "events": [e.as_dict() for e in record.events],
            }
        if slow:
            yield "timing", {"tick": tick, "t": t, "compute_us": record.compute_s * 1e6}
            if truth is not None:
                yield "truth", encode_truth(tick, t, truth)


def encode_control(tick: int, t: float, control: ControlSample, extras: Mapping[str, Any] | None) -> dict[str, Any]:
    """The `control` message of a tick where a controller produced new targets."""
    task = control.task
    return {
        "tick": tick,
        "t": t,
        "controller": control.controller,
        "submitted_tick": control.submitted_tick,
        "task": None if task is None else encode_task(task.t, task.p_hand_H, task.force, task.normal_H),
        "targets": encode_targets(control.targets),
        "extras": None if extras is None else plain(extras),
    }


def encode_truth(tick: int, t: float, truth: SimTruth) -> dict[str, Any]:
    return {
        "tick": tick,
        "t": t,
        "sim_time": truth.time,
        "base_pos": plain(truth.base_pos),
        "base_quat": plain(truth.base_quat),
        "com": plain(truth.com),
        "zmp": plain(truth.zmp),
        "foot_force": plain(truth.foot_force),
        "foot_pos": plain(truth.foot_pos),
        "hand_force": plain(truth.hand_force),
        "hand_contact": dict(truth.hand_contact),
        "palm_pos": plain(truth.palm_pos),
    }
