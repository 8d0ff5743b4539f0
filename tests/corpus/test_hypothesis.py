"""Hypothesis-generated YAML fed to the loaders: random nested mappings / lists / scalars (NaN and
infinities, huge integers, random unicode keys), valid files with one subtree replaced by such a
structure, and random YAML-ish text. Each loader must either load the file or raise
`ConfigError` (never another exception), within 5 s."""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.errors import ConfigError
from hal.schema import schema_fields, to_dict
from safety.config import load_safety_config
from shs_runtime.cli import run as run_cli
from shs_runtime.cli.run import RunConfig
from shs_runtime.trso.regions import RegionFile, load_region
from shs_runtime.trso.support import InvalidSupportConfigurationError, SupportConfiguration

from ._harness import DEFAULT_SAFETY, MAX_SECONDS, T1_REGION, T1_SUPPORT

pytestmark = pytest.mark.filterwarnings("ignore::hypothesis.errors.HypothesisWarning")  # large reprs of big files

SETTINGS = settings(
    max_examples=40,
    deadline=None,  # timed below: a slow example fails with its duration
    database=None,  # write nothing into the work tree
    derandomize=True,  # the same examples every run: a failure list that other engineers can reproduce
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


# ------------------------------------------------------------------------------ strategies
def _names(cls: type) -> list[str]:
    return sorted({n.rsplit(".", 1)[-1] for n, _ in schema_fields(cls)})


RUN_KEYS = _names(RunConfig)
REGION_KEYS = _names(RegionFile)

# (a 5000-digit integer is in YAML_TEXT: Hypothesis can not print one in a failure report)
HUGE_INTS = st.sampled_from([10**20, -(10**20), 2**63, 2**64 + 1, 10**300, 10**4299, -(10**4299)])
FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0, 1e12]),
)
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    HUGE_INTS,
    FLOATS,
    st.text(max_size=16),
    st.sampled_from(["", "yes", "no", "null", "~", ".nan", "-.inf", "0x1F", "1e400", "1_000", "0o17", "left", "right",
                     "sim", "policy", "2024-01-01", "!!binary", "*alias", "&anchor", "<<", "\u0000", "\ud7ff",
                     "\U0001f916", "a" * 5000]),
)


def keys(known: list[str]) -> st.SearchStrategy[Any]:
    return st.one_of(
        st.sampled_from(known),
        st.text(min_size=0, max_size=12),  # random unicode keys
        st.integers(min_value=-5, max_value=5),
        st.booleans(),
        st.none(),
        st.floats(allow_nan=False, allow_infinity=True),
    )


def structures(known: list[str]) -> st.SearchStrategy[Any]:
    return st.recursive(
        SCALARS,
        lambda inner: st.one_of(
            st.lists(inner, max_size=6),
            st.dictionaries(keys(known), inner, max_size=6),
        ),
        max_leaves=40,
    )


def top_level(known: list[str]) -> st.SearchStrategy[Any]:
    # mostly mappings (a config file), sometimes anything
    return st.one_of(st.dictionaries(keys(known), structures(known), max_size=8), structures(known))


def _paths(data: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _paths(v, (*prefix, i))


@st.composite
def mutated(draw: st.DrawFn, valid: dict[str, Any], known: list[str]) -> Any:
    """The valid data with 1-3 subtrees replaced by random structures (or new random keys)."""
    import copy

    data = copy.deepcopy(valid)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(data) if p]
        path = draw(st.sampled_from(paths))
        node = data
        for p in path[:-1]:
            node = node[p]
        if draw(st.booleans()) or not isinstance(node, dict):
            node[path[-1]] = draw(structures(known))
        else:
            node[draw(keys(known))] = draw(structures(known))
    return data


TOKENS = st.sampled_from([
    "a", "b:", "key: ", ": ", "- ", "-", "\n", "  ", "\t", "{", "}", "[", "]", ",", "&x ", "*x", "<<: ", "? ",
    "!!str ", "!!python/object:os.system ", "!!binary ", "!!float ", "'", '"', "#", "---\n", "...\n", "%YAML 1.1\n",
    ".nan", ".inf", "-.inf", "1e400", "9" * 5000, "0x", "~", "null", "true", "|\n", ">\n", "\\", "\x00", "\x85",
    "\ufeff", "\U0001f916", "duration", "runner", "sim", "samples", "forces", "count", "grid", "name", "T1",
])
YAML_TEXT = st.lists(TOKENS, max_size=60).map("".join)


# --------------------------------------------------------------------------------- checking
@contextlib.contextmanager
def alarm(seconds: float) -> Iterator[None]:
    """Raise TimeoutError in the main thread after `seconds` (a hang fails instead of blocking)."""

    def fire(signum: int, frame: object) -> None:
        raise TimeoutError(f"loader still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def dump(data: Any) -> str:
    old = sys.get_int_max_str_digits()
    sys.set_int_max_str_digits(0)  # the dumper may write long integers; the loader sees the default cap
    try:
        return yaml.safe_dump(data, allow_unicode=True, sort_keys=False)
    finally:
        sys.set_int_max_str_digits(old)


def check_loader(load: Callable[[Path], Any], content: str | bytes, *, name: str,
                 allowed: tuple[type[BaseException], ...] = (ConfigError,)) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8", errors="surrogatepass")
        t0 = time.perf_counter()
        try:
            with alarm(2 * MAX_SECONDS):
                load(path)
        except allowed:
            pass
        elapsed = time.perf_counter() - t0
        assert elapsed < MAX_SECONDS, f"took {elapsed:.1f} s"


def load_run_config(path: Path) -> Any:
    return run_cli.resolve_config(run_cli.build_parser().parse_args(["--config", str(path)]))


def load_support(path: Path) -> Any:
    return SupportConfiguration.load(path)


VALID_RUN = to_dict(RunConfig())
VALID_REGION = yaml.safe_load(T1_REGION.read_text())
VALID_SAFETY = yaml.safe_load(DEFAULT_SAFETY.read_text())
VALID_SUPPORT = yaml.safe_load(T1_SUPPORT.read_text())
SAFETY_KEYS = sorted({k for p in _paths(VALID_SAFETY) for k in p if isinstance(k, str)})
SUPPORT_KEYS = sorted({k for p in _paths(VALID_SUPPORT) for k in p if isinstance(k, str)})


# ------------------------------------------------------------------------------------ tests
@SETTINGS
@given(data=top_level(RUN_KEYS))
def test_run_config_random_structures(data):
    check_loader(load_run_config, dump(data), name="run.yaml")


@SETTINGS
@given(data=mutated(VALID_RUN, RUN_KEYS))
def test_run_config_mutated_valid_file(data):
    check_loader(load_run_config, dump(data), name="run.yaml")


@settings(SETTINGS, max_examples=60)
@given(text=YAML_TEXT)
def test_run_config_random_text(text):
    check_loader(load_run_config, text.encode("utf-8", errors="surrogatepass"), name="run.yaml")


@SETTINGS
@given(data=top_level(REGION_KEYS))
def test_region_random_structures(data):
    check_loader(load_region, dump(data), name="region.yaml")


@SETTINGS
@given(data=mutated(VALID_REGION, REGION_KEYS))
def test_region_mutated_valid_file(data):
    check_loader(load_region, dump(data), name="region.yaml")


@settings(SETTINGS, max_examples=60)
@given(text=YAML_TEXT)
def test_region_random_text(text):
    check_loader(load_region, text.encode("utf-8", errors="surrogatepass"), name="region.yaml")


@settings(SETTINGS, max_examples=25)
@given(data=mutated(VALID_SAFETY, SAFETY_KEYS))
def test_safety_config_mutated_valid_file(data):
    check_loader(load_safety_config, dump(data), name="safety.yaml")


@settings(SETTINGS, max_examples=15)
@given(data=mutated(VALID_SUPPORT, SUPPORT_KEYS))
def test_support_mutated_valid_file(data):
    check_loader(load_support, dump(data), name="support.yaml",
                 allowed=(ConfigError, InvalidSupportConfigurationError))


# Explicit YAML tags whose PyYAML constructors raise something other than YAMLError on odd input
# (found by the random-text tests above; kept as fixed examples so they stay covered).
TAG_TRAPS = ["a: !!float", "a: !!int", "a: !!bool maybe", "a: !!timestamp", "a: !!set [1]", "a: !!map [1]"]


@pytest.mark.parametrize("loader", ["run-config", "region"])
@pytest.mark.parametrize("text", TAG_TRAPS)
def test_yaml_tag_traps(loader, text):
    load, name = (load_run_config, "run.yaml") if loader == "run-config" else (load_region, "region.yaml")
    check_loader(load, text, name=name)
