"""Live: a real Zenoh publisher on a free loopback port feeding the dashboard, saved to an .rrd."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from hal.record.schema import CHANNELS
from hal.replay.recording import MessageStream
from hal.zenoh_config import session_config
from shs_runtime.dashboard.app import DashboardConfig, LiveDashboard, open_outputs
from shs_runtime.dashboard.sources import ZenohSubscription

from ._helpers import free_port, read_rrd, values

ROOT = Path(__file__).resolve().parents[2]


def _until(cond: Callable[[], bool], timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


class Publisher:
    """The runtime's side: a peer listening on `endpoint`, one publisher per channel."""

    def __init__(self, endpoint: str, robot_id: str) -> None:
        conf = zenoh.Config.from_json5(json.dumps(session_config(mode="peer", listen=[endpoint])))
        self.session = zenoh.open(conf)
        self.pubs = {
            name: self.session.declare_publisher(spec.key(robot_id), congestion_control=zenoh.CongestionControl.BLOCK)
            for name, spec in CHANNELS.items()
        }

    def matched(self) -> bool:
        return bool(self.pubs["state"].matching_status.matching)

    def put(self, channel: str, data: bytes) -> None:
        self.pubs[channel].put(data)

    def close(self) -> None:
        self.session.close()


@pytest.fixture(scope="module")
def messages(recording: Path) -> list[tuple[str, bytes]]:
    """The first 600 messages of the recording (~1.1 s of the run), as published."""
    out = []
    for channel, _, _, data in MessageStream(recording):
        out.append((channel, data))
        if len(out) == 600:
            break
    return out


def test_a_live_stream_arrives_the_banner_shows_when_it_stops_and_clears_when_it_returns(messages, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "live.rrd"
    cfg = DashboardConfig(connect=endpoint, robot_id="lab-g1", save=str(out), stale_after_s=0.3, batch_s=0.1)
    outputs = open_outputs(cfg)
    live = LiveDashboard(cfg, outputs)
    live.start()  # before the runtime is up: it keeps trying to connect
    pub = Publisher(endpoint, "lab-g1")
    other = Publisher(f"tcp/127.0.0.1:{free_port()}", "other")  # not connected to the dashboard at all
    try:
        assert _until(pub.matched), "the dashboard's subscriber never matched"
        first, rest = messages[:500], messages[500:]
        for channel, data in first:
            pub.put(channel, data)
            other.put(channel, data)
        assert _until(lambda: live.stats.messages == len(first)), live.stats
        assert _until(lambda: live.logger.stopped, 5.0)  # nothing for 0.3 s: STREAM STOPPED
        for channel, data in rest:
            pub.put(channel, data)
        assert _until(lambda: live.stats.messages == len(messages))
        assert not live.logger.stopped
    finally:
        pub.close()
        other.close()
        stats = live.stop()
        outputs.close()
    assert stats.stopped_banners == 1 and stats.dropped == 0 and stats.malformed == 0
    assert live.sub.heard == "lab-g1" and live.sub.received == len(messages)
    table = read_rrd(out)
    n_state = sum(1 for c, _ in messages if c == "state")
    assert len(values(table, "/plots/force/measured:Scalars:scalars")) == n_state
    assert len(values(table, "/world/robot/pelvis:Transform3D:translation")) >= n_state / 200 * 30 * 0.9
    by_wall = read_rrd(out, "wall")  # one row per receive time: the banner is not folded into its tick's row
    status = [v[0] for v in values(by_wall, "/status:TextDocument:text")]
    assert any(s.startswith("# STREAM STOPPED") for s in status) and not status[-1].startswith("# STREAM")
    texts = [t[0] for t in values(table, "/events:TextLog:text")]
    assert "stream resumed" in texts
    assert table.column("wall").null_count < table.num_rows  # the receive-time timeline


def test_with_any_robot_id_the_first_robot_heard_is_followed(messages):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sub = ZenohSubscription(endpoint, "*")
    sub.open()
    a = Publisher(endpoint, "a")
    try:
        assert _until(a.matched)
        a.put("state", messages[0][1])
        got = sub.get(5.0)
        assert got is not None and got[0][0] == "state" and sub.heard == "a"
        a.session.put("shs/b/state", messages[0][1])  # a second robot: ignored
        a.session.put("shs/a/nochannel", b"{}")  # not a record channel: ignored
        a.put("timing", b'{"tick": 20, "t": 0.1, "compute_us": 50.0}')
        got = sub.get(5.0)
        assert got is not None and got[0][0] == "timing"
        assert sub.ignored == 2
    finally:
        a.close()
        sub.close()


def test_the_dashboard_declares_no_publisher_and_sends_nothing():
    """It can not affect the robot: no Zenoh publisher, queryable or querier, no put/get/delete."""
    import re

    src = "\n".join(p.read_text() for p in (ROOT / "shs_runtime" / "dashboard").glob("*.py"))
    assert "declare_subscriber" in src
    assert not re.search(r"declare_(publisher|queryable|querier)|_session\.(put|get|delete)\(", src)
