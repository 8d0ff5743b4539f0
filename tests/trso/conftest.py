"""TRSO fixtures: the kinematic model and one T1 solve, shared by the whole TRSO suite."""

from __future__ import annotations

import pytest

from shs_runtime.trso.model import SupportModel
from shs_runtime.trso.optimiser import TrsoResult, optimise
from shs_runtime.trso.regions import TaskRegion, load_bundled_region


@pytest.fixture(scope="session")
def support_model() -> SupportModel:
    return SupportModel(working_side="right")


@pytest.fixture(scope="session")
def t1() -> TaskRegion:
    return load_bundled_region("T1")


@pytest.fixture(scope="session")
def t1_result(t1: TaskRegion, support_model: SupportModel) -> TrsoResult:
    """T1 solved once (about 1 s)."""
    return optimise(t1, model=support_model)
