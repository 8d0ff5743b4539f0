"""Fixtures of the malformed-input corpus: the valid inputs every bad one is mutated from.

`shared` is one session directory holding a valid policy bundle, the T1 region and its solved
support configuration (copies: the cases must not write into it, and the corpus checks that).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from ._harness import T1_REGION, T1_SUPPORT, Result, assert_refused, run_forked, run_subprocess, snapshot


@dataclass(frozen=True)
class Shared:
    root: Path
    bundle: Path
    """A valid bundle (contract in manifest.yaml and in both ONNX files)."""
    bundle_no_manifest: Path
    """A valid bundle whose contract is only in the ONNX metadata_props."""
    region: Path
    support: Path


def _preload() -> None:
    """Import what the CLIs import lazily, once, before the first fork (each forked case would
    otherwise import scipy, matplotlib, ONNX Runtime... again: ~0.3 s a case)."""
    import importlib

    for name in (
        "matplotlib.pyplot",
        "onnxruntime",
        "scipy.optimize",
        "policies.dual_policy",
        "policies.task",
        "shs_runtime.cli.eval",
        "shs_runtime.cli.policy",
        "shs_runtime.cli.run",
        "shs_runtime.cli.trso",
        "shs_runtime.eval.experiments",
        "shs_runtime.eval.report",
        "shs_runtime.trso.generic",
        "shs_runtime.trso.optimiser",
        "shs_runtime.trso.plot",
        "shs_runtime.trso.regions",
        "shs_runtime.trso.support",
    ):
        importlib.import_module(name)


@pytest.fixture(scope="session")
def shared(tmp_path_factory: pytest.TempPathFactory) -> Shared:
    from policies.export import make_synthetic_bundle

    _preload()
    root = tmp_path_factory.mktemp("corpus_shared")
    bundle = make_synthetic_bundle(root / "bundle", seed=3, hidden=(16,))
    bare = make_synthetic_bundle(root / "bundle_no_manifest", seed=3, hidden=(16,), write_manifest=False)
    region = Path(shutil.copy(T1_REGION, root / "t1.yaml"))
    support = Path(shutil.copy(T1_SUPPORT, root / "t1_support.yaml"))
    return Shared(root=root, bundle=bundle, bundle_no_manifest=bare, region=region, support=support)


@dataclass
class Runner:
    """Runs one case: snapshot, run the CLI in a forked child, snapshot, check the refusal."""

    tmp: Path
    shared: Shared

    def refuse(
        self,
        main: Callable[[list[str]], object] | str,
        argv: list[str | Path],
        *,
        file: str | Path | None,
        key: str | None,
        outs: tuple[Path, ...] = (),
        run: Callable[..., Result] | None = None,
    ) -> Result:
        roots = (self.tmp, self.shared.root)
        before = snapshot(*roots)
        r = (run or run_forked)(main, argv, cwd=self.tmp)
        after = snapshot(*roots)
        if os.environ.get("CORPUS_VERBOSE"):  # CORPUS_VERBOSE=1 pytest -s: print every message
            print(f"\n[{r.code}, {r.elapsed:.2f} s] {r.stderr.strip()[:600]}")
        assert_refused(r, file=file, key=key, outs=outs, before=before, after=after)
        return r


    def refuse_script(self, script: str, argv: list[str | Path], **kwargs: object) -> Result:
        """The same, running the real console script `.venv/bin/<script>` as a subprocess."""
        def run(s: str, a: list[str | Path], cwd: Path) -> Result:
            return run_subprocess([s, *a], cwd=cwd)

        return self.refuse(script, argv, run=run, **kwargs)  # type: ignore[arg-type]


@pytest.fixture
def corpus(tmp_path: Path, shared: Shared) -> Runner:
    work = tmp_path / "case"
    work.mkdir()
    return Runner(tmp=work, shared=shared)
