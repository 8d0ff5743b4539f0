"""Region files: bundled examples, sample generation, and refusals that name the key."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from hal.errors import ConfigError
from shs_runtime.trso.regions import bundled_region_path, load_bundled_region, load_region, region_from_dict


def _t1_data() -> dict[str, Any]:
    return yaml.safe_load(bundled_region_path("T1").read_text())


def test_bundled_regions_have_30_samples_over_0_to_75_N(t1):
    assert t1.n_samples == 30
    assert t1.forces.min() == 0.0 and t1.forces.max() == 75.0
    assert len(np.unique(t1.forces)) == 6
    # four corners + centre of the 20 x 20 cm rectangle, on the task plane
    pts = np.unique(t1.positions, axis=0)
    assert len(pts) == 5
    np.testing.assert_allclose((pts - t1.task.centre) @ t1.task.normal, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(t1.task.local(pts)[:, :2]).max(axis=0), [0.10, 0.10])
    np.testing.assert_allclose(t1.normals, np.tile([-1.0, 0.0, 0.0], (30, 1)))


def test_transfer_regions_are_t1_shifted_5_cm(t1):
    t2, t3 = load_bundled_region("T2"), load_bundled_region("T3")
    np.testing.assert_allclose(t2.task.centre - t1.task.centre, 0.05 * t1.task.u, atol=1e-12)
    np.testing.assert_allclose(t3.task.centre - t1.task.centre, 0.05 * t1.task.v, atol=1e-12)
    np.testing.assert_allclose(t1.task.u, [0, -1, 0], atol=1e-12)  # lateral: to the robot's right
    np.testing.assert_allclose(t1.task.v, [0, 0, 1], atol=1e-12)  # vertical: up
    for t in (t2, t3):
        np.testing.assert_allclose(t.support.centre, t1.support.centre)


def test_region_hash_is_the_file_sha256(t1):
    import hashlib

    assert t1.sha256 == hashlib.sha256(bundled_region_path("T1").read_bytes()).hexdigest()


def test_grid_and_force_levels_are_configurable():
    d = _t1_data()
    d["samples"] = {"grid": [3, 2], "include_centre": False, "forces": {"min": 10.0, "max": 40.0, "count": 4}}
    r = region_from_dict(d)
    assert r.n_samples == 24
    np.testing.assert_allclose(np.unique(r.forces), [10, 20, 30, 40])


def _set(d: dict[str, Any], dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value


_DELETE = object()

BAD = [
    ("format", "shs-trso-region/9", "format"),
    ("colour", "red", "colour"),  # unknown top-level key
    ("task_region.colour", "red", "task_region.colour"),
    ("task_surface", _DELETE, "task_surface"),
    ("task_surface.normal", [0.0, 0.0, 0.0], "task_surface.normal"),
    ("task_surface.normal", [1.0, 0.0], "task_surface.normal"),
    ("task_surface.point", "here", "task_surface.point"),
    ("task_region.centre", [0.60, -0.15, 1.0], "task_region.centre"),  # 10 cm off the plane
    ("task_region.size", [0.2, -0.1], "task_region.size"),
    ("task_region.u_axis", [1.0, 0.0, 0.0], "task_region.u_axis"),  # along the normal
    ("support_region.centre", [0.45, 0.3, 1.0], "support_region.centre"),
    ("samples.grid", [0, 2], "samples.grid"),
    ("samples.forces.min", -5.0, "samples.forces.min"),
    ("samples.forces.max", "lots", "samples.forces.max"),
    ("samples.forces.count", 0, "samples.forces.count"),
    ("friction.ground", 0.0, "friction.ground"),
    ("friction.support_hand", 7.0, "friction.support_hand"),
    ("feet.rectangle_x", [0.09, -0.09], "feet.rectangle_x"),
    ("feet.rectangle_y", [0.01, 0.2], "feet.rectangle_y"),
    ("feet.nominal_position", [1.0, 0.0], "feet.nominal_position"),
    ("working_side", "middle", "working_side"),
    ("name", "  ", "name"),
]


@pytest.mark.parametrize(("key", "value", "named"), BAD, ids=[b[0] + "=" + str(b[1]) for b in BAD])
def test_bad_region_files_are_refused_naming_the_key(tmp_path: Path, key: str, value: Any, named: str):
    d = copy.deepcopy(_t1_data())
    _set(d, key, value)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError) as err:
        load_region(p)
    assert err.value.key == named, str(err.value)
    assert str(p) in str(err.value)
    assert f"'{named}'" in str(err.value)


def test_unreadable_and_malformed_files_name_the_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_region(tmp_path / "missing.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("format: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML") as err:
        load_region(p)
    assert str(p) in str(err.value)
    p.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_region(p)
