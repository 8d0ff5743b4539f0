"""Shared fixtures: one real recording of the sim main job, and the dashboard's .rrd of it, read back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from ._helpers import RUN_SECONDS, read_rrd


@pytest.fixture(scope="session")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`shs-run --backend sim --record run.mcap` of 13 s of the main job (lockstep)."""
    from shs_runtime.cli.run import main

    path = tmp_path_factory.mktemp("dashboard") / "run.mcap"
    rc = main(["--backend", "sim", "--duration", str(RUN_SECONDS), "--record", str(path), "--quiet", "--no-keyboard"])
    assert rc == 0 and path.is_file()
    return path


@pytest.fixture(scope="session")
def offline(recording: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """`shs-dashboard --recording run.mcap --save out.rrd`, and what Rerun reads back from it."""
    from shs_runtime.dashboard.cli import main

    out = tmp_path_factory.mktemp("dashboard_rrd") / "out.rrd"
    rc = main(["--recording", str(recording), "--save", str(out), "--nice", "0"])
    assert rc == 0 and out.is_file()
    return {"rrd": out, "table": read_rrd(out), "static": read_rrd(out, None)}
