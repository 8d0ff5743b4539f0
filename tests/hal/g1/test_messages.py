"""unitree_hg messages: C layout sizes, the CRC, and the fast codec against the IDL serializer."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from hal.g1.crc import crc32_reference, crc32_words, message_crc
from hal.g1.messages import (
    LOWCMD,
    LOWCMD_DTYPE,
    LOWSTATE,
    LOWSTATE_DTYPE,
    LowCmd_,
    LowState_,
    from_idl,
    to_idl,
)
from hal.g1.remote import BUTTONS, RemoteEStop, decode_remote, encode_remote

LOWCMD_FMT = "<2B2x" + "B3x5fI" * 35 + "5I"
LOWSTATE_FMT = "<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * 35 + "40B5I"
"""The C layouts as given in UNITREE_G1_LOWLEVEL.md."""


def test_c_layout_sizes_match_the_facts():
    assert LOWCMD_DTYPE.itemsize == struct.calcsize(LOWCMD_FMT) == 1004
    assert LOWSTATE_DTYPE.itemsize == struct.calcsize(LOWSTATE_FMT) == 2092
    assert LOWCMD.cdr_size == 1000 and LOWSTATE.cdr_size == 2088


def test_crc_of_all_zero_lowcmd():
    assert message_crc(LOWCMD.to_c_bytes(LOWCMD.zeros())) == 0xFE172F9F


@pytest.mark.parametrize("seed", range(5))
def test_fast_crc_equals_the_bitwise_definition(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 600))
    data = rng.integers(0, 256, 4 * n, dtype=np.uint8)
    assert crc32_words(data) == crc32_reference(np.frombuffer(data.tobytes(), "<u4"))
    assert crc32_words(data.tobytes()) == crc32_words(data)


def test_crc_excludes_the_crc_word():
    msg = LOWCMD.zeros()
    before = message_crc(LOWCMD.to_c_bytes(msg))
    msg["crc"] = 0xDEADBEEF
    assert message_crc(LOWCMD.to_c_bytes(msg)) == before
    msg["motor_cmd"]["kp"][3] = 1.0
    assert message_crc(LOWCMD.to_c_bytes(msg)) != before


def test_crc_input_must_be_whole_words():
    with pytest.raises(ValueError, match="32-bit words"):
        crc32_words(b"abc")


def _random_lowstate(rng: np.random.Generator) -> LowState_:
    s = LowState_(tick=int(rng.integers(0, 2**32)), mode_machine=5, mode_pr=0, version=[1, 2])
    s.imu_state.quaternion = [float(np.float32(v)) for v in rng.normal(size=4)]
    s.imu_state.temperature = int(rng.integers(-100, 100))
    for i, m in enumerate(s.motor_state):
        m.mode = i % 2
        m.q, m.dq, m.tau_est = (float(np.float32(v)) for v in rng.normal(size=3))
        m.temperature = [int(v) for v in rng.integers(-40, 150, 2)]
        m.motorstate = int(rng.integers(0, 2**32))
        m.reserve = [int(v) for v in rng.integers(0, 2**32, 4)]
    s.wireless_remote = rng.integers(0, 256, 40, dtype=np.uint8).tobytes()
    s.crc = int(rng.integers(0, 2**32))
    return s


def _random_lowcmd(rng: np.random.Generator) -> LowCmd_:
    c = LowCmd_(mode_pr=1, mode_machine=5, reserve=[1, 2, 3, 4], crc=int(rng.integers(0, 2**32)))
    for m in c.motor_cmd:
        m.mode = int(rng.integers(0, 2))
        m.q, m.dq, m.tau, m.kp, m.kd = (float(np.float32(v)) for v in rng.normal(size=5))
        m.reserve = int(rng.integers(0, 2**32))
    return c


@pytest.mark.parametrize("seed", range(3))
def test_codec_matches_the_idl_serializer(seed):
    rng = np.random.default_rng(seed)
    for obj, codec in ((_random_lowstate(rng), LOWSTATE), (_random_lowcmd(rng), LOWCMD)):
        wire = obj.serialize()
        assert wire[:4] == b"\x00\x01\x00\x00", "plain CDR, little endian (@final)"
        msg = codec.decode(wire)
        assert codec.encode(msg) == wire
        assert codec.encode(from_idl(obj)) == wire
        assert to_idl(msg) == obj
        assert type(obj).deserialize(codec.encode(msg)) == obj


def test_c_layout_matches_struct_packing_from_the_facts():
    rng = np.random.default_rng(7)
    c = _random_lowcmd(rng)
    values: list[object] = [c.mode_pr, c.mode_machine]
    for m in c.motor_cmd:
        values += [m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve]
    values += [*c.reserve, c.crc]
    assert LOWCMD.to_c_bytes(from_idl(c)) == struct.pack(LOWCMD_FMT, *values)
    s = _random_lowstate(rng)
    imu = s.imu_state
    values = [*s.version, s.mode_pr, s.mode_machine, s.tick]
    values += [*imu.quaternion, *imu.gyroscope, *imu.accelerometer, *imu.rpy, imu.temperature]
    for m in s.motor_state:
        values += [m.mode, m.q, m.dq, m.ddq, m.tau_est, *m.temperature, m.vol, *m.sensor, m.motorstate, *m.reserve]
    values += [*s.wireless_remote, *s.reserve, s.crc]
    assert LOWSTATE.to_c_bytes(from_idl(s)) == struct.pack(LOWSTATE_FMT, *values)


def test_type_names_on_the_wire():
    assert LowCmd_.__idl_typename__ == "unitree_hg.msg.dds_.LowCmd_"
    assert LowState_.__idl_typename__ == "unitree_hg.msg.dds_.LowState_"


def test_decode_refuses_short_or_foreign_samples():
    with pytest.raises(ValueError, match="1004-byte"):
        LOWCMD.decode(b"\x00\x01\x00\x00" + bytes(100))
    with pytest.raises(ValueError, match="header"):
        LOWCMD.decode(b"\x00\x00\x00\x00" + bytes(1000))  # big-endian CDR


def test_remote_round_trip_and_button_bits():
    raw = encode_remote(["select", "A"], sticks=(0.5, -0.25, 1.0, 0.0, -1.0))
    assert raw[2] == 1 << 3 and raw[3] == 1 << 0
    r = decode_remote(raw)
    assert r.pressed("select") and r.pressed("A") and not r.pressed("start")
    assert r.pressed_names == ("select", "A")
    assert (r.lx, r.rx, r.ry, r.l2, r.ly) == (0.5, -0.25, 1.0, 0.0, -1.0)
    assert len(BUTTONS) == 16
    with pytest.raises(KeyError, match="Available buttons"):
        r.pressed("Z")


def test_remote_estop_triggers_once_per_press():
    sources: list[str] = []
    estop = RemoteEStop(sources.append, ["select", "B"])
    for buttons in ([], ["A"], ["select"], ["select"], ["select", "B"], [], ["B"]):
        estop(decode_remote(encode_remote(buttons)))
    assert sources == ["g1 remote: select", "g1 remote: B", "g1 remote: B"]
