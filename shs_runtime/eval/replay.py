"""Replay evaluation: each recomputed command against the one the recorded run wrote.

`ReplayCheck` is an inline sink and `shs_runtime.runner.Evaluator` for a run on the replay
backend (`hal.replay.backend.ReplayBackend`): at every tick it compares the runner's command
with the recorded command of the same tick, field by field and joint by joint (bit for bit:
the recording's floats are exact), and the runner's mode with the recorded mode. When the run
ends it contributes `summary.replay`::

    ticks, recorded_ticks, identical, max_abs_command_difference, first_difference_tick,
    first_difference_t, differing_ticks, fields, per_joint, mode_differences,
    first_mode_difference, truncated, end_reason, notes

`notes` says why a difference is expected when the replay can not be exact (a wall-clock
recording whose controller results arrived late, a changed controller, configuration or
bundle) and what the replay could not check.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hal.replay.backend import ReplayBackend
from hal.robot.description import RobotDescription, default_description
from hal.types import JOINT_ARRAYS, JointCommand
from shs_runtime.runner import RunSummary
from shs_runtime.sinks import TickRecord


@dataclass
class _JointDiff:
    max_abs: float = 0.0
    field: str = ""
    first_tick: int | None = None


@dataclass
class ReplayCheck:
    """Compares the replayed run with the recording, tick by tick.

    Args:
        backend: the replay backend of the run (its current recorded tick is the record's tick).
        notes: what the caller knows makes this replay differ (overrides, another controller...).
        desc: robot description (joint names of the per-joint report).
    """

    backend: ReplayBackend
    notes: list[str] = field(default_factory=list)
    desc: RobotDescription = field(default_factory=default_description)
    name: str = "replay"
    ticks: int = 0
    unmatched: int = 0
    """Replayed ticks without a recorded command to compare with."""
    differing_ticks: int = 0
    max_abs: float = 0.0
    first_difference_tick: int | None = None
    field_max: dict[str, float] = field(default_factory=lambda: dict.fromkeys(JOINT_ARRAYS, 0.0))
    enable_differences: int = 0
    mode_differences: int = 0
    first_mode_difference: dict[str, Any] | None = None
    late_results: int = 0
    """Recorded controller results used after their submitting tick (wall clock)."""
    first_late_tick: int | None = None
    _joints: dict[int, _JointDiff] = field(default_factory=dict)

    def publish(self, record: TickRecord) -> None:
        rec = self.backend.recorded_at(record.tick)
        if rec is None or rec.command is None or record.command is None:
            self.unmatched += 1
            return
        self.ticks += 1
        if rec.control_submitted_tick is not None and rec.control_submitted_tick != rec.tick:
            self.late_results += 1
            if self.first_late_tick is None:
                self.first_late_tick = rec.tick
        if rec.mode is not None and rec.mode != record.mode:
            self.mode_differences += 1
            if self.first_mode_difference is None:
                self.first_mode_difference = {"tick": record.tick, "recorded": rec.mode, "replayed": record.mode}
        self._compare(record.tick, record.command, rec.command)

    def _compare(self, tick: int, replayed: JointCommand, recorded: JointCommand) -> None:
        if replayed is recorded:
            return
        differs = False
        for name in JOINT_ARRAYS:
            a, b = getattr(replayed, name), getattr(recorded, name)
            if np.array_equal(a, b, equal_nan=True):
                continue
            differs = True
            with np.errstate(invalid="ignore"):
                d = np.abs(a - b)
            # NaN on one side only is an infinite difference; NaN on both is no difference.
            d = np.where(np.isnan(a) & np.isnan(b), 0.0, np.where(np.isnan(d), np.inf, d))
            self._joint_report(tick, name, d)
        if not np.array_equal(replayed.enable, recorded.enable):
            differs = True
            self.enable_differences += 1
            self._joint_report(tick, "enable", (replayed.enable != recorded.enable).astype(float))
        if differs:
            self.differing_ticks += 1
            if self.first_difference_tick is None:
                self.first_difference_tick = tick

    def _joint_report(self, tick: int, name: str, d: np.ndarray) -> None:
        m = float(d.max())
        if name != "enable":
            self.field_max[name] = max(self.field_max[name], m)
            self.max_abs = max(self.max_abs, m)
        for j in np.flatnonzero(d > 0):
            jd = self._joints.setdefault(int(j), _JointDiff())
            if jd.first_tick is None:
                jd.first_tick = tick
            if float(d[j]) > jd.max_abs or not jd.field:
                jd.max_abs, jd.field = float(d[j]), name

    def close(self) -> None:
        pass

    def report(self) -> dict[str, Any]:
        """The `summary.replay` document."""
        b = self.backend
        period = b.period
        stop = b.stop
        truncated = stop is not None and not stop.complete and b.ended
        notes = list(self.notes)
        if truncated and stop is not None:
            notes.append(f"truncated recording: replayed the {b.ticks_served} readable ticks ({stop.reason})")
        if b.end_reason and "misses ticks" in b.end_reason:
            notes.append(b.end_reason)
        if self.late_results:
            notes.append(
                f"{self.late_results} recorded controller results were used after the tick they were submitted "
                f"(first at tick {self.first_late_tick}): the recording ran on a wall clock, where a step that "
                "outlasts its wait is picked up a tick later; the lockstep replay uses every result in its "
                "submitting tick, so commands from there on can differ"
            )
        if self.unmatched:
            notes.append(f"{self.unmatched} replayed ticks had no recorded command to compare with")
        identical = self.differing_ticks == 0 and self.mode_differences == 0 and self.ticks > 0
        if not identical and self.ticks and not notes:
            notes.append(
                "unexplained difference: same controller and configuration as recorded; the first difference "
                f"is at tick {self.first_difference_tick} (report a bug with the recording)"
            )
        if b.operator_inputs:
            notes.append("repeated the recorded operator inputs at their ticks: " + ", ".join(
                f"{what} at tick {tick}" for what, tick in b.operator_inputs[:20])
                + (" ..." if len(b.operator_inputs) > 20 else ""))
        per_joint = {
            self.desc.joint_names[j]: {"max_abs": d.max_abs, "field": d.field, "first_tick": d.first_tick}
            for j, d in sorted(self._joints.items(), key=lambda kv: (-kv[1].max_abs, kv[0]))
        }
        first = self.first_difference_tick
        return {
            "recording": b.path,
            "ticks": self.ticks,
            "recorded_ticks": b.ticks_served,
            "identical": identical,
            "max_abs_command_difference": self.max_abs,
            "first_difference_tick": first,
            "first_difference_t": None if first is None else first * period,
            "differing_ticks": self.differing_ticks,
            "fields": {**self.field_max, "enable_ticks": self.enable_differences},
            "per_joint": per_joint,
            "mode_differences": self.mode_differences,
            "first_mode_difference": self.first_mode_difference,
            "truncated": truncated,
            "end_reason": b.end_reason,
            "writes_after_end": b.writes_after_end,
            "notes": notes,
        }

    def contribute(self, summary: RunSummary) -> None:
        summary.replay = self.report()
