"""The base-velocity command: constant, scheduled, from the G1 remote's sticks; one source at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from hal.g1.remote import decode_remote, encode_remote
from hal.schema import from_dict
from shs_runtime.cli.run import RemoteVelocity, RunConfig, main, remote_velocity_task, velocity_task


def _error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("shs-run: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_schedule_is_linear_between_points_and_held_outside():
    cfg = from_dict(
        RunConfig, {"velocity_schedule": [{"t": 1.0, "v": [0.0, 0.0, 0.0]}, {"t": 3.0, "v": [0.6, -0.2, 0.4]}]}
    )
    task = velocity_task(cfg)
    assert task is not None
    for t, v in ((0.0, [0, 0, 0]), (2.0, [0.3, -0.1, 0.2]), (3.0, [0.6, -0.2, 0.4]), (9.0, [0.6, -0.2, 0.4])):
        np.testing.assert_allclose(task(t).base_velocity, v)
    assert velocity_task(RunConfig()) is None
    np.testing.assert_allclose(velocity_task(RunConfig(velocity=(0.5, 0.0, 0.1)))(7.0).base_velocity, [0.5, 0, 0.1])


class _G1Like:
    """Stands for the G1 backend's decoded remote (`G1Backend.remote`)."""

    def __init__(self) -> None:
        self.remote = decode_remote(encode_remote())


def test_the_remote_sticks_scale_to_the_maxima_with_a_deadzone():
    be = _G1Like()
    task = remote_velocity_task(be, RemoteVelocity(max=(1.0, 0.4, 0.8), deadzone=0.1))  # type: ignore[arg-type]
    np.testing.assert_allclose(task(0.0).base_velocity, 0.0)
    be.remote = decode_remote(encode_remote(sticks=(0.5, -1.0, 0.0, 0.0, 0.5)))  # lx, rx, ry, L2, ly
    np.testing.assert_allclose(task(0.0).base_velocity, [0.5, -0.2, 0.8])  # forward, right (lx > 0), ccw
    be.remote = decode_remote(encode_remote(sticks=(0.05, 0.0, 0.0, 0.0, -0.08)))
    np.testing.assert_allclose(task(0.0).base_velocity, 0.0)  # inside the deadzone


@pytest.mark.parametrize(
    ("argv", "yaml_cfg", "says"),
    [
        (["--velocity", "0.5", "0", "9"], None, "key '--velocity[2]': out of range"),
        (["--velocity-remote"], None, "key '--velocity-remote'"),
        (
            ["--velocity", "0.5", "0", "0"],
            {"velocity_schedule": [{"t": 0.0, "v": [0, 0, 0]}]},
            "one base-velocity source at a time",
        ),
        (
            [],
            {"velocity_schedule": [{"t": 2.0, "v": [0, 0, 0]}, {"t": 1.0, "v": [0, 0, 0]}]},
            "key 'velocity_schedule': schedule times must increase",
        ),
    ],
)
def test_bad_velocity_input_exits_2(tmp_path: Path, capsys, argv, yaml_cfg, says):
    if yaml_cfg is not None:
        (tmp_path / "c.yaml").write_text(yaml.safe_dump(yaml_cfg))
        argv = [*argv, "--config", str(tmp_path / "c.yaml")]
    assert main(["--backend", "sim", "--controller", "hold", "--duration", "1", "--no-keyboard", *argv]) == 2
    assert says in _error(capsys.readouterr().err)
