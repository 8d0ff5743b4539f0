"""`shs-trso generic DIR --out GENERIC.yaml`: a directory with one valid support configuration and
one bad file (so fewer than the two valid configurations needed: the bad file decides the exit);
the message must name the bad file (and its key), and nothing may be written."""

from __future__ import annotations

import shutil

import pytest

from shs_runtime.cli import trso as trso_cli

from ._harness import T1_SUPPORT, T2_SUPPORT, Set, Special, Text, alias_bomb, deep_flow, latin1, replace_line, write_bad

NAN = float("nan")

CASES: list[tuple[str, object, str | None]] = [
    ("non-utf8", Text(latin1), None),
    ("x_s-nan", Set("x_s.b_x", NAN), "x_s.b_x"),
    ("k_star-strings", Set("k_star[0]", "0.25"), "k_star"),
    ("unknown-key", Set("trainer", "ppo"), "trainer"),
    ("other-working-side", Set("working_side", "left"), "working_side"),
    ("duplicate-key", Text(lambda t: t + "robot: unitree_h1\n"), "robot"),
    ("alias-bomb-typed-key", Text(lambda t: alias_bomb() + "\n" + replace_line(t, r"^k_star:", "k_star: *b7")), None),
    ("deep-nesting", Text(lambda t: t + "extra: " + deep_flow(10_000) + "\n"), None),
    ("directory", Special("directory"), None),
    ("symlink-loop", Special("symlink-loop"), None),
    ("fifo", Special("fifo"), None),
]


@pytest.mark.parametrize(("mutation", "key"), [pytest.param(m, k, id=i) for i, m, k in CASES])
def test_generic_refused(corpus, mutation, key):
    d = corpus.tmp / "configs"
    d.mkdir()
    shutil.copy(T1_SUPPORT, d / "t1_support.yaml")
    bad = write_bad(d / "t2_support.yaml", T2_SUPPORT.read_text(), mutation)
    out = corpus.tmp / "out" / "generic.yaml"
    corpus.refuse(trso_cli.main, ["generic", d, "--out", out], file=bad, key=key, outs=(out, out.parent))


def test_generic_missing_directory(corpus):
    d = corpus.tmp / "no_such_dir"
    out = corpus.tmp / "generic.yaml"
    corpus.refuse(trso_cli.main, ["generic", d, "--out", out], file=d, key=None, outs=(out,))


def test_generic_directory_is_a_file(corpus):
    f = corpus.tmp / "configs.yaml"
    shutil.copy(T1_SUPPORT, f)
    out = corpus.tmp / "generic.yaml"
    corpus.refuse(trso_cli.main, ["generic", f, "--out", out], file=f, key=None, outs=(out,))


def test_generic_empty_directory(corpus):
    d = corpus.tmp / "configs"
    d.mkdir()
    out = corpus.tmp / "generic.yaml"
    corpus.refuse(trso_cli.main, ["generic", d, "--out", out], file=d, key=None, outs=(out,))


def test_generic_out_is_a_directory(corpus):
    d = corpus.tmp / "configs"
    d.mkdir()
    shutil.copy(T1_SUPPORT, d / "t1_support.yaml")
    shutil.copy(T2_SUPPORT, d / "t2_support.yaml")
    out = corpus.tmp / "existing_dir"
    out.mkdir()
    corpus.refuse(trso_cli.main, ["generic", d, "--out", out], file=None, key="--out")
