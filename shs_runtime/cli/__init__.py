"""The console scripts (`shs-run`, `shs-eval`, ...) and what their parsers share."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi] (anything else is an argparse error, exit 2)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, found {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"out of range (expected {lo}..{hi}, found {v})")
        return v

    return parse
