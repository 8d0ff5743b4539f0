"""`shs-trso optimise REGION.yaml --out CFG.yaml [--settings SETTINGS.yaml]`: one fault per case,
mutated from the bundled T1 region (and from the default optimiser settings). A wrongly accepted
region is solved (seconds to minutes); a refusal must come before any solve, in < 5 s."""

from __future__ import annotations

import pytest

from hal.schema import to_dict
from shs_runtime.cli import trso as trso_cli
from shs_runtime.trso.problem import TrsoSettings

from ._harness import (
    T1_REGION,
    Delete,
    Edit,
    Set,
    Special,
    Text,
    Whole,
    alias_bomb,
    alias_bomb_flow,
    deep_flow,
    dump_yaml,
    insert_after,
    latin1,
    oversized,
    replace_line,
    write_bad,
)

NAN, INF = float("nan"), float("inf")


def _forty_thousand_samples(d: dict) -> None:
    # 20 x 20 grid + the centre = 401 positions, x 100 force levels = 40 100 samples
    d["samples"]["grid"] = [20, 20]
    d["samples"]["forces"]["count"] = 100


CASES: list[tuple[str, object, str | None]] = [
    # keys
    ("unknown-top-key", Set("trainer", "ppo"), "trainer"),
    ("unknown-nested-key", Set("samples.forces.cnt", 6), "samples.forces.cnt"),
    ("unknown-feet-key", Set("feet.rectangle_z", [-0.1, 0.1]), "feet.rectangle_z"),
    ("missing-name", Delete("name"), "name"),
    ("missing-task-surface", Delete("task_surface"), "task_surface"),
    # sample counts (the work a region sets)
    ("40100-samples", Edit(_forty_thousand_samples), "samples"),
    ("force-count-1000", Set("samples.forces.count", 1000), "samples.forces.count"),
    ("force-count-inf", Set("samples.forces.count", INF), "samples.forces.count"),
    ("force-count-nan", Set("samples.forces.count", NAN), "samples.forces.count"),
    ("force-count-float", Set("samples.forces.count", 6.0), "samples.forces.count"),
    ("force-count-huge-int", Set("samples.forces.count", 10**30), "samples.forces.count"),
    ("force-count-5000-digits", Text(lambda t: t.replace("count: 6", "count: " + "9" * 5000, 1)), None),
    ("grid-nan", Set("samples.grid", [2, NAN]), "samples.grid"),
    ("grid-3-values", Set("samples.grid", [2, 2, 2]), "samples.grid"),
    ("grid-strings", Set("samples.grid", ["2", "2"]), "samples.grid"),
    ("grid-1000", Set("samples.grid", [1000, 1000]), "samples.grid"),
    # forces, geometry, friction
    ("force-max-nan", Set("samples.forces.max", NAN), "samples.forces.max"),
    ("force-max-inf", Set("samples.forces.max", INF), "samples.forces.max"),
    ("force-min-negative", Set("samples.forces.min", -5.0), "samples.forces.min"),
    ("normal-nan", Set("task_surface.normal", [NAN, 0.0, 0.0]), "task_surface.normal"),
    ("normal-zero", Set("task_surface.normal", [0.0, 0.0, 0.0]), "task_surface.normal"),
    ("normal-strings", Set("task_surface.normal", ["-1", "0", "0"]), "task_surface.normal"),
    ("point-inf", Set("task_surface.point", [0.5, -0.2, INF]), "task_surface.point"),
    ("point-2-values", Set("task_surface.point", [0.5, -0.2]), "task_surface.point"),
    ("size-negative", Set("task_region.size", [0.2, -0.2]), "task_region.size"),
    ("size-1e300", Set("task_region.size", [1e300, 0.2]), "task_region.size"),
    ("centre-off-plane", Set("task_region.centre", [0.9, -0.15, 1.0]), "task_region.centre"),
    ("u-axis-normal-to-plane", Set("task_region.u_axis", [1.0, 0.0, 0.0]), "task_region.u_axis"),
    ("support-normal-nan", Set("support_surface.normal", [NAN, 0.0, 0.0]), "support_surface.normal"),
    ("friction-nan", Set("friction.ground", NAN), "friction.ground"),
    ("friction-zero", Set("friction.support_hand", 0.0), "friction.support_hand"),
    ("feet-bounds-reversed", Set("feet.position_bounds_x", [0.25, -0.15]), "feet.position_bounds_x"),
    ("feet-nominal-outside", Set("feet.nominal_position", [5.0, 0.0]), "feet.nominal_position"),
    ("feet-rectangle-inf", Set("feet.rectangle_x", [-INF, 0.09]), "feet.rectangle_x"),
    # choices and strings
    ("working-side-unknown", Set("working_side", "middle"), "working_side"),
    ("format-wrong", Set("format", "shs-trso-region/2"), "format"),
    ("name-empty", Set("name", "  "), "name"),
    ("name-list", Set("name", ["T1"]), "name"),
    ("description-10000-chars", Set("description", "d" * 10_000), "description"),
    ("include-centre-string", Set("samples.include_centre", "yes"), "samples.include_centre"),
    # YAML level
    ("duplicate-key", Text(lambda t: insert_after(t, r"^name:", "name: T9")), "name"),
    ("duplicate-nested-key", Text(lambda t: insert_after(t, r"^  ground:", "ground: 0.1")), "ground"),
    ("alias-bomb-typed-key", Text(lambda t: alias_bomb() + "\n" + replace_line(t, r"^  size:", "size: *b7")), None),
    ("alias-bomb-in-grid", Text(lambda t: replace_line(t, r"^  grid:", "grid: " + alias_bomb_flow())), None),
    ("merge-key", Text(lambda t: t.replace("friction:\n", "friction:\n  <<: {ground: 0.8}\n", 1)), None),
    ("deep-nesting", Text(lambda t: t + "extra: " + deep_flow(10_000) + "\n"), None),
    ("python-tag", Text(lambda t: replace_line(t, r"^name:", "name: !!python/object/apply:os.getpid []")), None),
    ("tag-bool-maybe", Text(lambda t: replace_line(t, r"^  include_centre:", "include_centre: !!bool maybe")), None),
    ("tag-float-empty", Text(lambda t: replace_line(t, r"^  ground:", "ground: !!float")), None),
    ("non-utf8", Text(latin1), None),
    ("oversized-3MB", Text(oversized), None),
    ("top-level-list", Whole("- format\n- name\n"), None),
    ("empty", Whole(""), None),
    ("directory", Special("directory"), None),
    ("symlink-loop", Special("symlink-loop"), None),
    ("fifo", Special("fifo"), None),
    ("missing", Special("missing"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CASES])
def test_region_refused_by_optimise(corpus, mutation, key):
    bad = write_bad(corpus.tmp / "region.yaml", T1_REGION.read_text(), mutation)
    out = corpus.tmp / "out" / "support.yaml"
    corpus.refuse(trso_cli.main, ["optimise", bad, "--out", out], file=bad, key=key, outs=(out, out.parent))


# ------------------------------------------------------------------------------- settings
def valid_settings_yaml() -> str:
    return dump_yaml(to_dict(TrsoSettings()))


SETTINGS_CASES: list[tuple[str, object, str | None]] = [
    ("unknown-key", Set("maxiterr", 300), "maxiterr"),
    ("unknown-weight", Set("weights.zmpp", 1.0), "weights.zmpp"),
    ("maxiter-inf", Set("maxiter", INF), "maxiter"),
    ("maxiter-float", Set("maxiter", 300.5), "maxiter"),
    ("maxiter-1e9", Set("maxiter", 10**9), "maxiter"),
    ("ftol-nan", Set("ftol", NAN), "ftol"),
    ("weight-inf", Set("weights.zmp", INF), "weights.zmp"),
    ("weight-negative", Set("weights.feet", -1.0), "weights.feet"),
    ("wrench-matrix-strings", Set("weights.wrench_matrix", ["0.01"] * 6), "weights.wrench_matrix"),
    ("palm-axis-zero", Set("palm_axis", [0.0, 0.0, 0.0]), "palm_axis"),
    ("palm-axis-nan", Set("palm_axis", [NAN, 0.0, 0.0]), "palm_axis"),
    ("tolerance-nan", Set("tolerances.work_position", NAN), "tolerances.work_position"),
    ("warm-start-unknown", Set("warm_start", "newton"), "warm_start"),
    ("duplicate-key", Text(lambda t: insert_after(t, r"^maxiter:", "maxiter: 5")), "maxiter"),
    ("non-utf8", Text(latin1), None),
    ("directory", Special("directory"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in SETTINGS_CASES])
def test_settings_refused_by_optimise(corpus, mutation, key):
    bad = write_bad(corpus.tmp / "settings.yaml", valid_settings_yaml(), mutation)
    out = corpus.tmp / "out" / "support.yaml"
    argv = ["optimise", corpus.shared.region, "--settings", bad, "--out", out]
    corpus.refuse(trso_cli.main, argv, file=bad, key=key, outs=(out, out.parent))


def test_optimise_out_is_a_directory(corpus):
    out = corpus.tmp / "existing_dir"
    out.mkdir()
    corpus.refuse(trso_cli.main, ["optimise", corpus.shared.region, "--out", out], file=None, key="--out")
