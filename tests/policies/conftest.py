"""Bundles generated for the policy tests: a synthetic one (random 256-256-128 ELU MLPs) and
helpers to copy and mutate it."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from policies.export import default_manifest, make_synthetic_bundle, mlp_to_onnx, write_bundle
from policies.observation import OBS_SIZE


@pytest.fixture(scope="session")
def synthetic_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A valid bundle with its contract in manifest.yaml and in both ONNX files."""
    return make_synthetic_bundle(tmp_path_factory.mktemp("bundles") / "synthetic", seed=1)


@pytest.fixture
def bundle_copy(synthetic_bundle: Path, tmp_path: Path) -> Path:
    """A private copy of the synthetic bundle that a test may break."""
    return Path(shutil.copytree(synthetic_bundle, tmp_path / "bundle"))


def read_manifest(bundle: Path) -> dict[str, Any]:
    return yaml.safe_load((bundle / "manifest.yaml").read_text())


def write_manifest(bundle: Path, data: dict[str, Any]) -> None:
    (bundle / "manifest.yaml").write_text(yaml.safe_dump(data, sort_keys=False))


def edit_manifest(bundle: Path, fn: Callable[[dict[str, Any]], None]) -> Path:
    data = read_manifest(bundle)
    fn(data)
    write_manifest(bundle, data)
    return bundle


def constant_bundle(
    directory: Path,
    a_arm: np.ndarray,
    a_body: np.ndarray,
    *,
    embed_contract: bool = True,
    **manifest_kwargs: Any,
) -> Path:
    """A bundle whose actors output constants (last layer zero weights, bias = the action)."""
    rng = np.random.default_rng(0)

    def net(a: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        W0 = (rng.standard_normal((OBS_SIZE, 16)) * 0.1).astype(np.float32)
        return [(W0, np.zeros(16, np.float32)), (np.zeros((16, a.size), np.float32), a.astype(np.float32))]

    manifest = default_manifest(**manifest_kwargs)
    models = {"arm": mlp_to_onnx(net(a_arm)), "body": mlp_to_onnx(net(a_body))}
    return write_bundle(directory, manifest, models, embed_contract=embed_contract)
