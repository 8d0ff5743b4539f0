"""SAFETY.md rows that need the G1 (DDS) backend, and the row covered by the policy suite."""

from __future__ import annotations

import pytest

DDS = "needs the G1 DDS backend (hal/g1), which does not exist yet"


@pytest.mark.skip(reason=f"wrong mode_machine -> refuse to start: {DDS}")
def test_wrong_mode_machine_is_refused() -> None: ...


@pytest.mark.skip(reason=f"a second rt/lowcmd writer -> refuse to start: {DDS}")
def test_second_lowcmd_writer_is_refused() -> None: ...


@pytest.mark.skip(
    reason=f"bad LowState CRC -> drop the frame: {DDS} (a dropped frame is covered by the frame-gate tests)"
)
def test_bad_crc_frames_are_dropped() -> None: ...


def test_joint_order_mismatch_is_covered_by_the_bundle_tests():
    """Joint order/sign mismatch between policy and robot: refuse to load, naming the joints.

    Covered by tests/policies/test_bundle.py (test_two_joint_names_swapped_in_manifest_vs_onnx,
    test_two_observation_joints_swapped, test_joint_swapped_between_arm_and_body,
    test_q0_of_two_joints_swapped). Here: the contract check exists and refuses a swap.
    """
    import shutil
    import tempfile
    from pathlib import Path

    import yaml

    from policies.bundle import ContractMismatchError, load_bundle
    from policies.export import make_synthetic_bundle

    with tempfile.TemporaryDirectory() as d:
        b = make_synthetic_bundle(Path(d) / "b", seed=1)
        m = yaml.safe_load((b / "manifest.yaml").read_text())
        j = m["actors"]["body"]["joint_names"]
        j[1], j[2] = j[2], j[1]
        (b / "manifest.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
        with pytest.raises(ContractMismatchError, match="left_hip_roll_joint"):
            load_bundle(b)
        shutil.rmtree(b)
