"""`shs-calibrate`: bad --config files (one fault per case, mutated from the full default
CalibrateConfig file) and bad arguments. Every refusal comes before anything moves: no backend
is built, no calibration and no summary is written."""

from __future__ import annotations

import pytest

from hal.schema import to_dict
from shs_runtime.cli import calibrate as calibrate_cli
from shs_runtime.cli.calibrate import CalibrateConfig

from ._harness import (
    Delete,
    Edit,
    Set,
    Special,
    Text,
    Whole,
    alias_bomb,
    dump_yaml,
    insert_after,
    latin1,
    oversized,
    replace_line,
    run_forked,
    utf16,
    write_bad,
)

NAN, INF = float("nan"), float("inf")
BASE = ["--non-interactive", "--no-keyboard", "--quiet"]


def valid_calibrate_yaml() -> str:
    """Every CalibrateConfig key at its default: the valid file each case mutates."""
    return dump_yaml(to_dict(CalibrateConfig()))


# (id, mutation, the key the message must name (None: a file-level fault))
CASES: list[tuple[str, object, str | None]] = [
    # keys
    ("unknown-top-key", Set("surfaces", "both"), "surfaces"),
    ("unknown-probe-key", Set("probe.force_limt", 10.0), "probe.force_limt"),
    ("unknown-expected-key", Set("probe.task.distance", 0.6), "probe.task.distance"),
    ("missing-required-in-class", Delete("sim.scene.task_surface.center"), "sim.scene.task_surface.center"),
    # choices and strings
    ("backend-replay", Set("backend", "replay"), "backend"),
    ("surface-unknown", Set("surface", "left"), "surface"),
    ("surface-list", Set("surface", ["task", "support"]), "surface"),
    ("robot-id-65-chars", Set("robot_id", "r" * 65), "robot_id"),
    ("out-number", Set("out", 3), "out"),
    ("working-side-unknown", Set("sim.scene.working_side", "middle"), "sim.scene.working_side"),
    # the probe: where it expects the surfaces, how it moves, what it accepts
    ("expected-normal-not-unit", Set("probe.task.normal_H", [-0.5, 0.0, 0.0]), "probe.task.normal_H"),
    ("expected-normal-2-values", Set("probe.support.normal_H", [-1.0, 0.0]), "probe.support.normal_H"),
    ("expected-distance-nan", Set("probe.support.distance_m", NAN), "probe.support.distance_m"),
    ("expected-distance-far", Set("probe.task.distance_m", 5.0), "probe.task.distance_m"),
    ("expected-centre-string", Set("probe.task.centre_H", ["0.6", 0.0, 1.0]), "probe.task.centre_H"),
    ("pattern-zero", Set("probe.support.pattern_m", 0.0), "probe.support.pattern_m"),
    ("force-limit-below-contact", Set("probe.force_limit", 2.0), "probe.force_limit"),
    ("force-limit-inf", Set("probe.force_limit", INF), "probe.force_limit"),
    ("approach-speed-1", Set("probe.approach_speed", 1.0), "probe.approach_speed"),
    ("search-beyond-negative", Set("probe.search_beyond", -0.01), "probe.search_beyond"),
    ("fit-rms-nan", Set("probe.fit.max_rms_m", NAN), "probe.fit.max_rms_m"),
    ("gain-scale-1e12", Set("probe.arm_kp_scale", 1e12), "probe.arm_kp_scale"),
    # the rest of the run
    ("ramp-duration-nan", Set("runner.ramp_duration", NAN), "runner.ramp_duration"),
    ("g1-domain-300", Set("g1.domain_id", 300), "g1.domain_id"),
    ("zenoh-key-empty", Set("estop.zenoh.key", ""), "estop.zenoh.key"),
    ("base-xy-3-values", Set("sim.initial_base_xy", [0.0, 0.0, 0.0]), "sim.initial_base_xy"),
    ("panel-centre-nan", Set("sim.scene.task_surface.center", [NAN, 0.0, 1.0]), "sim.scene.task_surface.center"),
    # YAML level
    ("top-level-list", Whole("- backend: sim\n"), None),
    ("top-level-scalar", Whole("42\n"), None),
    ("duplicate-top-key", Text(lambda t: t + "surface: task\n"), "surface"),
    ("duplicate-nested-key", Text(lambda t: insert_after(t, r"^  force_limit:", "force_limit: 12.0")),
     "force_limit"),
    ("alias-bomb", Text(lambda t: alias_bomb() + "\n" + replace_line(t, r"^  force_limit:", "force_limit: *b7")),
     None),
    ("python-tag", Text(lambda t: replace_line(t, r"^surface:", "surface: !!python/object/apply:os.getpid []")),
     None),
    ("tab-indent", Text(lambda t: t.replace("  force_limit:", "\tforce_limit:", 1)), None),
    ("edit-probe-to-list", Edit(lambda d: d.__setitem__("probe", [1, 2])), "probe"),
    # bytes and files
    ("non-utf8-latin1", Text(latin1), None),
    ("utf16", Text(utf16), None),
    ("oversized-3MB", Text(oversized), None),
    ("directory", Special("directory"), None),
    ("dangling-symlink", Special("dangling-symlink"), None),
    ("fifo", Special("fifo"), None),
    ("missing", Special("missing"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CASES])
def test_calibrate_config_refused(corpus, mutation, key):
    bad = write_bad(corpus.tmp / "cal_run.yaml", valid_calibrate_yaml(), mutation)
    cal, summary = corpus.tmp / "cal.yaml", corpus.tmp / "summary.json"
    argv = ["--config", bad, *BASE, "--out", cal, "--summary-json", summary]
    corpus.refuse(calibrate_cli.main, argv, file=bad, key=key, outs=(cal, summary))


def test_calibrate_config_out_is_a_directory(corpus):
    """`out:` in the file (no --out flag) naming a directory: the file and key are named."""
    (corpus.tmp / "cal_dir").mkdir()
    bad = write_bad(corpus.tmp / "cal_run.yaml", valid_calibrate_yaml(), Set("out", "cal_dir"))
    summary = corpus.tmp / "summary.json"
    corpus.refuse(calibrate_cli.main, ["--config", bad, *BASE, "--summary-json", summary], file=bad, key="out",
                  outs=(summary,))


ARG_CASES: list[tuple[str, list[str], str]] = [
    ("surface-unknown", ["--surface", "left"], "--surface"),
    ("backend-replay", ["--backend", "replay"], "--backend"),
    ("seed-negative", ["--seed", "-1"], "--seed"),
    ("domain-id-300", ["--backend", "g1", "--domain-id", "300"], "--domain-id"),
    ("network-interface-empty", ["--backend", "g1", "--network-interface", " "], "--network-interface"),
    ("robot-id-65-chars", ["--robot-id", "r" * 65], "--robot-id"),
    ("estop-key-wildcard", ["--estop-key", "shs/**"], "--estop-key"),
    ("zenoh-listen-udp", ["--estop-zenoh", "--zenoh-listen", "udp/127.0.0.1:7448"], "--zenoh-listen"),
]


@pytest.mark.parametrize(("argv", "key"), [pytest.param(a, k, id=i) for i, a, k in ARG_CASES])
def test_calibrate_bad_argument(corpus, argv, key):
    cal, summary = corpus.tmp / "cal.yaml", corpus.tmp / "summary.json"
    corpus.refuse(calibrate_cli.main, [*BASE, "--out", cal, "--summary-json", summary, *argv], file=None, key=key,
                  outs=(cal, summary))


def test_calibrate_out_missing(corpus):
    summary = corpus.tmp / "summary.json"
    corpus.refuse(calibrate_cli.main, [*BASE, "--summary-json", summary], file=None, key="--out", outs=(summary,))


def test_calibrate_out_is_a_directory(corpus):
    out = corpus.tmp / "cal_dir"
    out.mkdir()
    summary = corpus.tmp / "summary.json"
    corpus.refuse(calibrate_cli.main, [*BASE, "--out", out, "--summary-json", summary], file=None, key="--out",
                  outs=(summary,))


def test_calibrate_out_under_a_file(corpus):
    blocker = corpus.tmp / "blocker"
    blocker.write_text("a file\n")
    corpus.refuse(calibrate_cli.main, [*BASE, "--out", blocker / "cal.yaml"], file=None, key="--out")


def test_calibrate_summary_json_is_the_out_file(corpus):
    cal = corpus.tmp / "cal.yaml"
    corpus.refuse(calibrate_cli.main, [*BASE, "--out", cal, "--summary-json", cal], file=None,
                  key="--summary-json", outs=(cal,))


def test_calibrate_safety_config_missing(corpus):
    missing = corpus.tmp / "safety.yaml"
    cal = corpus.tmp / "cal.yaml"
    corpus.refuse(calibrate_cli.main, [*BASE, "--out", cal, "--safety-config", missing], file=missing, key=None,
                  outs=(cal,))


def test_shs_calibrate_script_non_utf8_config(corpus):
    """Through the real console script: what a user sees."""
    bad = write_bad(corpus.tmp / "cal_run.yaml", valid_calibrate_yaml(), Text(latin1))
    cal = corpus.tmp / "cal.yaml"
    corpus.refuse_script("shs-calibrate", ["--config", bad, *BASE, "--out", cal], file=bad, key=None, outs=(cal,))


def test_valid_calibrate_config_is_accepted(corpus):
    """Control: the valid file the cases mutate resolves (same arguments, nothing runs)."""
    good = corpus.tmp / "cal_run.yaml"
    good.write_text(valid_calibrate_yaml())
    args = calibrate_cli.build_parser().parse_args(["--config", str(good), *BASE, "--out", str(corpus.tmp / "c.yaml")])
    plan = calibrate_cli.resolve_config(args)
    assert plan.config.probe == CalibrateConfig().probe and not plan.interactive
    # ...and through the same forked runner as the cases: refused only by what the case adds
    # (here: a blocked --out), never by the valid file itself.
    blocker = corpus.tmp / "blocker"
    blocker.write_text("x\n")
    r = run_forked(calibrate_cli.main, ["--config", good, *BASE, "--out", blocker / "c.yaml"], cwd=corpus.tmp)
    assert r.code == 2 and str(good) not in r.stderr and "--out" in r.stderr, r.stderr
