"""Surface calibration files: `shs-run --calibration CAL.yaml`; one fault per case, mutated from a
valid measured calibration of T1 seen from the main job's stance (written fresh by the test:
the age check would refuse a stored one on the robot). Every refusal comes before the backend
opens and before the main job would measure anything."""

from __future__ import annotations

import datetime as dt

import pytest

from calibration.surfaces import Stance, SurfaceCalibration, SurfacePlane, utc_now
from hal.errors import NotAvailableError
from shs_runtime.cli import run as run_cli

from ._harness import (
    Delete,
    Edit,
    Set,
    Special,
    Text,
    Whole,
    alias_bomb,
    deep_flow,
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


def _plane(y0: float) -> SurfacePlane:
    pts = tuple((0.65, y0 + dy, 1.0 + dz) for dy, dz in ((0, 0), (0.04, 0.04), (-0.04, 0.04), (0.04, -0.04),
                                                          (-0.04, -0.04), (0, 0)))
    return SurfacePlane(normal_H=(-1.0, 0.0, 0.0), distance_m=0.65, points_H=pts, residuals_m=(0.0,) * 6,
                        rms_m=1e-4, repeatability_m=1e-4, spread_m=0.08, peak_force_n=8.0, duration_s=20.0)


def valid_calibration(backend: str = "sim", created_utc: str | None = None) -> str:
    """A valid measured calibration file (T1 from the main job's stance, measured now)."""
    cal = SurfaceCalibration(
        task_surface=_plane(-0.168),
        support_surface=_plane(0.24),
        method="touch",
        created_utc=created_utc or utc_now(),
        robot_id="corpus",
        backend=backend,  # type: ignore[arg-type]
        stance=Stance(heading_rad=0.0, feet_offset_m=(0.0, 0.237, 0.0), feet_yaw_rad=0.0,
                      sim_base_xy=(-0.15, 0.0178) if backend == "sim" else None,
                      sim_yaw_rad=0.0 if backend == "sim" else None),
    )
    return dump_yaml(cal.as_dict())


def _hours_ago(h: float) -> str:
    return (dt.datetime.now(dt.UTC) - dt.timedelta(hours=h)).isoformat(timespec="seconds")


def _points(n: int) -> Edit:
    def fn(d: dict) -> None:
        s = d["support_surface"]
        s["points_H"] = s["points_H"][:n]
        s["residuals_m"] = s["residuals_m"][:n]

    return Edit(fn)


# (id, mutation, the key the message must name (None: a file-level fault))
CASES: list[tuple[str, object, str | None]] = [
    # keys
    ("unknown-top-key", Set("calibrated_by", "me"), "calibrated_by"),
    ("unknown-plane-key", Set("support_surface.colour", "red"), "support_surface.colour"),
    ("unknown-stance-key", Set("stance.knees", 0.1), "stance.knees"),
    ("schema-version-2", Set("schema_version", 2), "schema_version"),
    ("schema-version-missing", Delete("schema_version"), "schema_version"),
    ("schema-version-string", Set("schema_version", "1"), "schema_version"),
    ("support-surface-missing", Delete("support_surface"), "support_surface"),
    ("support-surface-null", Set("support_surface", None), "support_surface"),
    ("task-surface-missing", Delete("task_surface"), "task_surface"),  # the main job pushes on it
    ("both-surfaces-null", Edit(lambda d: d.update(task_surface=None, support_surface=None)), "support_surface"),
    ("plane-not-a-mapping", Set("task_surface", [0.65, -1.0]), "task_surface"),
    ("distance-missing", Delete("task_surface.distance_m"), "task_surface.distance_m"),
    # normals
    ("normal-non-unit", Set("support_surface.normal_H", [-0.5, 0.0, 0.0]), "support_surface.normal_H"),
    ("normal-zero", Set("support_surface.normal_H", [0.0, 0.0, 0.0]), "support_surface.normal_H"),
    ("normal-2-values", Set("support_surface.normal_H", [-1.0, 0.0]), "support_surface.normal_H"),
    ("normal-nan", Set("task_surface.normal_H", [NAN, 0.0, 0.0]), "task_surface.normal_H"),
    ("normal-component-2", Set("task_surface.normal_H", [-2.0, 0.0, 0.0]), "task_surface.normal_H"),
    ("normal-strings", Set("task_surface.normal_H", ["-1", "0", "0"]), "task_surface.normal_H"),
    # distances and fit quality
    ("distance-nan", Set("task_surface.distance_m", NAN), "task_surface.distance_m"),
    ("distance-inf", Set("task_surface.distance_m", INF), "task_surface.distance_m"),
    ("distance-zero", Set("task_surface.distance_m", 0.0), "task_surface.distance_m"),
    ("distance-negative", Set("support_surface.distance_m", -0.65), "support_surface.distance_m"),
    ("distance-string", Set("support_surface.distance_m", "0.65 m"), "support_surface.distance_m"),
    ("distance-implausibly-far", Set("task_surface.distance_m", 2.0), "task_surface.distance_m"),
    ("distance-implausibly-near", Set("support_surface.distance_m", 0.1), "support_surface.distance_m"),
    ("too-few-points", _points(2), "support_surface.points_H"),
    ("points-65", Edit(lambda d: d["task_surface"].update(points_H=[[0.65, 0.0, 1.0] for _ in range(65)],
                                                           residuals_m=[0.0] * 65)), "task_surface.points_H"),
    ("point-2-values", Set("task_surface.points_H[0]", [0.65, -0.168]), "task_surface.points_H"),
    ("point-nan", Set("task_surface.points_H[1][2]", NAN), "task_surface.points_H"),
    ("residuals-mismatch", Edit(lambda d: d["task_surface"]["residuals_m"].pop()), "task_surface.residuals_m"),
    ("rms-too-large", Set("support_surface.rms_m", 0.01), "support_surface.rms_m"),
    ("rms-negative", Set("support_surface.rms_m", -1e-4), "support_surface.rms_m"),
    ("repeatability-too-large", Set("task_surface.repeatability_m", 0.01), "task_surface.repeatability_m"),
    ("peak-force-inf", Set("task_surface.peak_force_n", INF), "task_surface.peak_force_n"),
    ("hand-unknown", Set("task_surface.hand", "foot"), "task_surface.hand"),
    # identity, time, stance
    ("method-unknown", Set("method", "guess"), "method"),
    ("backend-unknown", Set("backend", "moon"), "backend"),
    ("working-side-other", Set("working_side", "left"), "working_side"),
    ("working-side-unknown", Set("working_side", "middle"), "working_side"),
    ("robot-id-100-chars", Set("robot_id", "r" * 100), "robot_id"),
    ("created-not-iso", Set("created_utc", "yesterday"), "created_utc"),
    ("created-empty-for-touch", Set("created_utc", ""), "created_utc"),
    ("created-in-the-future", Set("created_utc", "2999-01-01T00:00:00+00:00"), "created_utc"),
    ("created-number", Set("created_utc", 20261215), "created_utc"),
    ("stance-heading-nan", Set("stance.heading_rad", NAN), "stance.heading_rad"),
    ("stance-heading-4-rad", Set("stance.heading_rad", 4.0), "stance.heading_rad"),
    ("stance-feet-2-values", Set("stance.feet_offset_m", [0.0, 0.237]), "stance.feet_offset_m"),
    ("stance-sim-xy-string", Set("stance.sim_base_xy", "here"), "stance.sim_base_xy"),
    # YAML level
    ("empty-file", Whole(""), None),
    ("top-level-list", Whole("- support_surface: {}\n"), None),
    ("top-level-scalar", Whole("0.65\n"), None),
    ("duplicate-top-key", Text(lambda t: t + "method: nominal\n"), "method"),
    ("duplicate-nested-key", Text(lambda t: insert_after(t, r"^  distance_m:", "distance_m: 0.7")), "distance_m"),
    ("alias-bomb", Text(lambda t: alias_bomb() + "\n" + t), None),
    ("deep-flow-10000", Text(lambda t: replace_line(t, r"^  repeatability_m:", "repeatability_m: "
                                                     + deep_flow(10_000))), None),
    ("python-tag", Text(lambda t: replace_line(t, r"^method:", "method: !!python/object/apply:os.getpid []")), None),
    ("tab-indent", Text(lambda t: t.replace("  distance_m:", "\tdistance_m:", 1)), None),
    ("non-utf8-latin1", Text(latin1), None),
    ("utf16", Text(utf16), None),
    ("nul-byte", Text(lambda t: t.replace("method: touch", "method: to\x00uch", 1)), None),
    ("oversized-3MB", Text(oversized), None),
    ("directory", Special("directory"), None),
    ("symlink-loop", Special("symlink-loop"), None),
    ("dangling-symlink", Special("dangling-symlink"), None),
    ("fifo", Special("fifo"), None),
    ("missing", Special("missing"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CASES])
def test_calibration_refused_by_shs_run(corpus, mutation, key):
    """The main job (the default controller) on a bad file: refused before it measures or runs."""
    bad = write_bad(corpus.tmp / "cal.yaml", valid_calibration(), mutation)
    out = corpus.tmp / "summary.json"
    argv = ["--calibration", bad, "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=bad, key=key, outs=(out,))


ROBOT_CASES: list[tuple[str, object, str]] = [
    ("sim-file-on-g1", Set("backend", "sim"), "backend"),
    ("nominal-file-on-g1", Edit(lambda d: d.update(method="nominal", backend="")), "backend"),
    ("too-old-on-g1", Set("created_utc", _hours_ago(9.0)), "created_utc"),
    ("no-time-on-g1", Set("created_utc", ""), "created_utc"),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in ROBOT_CASES])
@pytest.mark.parametrize("controller", ["hold", "policy"])
def test_calibration_refused_on_the_robot_before_dds(corpus, mutation, key, controller):
    """On the robot a file must be fresh and measured there; refused before the backend opens (no DDS)."""
    bad = write_bad(corpus.tmp / "cal.yaml", valid_calibration("g1"), mutation)
    out = corpus.tmp / "summary.json"
    argv = ["--backend", "g1", "--controller", controller, "--calibration", bad, "--network-interface", "lo",
            "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    if controller == "policy":
        argv += ["--bundle", corpus.shared.bundle]
    corpus.refuse(run_cli.main, argv, file=bad, key=key, outs=(out,))


def test_policy_on_the_robot_without_a_calibration_refused(corpus):
    out = corpus.tmp / "summary.json"
    argv = ["--backend", "g1", "--controller", "policy", "--bundle", corpus.shared.bundle, "--network-interface",
            "lo", "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    r = corpus.refuse(run_cli.main, argv, file=None, key="--calibration", outs=(out,))
    assert "a calibration file from shs-calibrate --backend g1" in r.stderr


@pytest.mark.parametrize(("value", "key"), [pytest.param(5, "calibration", id="number"),
                                            pytest.param(["a.yaml"], "calibration", id="list")])
def test_calibration_key_of_the_run_config_refused(corpus, value, key):
    cfg = corpus.tmp / "run.yaml"
    cfg.write_text(dump_yaml({"controller": "hold", "calibration": value}))
    out = corpus.tmp / "summary.json"
    argv = ["--config", cfg, "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    corpus.refuse(run_cli.main, argv, file=cfg, key=key, outs=(out,))


def test_valid_calibration_files_are_accepted(corpus, monkeypatch):
    """Controls: the valid files the cases mutate are accepted (sim: the main job on the file, too
    short to reach ACTIVE; g1: up to the backend, which is not opened here)."""
    good = corpus.tmp / "cal.yaml"
    good.write_text(valid_calibration())
    out = corpus.tmp / "summary.json"
    argv = ["--calibration", good, "--duration", "0.2", "--no-keyboard", "--quiet", "--summary-json", out]
    r = run_forked(run_cli.main, argv, cwd=corpus.tmp)
    assert r.code == 0, r.stderr[-1500:]
    assert out.exists() and "Traceback" not in r.stderr

    def no_robot(cfg: object) -> None:
        raise NotAvailableError("no robot in the corpus")

    monkeypatch.setattr(run_cli, "make_backend", no_robot)  # the forked child inherits it
    g1 = corpus.tmp / "g1.yaml"
    g1.write_text(valid_calibration("g1", created_utc=_hours_ago(1.0)))
    for controller in ("hold", "policy"):
        argv = ["--backend", "g1", "--controller", controller, "--bundle", corpus.shared.bundle, "--calibration", g1,
                "--network-interface", "lo", "--duration", "0.2", "--no-keyboard", "--quiet"]
        r = run_forked(run_cli.main, argv, cwd=corpus.tmp)
        assert r.code == 2 and "no robot in the corpus" in r.stderr, r.stderr[-1500:]
