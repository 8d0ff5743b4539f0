"""Typed YAML configs: every error names the source and the dotted key."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from hal.errors import ConfigError
from hal.schema import from_dict, load_config, require, to_dict


@dataclass(frozen=True, kw_only=True)
class Inner:
    gain: float = 1.0
    mode: Literal["a", "b"] = "a"

    def validate(self, source: str) -> None:
        require(self.gain > 0, "must be > 0", source=source, key="gain", found=self.gain)


@dataclass(frozen=True, kw_only=True)
class Outer:
    name: str
    size: tuple[float, float] = (1.0, 2.0)
    count: int = 3
    inner: Inner = field(default_factory=Inner)
    optional: float | None = None


def test_round_trip_and_defaults():
    cfg = from_dict(Outer, {"name": "x", "inner": {"mode": "b"}})
    assert cfg.inner.mode == "b" and cfg.size == (1.0, 2.0)
    assert from_dict(Outer, to_dict(cfg)) == cfg


@pytest.mark.parametrize(
    ("data", "pattern"),
    [
        ({}, "key 'name': missing required key"),
        ({"name": "x", "colour": 1}, "key 'colour': unknown key"),
        ({"name": "x", "size": [1.0]}, "key 'size': wrong length"),
        ({"name": "x", "count": 1.5}, "key 'count': expected an integer"),
        ({"name": "x", "count": True}, "key 'count': expected an integer"),
        ({"name": 3}, "key 'name': expected a string"),
        ({"name": "x", "inner": {"mode": "c"}}, r"key 'inner.mode': invalid choice \(expected one of \['a', 'b'\]"),
        ({"name": "x", "inner": {"gain": -1}}, "key 'inner.gain': must be > 0"),
        ({"name": "x", "inner": 4}, "key 'inner': expected a mapping"),
        ({"name": "x", "optional": "no"}, "key 'optional': expected a number"),
    ],
)
def test_errors_name_the_key(data, pattern):
    with pytest.raises(ConfigError, match=pattern) as exc:
        from_dict(Outer, data, source="cfg.yaml")
    assert str(exc.value).startswith("cfg.yaml")


def test_load_config_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_config(Outer, bad)
    with pytest.raises(ConfigError, match="cannot read file"):
        load_config(Outer, tmp_path / "missing.yaml")
