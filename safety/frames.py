"""Frame validity: a state frame is used only if its robot tick advanced.

A repeated tick (no new frame, or a firmware that froze its counter) or a tick going backwards
(reordered or replayed frames) is dropped and counted; the loop keeps the last accepted frame,
which the `StaleState` watchdog then sees as not fresh: persistent drops end in damping. (A bad
CRC is the G1 backend's to detect: such a frame never becomes a `RobotState`, which shows here as
no new frame.)
"""

from __future__ import annotations

from dataclasses import dataclass

from hal.types import RobotState


@dataclass(slots=True)
class FrameStats:
    """Counts of what the gate saw."""

    accepted: int = 0
    no_new_frame: int = 0
    """The backend delivered the same frame again (nothing new arrived)."""
    repeated_tick: int = 0
    """A new frame carrying the tick of the last accepted one."""
    backwards: int = 0
    """A frame older than the last accepted one."""

    @property
    def dropped(self) -> int:
        return self.no_new_frame + self.repeated_tick + self.backwards

    def as_dict(self) -> dict[str, int]:
        return {
            "accepted": self.accepted,
            "dropped": self.dropped,
            "no_new_frame": self.no_new_frame,
            "repeated_tick": self.repeated_tick,
            "backwards": self.backwards,
        }


class FrameGate:
    """Accepts frames whose tick advanced; otherwise returns the last accepted frame."""

    def __init__(self) -> None:
        self.last: RobotState | None = None
        self.stats = FrameStats()

    def accept(self, frame: RobotState) -> tuple[RobotState, bool]:
        """(the frame to use, whether `frame` was accepted)."""
        last = self.last
        if last is None or frame.tick > last.tick:
            self.last = frame
            self.stats.accepted += 1
            return frame, True
        st = self.stats
        if frame is last:
            st.no_new_frame += 1
        elif frame.tick == last.tick:
            st.repeated_tick += 1
        else:
            st.backwards += 1
        return last, False
