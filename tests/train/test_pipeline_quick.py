"""`shs-train --quick`: the whole pipeline on tiny data (no quality asserted).

Two short teacher episodes on T1, one DAgger round, one epoch, the export through
`policies.export.write_bundle`, the loader, `shs-policy check` (2 s in ACTIVE), the log.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from policies.bundle import load_bundle
from policies.dual_policy import DualPolicyController
from policies.observation import OBS_SIZE
from shs_runtime.train.cli import main
from shs_runtime.train.dagger import LOG_FILE, MAX_BUNDLE_BYTES


@pytest.mark.slow
def test_quick_pipeline_writes_a_bundle_that_loads_and_runs(tmp_path: Path) -> None:
    out, work = tmp_path / "bundle", tmp_path / "work"
    rc = main(["--out", str(out), "--work", str(work), "--quick", "--jobs", "1", "--no-progress"])
    assert rc == 0

    bundle = load_bundle(out)  # the loader's every check (contract, ONNX signatures, normalisers)
    prov = bundle.manifest.provenance
    assert prov["trained"] is True and prov["quick"] is True
    assert prov["teacher"]["controller"] == "policies.bracing.BracingController"
    assert len(prov["data_sha256"]) == 1 and prov["commit"]
    DualPolicyController(bundle)  # runs its warm-up: finite outputs
    assert sum(p.stat().st_size for p in out.iterdir()) <= MAX_BUNDLE_BYTES

    log = json.loads((out / LOG_FILE).read_text())
    (r0,) = log["rounds"]
    assert r0["beta"] == 1.0 and r0["episodes"] == 2 and r0["samples"] > 0
    assert r0["fit"]["epochs"] == 1 and np.isfinite(r0["fit"]["train_loss"][0])
    # The check ran the bundle in the sim (2 s asked); a one-epoch student may fall: not asserted.
    assert log["check"]["ok"] and log["check"]["policy_ticks"] >= 1 and not log["check"]["non_finite_actions"]

    data = np.load(r0["data_file"])
    assert data["obs"].shape == (r0["samples"], OBS_SIZE) and data["labels"].shape == (r0["samples"], 29)
    assert (work / "checkpoints" / "round_0.pt").is_file()


def test_bad_arguments_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "b"), "--jobs", "0"])
    assert e.value.code == 2
    assert "--jobs" in capsys.readouterr().err
