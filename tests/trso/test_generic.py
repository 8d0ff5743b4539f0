"""The Generic medoid reference and d_med."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError, ShsError
from shs_runtime.trso.generic import GenericReference, compute_generic, load_configurations, medoid_index, normalise
from shs_runtime.trso.support import bundled_configuration_path, load_bundled_configuration


def test_medoid_is_closest_to_the_mean_in_normalised_space():
    rng = np.random.default_rng(0)
    K = rng.normal(size=(50, 18)) * np.linspace(0.01, 1.0, 18)  # very different scales per dimension
    i = medoid_index(K)
    Z, mean, std = normalise(K)
    np.testing.assert_allclose(Z.mean(axis=0), 0.0, atol=1e-12)
    assert i == int(np.argmin(np.linalg.norm((K - mean) / std, axis=1)))


def test_constant_dimensions_do_not_divide_by_zero():
    K = np.zeros((4, 18))
    K[:, 0] = [0.0, 1.0, 2.0, 10.0]
    assert medoid_index(K) == 2  # mean 3.25


def test_generic_of_the_bundled_configurations(tmp_path: Path):
    cfgs = [load_bundled_configuration(n) for n in ("T1", "T2", "T3")]
    gen = compute_generic(cfgs, ["T1", "T2", "T3"])
    assert gen.medoid in ("T1", "T2", "T3")
    assert gen.size == 3
    i = ["T1", "T2", "T3"].index(gen.medoid)
    assert gen.distances[i] == 0.0
    for c, d in zip(cfgs, gen.distances, strict=True):
        assert gen.distance(c.k_star) == pytest.approx(d)
    assert gen.percentile(gen.k_star) == 0.0
    p = tmp_path / "generic.yaml"
    gen.save(p)
    back = GenericReference.load(p)
    np.testing.assert_allclose(back.k_star, gen.k_star)
    np.testing.assert_allclose(back.distances, gen.distances)
    assert back.names == gen.names and back.posture.shape == (29,)


def test_generic_needs_two_and_skips_failed(tmp_path: Path):
    with pytest.raises(ShsError):
        compute_generic([load_bundled_configuration("T1")], ["T1"])
    with pytest.raises(ConfigError):
        GenericReference.load(tmp_path / "none.yaml")
    load_bundled_configuration("T1").save(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text(
        "format: shs-support-configuration\nversion: 1\nstatus: failed\nvalid: false\nviolations: []\n"
    )
    (tmp_path / "region.yaml").write_text("format: shs-trso-region/1\n")
    _, names, skipped = load_configurations(tmp_path)
    assert names == ["a.yaml"] and len(skipped) == 1 and "failed" in skipped[0]


def test_a_configuration_for_the_other_working_side_is_skipped(tmp_path: Path):
    load_bundled_configuration("T1").save(tmp_path / "a_support.yaml")
    text = bundled_configuration_path("T2").read_text().replace("working_side: right", "working_side: left")
    (tmp_path / "b_support.yaml").write_text(text)
    _, names, skipped = load_configurations(tmp_path)
    assert names == ["a_support.yaml"] and len(skipped) == 1
    assert "b_support.yaml" in skipped[0] and "key 'working_side'" in skipped[0]
    _, names, skipped = load_configurations(tmp_path, working_side="left")
    assert names == ["b_support.yaml"] and "a_support.yaml" in skipped[0]


def test_too_many_files_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from shs_runtime.trso import generic

    monkeypatch.setattr(generic, "MAX_CONFIGURATIONS", 3)
    for i in range(4):
        (tmp_path / f"r{i}.yaml").write_text("a: 1\n")
    with pytest.raises(ConfigError, match="too many files"):
        load_configurations(tmp_path)
