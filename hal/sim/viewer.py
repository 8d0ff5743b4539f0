"""The passive MuJoCo viewer for a running sim backend (needs a display)."""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any

from hal.backend import Lifecycle
from hal.errors import NotAvailableError
from hal.sim.backend import SimBackend

VIEWER_HZ = 60.0
"""Viewer refresh rate [Hz]: synced from its own thread, never from the control loop."""


class SimViewer:
    """A passive viewer window on an open `SimBackend`, refreshed from a background thread."""

    def __init__(self, backend: SimBackend) -> None:
        if not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
            raise NotAvailableError("--viewer needs a display (DISPLAY is not set); run headless without it")
        import mujoco.viewer

        self._backend = backend
        self._handle: Any = mujoco.viewer.launch_passive(backend.model, backend.data)
        self._thread = threading.Thread(target=self._loop, name="viewer", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while self._handle.is_running() and self._backend.lifecycle is not Lifecycle.CLOSED:
            with self._backend.physics_lock:
                self._handle.sync()
            time.sleep(1.0 / VIEWER_HZ)

    def close(self) -> None:
        self._handle.close()
