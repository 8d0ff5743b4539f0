"""Reading recordings: a file cut anywhere reads as an exact prefix, never raises past its header."""

from __future__ import annotations

import random

import pytest

from hal.errors import ConfigError
from hal.record.schema import decode_state, loads
from hal.replay.recording import MessageStream, read_header, scan

from .conftest import TICKS


def test_a_complete_recording_scans_complete(recording):
    info = scan(recording)
    assert info.stop.complete and not info.truncated and info.stop.reason is None
    assert info.channels["state"].count == TICKS and info.channels["command"].count == TICKS
    assert (info.channels["state"].first_tick, info.channels["state"].last_tick) == (0, TICKS - 1)
    assert info.duration_s == pytest.approx(TICKS * 0.005) and info.missing_state_ticks == 0
    assert info.end is not None and info.end["ticks"] == str(TICKS)


def test_states_read_back_bit_identical(recording, records):
    for (_ch, tick, _log, data), rec in zip(MessageStream(recording, channels=["state"]), records, strict=True):
        s = decode_state(loads(data))
        assert tick == rec.tick and s.stamp == rec.state.stamp
        for name in ("q", "dq", "tau_est", "temperature", "imu_quat", "imu_gyro", "imu_acc"):
            assert getattr(s, name).tobytes() == getattr(rec.state, name).tobytes()


def test_a_cut_file_reads_as_an_exact_prefix_of_whole_chunks(recording, tmp_path):
    data = recording.read_bytes()
    rng = random.Random(0)
    cut = tmp_path / "cut.mcap"
    seen = []
    for offset in sorted(rng.sample(range(len(data) // 4, len(data) - 1), 60)):
        cut.write_bytes(data[:offset])
        info = scan(cut)  # never raises once the header is complete
        n = info.channels["state"].count
        assert info.truncated and info.stop.reason and info.stop.readable_bytes <= offset
        assert n % 100 == 0 or n == TICKS  # chunks of 0.5 s: nothing of a half-written chunk
        ticks = [t for _c, t, _l, _d in MessageStream(cut, channels=["state"])]
        assert ticks == list(range(n))
        seen.append(n)
    assert seen == sorted(seen) and seen[0] < seen[-1]


def test_a_file_cut_in_its_header_is_refused_naming_it(recording, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[:200])
    with pytest.raises(ConfigError, match="truncated") as e:
        scan(cut)
    assert e.value.source == str(cut)


@pytest.mark.parametrize("content", [b"", b"PAR1 not mcap", b"\x89MCAP0\r\n"], ids=["empty", "other", "magic-only"])
def test_not_an_mcap_file(tmp_path, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(ConfigError) as e:
        read_header(bad)
    assert e.value.source == str(bad) and ("not an MCAP file" in e.value.message or "truncated" in e.value.message)


def test_a_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read recording"):
        read_header(tmp_path / "nothing.mcap")
