"""Shared fixtures: the robot description and kinematics are built once per session."""

from __future__ import annotations

import pytest

from hal.robot.description import RobotDescription, default_description
from hal.robot.pinocchio_model import RobotKinematics


@pytest.fixture(scope="session")
def desc() -> RobotDescription:
    return default_description()


@pytest.fixture(scope="session")
def kin(desc: RobotDescription) -> RobotKinematics:
    return RobotKinematics.build(desc)


# Tests on the wall clock against other processes (the DDS bridge, live Zenoh peers, a killed
# run): they measure deadlines, so they run alone, after the rest (tools/test.sh: `-m serial`),
# not beside another pytest-xdist worker's sims.
_SERIAL = (
    "tests/hal/g1/",
    "tests/hal/ft/",
    "tests/safety/test_dds_rows.py",
    "tests/telemetry/test_live_run.py",
    "tests/telemetry/test_robustness.py",
    "tests/runtime/test_cli_calibrate.py",
    "tests/runtime/test_recording_crash.py",
    "tests/runtime/test_velocity_zenoh.py",
    "tests/corpus/test_console_scripts.py",  # each refusal within 5 s of wall time
    "tests/dashboard/test_live.py",  # a live Zenoh stream against wall-clock timeouts
    "tests/eval/test_executors.py",  # a Ray head of its own: its client server misses its start beside the sims
)
_LAST = ("tests/eval/test_executors.py",)
"""Serial tests run last: a Ray head's processes wind down after its test (a DDS bridge test
right after it once missed its 90 s wait)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(_SERIAL):
            item.add_marker(pytest.mark.serial)
    items.sort(key=lambda item: item.nodeid.startswith(_LAST))  # stable: the rest keep their order
