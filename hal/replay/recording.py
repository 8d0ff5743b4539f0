"""Reading SHS recordings (MCAP files written by `shs_runtime.telemetry.recorder`).

Everything reads the file front to back with the MCAP stream reader, so a file that ends early
(a killed run: no summary, no footer, maybe half a chunk) reads exactly like a complete one up
to its last complete record, and the reader says where and why it stopped. Nothing here
raises on a truncated or corrupt tail; a file that is not an MCAP file, or not an SHS
recording of this schema, is a `ConfigError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import io
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from hal.errors import ConfigError
from hal.record.schema import (
    CHANNELS,
    META_ATTACHMENTS,
    META_CONFIG,
    META_END,
    META_RUN,
    RUN_KEYS,
    SCHEMA_NAME,
    SCHEMA_VERSION,
)
from hal.schema import parse_json

_UNREADABLE = (McapError, EOFError, struct.error, ValueError, UnicodeDecodeError, RuntimeError, MemoryError)
"""What reading a cut or damaged file raises: the MCAP reader's own errors (the file ends inside a
record), struct errors on a short read, a damaged string, lz4's RuntimeError on half a chunk."""


_MAGIC_BYTES = 8


def _is_unreadable(exc: Exception) -> bool:
    # zstandard.ZstdError (half a zstd chunk) derives from Exception directly; it is matched by
    # its module, so that this floor does not import the compressors itself.
    return isinstance(exc, _UNREADABLE) or type(exc).__module__.startswith("zstandard")


@dataclass(frozen=True)
class AttachmentInfo:
    name: str
    media_type: str
    data: bytes
    sha256: str
    """Of `data`."""
    recorded_sha256: str | None
    """What the `shs.attachments` metadata says (None: not listed)."""


@dataclass
class RecordingHeader:
    """The part of a recording written before the first tick: run metadata and files."""

    path: str
    library: str
    run: dict[str, str]
    """The `shs.run` metadata (`hal.record.schema.META_RUN`)."""
    run_config: dict[str, Any]
    """The run configuration (plain data; a reader builds its schema class from it)."""
    attachments: dict[str, AttachmentInfo] = field(default_factory=dict)

    @property
    def robot(self) -> str:
        return self.run["robot"]

    @property
    def working_side(self) -> str:
        return self.run["working_side"]

    @property
    def backend(self) -> str:
        return self.run["backend"]

    @property
    def controller(self) -> str:
        return self.run["controller"]

    @property
    def clock(self) -> str:
        return self.run["clock"]

    @property
    def pd_period_s(self) -> float:
        return float(self.run["pd_period_s"])

    @property
    def start_time_ns(self) -> int:
        return int(self.run["start_time_ns"])

    @property
    def has_wrench(self) -> bool:
        return self.run.get("has_wrench", "true") == "true"


@dataclass
class ChannelStats:
    """Messages of one channel in the readable part of a recording."""

    topic: str
    count: int = 0
    first_tick: int | None = None
    last_tick: int | None = None
    bytes: int = 0


@dataclass
class Stop:
    """Where reading stopped: at the footer (complete) or at the first unreadable byte."""

    complete: bool = False
    readable_bytes: int = 0
    """Offset after the last complete record."""
    reason: str | None = None
    """Why it stopped early (None when complete)."""


class MessageStream:
    """The messages of a recording in file order: `(channel, tick, log_time, data)`.

    Iterating stops quietly at the first unreadable record; `stop` then says where and why.
    `header` is available after the first message (or the end).

    Args:
        path: the recording.
        channels: only these channels (names of `hal.record.schema.CHANNELS`); default all.
    """

    def __init__(self, path: str | Path, channels: Iterable[str] | None = None) -> None:
        self.path = str(path)
        self.channels = None if channels is None else {f"/{c}" for c in channels}
        self.stop = Stop()
        self.header: RecordingHeader | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self._topics: dict[int, str] = {}
        self._attachments: list[Attachment] = []
        self.file_bytes = 0

    def __iter__(self) -> Iterator[tuple[str, int, int, bytes]]:
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed below (a generator)
        except OSError as exc:
            raise ConfigError(f"cannot read recording: {exc.strerror}", source=self.path) from exc
        with f:
            self.file_bytes = _size(f)
            yield from self._records(f)

    def _records(self, f: IO[bytes]) -> Iterator[tuple[str, int, int, bytes]]:
        records = StreamReader(f, skip_magic=False, emit_chunks=True, record_size_limit=1 << 30).records
        first = True
        footer = False
        pos = 0
        while True:
            try:
                record = next(records)
            except StopIteration:
                self.stop.complete = footer
                break
            except Exception as exc:
                if first and (isinstance(exc, InvalidMagic) or self.file_bytes < _MAGIC_BYTES):
                    raise ConfigError(f"not an MCAP file ({_why(exc)})", source=self.path,
                                      expected="an MCAP recording") from exc
                if first:
                    raise ConfigError(f"truncated in its MCAP header ({_why(exc)})", source=self.path,
                                      expected="an MCAP recording") from exc
                if not _is_unreadable(exc):
                    raise
                self.stop.reason = f"unreadable after byte {pos} of {self.file_bytes}: {_why(exc)}"
                break
            if first:
                first = False
                if not isinstance(record, Header):
                    raise ConfigError("not an MCAP file (no header record)", source=self.path)
                self._library = record.library
                pos = f.tell()
                continue
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record)
                except Exception as exc:
                    if not _is_unreadable(exc):
                        raise
                    self.stop.reason = f"damaged chunk at byte {pos} of {self.file_bytes}: {_why(exc)}"
                    break
                pos = f.tell()
                for r in inner:
                    yield from self._one(r)
                continue
            pos = f.tell()
            if isinstance(record, Footer):
                footer = True  # complete once the closing magic reads too (the next step)
                continue
            if isinstance(record, DataEnd):
                continue
            yield from self._one(record)
        self.stop.readable_bytes = pos
        if not self.stop.complete and self.stop.reason is None:
            self.stop.reason = f"the file ends after byte {pos} (no summary and footer: a run that was killed?)"
        self._finish_header()

    def _one(self, record: Any) -> Iterator[tuple[str, int, int, bytes]]:
        if isinstance(record, Message):
            if self.header is None:
                self._finish_header()
            topic = self._topics.get(record.channel_id)
            if topic is None or (self.channels is not None and topic not in self.channels):
                return
            yield topic[1:], record.sequence, record.log_time, record.data
        elif isinstance(record, Channel):
            self._topics[record.id] = record.topic
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            self._attachments.append(record)

    def _finish_header(self) -> None:
        if self.header is not None:
            return
        try:
            self.header = make_header(self.path, getattr(self, "_library", ""), self.metadata, self._attachments)
        except ConfigError as exc:
            if self.stop.reason is None:
                raise
            raise ConfigError(f"truncated before its run metadata was complete ({self.stop.reason})",
                              source=self.path, key=exc.key) from exc

    @property
    def end(self) -> dict[str, str] | None:
        """The `shs.run_end` metadata (None in a truncated file)."""
        return self.metadata.get(META_END)


def make_header(
    path: str, library: str, metadata: dict[str, dict[str, str]], attachments: list[Attachment]
) -> RecordingHeader:
    """Check the run metadata of a recording and build its header.

    Raises:
        ConfigError: not an SHS recording, another schema or schema version, a missing key or a
            run configuration that is not JSON (naming the file and the metadata key).
    """
    run = metadata.get(META_RUN)
    if run is None:
        raise ConfigError("not an SHS recording (no run metadata before the first message)", source=path,
                          key=f"metadata {META_RUN}")
    if run.get("schema") != SCHEMA_NAME:
        raise ConfigError("recording of another schema", source=path, key=f"metadata {META_RUN}.schema",
                          expected=SCHEMA_NAME, found=run.get("schema"))
    if run.get("schema_version") != str(SCHEMA_VERSION):
        raise ConfigError("recording of another schema version", source=path,
                          key=f"metadata {META_RUN}.schema_version", expected=SCHEMA_VERSION,
                          found=run.get("schema_version"))
    for key in RUN_KEYS:
        if key not in run:
            raise ConfigError("missing run metadata", source=path, key=f"metadata {META_RUN}.{key}")
    for key, conv in (("pd_period_s", float), ("start_time_ns", int)):
        try:
            conv(run[key])
        except ValueError as exc:
            raise ConfigError("malformed run metadata", source=path, key=f"metadata {META_RUN}.{key}",
                              found=run[key]) from exc
    cfg_text = metadata.get(META_CONFIG, {}).get("json")
    if cfg_text is None:
        raise ConfigError("missing run configuration", source=path, key=f"metadata {META_CONFIG}.json")
    run_config = parse_json(cfg_text, f"{path}: metadata {META_CONFIG}.json")
    if not isinstance(run_config, dict):
        raise ConfigError("run configuration is not a mapping", source=path, key=f"metadata {META_CONFIG}.json")
    hashes = metadata.get(META_ATTACHMENTS, {})
    infos = {
        a.name: AttachmentInfo(a.name, a.media_type, a.data, hashlib.sha256(a.data).hexdigest(), hashes.get(a.name))
        for a in attachments
    }
    return RecordingHeader(path=path, library=library, run=run, run_config=run_config, attachments=infos)


def read_header(path: str | Path) -> RecordingHeader:
    """The header of a recording (reads up to the first message).

    Raises:
        ConfigError: see `make_header`; also a file that is not MCAP or has no message at all.
    """
    stream = MessageStream(path)
    for _ in stream:
        break  # the header is complete at the first message
    assert stream.header is not None  # finished at the first message or at the end
    return stream.header


@dataclass
class RecordingScan:
    """A whole pass over a recording: what is in it and whether it is complete."""

    header: RecordingHeader
    channels: dict[str, ChannelStats]
    stop: Stop
    file_bytes: int
    end: dict[str, str] | None
    """`shs.run_end` (None when the writer did not finish)."""
    missing_state_ticks: int
    """Ticks absent between the first and last state message (records the writer dropped)."""
    metadata: dict[str, dict[str, str]]

    @property
    def truncated(self) -> bool:
        return not self.stop.complete

    @property
    def duration_s(self) -> float:
        st = self.channels["state"]
        if st.first_tick is None or st.last_tick is None:
            return 0.0
        return (st.last_tick - st.first_tick + 1) * self.header.pd_period_s


def scan(path: str | Path) -> RecordingScan:
    """Read a recording once, counting messages per channel (messages are not decoded)."""
    stream = MessageStream(path)
    stats = {name: ChannelStats(spec.topic) for name, spec in CHANNELS.items()}
    missing = 0
    last_state: int | None = None
    for channel, tick, _log, data in stream:
        st = stats.setdefault(channel, ChannelStats(f"/{channel}"))
        st.count += 1
        st.bytes += len(data)
        if st.first_tick is None:
            st.first_tick = tick
        st.last_tick = tick
        if channel == "state":
            if last_state is not None and tick > last_state + 1:
                missing += tick - last_state - 1
            last_state = tick
    assert stream.header is not None
    return RecordingScan(
        header=stream.header,
        channels=stats,
        stop=stream.stop,
        file_bytes=stream.file_bytes,
        end=stream.end,
        missing_state_ticks=missing,
        metadata=stream.metadata,
    )


def _size(f: IO[bytes]) -> int:
    try:
        return int(f.seek(0, io.SEEK_END))
    finally:
        f.seek(0)


def _why(exc: Exception) -> str:
    text = " ".join(str(exc).split())[:120]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
