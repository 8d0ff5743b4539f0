"""The G1 wireless remote, as carried in `LowState.wireless_remote` (40 bytes).

Bytes 0-1 header; bytes 2-3 buttons (bit i of the little-endian 16-bit value: `BUTTONS[i]`);
then little-endian float32 lx, rx, ry, L2, ly at bytes 4, 8, 12, 16, 20. Verify the button map
against a recording from the robot before relying on a button for e-stop, and keep a software
e-stop that does not depend on the remote.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

BUTTONS = (
    "R1", "L1", "start", "select", "R2", "L2", "F1", "F2",
    "A", "B", "X", "Y", "up", "right", "down", "left",
)  # fmt: skip
"""Button names by bit of the buttons field (byte 2 bits 0..7, then byte 3 bits 0..7)."""
_BIT = {name: i for i, name in enumerate(BUTTONS)}
_STICKS = struct.Struct("<5f")


@dataclass(frozen=True, slots=True)
class RemoteState:
    """One decoded remote sample."""

    buttons: int
    """Buttons bitfield (16 bits, see `BUTTONS`)."""
    lx: float = 0.0
    """Left stick x [-1, 1]."""
    rx: float = 0.0
    """Right stick x [-1, 1]."""
    ry: float = 0.0
    """Right stick y [-1, 1]."""
    l2: float = 0.0
    """L2 trigger [0, 1]."""
    ly: float = 0.0
    """Left stick y [-1, 1]."""

    def pressed(self, button: str) -> bool:
        return bool(self.buttons >> button_bit(button) & 1)

    @property
    def pressed_names(self) -> tuple[str, ...]:
        return tuple(n for i, n in enumerate(BUTTONS) if self.buttons >> i & 1)


def button_bit(name: str) -> int:
    """Bit of a button in the buttons field; a `KeyError` lists the names."""
    try:
        return _BIT[name]
    except KeyError:
        raise KeyError(f"unknown remote button '{name}'. Available buttons: {', '.join(BUTTONS)}") from None


def decode_remote(raw: bytes) -> RemoteState:
    """40 remote bytes -> `RemoteState`."""
    if len(raw) < 24:
        raise ValueError(f"wireless_remote: expected 40 bytes, found {len(raw)}")
    return RemoteState(raw[2] | raw[3] << 8, *_STICKS.unpack_from(raw, 4))


def encode_remote(
    buttons: Iterable[str] = (), *, sticks: tuple[float, float, float, float, float] = (0, 0, 0, 0, 0)
) -> bytes:
    """Remote bytes with the named buttons pressed (the sim bridge and tests)."""
    bits = 0
    for b in buttons:
        bits |= 1 << button_bit(b)
    out = bytearray(40)
    out[2], out[3] = bits & 0xFF, bits >> 8
    _STICKS.pack_into(out, 4, *sticks)
    return bytes(out)


class RemoteEStop:
    """Calls `trigger(source)` when any of `buttons` goes from released to pressed.

    Edge-triggered, so a held button triggers once; pass `safety.supervisor.EStop.trigger` (or
    `Runner.emergency_stop`). Called from the backend's receive thread at frame receipt.

    Args:
        trigger: the e-stop input, called with a source text ("g1 remote: select").
        buttons: names of the buttons that stop (any one of them).
    """

    def __init__(self, trigger: Callable[[str], None], buttons: Iterable[str] = ("select",)) -> None:
        self.trigger = trigger
        self.mask = 0
        for b in buttons:
            self.mask |= 1 << button_bit(b)
        self._prev = 0
        self.triggered = 0
        """How many times it triggered."""

    def __call__(self, remote: RemoteState) -> None:
        rising = remote.buttons & self.mask & ~self._prev
        self._prev = remote.buttons & self.mask
        if rising:
            self.triggered += 1
            names = "+".join(n for i, n in enumerate(BUTTONS) if rising >> i & 1)
            self.trigger(f"g1 remote: {names}")
