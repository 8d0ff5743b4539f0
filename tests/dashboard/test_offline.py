"""`shs-dashboard --recording run.mcap --save out.rrd`, read back with Rerun's dataframe API."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.replay.recording import MessageStream
from hal.robot.description import default_description

from ._helpers import RUN_SECONDS, read_rrd, values


def _truth(recording: Path) -> dict[int, dict[str, Any]]:
    return {tick: json.loads(data) for _, tick, _, data in MessageStream(recording, channels=["truth"])}


def _by_tick(table: Any, column: str) -> dict[int, Any]:
    ticks = table.column("tick").to_pylist()
    return {t: v for t, v in zip(ticks, table.column(column).to_pylist(), strict=True) if v is not None}


def test_every_link_has_a_transform_per_frame_and_its_collision_shapes(offline):
    table, static = offline["table"], offline["static"]
    frames = RUN_SECONDS * 30 * 0.9  # 30 Hz of run time, render decimated
    for body in default_description().bodies:
        rows = values(table, f"/world/robot/{body.name}:Transform3D:translation")
        assert len(rows) >= frames, body.name
        assert all(math.isfinite(c) for row in rows for c in row[0])
        quats = values(table, f"/world/robot/{body.name}:Transform3D:quaternion")
        assert len(quats) == len(rows)
        if any(g.type == "capsule" for g in body.geoms):
            lengths = values(static, f"/world/robot/{body.name}/collision/capsules:Capsules3D:lengths")
            assert lengths and len(lengths[0]) == sum(g.type == "capsule" for g in body.geoms)
    for name in ("task", "support"):
        assert values(static, f"/world/surfaces/{name}:Boxes3D:half_sizes")


def test_the_robot_stands_where_the_sim_truth_says(offline, recording):
    """FK from q + IMU with the feet on the ground, shifted by the truth: the pelvis within 1 cm."""
    pelvis = _by_tick(offline["table"], "/world/robot/pelvis:Transform3D:translation")
    truth = _truth(recording)
    errors = []
    for tick, msg in truth.items():
        near = [t for t in range(tick + 1, tick + 8) if t in pelvis]  # the next frame after the truth sample
        if near and tick > 0:
            errors.append(np.linalg.norm(np.asarray(pelvis[near[0]][0]) - msg["base_pos"]))
    assert len(errors) > 50
    assert float(np.median(errors)) < 0.01, errors


def test_force_target_measured_and_truth_are_plotted_and_agree_in_contact(offline, recording):
    table = offline["table"]
    target = values(table, "/plots/force/target:Scalars:scalars")
    assert target and all(v == [25.0] for v in target)
    measured = _by_tick(table, "/plots/force/measured:Scalars:scalars")
    truth = _by_tick(table, "/plots/force/truth:Scalars:scalars")
    assert len(measured) == RUN_SECONDS * 200  # every state
    # In contact the wrist F/T, rotated to the world by FK, gives the truth's normal force.
    pairs = [(measured[t][0], f[0]) for t, f in truth.items() if f[0] > 5.0 and t in measured]
    assert len(pairs) >= 10
    diff = np.array([m - f for m, f in pairs])
    assert float(np.mean(np.abs(diff))) < 3.0, pairs
    support = values(table, "/plots/force/support:Scalars:scalars")
    assert max(v[0] for v in support) > 20.0  # the braced hand carries load


def test_hand_error_utilisation_rho_temperatures_and_timing(offline):
    table = offline["table"]
    err = values(table, "/plots/hand_error:Scalars:scalars")
    assert err and all(len(v) == 3 for v in err)
    assert np.median([v[0] for v in err[-25:]]) < 0.05  # |e| in contact, the last 0.5 s [m]
    util = values(table, "/plots/torque/utilisation:Scalars:scalars")
    assert len(util) == RUN_SECONDS * 50 and all(len(v) == 29 for v in util)
    assert all(0.0 <= u <= 1.5 for v in util for u in v) and max(max(v) for v in util) > 0.1
    rho = values(table, "/plots/torque/rho:Scalars:scalars")
    assert rho and all(len(v) == 4 and all(0.0 <= r <= 1.5 for r in v) for v in rho)
    hottest = values(table, "/plots/temperature/hottest:Scalars:scalars")
    assert len(hottest) == RUN_SECONDS * 10 and all(len(v) == 3 for v in hottest)
    assert all(20.0 < v[0] < 150.0 for v in hottest) and math.isfinite(hottest[-1][2])
    assert len(values(table, "/plots/temperature/predicted:Scalars:scalars")[-1]) == 29
    assert len(values(table, "/plots/timing/compute_us:Scalars:scalars")) == RUN_SECONDS * 10


def test_safety_levels_events_markers_status_and_the_top_view(offline):
    table = offline["table"]
    levels = values(table, "/plots/safety/level:Scalars:scalars")
    assert levels and all(v[0] in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0) for v in levels)
    texts = [t[0] for t in values(table, "/events:TextLog:text")]
    assert "mode ramp -> hold" in texts and "mode hold -> active" in texts
    events = [t for t in texts if "->" in t and ":" in t]  # watchdog events of the safety channel
    markers = values(table, "/plots/safety/events:Scalars:scalars")
    assert len(markers) == len(events)
    status = values(table, "/status:TextDocument:text")
    assert status and "active" in status[-1][0] and "run's sim scene" in status[-1][0]
    polygon = values(table, "/top/polygon:LineStrips2D:strips")
    assert polygon and len(polygon[-1]) == 3  # left foot, right foot, support polygon
    points = values(table, "/top/points:Points2D:labels")
    assert points[-1] == ["CoM", "left hand", "right hand", "ZMP (sim truth)"]
    arrows = values(table, "/world/forces:Arrows3D:labels")
    assert any(len(a) == 3 for a in arrows)  # measured, target and support in contact


def test_the_file_carries_the_blueprint(offline):
    from rerun.chunk import RrdReader

    assert RrdReader(offline["rrd"]).blueprints()


def test_a_recording_cut_short_is_read_up_to_the_cut(recording, tmp_path, capsys):
    from shs_runtime.dashboard.cli import main

    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "cut.rrd"
    assert main(["--recording", str(cut), "--save", str(out), "--nice", "0"]) == 0
    err = capsys.readouterr().err
    assert "warning: the recording ends early" in err
    ticks = [t for t in read_rrd(out).column("tick").to_pylist() if t is not None]
    assert 200 < max(ticks) < RUN_SECONDS * 200


@pytest.mark.parametrize("side", ["left", "right"])
def test_the_working_side_flag_overrides_the_recording(recording, tmp_path, side):
    from shs_runtime.dashboard.cli import main

    out = tmp_path / "side.rrd"
    assert main(["--recording", str(recording), "--save", str(out), "--working-side", side, "--nice", "0"]) == 0
    names = values(read_rrd(out, None), "/plots/force/measured:SeriesLines:names")
    assert names == [[f"measured (F/T, {side} wrist)"]]
