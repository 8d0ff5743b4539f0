"""Every G1 test leaves no receive thread behind (bridges are stopped by their fixtures)."""

from __future__ import annotations

import threading

import pytest


@pytest.fixture(autouse=True)
def _no_g1_thread_left():
    yield
    left = [t.name for t in threading.enumerate() if t.name.startswith("g1-")]
    assert not left, f"threads left running: {left}"
