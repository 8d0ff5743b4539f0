"""The robot description file goes through `hal.schema` (read_text + strict JSON)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hal.errors import ConfigError
from hal.robot.description import load_description

BUNDLED = Path(__file__).resolve().parents[3] / "hal" / "robot" / "data" / "g1_29dof.json"


def test_the_bundled_description_loads_from_a_path():
    assert load_description(BUNDLED).name == load_description().name


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[1, 2]", "expected a JSON object"),
        ('{"robot": NaN}', "key 'robot': must be a finite number"),
        ('{"robot": "g1", "robot": "h1"}', "key 'robot': duplicate key"),
        ('{"robot": "g1", "bodies": []}', "key 'actuators': missing key"),
        ('{"robot": "g1", "bodies": [{"name": "b"}], "actuators": {}}', "key 'parent': missing key"),
        ('{"robot": "g1", "bodies": 5, "actuators": {}}', "malformed robot description"),
        ('{"robot": ' + "[" * 100 + "]" * 100 + "}", "nested deeper"),
        ('{"robot": ', "invalid JSON"),
    ],
)
def test_a_malformed_description_is_a_config_error_naming_the_file(tmp_path: Path, text: str, says: str):
    p = tmp_path / "robot.json"
    p.write_text(text)
    with pytest.raises(ConfigError, match=says) as err:
        load_description(p)
    assert str(p) in str(err.value)


def test_unreadable_descriptions_are_refused(tmp_path: Path):
    with pytest.raises(ConfigError, match="it is a directory"):
        load_description(tmp_path)
    p = tmp_path / "latin1.json"
    p.write_bytes(json.dumps({"robot": "g1"}).encode().replace(b"g1", b"g\xf61"))
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_description(p)
