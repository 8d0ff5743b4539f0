"""The replay backend: plays a recording's states, tick by tick, in lockstep.

`read` returns the state the recorded run's loop accepted at the current tick; `advance(dt)`
moves to the next recorded tick (the runner's `SimClock` calls it once per PD tick, so the
replayed tick k reads recorded state k); `write` is recorded here, never sent anywhere. The
commands the original run wrote are available next to each state (`recorded_at`), so an
evaluator of the runner (`shs_runtime.eval.replay`) can compare them with the recomputed ones.

The file is streamed (one tick decoded at a time), so a replay needs no more memory for an hour
than for a minute. At the end of what is readable (the end of the run, a truncated file, or a
gap of dropped records) the backend keeps returning the last state and calls `on_end` once: the
caller stops the runner there.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from hal.backend import Capabilities, Lifecycle
from hal.errors import BackendError, ConfigError
from hal.record.schema import decode_command, decode_state, loads
from hal.replay.recording import MessageStream, RecordingHeader, Stop, read_header
from hal.types import JointCommand, RobotState

_TOPICS = ("state", "command", "control", "safety")
OPERATOR_INPUTS = ("estop", "reset", "activate")
"""Operator inputs a recording shows and a replay can repeat at the same tick: an e-stop (the
`estop` watchdog's event), an operator reset (an `operator` event: reset or reset refused), an
activation (the recorded mode went from hold to active in a run that did not activate by
itself: `runner.auto_activate` false in its configuration)."""


@dataclass(frozen=True, slots=True)
class RecordedTick:
    """One tick of the recorded run."""

    tick: int
    state: RobotState
    """The state the recorded loop accepted (the last accepted one when `frame_ok` is False)."""
    frame_ok: bool
    command: JointCommand | None
    """What the recorded run wrote (None when the tick's command message is not in the file)."""
    mode: str | None
    """The recorded runner mode."""
    control_submitted_tick: int | None
    """On ticks where the recorded controller produced targets: the tick of the state it used."""
    operator: tuple[str, ...] = ()
    """Operator inputs seen by the recorded loop at this tick (`OPERATOR_INPUTS`)."""


class ReplayBackend:
    """A recording behind the `Backend` and `LockstepBackend` protocols.

    Args:
        path: the recording (an MCAP file written by `shs-run --record`).
        header: its header, if the caller read it already (`hal.replay.recording.read_header`).

    Raises:
        ConfigError: not an MCAP file or not an SHS recording of this schema (from the header).
    """

    def __init__(self, path: str | Path, header: RecordingHeader | None = None) -> None:
        self.path = str(path)
        self.header = header or read_header(path)
        self.period = self.header.pd_period_s
        runner_cfg = self.header.run_config.get("runner")
        self._manual_activation = isinstance(runner_cfg, dict) and runner_cfg.get("auto_activate") is False
        self._caps = Capabilities(
            name="replay", has_wrench=self.header.has_wrench, is_simulated=True, supports_lockstep=True
        )
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._stream: MessageStream | None = None
        self._ticks: Iterator[RecordedTick] | None = None
        self._current: RecordedTick | None = None
        self._previous: RecordedTick | None = None
        self._next: RecordedTick | None = None
        self.on_end: Callable[[], None] | None = None
        """Called once when the replay has no further tick (the CLI stops the runner)."""
        self.on_operator: Callable[[str, int], None] | None = None
        """Called with (input, tick) when the replay reaches a tick whose recorded loop saw an
        operator input, before the runner reads that tick (the CLI repeats it on the runner)."""
        self.ended = False
        self.end_reason: str | None = None
        """Why the replay ended (end of the recording, truncated, a gap)."""
        self.ticks_served = 0
        """Recorded ticks handed to the runner (advanced to)."""
        self.writes = 0
        """Commands written (recorded here, sent nowhere)."""
        self.writes_after_end = 0
        """Of those, written after the last recorded tick (the runner's exit damping)."""
        self.last_command: JointCommand | None = None
        self.operator_inputs: list[tuple[str, int]] = []
        """Every recorded operator input reached so far, with its tick."""

    # -- protocol --------------------------------------------------------------------------
    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    def open(self) -> None:
        """UNCONFIGURED -> INACTIVE: start streaming; the first recorded state is readable.

        Raises:
            BackendError: called twice.
            ConfigError: the recording has no readable state.
        """
        if self._lifecycle is not Lifecycle.UNCONFIGURED:
            raise BackendError(f"replay: open() in state {self._lifecycle.value}; expected unconfigured")
        self._stream = MessageStream(self.path, channels=_TOPICS)
        self._ticks = self._iter_ticks(self._stream)
        first = next(self._ticks, None)
        if first is None:
            raise ConfigError(
                f"no readable state in the recording ({self._stream.stop.reason or 'no state messages'})",
                source=self.path, key="/state",
            )
        self._current = first
        self._next = next(self._ticks, None)
        self.ticks_served = 1
        self._lifecycle = Lifecycle.INACTIVE
        self._announce(first)

    def activate(self) -> None:
        if self._lifecycle is not Lifecycle.INACTIVE:
            raise BackendError(f"replay: activate() in state {self._lifecycle.value}; expected inactive")
        self._lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE

    def read(self) -> RobotState:
        if self._current is None or self._lifecycle is Lifecycle.CLOSED:
            raise BackendError(f"replay: read() in state {self._lifecycle.value}; open() first")
        return self._current.state

    def write(self, command: JointCommand) -> None:
        if self._lifecycle is not Lifecycle.ACTIVE:
            raise BackendError(f"replay: write() refused in state {self._lifecycle.value}; activate() first")
        self.writes += 1
        self.last_command = command
        if self.ended:
            self.writes_after_end += 1

    def close(self) -> None:
        if self._ticks is not None:
            close = getattr(self._ticks, "close", None)
            if close is not None:
                close()
        self._lifecycle = Lifecycle.CLOSED

    def advance(self, dt: float) -> None:
        """Move `dt` [s] (a whole number of recorded PD periods) through the recording."""
        if self._current is None or self._lifecycle is Lifecycle.CLOSED:
            raise BackendError(f"replay: advance() in state {self._lifecycle.value}")
        for _ in range(max(1, round(dt / self.period))):
            self._step()

    # -- replay API --------------------------------------------------------------------------
    @property
    def current(self) -> RecordedTick | None:
        return self._current

    def recorded_at(self, tick: int) -> RecordedTick | None:
        """The recorded tick `tick` if it is the current or the previous one (else None)."""
        for rec in (self._current, self._previous):
            if rec is not None and rec.tick == tick:
                return rec
        return None

    @property
    def stop(self) -> Stop | None:
        """Where reading the file stopped (complete, or truncated and why), once it is read."""
        return self._stream.stop if self._stream is not None else None

    # -- internals ---------------------------------------------------------------------------
    def _step(self) -> None:
        if self.ended:
            return
        nxt = self._next
        cur = self._current
        assert cur is not None
        if nxt is None or nxt.tick != cur.tick + 1:
            self.ended = True
            if nxt is not None:
                self.end_reason = (
                    f"the recording misses ticks {cur.tick + 1}..{nxt.tick - 1} (records dropped while "
                    f"recording); the replay stops at tick {cur.tick}"
                )
            else:
                stop = self.stop
                self.end_reason = (
                    "end of the recording" if stop is not None and stop.complete else
                    f"truncated recording: {stop.reason if stop else 'unknown'}"
                )
            if self.on_end is not None:
                self.on_end()
            return
        self._previous, self._current = cur, nxt
        assert self._ticks is not None
        self._next = next(self._ticks, None)
        self.ticks_served += 1
        self._announce(nxt)

    def _announce(self, rec: RecordedTick) -> None:
        for what in rec.operator:
            self.operator_inputs.append((what, rec.tick))
            if self.on_operator is not None:
                self.on_operator(what, rec.tick)

    def _iter_ticks(self, stream: MessageStream) -> Iterator[RecordedTick]:
        """Group the messages of each tick (state first, then command and control)."""
        pending: dict[str, bytes] = {}
        tick = -1
        mode: str | None = None
        for channel, seq, _log, data in stream:
            if channel == "state":
                if pending:
                    rec = self._decode(tick, pending, mode)
                    mode = rec.mode
                    yield rec
                pending = {"state": data}
                tick = seq
            elif pending and seq == tick:
                pending[channel] = data
        if pending:
            yield self._decode(tick, pending, mode)

    def _decode(self, tick: int, msgs: dict[str, bytes], previous_mode: str | None) -> RecordedTick:
        src = f"{self.path}: tick {tick}"
        s = loads(msgs["state"], src)
        command = mode = submitted = None
        operator: list[str] = []
        if "command" in msgs:
            c = loads(msgs["command"], src)
            command = decode_command(c, src)
            mode = str(c.get("mode"))
            # An activation leaves HOLD for ACTIVE, or for HANDOVER first (a controller with its own pose).
            if previous_mode == "hold" and mode in ("active", "handover") and self._manual_activation:
                operator.append("activate")
        if "control" in msgs:
            ctl = loads(msgs["control"], src)
            sub = ctl.get("submitted_tick")
            submitted = sub if isinstance(sub, int) else None
        if "safety" in msgs:
            for e in loads(msgs["safety"], src).get("events", ()):
                if not isinstance(e, dict):
                    continue
                reason = str(e.get("reason") or "")
                if e.get("watchdog") == "estop" and e.get("level") not in ("ok", None) and "estop" not in operator:
                    operator.insert(0, "estop")
                elif e.get("watchdog") == "operator" and reason.startswith("reset") and "reset" not in operator:
                    operator.append("reset")
        return RecordedTick(
            tick=int(s.get("tick", tick)),
            state=decode_state(s, src),
            frame_ok=bool(s.get("frame_ok", True)),
            command=command,
            mode=mode,
            control_submitted_tick=submitted,
            operator=tuple(operator),
        )
