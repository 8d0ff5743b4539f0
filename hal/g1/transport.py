"""The process's one DDS participant, its Cyclone DDS configuration, and raw sample I/O.

Initialising DDS twice in one process is a known source of silent failures, so
`participant(config)` creates the participant once and hands the same one to every later
caller with the same domain and interface; a request for different ones is an error.

`take_raw` / `write_raw` move serialized samples: the hot messages are encoded by
`hal.g1.messages.Codec` (a byte gather) instead of the binding's generic serializer. They call
the same C-layer functions `DataReader.take` and `DataWriter.write` of cyclonedds-python call,
minus the (de)serialization.
"""

from __future__ import annotations

import threading
import uuid
from dataclasses import dataclass
from typing import Any
from xml.sax.saxutils import quoteattr

from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.topic import Topic

from hal.errors import BackendError
from hal.g1.config import G1Config
from hal.g1.messages import LowCmd_, LowState_

LOWSTATE_TOPIC = "rt/lowstate"
LOWCMD_TOPIC = "rt/lowcmd"
_ANY = SampleState.Any | ViewState.Any | InstanceState.Any


def cyclone_xml(network_interface: str | None, peers: tuple[str, ...] = ()) -> str | None:
    """A Cyclone DDS configuration selecting the interface (None: nothing to configure).

    On `lo` multicast is usually unavailable: discovery goes by unicast to 127.0.0.1.
    """
    if network_interface is None and not peers:
        return None
    if network_interface == "lo" and not peers:
        peers = ("127.0.0.1",)
    general = ""
    if network_interface is not None:
        general += f"<Interfaces><NetworkInterface name={quoteattr(network_interface)}/></Interfaces>"
    discovery = ""
    if peers:
        general += "<AllowMulticast>false</AllowMulticast>"
        discovery = (
            "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>20</MaxAutoParticipantIndex>"
            "<Peers>" + "".join(f"<Peer address={quoteattr(p)}/>" for p in peers) + "</Peers></Discovery>"
        )
    return f'<CycloneDDS><Domain id="any"><General>{general}</General>{discovery}</Domain></CycloneDDS>'


@dataclass
class Participant:
    """The process's participant and its topics."""

    domain_id: int
    network_interface: str | None
    peers: tuple[str, ...]
    domain: Domain | None
    dp: DomainParticipant
    lowstate: Topic
    lowcmd: Topic
    publications: BuiltinDataReader
    _alive: ReadCondition

    def lowcmd_writers(self) -> list[tuple[uuid.UUID, uuid.UUID]]:
        """(writer GUID, participant GUID) of every live rt/lowcmd writer known (ours included)."""
        found = []
        for ep in self.publications.read(N=1024, condition=self._alive):
            if getattr(ep, "topic_name", None) == LOWCMD_TOPIC:
                found.append((ep.key, ep.participant_key))
        return found

    @property
    def guid(self) -> uuid.UUID:
        return self.dp.get_guid()


_lock = threading.Lock()
_participant: Participant | None = None


def participant(cfg: G1Config) -> Participant:
    """The process's DDS participant for `cfg`'s domain and interface (created on first use).

    Raises:
        BackendError: a participant with another domain or interface exists in this process,
            or DDS could not be initialised on the interface.
    """
    global _participant  # noqa: PLW0603 - the one participant of the process
    with _lock:
        p = _participant
        if p is not None:
            if (p.domain_id, p.network_interface, p.peers) != (cfg.domain_id, cfg.network_interface, cfg.peers):
                raise BackendError(
                    f"g1: this process already has its DDS participant on domain {p.domain_id}, interface "
                    f"{p.network_interface or '<default>'}; one participant per process, so keys 'g1.domain_id' / "
                    f"'g1.network_interface' must stay the same (requested domain {cfg.domain_id}, interface "
                    f"{cfg.network_interface or '<default>'})"
                )
            return p
        xml = cyclone_xml(cfg.network_interface, cfg.peers)
        try:
            domain = Domain(cfg.domain_id, xml) if xml is not None else None
            dp = DomainParticipant(cfg.domain_id)
            lowstate = Topic(dp, LOWSTATE_TOPIC, LowState_)
            lowcmd = Topic(dp, LOWCMD_TOPIC, LowCmd_)
            pubs = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
            alive = ReadCondition(pubs, SampleState.Any | ViewState.Any | InstanceState.Alive)
        except DDSException as exc:
            raise BackendError(
                f"g1: cannot start DDS on {cfg.where} (keys 'g1.network_interface', 'g1.domain_id'): {exc}"
            ) from exc
        _participant = Participant(
            cfg.domain_id, cfg.network_interface, cfg.peers, domain, dp, lowstate, lowcmd, pubs, alive
        )
        return _participant


def take_raw(reader: Any, n: int = 32) -> list[bytes]:
    """Take up to `n` samples from `reader`, serialized (encapsulation header included)."""
    ret = ddspy_take(reader._ref, _ANY, n)
    if isinstance(ret, int):
        raise DDSException(ret, "take")
    return [data for data, info in ret if info.valid_data]


def write_raw(writer: Any, data: bytes) -> None:
    """Write one serialized sample (a multiple of 4 bytes, header included)."""
    ret = ddspy_write(writer._ref, data)
    if ret < 0:
        raise DDSException(ret, "write")


def delete(entity: Any) -> None:
    """Delete a DDS entity now (cyclonedds-python deletes on finalisation; this is the same call)."""
    if entity is not None:
        entity.__del__()
