"""`DashboardLogger` without a source: the STREAM STOPPED banner, malformed messages, decimation."""

from __future__ import annotations

import json
from pathlib import Path

import rerun as rr

from hal.replay.recording import MessageStream
from hal.robot.description import default_description
from shs_runtime.dashboard.logger import DashboardLogger, LoggerConfig
from shs_runtime.dashboard.model import DisplayModel

from ._helpers import read_rrd, values


def _logger(path: Path, **cfg: object) -> DashboardLogger:
    rec = rr.RecordingStream("test_dashboard")
    rec.set_sinks(rr.FileSink(path))
    lg = DashboardLogger(rec, DisplayModel(default_description()), LoggerConfig(**cfg))  # type: ignore[arg-type]
    lg.log_static()
    return lg


def _messages(recording: Path, n: int) -> list[tuple[str, dict]]:
    out = []
    for channel, _, _, data in MessageStream(recording):
        out.append((channel, json.loads(data)))
        if len(out) == n:
            break
    return out


def test_the_banner_shows_when_the_stream_stops_and_clears_when_data_returns(recording, tmp_path):
    path = tmp_path / "banner.rrd"
    lg = _logger(path, wall_timeline=True, source="live test")
    msgs = _messages(recording, 300)
    for channel, msg in msgs[:200]:
        lg.handle(channel, msg)
    assert not lg.stopped
    lg.stream_stopped(0.7)
    lg.stream_stopped(0.9)  # idempotent: one banner per stop
    assert lg.stopped
    for channel, msg in msgs[200:]:
        lg.handle(channel, msg)
    assert not lg.stopped
    lg.close()
    lg.rec.flush()
    lg.rec.disconnect()
    table = read_rrd(path, "wall")  # one row per receive time: every status update is its own row
    status = [v[0] for v in values(table, "/status:TextDocument:text")]
    stops = [i for i, s in enumerate(status) if s.startswith("# STREAM STOPPED")]
    assert len(stops) == 1 and stops[0] < len(status) - 1  # shown once, then replaced
    assert "live test" in status[stops[0]] and not status[-1].startswith("# STREAM STOPPED")
    texts = [t[0] for t in values(table, "/events:TextLog:text")]
    assert texts.count("STREAM STOPPED: no message for 0.7 s") == 1 and "stream resumed" in texts
    assert "wall" in table.column_names


def test_malformed_and_unknown_messages_are_counted_never_raised(tmp_path):
    lg = _logger(tmp_path / "bad.rrd")
    lg.handle("state", {"tick": 1, "t": 0.005})  # no q, ...
    lg.handle("state", {"tick": "x", "t": 0.0})
    lg.handle("safety", {"tick": 2, "t": 0.01, "mode": "active", "level": "warn"})  # no derate
    lg.handle("control", {"tick": 3, "t": 0.015, "controller": "c", "task": {"p_hand_H": [1, 2]}})  # no state yet
    lg.handle("nonsense", {"tick": 3, "t": 0.0})
    assert lg.malformed == 3 and lg.unknown == 1 and lg.counts["control"] == 1
    assert "state tick 1" in lg.last_error or "safety" in lg.last_error
    lg.close()


def test_3d_frames_are_decimated_to_the_render_rate(recording, tmp_path):
    lg = _logger(tmp_path / "rate.rrd", render_hz=10.0)
    states = [(c, m) for c, m in _messages(recording, 2500) if c == "state"][:400]  # 2 s at 200 Hz
    for channel, msg in states:
        lg.handle(channel, msg)
    assert lg.frames == 20 and lg.counts["state"] == 400
    lg.close()
