"""Helpers of the dashboard tests (ports, tools/ scripts, reading an .rrd back)."""

from __future__ import annotations

import importlib.util
import socket
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
RUN_SECONDS = 13.0
"""The main job pushes on the task surface from ~11.5 s: 13 s gives 1.5 s of contact."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def load_tool(name: str) -> ModuleType:
    """A developer script of tools/ as a module (tools/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def read_rrd(path: Path, index: str | None = "tick") -> Any:
    """The recording in an .rrd as one Arrow table, through Rerun's dataframe API."""
    from rerun.chunk import RrdReader

    store = RrdReader(path).stream().collect()
    return store.reader(index=index).to_arrow_table()


def values(table: Any, column: str) -> list[Any]:
    """The non-null cells of a column (each a list: one row of a component batch)."""
    return [v for v in table.column(column).to_pylist() if v is not None]
