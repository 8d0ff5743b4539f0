"""`shs-run --config RUN.yaml`: one fault per case, mutated from the full default RunConfig file."""

from __future__ import annotations

import re

import pytest

from hal.schema import to_dict
from shs_runtime.cli import run as run_cli
from shs_runtime.cli.run import RunConfig

from ._harness import (
    Delete,
    Edit,
    Set,
    Special,
    Text,
    Whole,
    alias_bomb,
    deep_block,
    deep_flow,
    dump_yaml,
    insert_after,
    latin1,
    oversized,
    replace_line,
    utf16,
    write_bad,
)

NAN, INF = float("nan"), float("inf")


def valid_run_yaml() -> str:
    """Every RunConfig key at its default: the valid file each case mutates."""
    return dump_yaml(to_dict(RunConfig()))


def _bomb_in(key_line: str, value: str = "*b7") -> Text:
    # An alias bomb defined at the top (as unknown keys would be) and used in a typed key.
    return Text(lambda t: alias_bomb() + "\n" + replace_line(t, key_line, value))


# (id, mutation, the key the message must name (None: a file-level fault))
CASES: list[tuple[str, object, str | None]] = [
    # keys
    ("unknown-top-key", Set("controler", "hold"), "controler"),
    ("unknown-nested-key", Set("runner.ramp_duraton", 2.0), "runner.ramp_duraton"),
    ("unknown-deep-key", Set("runner.safety.motion.max_tilt_deg", 30.0), "runner.safety.motion.max_tilt_deg"),
    ("non-string-key", Edit(lambda d: d["sim"].__setitem__(1, 2)), "sim"),
    ("missing-required-in-class", Delete("runner.safety.thermal.model.4010.rise_at_peak_c"),
     "runner.safety.thermal.model.4010.rise_at_peak_c"),
    # durations, rates, counts
    ("duration-inf", Set("duration", INF), "duration"),
    ("duration-nan", Set("duration", NAN), "duration"),
    ("duration-1e400", Text(lambda t: replace_line(t, r"^duration:", "duration: 1.0e+400")), "duration"),
    ("duration-negative", Set("duration", -1.0), "duration"),
    ("duration-string", Set("duration", "ten"), "duration"),
    ("duration-bool", Set("duration", True), "duration"),
    ("pd-rate-inf", Set("runner.pd_rate_hz", INF), "runner.pd_rate_hz"),
    ("pd-rate-nan", Set("runner.pd_rate_hz", NAN), "runner.pd_rate_hz"),
    ("decimation-float", Set("runner.control_decimation", 4.5), "runner.control_decimation"),
    ("decimation-inf", Set("runner.control_decimation", INF), "runner.control_decimation"),
    ("decimation-5000-digits",
     Text(lambda t: replace_line(t, r"control_decimation:", "control_decimation: " + "9" * 5000)), None),
    ("ramp-duration-nan", Set("runner.ramp_duration", NAN), "runner.ramp_duration"),
    ("hold-duration-inf", Set("runner.hold_duration", INF), "runner.hold_duration"),
    ("gain-scale-1e12", Set("runner.max_gain_scale", 1e12), "runner.max_gain_scale"),
    ("damping-kd-1e12", Set("runner.damping_kd", 1e12), "runner.damping_kd"),
    ("latency-ticks-inf", Set("sim.latency_ticks", INF), "sim.latency_ticks"),
    ("pd-period-nan", Set("sim.pd_period", NAN), "sim.pd_period"),
    ("timestep-zero", Set("sim.scene.timestep", 0.0), "sim.scene.timestep"),
    ("thermal-time-scale-nan", Set("sim.thermal.time_scale", NAN), "sim.thermal.time_scale"),
    ("thermal-class-tau-inf", Set("sim.thermal.classes.4010.winding_time_constant_s", INF),
     "sim.thermal.classes.4010.winding_time_constant_s"),
    ("thermal-class-tau-zero", Set("sim.thermal.classes.4010.winding_time_constant_s", 0.0),
     "sim.thermal.classes.4010.winding_time_constant_s"),
    # temperatures, geometry, noise
    ("ambient-nan", Set("sim.ambient_temperature", NAN), "sim.ambient_temperature"),
    ("ambient-1e6", Set("sim.ambient_temperature", 1e6), "sim.ambient_temperature"),
    ("safety-ambient-nan", Set("runner.safety.thermal.ambient_c", NAN), "runner.safety.thermal.ambient_c"),
    ("safety-limit-inf", Set("runner.safety.motion.max_tilt", INF), "runner.safety.motion.max_tilt"),
    ("joint-offset-strings", Set("sim.initial_joint_offset", ["0.1"] * 29), "sim.initial_joint_offset"),
    ("joint-offset-nan", Set("sim.initial_joint_offset", [0.0] * 28 + [NAN]), "sim.initial_joint_offset"),
    ("joint-offset-30-values", Set("sim.initial_joint_offset", [0.0] * 30), "sim.initial_joint_offset"),
    ("base-xy-3-values", Set("sim.initial_base_xy", [0.0, 0.0, 0.0]), "sim.initial_base_xy"),
    ("surface-normal-zero", Set("sim.scene.task_surface.normal", [0.0, 0.0, 0.0]), "sim.scene.task_surface.normal"),
    ("surface-center-nan", Set("sim.scene.task_surface.center", [NAN, 0.0, 1.0]), "sim.scene.task_surface.center"),
    ("solimp-4-values", Set("sim.scene.contact.solimp", [0.9, 0.95, 0.001, 0.5]), "sim.scene.contact.solimp"),
    ("noise-negative", Set("sim.noise.q", -0.1), "sim.noise.q"),
    ("seed-string", Set("sim.seed", "abc"), "sim.seed"),
    # choices, strings, booleans
    ("backend-unknown", Set("backend", "moon"), "backend"),
    ("working-side-unknown", Set("sim.scene.working_side", "middle"), "sim.scene.working_side"),
    ("viewer-int", Set("viewer", 1), "viewer"),
    ("keyboard-string", Set("estop.keyboard", "yes"), "estop.keyboard"),
    ("zenoh-key-empty", Set("estop.zenoh.key", ""), "estop.zenoh.key"),
    ("zenoh-listen-not-tcp", Set("estop.zenoh.listen", ["udp/127.0.0.1:7448"]), "estop.zenoh.listen[0]"),
    ("telemetry-endpoint-no-port", Set("telemetry.endpoints", ["tcp/127.0.0.1"]), "telemetry.endpoints[0]"),
    ("telemetry-endpoints-empty", Set("telemetry.endpoints", []), "telemetry.endpoints"),
    ("telemetry-robot-id-wildcard", Set("telemetry.robot_id", "*"), "telemetry.robot_id"),
    ("telemetry-decimation-zero", Set("telemetry.state_every_ticks", 0), "telemetry.state_every_ticks"),
    ("interface-5000-chars", Set("g1.network_interface", "e" * 5000), "g1.network_interface"),
    # the G1 section
    ("g1-domain-300", Set("g1.domain_id", 300), "g1.domain_id"),
    ("g1-timeout-inf", Set("g1.connect_timeout_s", INF), "g1.connect_timeout_s"),
    ("g1-button-unknown", Set("g1.remote_estop_buttons", ["nuke"]), "g1.remote_estop_buttons"),
    ("g1-mode-machine-23dof", Set("g1.expected_mode_machine", 4), "g1.expected_mode_machine"),
    # YAML level
    ("top-level-list", Whole("- backend: sim\n- duration: 1.0\n"), None),
    ("top-level-scalar", Whole("42\n"), None),
    ("duplicate-top-key", Text(lambda t: t + "duration: 5.0\n"), "duration"),
    ("duplicate-nested-key", Text(lambda t: insert_after(t, r"^  ramp_duration:", "ramp_duration: 3.0")),
     "ramp_duration"),
    ("alias-bomb-typed-key", _bomb_in(r"^  pd_rate_hz:", "pd_rate_hz: *b7"), None),
    ("alias-plain", Text(lambda t: "x: &d 5.0\n" + replace_line(t, r"^duration:", "duration: *d")), None),
    ("merge-key", Text(lambda t: t.replace("runner:\n", "defaults: &r {ramp_duration: 2.0}\nrunner:\n  <<: *r\n", 1)),
     None),
    ("deep-flow-10000", Text(lambda t: replace_line(t, r"^  initial_joint_offset:", "initial_joint_offset: "
                                                     + deep_flow(10_000))), None),
    ("deep-block-60", Text(lambda t: t + "sim2:" + deep_block(60) + "\n"), None),
    ("python-tag", Text(lambda t: replace_line(t, r"^duration:", "duration: !!python/object/apply:os.getpid []")),
     None),
    # explicit YAML tags whose constructors fail on odd input
    ("tag-float-empty", Text(lambda t: replace_line(t, r"^duration:", "duration: !!float")), None),
    ("tag-int-empty", Text(lambda t: replace_line(t, r"^  control_decimation:", "control_decimation: !!int")), None),
    ("tag-bool-maybe", Text(lambda t: replace_line(t, r"^viewer:", "viewer: !!bool maybe")), None),
    ("tag-timestamp-empty", Text(lambda t: replace_line(t, r"^  seed:", "seed: !!timestamp")), None),
    ("tag-set-on-list", Text(lambda t: t.replace("  remote_estop_buttons:\n  - select\n",
                                                 "  remote_estop_buttons: !!set [select]\n", 1)), None),
    ("tag-map-on-list", Text(lambda t: re.sub(r"^  noise:\n(    .*\n)+", "  noise: !!map [1, 2]\n", t, count=1,
                                              flags=re.MULTILINE)), None),
    ("tab-indent", Text(lambda t: t.replace("  ramp_duration:", "\tramp_duration:", 1)), None),
    # bytes and files
    ("non-utf8-latin1", Text(latin1), None),
    ("utf16", Text(utf16), None),
    ("nul-byte", Text(lambda t: t.replace("backend: sim", "backend: s\x00im", 1)), None),
    ("oversized-3MB", Text(oversized), None),
    ("directory", Special("directory"), None),
    ("symlink-loop", Special("symlink-loop"), None),
    ("dangling-symlink", Special("dangling-symlink"), None),
    ("fifo", Special("fifo"), None),
    ("missing", Special("missing"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CASES])
def test_run_config_refused(corpus, mutation, key):
    bad = write_bad(corpus.tmp / "run.yaml", valid_run_yaml(), mutation)
    out = corpus.tmp / "summary.json"
    argv = ["--config", bad, "--controller", "hold", "--duration", "0.2", "--no-keyboard", "--quiet",
            "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=bad, key=key, outs=(out,))


def test_run_config_policy_without_bundle_refused(corpus, monkeypatch):
    """controller: policy in the file (no --controller flag to override it), no bundle and no
    shipped bundle installed."""
    import policies.bundle

    monkeypatch.setattr(policies.bundle, "SHIPPED_BUNDLE", corpus.tmp / "not_installed")
    bad = write_bad(corpus.tmp / "run.yaml", valid_run_yaml(), Set("controller", "policy"))
    out = corpus.tmp / "summary.json"
    argv = ["--config", bad, "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=bad, key="policy", outs=(out,))
