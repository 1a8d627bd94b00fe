"""Replay an MCAP recording as a :class:`~layers.transport.bus.Bus`.

:class:`ReplayBus` is a :class:`~layers.transport.bus.MemoryBus` whose broker is also fed
from a file: nodes subscribe and publish on it as on any bus, and :meth:`ReplayBus.play`
delivers the recorded messages whose keys match ``keys`` in log-time order (ties broken by the
recorded sequence number, i.e. arrival order), through the codec like any other payload.
Replaying only a node's inputs (``keys=("clock", "control/**")``) and comparing what it
publishes with what was recorded (:meth:`ReplayBus.recorded`) is a regression test.

Queries are not recorded; a node that queries needs its queryable on the same broker.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Sequence, TypeVar

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message as McapMessage, Metadata
from mcap.stream_reader import StreamReader

from layers.transport import codec, keyexpr, registry
from layers.transport.bus import MemoryBroker, MemoryBus
from layers.transport.messages import Message
from layers.transport.recorder import MESSAGE_ENCODING, METADATA_NAME

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)


class RecordingError(ValueError):
    """An MCAP file is not a layers recording; names the file and the problem."""

    def __init__(self, path: Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")


def read_recording(path: str | Path) -> tuple[str, list[tuple[int, str, bytes]]]:
    """The namespace and the ``(log_time_ns, relative_key, data)`` of every message, in order.

    A file without its summary (the recorder was killed) is read record by record up to the
    first incomplete or corrupt one: every chunk flushed before the crash is recovered.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "no such file")
    try:
        namespace, rows = _read_indexed(path)
    except McapError as e:
        log.warning("%s: no valid summary (%s); recovering what was written", path, e)
        meta, rows = _read_linear(path)
        namespace = (meta or {}).get("namespace")
    if namespace is None:
        raise RecordingError(path, f"no '{METADATA_NAME}' metadata record: not written by layers' Recorder")
    rows.sort(key=lambda r: (r[0], r[1]))
    return namespace, [(t, registry.relative_key(namespace, topic), data) for t, _, topic, data in rows]


def _check_channel(path: Path, channel) -> None:
    if channel.message_encoding != MESSAGE_ENCODING:
        raise RecordingError(path, f"channel '{channel.topic}' has encoding '{channel.message_encoding}', expected 'json'")


def run_metadata(path: str | Path) -> dict[str, str]:
    """What the recording says about its run (scenario, controller, seed ...: the ``layers``
    metadata record without the namespace); empty for a file recorded without it."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "no such file")
    try:
        with open(path, "rb") as f:
            meta = _layers_metadata(make_reader(f).iter_metadata())
    except McapError:
        meta = _read_linear(path, messages=False)[0]
    if meta is None:
        raise RecordingError(path, f"no '{METADATA_NAME}' metadata record: not written by layers' Recorder")
    return {k: v for k, v in meta.items() if k != "namespace"}


def _layers_metadata(records) -> dict[str, str] | None:
    meta = None
    for m in records:
        if m.name == METADATA_NAME:
            meta = dict(m.metadata)
    return meta


def _read_indexed(path: Path) -> tuple[str | None, list]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        namespace = (_layers_metadata(reader.iter_metadata()) or {}).get("namespace")
        rows = []
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            _check_channel(path, channel)
            rows.append((message.log_time, message.sequence, channel.topic, message.data))
    return namespace, rows


def _read_linear(path: Path, messages: bool = True) -> tuple[dict[str, str] | None, list]:
    """Read records in file order until the first one that is cut off or fails its CRC (only up
    to the ``layers`` metadata record unless ``messages``); that record and the rows."""
    meta = None
    channels: dict[int, Channel] = {}
    rows = []
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError) as e:
                log.warning("%s: stopped at an incomplete record after %d messages (%s)", path, len(rows), e)
                break
            if isinstance(record, Metadata) and record.name == METADATA_NAME:
                meta = dict(record.metadata)
                if not messages:
                    break
            elif isinstance(record, Channel):
                _check_channel(path, record)
                channels[record.id] = record
            elif isinstance(record, McapMessage) and record.channel_id in channels:
                rows.append((record.log_time, record.sequence, channels[record.channel_id].topic, record.data))
    return meta, rows


@dataclass(frozen=True)
class ChannelInfo:
    """One channel of a recording: its topic, schema name and message count."""

    topic: str
    schema: str
    messages: int


@dataclass(frozen=True)
class RecordingInfo:
    """What ``layers info`` shows: from the MCAP summary, or a linear scan if it has none."""

    path: Path
    namespace: str
    start_ns: int
    end_ns: int
    messages: int
    channels: tuple[ChannelInfo, ...]
    indexed: bool
    """False if the file had no summary (recovered from an interrupted recording)."""
    run: Mapping[str, str] = field(default_factory=dict)
    """What the recording says about its run (:func:`run_metadata`)."""

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns


def recording_info(path: str | Path) -> RecordingInfo:
    """Channels, counts, time span and schema names of the recording at ``path``."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "no such file")
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            namespace = next((m.metadata.get("namespace") for m in reader.iter_metadata()
                              if m.name == METADATA_NAME), None)
    except McapError:
        summary = None
    if summary is None or summary.statistics is None:
        namespace, rows = read_recording(path)
        counts: dict[str, int] = {}
        for _, key, _ in rows:
            counts[key] = counts.get(key, 0) + 1
        channels = tuple(ChannelInfo(registry.full_key(namespace, k), registry.type_for(k).__name__, n)
                         for k, n in sorted(counts.items()))
        times = [t for t, _, _ in rows] or [0]
        return RecordingInfo(path, namespace, min(times), max(times), len(rows), channels, indexed=False,
                             run=run_metadata(path))
    if namespace is None:
        raise RecordingError(path, f"no '{METADATA_NAME}' metadata record: not written by layers' Recorder")
    stats = summary.statistics
    channels = tuple(sorted(
        (ChannelInfo(c.topic, summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                     stats.channel_message_counts.get(cid, 0))
         for cid, c in summary.channels.items()), key=lambda c: c.topic))
    return RecordingInfo(path, namespace, stats.message_start_time, stats.message_end_time,
                         stats.message_count, channels, indexed=True, run=run_metadata(path))


class ReplayBus(MemoryBus):
    """A bus that plays back a recording; otherwise exactly a :class:`MemoryBus`.

    ``keys`` (relative key expressions) selects what :meth:`play` delivers; everything
    recorded stays available through :meth:`recorded`.
    """

    def __init__(
        self, path: str | Path, keys: Sequence[str] = ("**",), process: str = "replay",
        broker: MemoryBroker | None = None, strict: bool = True,
    ) -> None:
        namespace, rows = read_recording(path)
        super().__init__(namespace, process, broker, strict)
        self.path = Path(path)
        self._rows = rows
        self._keys = tuple(keyexpr.check(k) for k in keys)
        self._next = 0

    @property
    def pending(self) -> int:
        """Recorded messages not yet played (among all keys)."""
        return len(self._rows) - self._next

    @property
    def now_ns(self) -> int:
        """The log time of the last message played (0 before the first)."""
        return self._rows[self._next - 1][0] if self._next else 0

    def _selected(self, key: str) -> bool:
        return any(keyexpr.includes(k, key) for k in self._keys)

    def _deliver(self, key: str, data: bytes) -> None:
        self.broker.put(self._full(key), data, registry.stream_for(key).qos.latched)

    def step(self) -> bool:
        """Deliver the next selected recorded message; False when the recording is over."""
        while self._next < len(self._rows):
            _, key, data = self._rows[self._next]
            self._next += 1
            if self._selected(key):
                self._deliver(key, data)
                return True
        return False

    def play(self, until_ns: int | None = None) -> int:
        """Deliver selected messages with log time <= ``until_ns`` (all if None); return the count."""
        played = 0
        while self._next < len(self._rows):
            t, key, data = self._rows[self._next]
            if until_ns is not None and t > until_ns:
                break
            self._next += 1
            if self._selected(key):
                self._deliver(key, data)
                played += 1
        return played

    def recorded(self, key: str, kind: type[M]) -> Iterator[tuple[int, M]]:
        """``(log_time_ns, message)`` of every recorded message on keys matching ``key``."""
        for t, rel, data in self._rows:
            if keyexpr.includes(key, rel):
                yield t, codec.decode(data, kind)
