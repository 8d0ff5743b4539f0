"""`shs-run --record` and `--backend replay`: the file (read by the mcap library's own reader, not
ours), bit-identical replay, difference reports, and the refusals."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from hal.record.schema import CHANNELS, META_ATTACHMENTS, META_CONFIG, META_RUN, SCHEMA_VERSION
from policies.export import make_synthetic_bundle
from shs_runtime.cli.run import main

RUN = ["--no-keyboard", "--quiet"]


def run(argv: list[str]) -> int:
    return main([*argv, *RUN])


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 s of the hold in the lockstep sim (ramp 2 s, hold 3 s), recorded."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    assert run(["--backend", "sim", "--controller", "hold", "--duration", "5", "--record", str(path)]) == 0
    return path


def replay(tmp_path: Path, recording: Path, *extra: str) -> tuple[int, dict[str, Any]]:
    out = tmp_path / "s.json"
    code = run(["--backend", "replay", "--recording", str(recording), "--summary-json", str(out), *extra])
    return code, json.loads(out.read_text())


# ---------------------------------------------------------------------------------- the file


def test_an_independent_reader_finds_one_valid_state_message_per_tick(recording):
    validators: dict[str, jsonschema.Draft202012Validator] = {}
    ticks: dict[str, list[int]] = {name: [] for name in CHANNELS}
    with recording.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema" and channel.message_encoding == "json"
            if channel.topic not in validators:
                validators[channel.topic] = jsonschema.Draft202012Validator(json.loads(schema.data))
            msg = json.loads(message.data)
            validators[channel.topic].validate(msg)
            ticks[channel.topic[1:]].append(msg["tick"])
        stats = reader.get_summary().statistics
    assert ticks["state"] == list(range(1000))  # exactly one per PD tick of the 5 s
    assert ticks["command"] == list(range(1000))
    assert stats.message_count == sum(len(v) for v in ticks.values())
    # The hold's targets at 50 Hz in HOLD (from 2 s), the 10 Hz channels, the sim truth.
    assert ticks["control"] == list(range(400, 1000, 4))
    assert len(ticks["timing"]) == len(ticks["truth"]) == 50


def test_state_messages_have_every_required_key(recording):
    required = CHANNELS["state"].schema["required"]
    with recording.open("rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=["/state"]):
            msg = json.loads(message.data)
            assert set(required) <= set(msg)
            assert len(msg["q"]) == len(msg["dq"]) == len(msg["tau_est"]) == 29


def test_the_run_metadata_and_files_are_in_the_recording(recording):
    with recording.open("rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        files = {a.name: a for a in reader.iter_attachments()}
    run_meta = meta[META_RUN]
    assert run_meta["schema_version"] == str(SCHEMA_VERSION)
    assert run_meta["robot"] == "unitree_g1_29dof_rev_1_0" and run_meta["working_side"] == "right"
    assert (run_meta["backend"], run_meta["controller"], run_meta["clock"]) == ("sim", "hold", "lockstep")
    config = json.loads(meta[META_CONFIG]["json"])
    assert config["controller"] == "hold" and config["runner"]["ramp_duration"] == 2.0
    desc = files["robot_description.json"]
    assert meta[META_ATTACHMENTS]["robot_description.json"] == hashlib.sha256(desc.data).hexdigest()
    assert json.loads(desc.data)["robot"] == run_meta["robot"]
    assert meta["shs.run_end"]["ticks"] == "1000" and meta["shs.run_end"]["missing_ticks"] == "0"


def test_recording_refuses_to_overwrite_a_file(tmp_path, capsys):
    existing = tmp_path / "run.mcap"
    existing.write_bytes(b"precious")
    assert run(["--controller", "hold", "--duration", "0.2", "--record", str(existing)]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and "--record" in err and str(existing) in err
    assert existing.read_bytes() == b"precious"


def test_a_directory_gets_a_timestamped_recording(tmp_path):
    assert run(["--controller", "hold", "--duration", "0.2", "--record", str(tmp_path)]) == 0
    (file,) = tmp_path.glob("shs-run-*.mcap")
    assert file.stat().st_size > 0


# -------------------------------------------------------------------------------- the replay


def test_replay_with_the_same_controller_is_bit_identical(tmp_path, recording):
    code, summary = replay(tmp_path, recording, "--controller", "hold")
    r = summary["replay"]
    assert code == 0 and summary["backend"] == "replay"
    assert r["max_abs_command_difference"] == 0 and r["identical"] is True
    assert r["first_difference_tick"] is None and r["differing_ticks"] == 0 and r["mode_differences"] == 0
    assert r["ticks"] == r["recorded_ticks"] == 1000 and summary["ticks"] == 1000
    assert r["truncated"] is False and r["notes"] == []
    assert summary["modes"]["ramp"] == 400 and summary["modes"]["hold"] == 600  # lined up tick by tick


def test_replay_with_another_controller_reports_where_and_which_joints(tmp_path, recording):
    code, summary = replay(tmp_path, recording, "--controller", "bracing")
    r = summary["replay"]
    assert code == 0 and r["identical"] is False
    # Ramp 2 s and hold 1 s are the same; the bracing controller takes over at 3.0 s.
    assert r["first_difference_tick"] == 600 and r["first_difference_t"] == pytest.approx(3.0)
    assert r["first_mode_difference"] == {"tick": 600, "recorded": "hold", "replayed": "active"}
    assert r["max_abs_command_difference"] > 0
    joint = r["per_joint"]["right_shoulder_pitch_joint"]  # the working arm moves
    assert joint["first_tick"] >= 600 and joint["max_abs"] > 0 and joint["field"] in ("q", "kp", "kd", "tau_ff")
    assert any("controller differs: recorded hold, replayed bracing" in n for n in r["notes"])


def test_replay_with_a_changed_configuration_names_the_key(tmp_path, recording):
    cfg = tmp_path / "ramp.yaml"
    cfg.write_text("runner:\n  ramp_duration: 2.5\n")
    code, summary = replay(tmp_path, recording, "--config", str(cfg))
    r = summary["replay"]
    assert code == 0 and r["first_difference_tick"] == 1  # the ramp's blend differs from its second tick
    assert any("runner.ramp_duration (2.0 -> 2.5)" in n for n in r["notes"])


def test_replay_of_a_truncated_recording_replays_what_is_readable(tmp_path, recording, capsys):
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    code, summary = replay(tmp_path, cut, "--controller", "hold")
    r = summary["replay"]
    assert code == 0 and r["truncated"] is True and r["identical"] is True
    assert 0 < r["ticks"] < 1000 and r["ticks"] % 100 == 0  # whole 0.5 s chunks
    assert summary["ticks"] == r["ticks"]
    assert any("truncated recording" in n for n in r["notes"])


def _rewrite(src: Path, dst: Path, run_changes: dict[str, str]) -> None:
    """A copy of a recording with some `shs.run` metadata changed (records copied one by one)."""
    with src.open("rb") as f, dst.open("wb") as out:
        w = Writer(out)
        w.start()
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for record in StreamReader(f, emit_chunks=True).records:
            for r in breakup_chunk(record) if isinstance(record, Chunk) else [record]:
                if isinstance(r, Metadata):
                    w.add_metadata(r.name, {**r.metadata, **run_changes} if r.name == META_RUN else r.metadata)
                elif isinstance(r, Attachment):
                    w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                elif isinstance(r, Schema):
                    schema_ids[r.id] = w.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, Channel):
                    channel_ids[r.id] = w.register_channel(r.topic, r.message_encoding, schema_ids[r.schema_id])
                elif isinstance(r, Message):
                    w.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
        w.finish()


@pytest.mark.parametrize(
    ("change", "key"),
    [({"schema_version": "2"}, "shs.run.schema_version"), ({"robot": "h1"}, "shs.run.robot")],
    ids=["other-schema-version", "other-robot"],
)
def test_replay_refuses_a_recording_of_another_schema_version_or_robot(tmp_path, recording, capsys, change, key):
    other = tmp_path / "other.mcap"
    _rewrite(recording, other, change)
    assert run(["--backend", "replay", "--recording", str(other)]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and str(other) in err and key in err


def test_replay_refuses_another_working_side(tmp_path, recording, capsys):
    cfg = tmp_path / "left.yaml"
    cfg.write_text("sim:\n  scene:\n    working_side: left\n")
    assert run(["--backend", "replay", "--recording", str(recording), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and "sim.scene.working_side" in err and "another working side" in err


@pytest.mark.parametrize("content", [b"", b"hello, not an MCAP file\n"], ids=["empty", "text"])
def test_replay_refuses_a_file_that_is_not_mcap(tmp_path, capsys, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    assert run(["--backend", "replay", "--recording", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and str(bad) in err and "not an MCAP file" in err


def test_replay_needs_a_recording(capsys):
    assert run(["--backend", "replay"]) == 2
    err = capsys.readouterr().err
    assert err.count("shs-run: error:") == 1 and "--recording" in err


def test_a_recording_without_replay_is_refused(tmp_path, recording, capsys):
    assert run(["--backend", "sim", "--recording", str(recording)]) == 2
    assert "--recording" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the policy


@pytest.fixture(scope="module")
def policy_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """4 s of a synthetic policy (ACTIVE from 3 s, on the controller's worker thread), recorded."""
    d = tmp_path_factory.mktemp("policy")
    bundle = make_synthetic_bundle(d / "bundle", seed=1)
    path = d / "policy.mcap"
    argv = ["--backend", "sim", "--controller", "policy", "--bundle", str(bundle), "--duration", "4"]
    assert run([*argv, "--record", str(path)]) == 0
    return path, bundle


def test_policy_replay_is_bit_identical_and_records_the_controller_io(tmp_path, policy_recording):
    path, _bundle = policy_recording
    code, summary = replay(tmp_path, path)
    assert code == 0 and summary["replay"]["identical"] is True and summary["replay"]["ticks"] == 800
    with path.open("rb") as f:
        reader = make_reader(f)
        control = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/control"])]
        names = {a.name for a in reader.iter_attachments()}
    active = [c for c in control if c["controller"] == "policy"]
    assert active and active[0]["tick"] == 600 and all(c["submitted_tick"] == c["tick"] for c in active)
    assert len(active[0]["extras"]["observation"]) == 143 and len(active[0]["extras"]["actions"]) == 29
    assert active[0]["task"]["force"] == 15.0 and len(active[0]["targets"]["q"]) == 29
    assert {"bundle/manifest.yaml", "support.yaml", "calibration.json", "robot_description.json"} <= names


def test_policy_replay_with_another_bundle_gives_a_per_joint_report(tmp_path, policy_recording):
    path, _bundle = policy_recording
    other = make_synthetic_bundle(tmp_path / "other", seed=2)
    code, summary = replay(tmp_path, path, "--bundle", str(other))
    r = summary["replay"]
    assert code == 0 and r["first_difference_tick"] == 600 and r["mode_differences"] == 0
    assert len(r["per_joint"]) > 10 and all(d["first_tick"] >= 600 for d in r["per_joint"].values())
    assert any("bundle differs: arm ONNX sha256" in n for n in r["notes"])
