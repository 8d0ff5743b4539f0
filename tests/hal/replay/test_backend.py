"""The replay backend: lifecycle, lockstep advance through the recorded ticks, the end."""

from __future__ import annotations

import dataclasses

import pytest

from hal.backend import Backend, Lifecycle, LockstepBackend
from hal.errors import BackendError
from hal.replay.backend import ReplayBackend
from hal.types import JointCommand
from shs_runtime.telemetry.recorder import McapRecorder

from .conftest import TICKS, run_info


def test_capabilities_and_protocols(recording):
    b = ReplayBackend(recording)
    assert isinstance(b, Backend) and isinstance(b, LockstepBackend)
    caps = b.capabilities
    assert (caps.name, caps.is_simulated, caps.supports_lockstep, caps.has_wrench) == ("replay", True, True, True)


def test_lifecycle(recording):
    b = ReplayBackend(recording)
    with pytest.raises(BackendError):
        b.read()
    b.open()
    assert b.lifecycle is Lifecycle.INACTIVE
    with pytest.raises(BackendError):
        b.write(JointCommand.passive())
    b.activate()
    b.write(JointCommand.passive())
    assert b.writes == 1 and b.last_command is not None
    b.close()
    assert b.lifecycle is Lifecycle.CLOSED
    with pytest.raises(BackendError):
        b.read()


def test_advance_walks_the_recorded_ticks_and_ends_once(recording, records):
    b = ReplayBackend(recording)
    ended = []
    b.on_end = lambda: ended.append(b.current.tick if b.current else None)
    b.open()
    for k in range(TICKS):
        assert b.read().tick == records[k].state.tick and b.current is not None and b.current.tick == k
        rec = b.recorded_at(k)
        assert rec is not None and rec.mode == records[k].mode
        assert rec.command is not None and rec.command.q.tobytes() == records[k].command.q.tobytes()
        b.advance(0.005)
    assert ended == [TICKS - 1] and b.ended and b.end_reason == "end of the recording"
    b.advance(0.005)  # past the end: the last state again, no second call
    assert ended == [TICKS - 1] and b.read().tick == records[-1].state.tick


def test_a_gap_of_dropped_records_ends_the_replay_before_it(tmp_path, records):
    path = tmp_path / "gap.mcap"
    rec = McapRecorder(path, run_info())
    for r in records:
        if not 50 <= r.tick < 60:
            rec.publish(r)
    rec.close()
    assert rec.missing_ticks == 10
    b = ReplayBackend(path)
    b.open()
    b.advance(0.005 * 100)
    assert b.ended and b.current is not None and b.current.tick == 49
    assert b.end_reason is not None and "misses ticks 50..59" in b.end_reason


def test_no_wrench_recording(tmp_path, records):
    path = tmp_path / "nowrench.mcap"
    rec = McapRecorder(path, run_info(has_wrench=False))
    for r in records[:10]:
        rec.publish(dataclasses.replace(r, state=r.state.with_fields(wrench=None)))
    rec.close()
    b = ReplayBackend(path)
    b.open()
    assert b.capabilities.has_wrench is False and b.read().wrench is None
