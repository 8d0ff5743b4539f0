"""Configuration of the G1 backend (the `g1:` section of a `shs-run` YAML file)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from hal.g1.remote import BUTTONS
from hal.schema import MaxLen, Range, check_declared, require

MODE_MACHINES = {5: "29-DoF rev 1.0", 6: "29-DoF waist-locked", 4: "23-DoF", 0: "simulator"}
"""`LowState.mode_machine` values and what they mean."""
SUPPORTED_MODE_MACHINES = (5, 0)
"""The runtime drives the 29-DoF rev 1.0 (5); 0 is a simulator (the sim bridge), allowed when configured."""


def mode_machine_name(value: int) -> str:
    return f"{value} ({MODE_MACHINES.get(value, 'unknown robot type')})"


@dataclass(frozen=True, kw_only=True)
class G1Config:
    """How to reach the robot, what robot to expect, and how long to wait."""

    domain_id: Annotated[int, Range(0, 232)] = 0
    """DDS domain: 0 on the robot; the Unitree MuJoCo convention is 1; tests pick their own
    (232 is the largest domain whose ports fit the DDS port mapping)."""
    network_interface: Annotated[str, MaxLen(64)] | None = None
    """Interface facing the robot (e.g. eth0, robot at 192.168.123.x); `lo` for a local bridge;
    None lets Cyclone DDS choose (or use CYCLONEDDS_URI)."""
    peers: Annotated[tuple[Annotated[str, MaxLen(256)], ...], MaxLen(32)] = ()
    """Unicast discovery peers (IP addresses). Empty: multicast discovery, except on `lo`, where
    multicast is off and the peer is 127.0.0.1."""
    expected_mode_machine: Annotated[int, Range(0, 255)] = 5
    """The robot type LowState must report (a uint8): 5 = 29-DoF rev 1.0; 0 = a simulator (the bridge)."""
    connect_timeout_s: Annotated[float, Range(0.0, 600.0, lo_open=True)] = 3.0
    """`open` waits this long for the first valid rt/lowstate [s]."""
    discovery_wait_s: Annotated[float, Range(0.0, 60.0)] = 0.5
    """After the first state, wait this long for other rt/lowcmd writers to be discovered [s]."""
    writer_check_period_s: Annotated[float, Range(0.0, 60.0, lo_open=True)] = 0.2
    """While open, look for other rt/lowcmd writers this often [s]."""
    remote_estop_buttons: Annotated[tuple[Annotated[str, MaxLen(16)], ...], MaxLen(len(BUTTONS))] = ("select",)
    """Remote buttons that engage the e-stop (any one; empty: none). Verify on the robot."""
    has_wrench: bool = False
    """A wrist F/T sensor source is attached (none is implemented yet: keep False)."""

    def validate(self, source: str) -> None:
        check_declared(self, source)  # also built in code and from flags (`shs-run --domain-id`)
        require(
            self.expected_mode_machine in SUPPORTED_MODE_MACHINES,
            "unsupported robot type",
            source=source,
            key="expected_mode_machine",
            expected=" or ".join(mode_machine_name(v) for v in SUPPORTED_MODE_MACHINES),
            found=self.expected_mode_machine,
        )
        require(
            self.network_interface is None or bool(self.network_interface.strip()),
            "must be an interface name or null",
            source=source,
            key="network_interface",
            found=self.network_interface,
        )
        for b in self.remote_estop_buttons:
            require(
                b in BUTTONS,
                "unknown remote button",
                source=source,
                key="remote_estop_buttons",
                expected=f"names from {list(BUTTONS)}",
                found=b,
            )
        require(
            not self.has_wrench,
            "no wrist F/T source is implemented for the G1 yet",
            source=source,
            key="has_wrench",
            expected=False,
            found=self.has_wrench,
        )

    @property
    def where(self) -> str:
        """'domain N, interface IF' for messages."""
        return f"domain {self.domain_id}, interface {self.network_interface or '<default>'}"
