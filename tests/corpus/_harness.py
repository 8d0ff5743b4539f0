"""Harness of the malformed-input corpus (project issue 9).

Every case runs one CLI entry point (`main(argv)`) on one bad input and checks the refusal
contract:

- exit code 2;
- stderr has exactly one `error:` line and no "Traceback";
- the message names the file (its path or its name) and, where one exists, the dotted key;
- the command finishes in < `MAX_SECONDS` (a hang is killed after `KILL_SECONDS`);
- nothing is written (the output path does not exist afterwards, no file in the case's
  directory or in the shared valid inputs appears, changes or disappears).

`run_forked` runs `main(argv)` in a forked child of the test process: the modules are already
imported (fast, like an in-process call), but a hang can be killed, a crash can not take the
test session down, and what reaches the child's stderr is exactly what a console script would
print (an escaping exception is printed as a traceback, exit code 1). `run_subprocess` runs the
real console script in `.venv/bin` for the few cases that prove it end to end.

Forking is safe here because the test process runs no other threads when a case forks (the
corpus starts none, and `conftest._preload` imports the lazily imported modules first). A
thread of an earlier test left running (holding a lock at fork time) could make a child block:
that shows as a HANG of the case, not as a hang of the session.
"""

from __future__ import annotations

import io
import os
import re
import resource
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

MAX_SECONDS = 5.0
"""Every refusal must finish within this [s]."""
KILL_SECONDS = 10.0
"""A case still running after this is killed and reported as a hang [s]."""
EXTRA_ADDRESS_SPACE = 3 << 30
"""A forked case may grow its address space by this much (an alias bomb must not take the machine) [bytes]."""

VENV_BIN = Path(sys.executable).parent

# The valid inputs the cases mutate (read only; the cases write copies).
REPO = Path(__file__).resolve().parents[2]
T1_REGION = REPO / "shs_runtime" / "trso" / "data" / "t1.yaml"
T1_SUPPORT = REPO / "shs_runtime" / "trso" / "data" / "t1_support.yaml"
T2_SUPPORT = REPO / "shs_runtime" / "trso" / "data" / "t2_support.yaml"
DEFAULT_SAFETY = REPO / "safety" / "default_safety.yaml"


# ---------------------------------------------------------------------------------- running
@dataclass(frozen=True)
class Result:
    code: int | None
    """Exit code (None: killed after `KILL_SECONDS`)."""
    stdout: str
    stderr: str
    elapsed: float
    """Wall time [s]."""

    @property
    def hung(self) -> bool:
        return self.code is None


def _child(main: Callable[[list[str]], Any], argv: list[str], cwd: Path, out_fd: int, err_fd: int) -> None:
    code = 1
    try:
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        vm = _vm_size()
        if vm is not None:
            limit = vm + EXTRA_ADDRESS_SPACE
            soft = limit if hard == resource.RLIM_INFINITY else min(limit, hard)
            resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        sys.stdin = open(os.devnull)  # noqa: SIM115 - lives as long as the child
        sys.stdout = io.TextIOWrapper(os.fdopen(1, "wb", closefd=False), write_through=True)
        sys.stderr = io.TextIOWrapper(os.fdopen(2, "wb", closefd=False), write_through=True)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.chdir(cwd)
        try:
            rc = main(argv)
            code = 0 if rc is None else (rc if isinstance(rc, int) else 1)
        except SystemExit as exc:  # what the console-script wrapper does with sys.exit(main())
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:  # the interpreter prints it and exits 1
            traceback.print_exc()
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code & 0xFF)


def _vm_size() -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def run_forked(
    main: Callable[[list[str]], Any], argv: Sequence[str | Path], *, cwd: Path, timeout: float = KILL_SECONDS
) -> Result:
    """Run `main(argv)` in a forked child with `cwd` as working directory; kill it after `timeout`.

    With another thread alive (an earlier test's), forking could copy a held lock into the child:
    the case then runs `main` in a fresh interpreter instead (slower, same contract).
    """
    args = [str(a) for a in argv]
    if threading.active_count() > 1:
        return _run_fresh(main, args, cwd=cwd, timeout=timeout)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        t0 = time.perf_counter()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            _child(main, args, cwd, out.fileno(), err.fileno())
        code: int | None = None
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                code = os.waitstatus_to_exitcode(status)
                break
            if time.perf_counter() - t0 > timeout:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                break
            time.sleep(0.01)
        elapsed = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        return Result(code, out.read().decode(errors="replace"), err.read().decode(errors="replace"), elapsed)


def _run_fresh(main: Callable[[list[str]], Any], args: list[str], *, cwd: Path, timeout: float) -> Result:
    code = f"import sys; from {main.__module__} import {main.__name__} as m; sys.exit(m(sys.argv[1:]))"
    return _run_process([sys.executable, "-c", code, *args], cwd=cwd, timeout=timeout)


def run_subprocess(argv: Sequence[str | Path], *, cwd: Path, timeout: float = KILL_SECONDS) -> Result:
    """Run a console script (`argv[0]` in the venv's bin) as its own process group."""
    cmd = [str(VENV_BIN / str(argv[0])), *(str(a) for a in argv[1:])]
    return _run_process(cmd, cwd=cwd, timeout=timeout)


def _run_process(cmd: list[str], *, cwd: Path, timeout: float) -> Result:
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        out, err = proc.communicate(timeout=timeout)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        code = None
    return Result(code, out.decode(errors="replace"), err.decode(errors="replace"), time.perf_counter() - t0)


# ------------------------------------------------------------------------------- snapshots
def snapshot(*roots: Path) -> dict[str, tuple[int, int, int]]:
    """Every entry under `roots` (not following symlinks): path -> (mode, size, mtime_ns)."""
    out: dict[str, tuple[int, int, int]] = {}
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            for name in (*dirnames, *filenames):
                p = os.path.join(dirpath, name)
                st = os.lstat(p)
                size = st.st_size if stat.S_ISREG(st.st_mode) else 0
                out[p] = (st.st_mode, size, st.st_mtime_ns if stat.S_ISREG(st.st_mode) else 0)
    return out


def snapshot_diff(before: dict[str, Any], after: dict[str, Any]) -> list[str]:
    created = sorted(set(after) - set(before))
    removed = sorted(set(before) - set(after))
    changed = sorted(p for p in set(before) & set(after) if before[p] != after[p])
    return [f"created {_tail(p)}" for p in created] + [f"removed {_tail(p)}" for p in removed] + [
        f"changed {_tail(p)}" for p in changed
    ]


def _tail(p: str | Path) -> str:
    parts = Path(p).parts
    return "/".join(parts[-2:])


# ------------------------------------------------------------------------------ the verdict
def refusal_problems(
    r: Result,
    *,
    file: str | Path | None,
    key: str | None,
    outs: Iterable[Path] = (),
    before: dict[str, Any] | None = None,
    after: dict[str, Any] | None = None,
) -> list[str]:
    """Everything that is wrong with this refusal (empty: the contract holds).

    Each problem starts with a tag: HANG, TRACEBACK, WRONG-ACCEPTANCE, EXIT, SLOW, WROTE,
    ERROR-LINE, NO-FILE, NO-KEY.
    """
    problems: list[str] = []
    err = r.stderr
    if r.hung:
        problems.append(f"HANG: still running after {r.elapsed:.1f} s (killed)")
    if "Traceback" in err:
        last = [ln for ln in err.strip().splitlines() if ln.strip()][-1:]
        problems.append(f"TRACEBACK: {last[0][:200] if last else '?'}")
    if r.code == 0:
        problems.append("WRONG-ACCEPTANCE: exit 0")
    elif r.code is not None and r.code != 2:
        problems.append(f"EXIT: exit code {r.code} (expected 2)")
    if not r.hung and r.elapsed >= MAX_SECONDS:
        problems.append(f"SLOW: took {r.elapsed:.1f} s (limit {MAX_SECONDS:g} s)")
    wrote = [f"{_tail(p)} exists" for p in outs if os.path.lexists(p)]
    if before is not None and after is not None:
        wrote += snapshot_diff(before, after)
    if wrote:
        problems.append("WROTE: " + "; ".join(wrote[:4]))
    if not r.hung and "Traceback" not in err:
        error_lines = [ln for ln in err.splitlines() if "error:" in ln]
        if len(error_lines) != 1:
            problems.append(f"ERROR-LINE: {len(error_lines)} lines with 'error:' on stderr (expected 1)")
        if file is not None and str(file) not in err and Path(file).name not in err:
            problems.append(f"NO-FILE: message does not name {Path(file).name}")
        if key is not None and key not in err:
            problems.append(f"NO-KEY: message does not name key {key!r}")
    return problems


def assert_refused(r: Result, **kwargs: Any) -> None:
    problems = refusal_problems(r, **kwargs)
    if problems:
        tail = r.stderr.strip()[-1200:]
        raise AssertionError(
            " | ".join(problems) + f"\n--- stderr (tail) ---\n{tail}\n--- exit {r.code}, {r.elapsed:.2f} s"
        )


# ------------------------------------------------------------------------------- mutations
_TOKEN = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def split_path(path: str) -> list[str | int]:
    """'a.b[2].c' -> ['a', 'b', 2, 'c'] (a key may not contain '.', '[' or ']')."""
    out: list[str | int] = []
    for name, index in _TOKEN.findall(path):
        out.append(int(index) if index else name)
    return out


def _parent(data: Any, path: str) -> tuple[Any, str | int]:
    parts = split_path(path)
    node = data
    for p in parts[:-1]:
        node = node[p]
    return node, parts[-1]


def get_path(data: Any, path: str) -> Any:
    node, last = _parent(data, path)
    return node[last]


def set_path(data: Any, path: str, value: Any) -> None:
    node, last = _parent(data, path)
    if isinstance(node, list) and isinstance(last, int) and last == len(node):
        node.append(value)
    else:
        node[last] = value


def del_path(data: Any, path: str) -> None:
    node, last = _parent(data, path)
    del node[last]


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True, width=120)


def alias_bomb(levels: int = 8, width: int = 10) -> str:
    """YAML anchors `b0`..`b{levels-1}`: the last expands to width**levels leaves (10**8 by default)."""
    lines = [f"b0: &b0 [{', '.join(['1.0'] * width)}]"]
    for i in range(1, levels):
        lines.append(f"b{i}: &b{i} [{', '.join([f'*b{i - 1}'] * width)}]")
    return "\n".join(lines)


def alias_bomb_flow(levels: int = 8, width: int = 10) -> str:
    """An alias bomb as one flow value (anchors defined inside it): `[&b0 [..], &b1 [*b0, ...], ...]`
    whose last element expands to width**levels leaves."""
    parts = [f"&b0 [{', '.join(['1.0'] * width)}]"]
    for i in range(1, levels):
        parts.append(f"&b{i} [{', '.join([f'*b{i - 1}'] * width)}]")
    return "[" + ", ".join(parts) + f", *b{levels - 1}]"


def deep_flow(depth: int = 10_000) -> str:
    """A `depth`-deep flow list: [[[ ... ]]]."""
    return "[" * depth + "]" * depth


def deep_block(depth: int = 60) -> str:
    """A `depth`-deep block mapping (indented), as a value on the next lines."""
    return "".join("\n" + "  " * (i + 1) + f"k{i}:" for i in range(depth)) + " 1"


def replace_line(text: str, pattern: str, repl: str, count: int = 1) -> str:
    """Replace the first line matching `pattern` (a regex) by `repl` (the line's indent kept)."""
    lines = text.splitlines(keepends=True)
    n = 0
    rx = re.compile(pattern)
    for i, ln in enumerate(lines):
        if rx.search(ln):
            indent = ln[: len(ln) - len(ln.lstrip())]
            lines[i] = indent + repl + "\n"
            n += 1
            if n == count:
                break
    if n == 0:
        raise AssertionError(f"no line matches {pattern!r}")
    return "".join(lines)


def insert_after(text: str, pattern: str, new: str) -> str:
    """Insert line(s) `new` after the first line matching `pattern`, with that line's indent."""
    lines = text.splitlines(keepends=True)
    rx = re.compile(pattern)
    for i, ln in enumerate(lines):
        if rx.search(ln):
            indent = ln[: len(ln) - len(ln.lstrip())]
            block = "".join(indent + x + "\n" for x in new.splitlines())
            return "".join([*lines[: i + 1], block, *lines[i + 1 :]])
    raise AssertionError(f"no line matches {pattern!r}")


def make_special(path: Path, kind: str) -> None:
    """Replace `path` by a directory, a symlink loop, a dangling symlink, a FIFO, or nothing."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    if kind == "directory":
        path.mkdir()
        (path / "inner.yaml").write_text("a: 1\n")
    elif kind == "symlink-loop":
        other = path.with_name(path.name + ".loop")
        os.symlink(other.name, path)
        os.symlink(path.name, other)
    elif kind == "dangling-symlink":
        os.symlink(path.name + ".gone", path)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "missing":
        pass
    else:
        raise ValueError(kind)


# ------------------------------------------------------------------------ case mutations
@dataclass(frozen=True)
class Set:
    """Set the dotted key `path` of the parsed valid file to `value` (adds a new key too)."""

    path: str
    value: Any

    def apply(self, valid: str) -> str:
        data = yaml.safe_load(valid)
        set_path(data, self.path, self.value)
        return dump_yaml(data)


@dataclass(frozen=True)
class Delete:
    """Remove the dotted key `path`."""

    path: str

    def apply(self, valid: str) -> str:
        data = yaml.safe_load(valid)
        del_path(data, self.path)
        return dump_yaml(data)


@dataclass(frozen=True)
class Edit:
    """Any change of the parsed data (`fn` mutates it in place)."""

    fn: Callable[[Any], None]

    def apply(self, valid: str) -> str:
        data = yaml.safe_load(valid)
        self.fn(data)
        return dump_yaml(data)


@dataclass(frozen=True)
class Text:
    """A change of the file's text (`fn`: valid text -> bad text or bytes)."""

    fn: Callable[[str], str | bytes]

    def apply(self, valid: str) -> str | bytes:
        return self.fn(valid)


@dataclass(frozen=True)
class Whole:
    """The whole file replaced by this text (or bytes)."""

    content: str | bytes

    def apply(self, valid: str) -> str | bytes:
        return self.content


@dataclass(frozen=True)
class Special:
    """The file is not a regular file: directory, symlink-loop, dangling-symlink, fifo, missing."""

    kind: str


Mutation = Set | Delete | Edit | Text | Whole | Special


def write_bad(target: Path, valid: str, mutation: Mutation) -> Path:
    """Write the valid file mutated by `mutation` to `target`."""
    if isinstance(mutation, Special):
        if mutation.kind not in ("missing",):
            target.write_text(valid)
        make_special(target, mutation.kind)
        return target
    content = mutation.apply(valid)
    if isinstance(content, bytes):
        target.write_bytes(content)
    else:
        target.write_text(content, encoding="utf-8")
    return target


def latin1(text: str) -> bytes:
    """The text with a Latin-1 (not UTF-8) comment line at the top."""
    return "# r\xe9glage d'usine, \xe9t\xe9 2024\n".encode("latin-1") + text.encode()


def utf16(text: str) -> bytes:
    return text.encode("utf-16")


def oversized(text: str) -> str:
    """The text plus a 3 MB comment (over the 2 MiB file cap)."""
    return text + "\n" + ("# padding " + "x" * 90 + "\n") * 30_000
