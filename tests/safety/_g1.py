"""Shared by the DDS rows: the real runner with the G1 backend over loopback DDS, against the sim
bridge (`python -m shs_runtime.bridge`) in a subprocess, with every tick recorded."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace

from hal.g1.backend import G1Backend
from hal.g1.config import G1Config
from safety.config import SafetyConfig, StateLimits, TimingLimits
from shs_runtime.bridge import BridgeProcess, loopback_test_domain
from shs_runtime.runner import Runner, RunnerConfig, RunSummary
from shs_runtime.sinks import ListSink, Sink, TickRecord

DOMAIN = loopback_test_domain()
SIM = G1Config(domain_id=DOMAIN, network_interface="lo", expected_mode_machine=0, connect_timeout_s=30.0)
"""The bridge reports mode_machine 0; generous discovery timeout for a loaded machine."""
STALE_TICKS = 200
CFG = replace(
    RunnerConfig(ramp_duration=1.0, hold_duration=0.5),
    safety=SafetyConfig(
        state=StateLimits(stale_ticks=STALE_TICKS, stale_warn_ticks=100),
        timing=TimingLimits(loop_overrun_limit=1_000_000),
    ),
)
"""Ramp ticks 0..199, then HOLD. Real time on a loaded 2-core machine, where the bridge process
can go without CPU for hundreds of ms: 1 s without a fresh frame before the stale reaction, and
late PD ticks only counted (the reactions are the same at any threshold, and their thresholds
are tested in lockstep by the rest of the suite)."""


@dataclass
class G1Run:
    runner: Runner
    backend: G1Backend
    summary: RunSummary
    records: list[TickRecord]

    def first_mode(self, mode: str) -> int | None:
        return next((r.tick for r in self.records if r.mode == mode), None)


def bridge(args: Sequence[str] = ()) -> BridgeProcess:
    return BridgeProcess(DOMAIN, args)


def run_g1(duration: float, inline: Sequence[Sink] = (), config: G1Config = SIM) -> G1Run:
    """Run the runner (hold controller) for `duration` [s] against a bridge already running."""
    backend = G1Backend(config)
    records = ListSink()
    runner = Runner(backend, config=CFG, inline_sinks=[records, *inline])
    for s in inline:
        bind = getattr(s, "bind", None)
        if bind is not None:
            bind(runner)
    try:
        summary = runner.run(duration, handle_signals=False)
    finally:
        left = [t.name for t in threading.enumerate() if t.name.startswith("g1-")]
        assert not left, f"threads left running: {left}"
    return G1Run(runner, backend, summary, list(records.records))


def bridge_counts(b: BridgeProcess) -> str:
    """The bridge's exit line (its counts), after `stop`."""
    b.stop()
    lines = [ln for ln in b.output if ln.startswith("bridge: BridgeStats")]
    assert lines, b.output
    return lines[-1]
