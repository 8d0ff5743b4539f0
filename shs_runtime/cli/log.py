"""`shs-log`: look into and export SHS recordings (MCAP files written by `shs-run --record`).

    shs-log info run.mcap                                           # channels, counts, duration, files
    shs-log info run.mcap --json                                    # the same as JSON
    shs-log export run.mcap --channels state,command --out csv/     # one CSV per channel
    shs-log export run.mcap --channels control --out pq/ --format parquet

Exports flatten each message to one row: arrays become numbered columns (`q_0` .. `q_28`,
`temperature_3_1`), nested objects join their keys (`wrench_force_0`, `task_p_hand_H_2`), and
lists of objects (the safety channel's `events`) are a JSON text column. Floats are written
with their shortest exact representation (CSV) or as float64 (Parquet).

A truncated recording (a killed run) is read up to its last complete chunk; `info` says it is
truncated and how much is readable, `export` exports the readable part and says so.

Exit codes: 0 done; 2 bad input (not an MCAP file, not an SHS recording or another schema
version, an unknown channel, an output that can not be written): one `shs-log: error:` line
naming the file (and key). shs-log has no exit 1.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from hal.errors import ConfigError, NotAvailableError, ShsError
from hal.record.schema import CHANNELS, loads
from hal.replay.recording import MessageStream, RecordingScan, Stop, read_header, scan

EXIT_OK, EXIT_INPUT = 0, 2
FORMATS = ("csv", "parquet")
PARQUET_BATCH = 4096
"""Rows per Parquet record batch (export streams; memory does not grow with the recording)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shs-log", description="Inspect and export SHS recordings (MCAP).")
    sub = p.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="channels, message counts, duration, metadata and attachments")
    info.add_argument("file", type=Path, help="the recording")
    info.add_argument("--json", action="store_true", help="print the information as JSON")
    ex = sub.add_parser("export", help="export channels to CSV or Parquet (one file per channel)")
    ex.add_argument("file", type=Path, help="the recording")
    ex.add_argument("--channels", required=True, help=f"comma-separated channels ({', '.join(CHANNELS)})")
    ex.add_argument("--out", type=Path, required=True, help="output directory (created; files are replaced)")
    ex.add_argument("--format", choices=FORMATS, default="csv", help="file format (default csv)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "info":
            info = scan(args.file)
            print(json.dumps(info_dict(info), indent=2) if args.json else format_info(info))
        else:
            channels = parse_channels(args.channels)
            written, stop = export(args.file, channels, args.out, args.format)
            for path, rows in written:
                print(f"shs-log: {path}: {rows} rows")
            if not stop.complete:
                print(f"shs-log: {args.file} is truncated: exported the readable part ({stop.reason})")
    except ShsError as exc:
        print(f"shs-log: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    return EXIT_OK


# ------------------------------------------------------------------------------------ info


def info_dict(info: RecordingScan) -> dict[str, Any]:
    """What `shs-log info --json` prints."""
    h = info.header
    duration = info.duration_s
    return {
        "file": h.path,
        "bytes": info.file_bytes,
        "complete": info.stop.complete,
        "truncated": info.truncated,
        "readable_bytes": info.stop.readable_bytes,
        "stop_reason": info.stop.reason,
        "library": h.library,
        "run": h.run,
        "duration_s": duration,
        "missing_state_ticks": info.missing_state_ticks,
        "channels": {
            name: {
                "topic": c.topic,
                "messages": c.count,
                "rate_hz": c.count / duration if duration > 0 else None,
                "first_tick": c.first_tick,
                "last_tick": c.last_tick,
                "bytes": c.bytes,
            }
            for name, c in info.channels.items()
        },
        "attachments": {
            a.name: {"media_type": a.media_type, "bytes": len(a.data), "sha256": a.sha256,
                     "sha256_ok": a.recorded_sha256 == a.sha256}
            for a in h.attachments.values()
        },
        "end": info.end,
    }


def format_info(info: RecordingScan) -> str:
    """What `shs-log info` prints."""
    d = info_dict(info)
    run = d["run"]
    if d["complete"]:
        state = "complete"
    else:
        pct = 100.0 * d["readable_bytes"] / max(d["bytes"], 1)
        state = (f"TRUNCATED: readable up to byte {d['readable_bytes']} of {d['bytes']} ({pct:.1f} %), "
                 f"{d['duration_s']:.3f} s of run; {d['stop_reason']}")
    st = info.channels["state"]
    ticks = f"ticks {st.first_tick}..{st.last_tick}" if st.first_tick is not None else "no ticks"
    lines = [
        f"{d['file']}: {d['bytes'] / 1e6:.2f} MB, {state}",
        f"  schema       {run['schema']} v{run['schema_version']} ({d['library']})",
        f"  run          robot {run['robot']}, backend {run['backend']}, controller {run['controller']}, "
        f"working side {run['working_side']}, clock {run['clock']}, started {run.get('started_utc', '?')}",
        f"  duration     {d['duration_s']:.3f} s ({ticks}, {1.0 / float(run['pd_period_s']):g} Hz)"
        + (f", {d['missing_state_ticks']} ticks missing" if d["missing_state_ticks"] else ""),
        f"  channels     {'topic':<10} {'messages':>9} {'rate':>10} {'ticks':>14} {'MB':>8}",
    ]
    for c in d["channels"].values():
        rate = f"{c['rate_hz']:.1f} Hz" if c["rate_hz"] else "-"
        span = f"{c['first_tick']}..{c['last_tick']}" if c["first_tick"] is not None else "-"
        lines.append(f"               {c['topic']:<10} {c['messages']:>9} {rate:>10} {span:>14} "
                     f"{c['bytes'] / 1e6:>8.2f}")
    for name, a in d["attachments"].items():
        ok = "sha256 ok" if a["sha256_ok"] else "SHA256 MISMATCH"
        lines.append(f"  attachment   {name} ({a['media_type']}, {a['bytes']} bytes, {a['sha256'][:12]}, {ok})")
    end = d["end"]
    if end is None:
        lines.append("  end          no end record (the writer did not finish: killed or crashed)")
    else:
        lines.append(f"  end          {end.get('reason')}: {end.get('ticks')} ticks written, "
                     f"{end.get('missing_ticks')} dropped")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- export


def parse_channels(text: str) -> list[str]:
    names = [c.strip() for c in text.split(",") if c.strip()]
    unknown = [c for c in names if c not in CHANNELS]
    if unknown or not names:
        raise ConfigError(f"unknown channel {unknown[0]!r}" if unknown else "no channel given", source="argument",
                          key="--channels", expected=f"some of {', '.join(CHANNELS)}")
    return list(dict.fromkeys(names))


def flatten(msg: dict[str, Any], prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """One message as one row: arrays numbered, objects joined with `_`, lists of objects as JSON."""
    out = {} if out is None else out
    for k, v in msg.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            flatten(v, f"{key}_", out)
        elif isinstance(v, list):
            if all(not isinstance(x, dict | list) for x in v):
                for i, x in enumerate(v):
                    out[f"{key}_{i}"] = x
            elif all(isinstance(x, list) and all(not isinstance(y, dict | list) for y in x) for x in v):
                for i, row in enumerate(v):
                    for j, y in enumerate(row):
                        out[f"{key}_{i}_{j}"] = y
            else:
                out[key] = json.dumps(v, separators=(",", ":"))
        else:
            out[key] = v
    return out


def _rows(path: Path, channel: str, stop: list[Stop] | None = None) -> Iterator[dict[str, Any]]:
    stream = MessageStream(path, channels=[channel])
    for _ch, tick, _log, data in stream:
        yield flatten(loads(data, f"{path}: /{channel} tick {tick}"))
    if stop is not None:
        stop.append(stream.stop)


def export(path: Path, channels: list[str], out: Path, fmt: Literal["csv", "parquet"] | str) -> tuple[
    list[tuple[Path, int]], Stop
]:
    """Export `channels` of a recording to `out/<channel>.<fmt>` (two passes over the file per
    channel: the columns, then the rows). Returns the files with their row counts, and where
    reading stopped."""
    if out.exists() and not out.is_dir():
        raise ConfigError("not a directory", source="argument", key="--out", found=str(out))
    read_header(path)  # the file and its header are checked before anything is written
    stops: list[Stop] = [Stop(complete=True)]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the output directory: {exc.strerror}", source=str(out),
                          key="--out") from exc
    written = []
    for channel in channels:
        columns: dict[str, set[type]] = {}
        for row in _rows(path, channel, stops):
            for k, v in row.items():
                columns.setdefault(k, set()).add(type(v))
        target = out / f"{channel}.{fmt}"
        try:
            n = _write_csv(path, channel, target, list(columns)) if fmt == "csv" else _write_parquet(
                path, channel, target, columns)
        except OSError as exc:
            raise ConfigError(f"cannot write: {exc.strerror}", source=str(target), key="--out") from exc
        written.append((target, n))
    return written, stops[-1]


def _write_csv(path: Path, channel: str, target: Path, columns: list[str]) -> int:
    n = 0
    with target.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="", lineterminator="\n")
        w.writeheader()
        for row in _rows(path, channel):
            w.writerow(row)  # str(float) is the shortest exact repr; None is an empty field
            n += 1
    return n


def _write_parquet(path: Path, channel: str, target: Path, columns: dict[str, set[type]]) -> int:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise NotAvailableError("--format parquet needs pyarrow (pip install 'shs-runtime[parquet]')") from exc

    def arrow_type(types: set[type]) -> Any:
        t = types - {type(None)}
        if t == {bool}:
            return pa.bool_()
        if t == {int}:
            return pa.int64()
        if t and t <= {int, float}:
            return pa.float64()
        if t and t <= {str}:
            return pa.string()
        return pa.float64() if not t else pa.string()

    schema = pa.schema([(k, arrow_type(t)) for k, t in columns.items()])
    stringify = {k for k, t in columns.items() if schema.field(k).type == pa.string() and t - {str, type(None)}}
    n = 0
    with pq.ParquetWriter(target, schema) as writer:
        batch: dict[str, list[Any]] = {k: [] for k in columns}
        for row in _rows(path, channel):
            for k, values in batch.items():
                v = row.get(k)
                values.append(json.dumps(v) if k in stringify and v is not None else v)
            n += 1
            if n % PARQUET_BATCH == 0:
                writer.write_table(pa.table(batch, schema=schema))
                batch = {k: [] for k in columns}
        if any(batch.values()) or n == 0:
            writer.write_table(pa.table(batch, schema=schema))
    return n


if __name__ == "__main__":
    sys.exit(main())
