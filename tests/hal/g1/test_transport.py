"""The transport's wire types against the plain IDL types, over real DDS in this process.

`take_raw` / `write_raw` rely on cyclonedds-python handing `DataReader.take`'s serialized sample
to the type's `deserialize` and writing what the sample's `serialize` returns. These tests fail
loudly if a new binding stops doing so, or if the wire types stop being the robot's types.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from hal.g1.config import G1Config
from hal.g1.messages import LOWCMD, LOWSTATE, LowCmd_, LowState_, from_idl, to_idl
from hal.g1.transport import (
    LowCmdWire,
    LowStateWire,
    WireTypeError,
    delete,
    participant,
    take_raw,
    wire_type,
    write_raw,
)
from shs_runtime.bridge import loopback_test_domain

CFG = G1Config(domain_id=loopback_test_domain(), network_interface="lo")


def _until(get, timeout: float = 10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = get()
        if got:
            return got
        time.sleep(0.01)
    raise AssertionError(f"nothing arrived within {timeout} s")


@pytest.mark.parametrize(("wire", "plain"), [(LowStateWire, LowState_), (LowCmdWire, LowCmd_)])
def test_wire_types_are_the_robots_types(wire, plain):
    assert wire.__idl_typename__ == plain.__idl_typename__
    assert wire.__idl_annotations__ == {"extensibility": "final"}
    assert wire.__idl__.get_type_info() == plain.__idl__.get_type_info(), "DDS type information differs"
    data = plain().serialize()
    assert wire(data).serialize() is data and wire.deserialize(data).data is data


def test_wire_type_refuses_a_non_final_struct():
    from dataclasses import dataclass

    from cyclonedds.idl import IdlStruct

    @dataclass
    class Appendable(IdlStruct, typename="shs_test.Appendable"):
        x: int = 0

    with pytest.raises(WireTypeError, match="@final"):
        wire_type(Appendable)


def test_raw_bytes_cross_to_and_from_the_plain_idl_types():
    """Plain IDL writer -> `take_raw`, and `write_raw` -> plain IDL reader: the same samples."""
    p = participant(CFG)
    rng = np.random.default_rng(11)
    state = LowState_(tick=1234, mode_machine=5)
    for i, m in enumerate(state.motor_state):
        m.q, m.motorstate = float(np.float32(rng.normal())), i
    cmd = LOWCMD.zeros()
    cmd["mode_machine"] = 5
    cmd["motor_cmd"]["q"][:29] = rng.normal(size=29)
    cmd["motor_cmd"]["mode"][:29] = 1
    cmd["crc"] = 0xDEADBEEF
    entities = []
    try:
        plain_w = DataWriter(p.dp, Topic(p.dp, "shs_test/lowstate", LowState_))
        wire_r = DataReader(p.dp, Topic(p.dp, "shs_test/lowstate", LowStateWire))
        wire_w = DataWriter(p.dp, Topic(p.dp, "shs_test/lowcmd", LowCmdWire))
        plain_r = DataReader(p.dp, Topic(p.dp, "shs_test/lowcmd", LowCmd_))
        entities += [plain_w, wire_r, wire_w, plain_r]

        def state_bytes():
            plain_w.write(state)
            return take_raw(wire_r)

        got = _until(state_bytes)
        assert got[-1] == state.serialize()
        assert int(LOWSTATE.decode(got[-1])["tick"]) == 1234
        np.testing.assert_array_equal(LOWSTATE.decode(got[-1]), from_idl(state))

        def cmd_samples():
            write_raw(wire_w, LOWCMD.encode(cmd))
            return plain_r.take(8)

        samples = _until(cmd_samples)
        assert type(samples[-1]) is LowCmd_ and samples[-1] == to_idl(cmd)

        delete(plain_w)  # the writer goes away: an invalid sample (no data), skipped
        entities.remove(plain_w)
        pending = _until(lambda: wire_r.read(4))
        assert not any(s.sample_info.valid_data for s in pending)
        assert take_raw(wire_r) == []
    finally:
        for e in entities:
            delete(e)


def test_take_raw_fails_loudly_without_the_wire_types_bytes():
    """What a binding that bypassed the wire type's `deserialize` would hand back: IDL objects."""
    p = participant(CFG)
    w = DataWriter(p.dp, Topic(p.dp, "shs_test/plain", LowState_))
    r = DataReader(p.dp, Topic(p.dp, "shs_test/plain", LowState_))
    try:

        def one():
            w.write(LowState_(tick=1))
            return r.read(1)

        _until(one)
        with pytest.raises(WireTypeError, match="no longer calls the wire type's deserialize"):
            take_raw(r)
    finally:
        delete(w)
        delete(r)


def test_a_wire_sample_has_nothing_for_the_generic_serializer():
    """A binding that bypassed the sample's `serialize` would fail, not send a zeroed LowCmd."""
    with pytest.raises(AttributeError):
        LowCmdWire.__idl__.serialize(LowCmdWire(LOWCMD.encode(LOWCMD.zeros())))
