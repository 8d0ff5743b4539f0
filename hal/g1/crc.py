"""The CRC-32 of unitree_hg low-level messages.

CRC-32 with polynomial 0x04C11DB7, initial value 0xFFFFFFFF, no reflection, no final XOR, fed
MSB-first with the message's little-endian 32-bit words (C struct layout), excluding the last
word (the crc field itself).

Feeding a word MSB-first is the non-reflected CRC of its big-endian bytes; a non-reflected CRC
equals the bit-reversed reflected CRC of bit-reversed input, and the reflected CRC-32 with this
polynomial and initial value is `zlib.crc32` (C speed). So: reverse the bits of every word, feed
the words' little-endian bytes to zlib, undo zlib's final XOR and reverse the result. A few
microseconds per message instead of milliseconds for a Python bit loop.
"""

from __future__ import annotations

import zlib

import numpy as np
from numpy.typing import NDArray

POLY = 0x04C11DB7
INIT = 0xFFFFFFFF

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
"""Bit reversal of a byte."""


def _rev32(x: int) -> int:
    return int(f"{x:032b}"[::-1], 2)


def crc32_words(data: bytes | NDArray[np.uint8]) -> int:
    """CRC of `data` (a multiple of 4 bytes, little-endian words), every word included."""
    b = np.frombuffer(bytes(data), dtype=np.uint8) if not isinstance(data, np.ndarray) else data
    if b.size % 4:
        raise ValueError(f"CRC input must be whole 32-bit words, found {b.size} bytes")
    # Bit-reversed word w' has little-endian bytes rev8(b3), rev8(b2), rev8(b1), rev8(b0).
    swapped = b.reshape(-1, 4)[:, ::-1].tobytes().translate(_REV8)
    return _rev32(zlib.crc32(swapped) ^ 0xFFFFFFFF)


def message_crc(c_bytes: bytes | NDArray[np.uint8]) -> int:
    """CRC of a message in its C layout: every word but the last (the crc field)."""
    b = np.frombuffer(bytes(c_bytes), dtype=np.uint8) if not isinstance(c_bytes, np.ndarray) else c_bytes
    return crc32_words(b[:-4])


def crc32_reference(words: list[int] | NDArray[np.uint32]) -> int:
    """The bit-by-bit definition (slow; for tests)."""
    crc = INIT
    for w in (int(x) for x in words):
        for bit in range(31, -1, -1):
            msb = crc & 0x80000000
            crc = (crc << 1) & 0xFFFFFFFF
            if msb:
                crc ^= POLY
            if (w >> bit) & 1:
                crc ^= POLY
    return crc
