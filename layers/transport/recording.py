"""The MCAP recording format: :class:`Recorder` writes it, :func:`read_recording` reads it back.

Writing: every message under a namespace into an MCAP file.

One channel per key (topic ``{ns}/{key}``, message encoding ``json``), one schema per message
type (schema encoding ``jsonschema``, the type's JSON Schema from :func:`codec.json_schema`,
named ``layers.NAME``, or Foxglove's name for the ``viz/...`` types, :func:`codec.schema_name`),
zstd-compressed chunks; the file opens in Foxglove and the ``mcap`` CLI. A metadata record
``layers`` holds the namespace and what describes the run (``run``: for a launch, its scenario,
controller, seed, rate and minutes), which ``layers replay --check`` and ``layers info`` read.

Times: ``log_time`` is simulated time, the latest ``{ns}/clock`` stamp the recorder has seen
(never decreasing), so log-time order is arrival order, and ``sequence`` numbers messages in
arrival order to break ties; ``publish_time`` is the message's own ``stamp_ns``.

Only valid messages are written (every one validates against its channel's schema): a payload
that does not decode, that is longer than its stream's bound (refused unread, as every
subscriber refuses it: :attr:`layers.transport.registry.Stream.max_bytes`), or whose key is not
in the registry, is counted in :attr:`Recorder.drops` under its reason and skipped. What
produced it is in the recording all the same: a ``corrupt`` fault's injection event and effect
report.

Reading: :func:`read_recording` gives the ``(log_time_ns, relative key, data)`` of every message
(a file whose recorder was killed is recovered chunk by chunk up to the first incomplete one),
:func:`read_recordings` the same of several files as one recording (the parts of a split
recording: part 0 is the path recorded to, part ``i`` is ``{stem}-{i:03d}{suffix}``,
:func:`part_path`, :func:`split_parts`), :func:`run_metadata` what the file says of its run, :func:`recording_info` its channels and
counts. A file that is not a recording of ours raises :class:`RecordingError`, naming it.
"""

from __future__ import annotations

import json
import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Callable, Mapping

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message as McapMessage, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from layers.errors import PartsError
from layers.transport import codec, keyexpr, registry
from layers.transport.messages import Clock, Message

if TYPE_CHECKING:
    from layers.transport.bus import Handle

log = logging.getLogger(__name__)

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
METADATA_NAME = "layers"


class Recorder:
    """Writes payloads to an MCAP file; use as a context manager, or call :meth:`close`.

    ``Recorder(path, namespace).attach(bus)`` records everything ``bus`` sees under its
    namespace; :meth:`write` records one payload given its relative key.
    """

    def __init__(self, path: str | Path, namespace: str = registry.DEFAULT_NAMESPACE,
                 chunk_size: int = 1024 * 1024, run: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.namespace = registry.check_namespace(namespace)
        run = dict(run or {})
        for k, v in run.items():
            if not (isinstance(k, str) and isinstance(v, str)) or k == "namespace" or not k:
                raise ValueError(f"recorder: run metadata {k!r} = {v!r}: expected a name other than "
                                 "'namespace' and a string value")
        self.written = 0
        self.counts: dict[str, int] = {}
        """Messages written per relative key."""
        self.drops: dict[str, int] = {}
        """Payloads refused per reason."""
        self._clock_ns = 0
        self._schemas: dict[type[Message], int] = {}
        self._channels: dict[str, int] = {}
        self._file: BinaryIO = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library="layers")
            self._writer.add_metadata(METADATA_NAME, {"namespace": self.namespace, **run})
        except Exception:
            self._file.close()
            raise
        self._closed = False

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def attach(self, bus) -> "Handle":
        """Record every payload on ``bus`` (under its namespace); returns the subscription handle."""
        if bus.namespace != self.namespace:
            raise ValueError(f"bus namespace '{bus.namespace}' differs from the recorder's '{self.namespace}'")
        return bus.subscribe_raw("**", self.write)

    def _drop(self, reason: str, detail: str) -> bool:
        self.drops[reason] = self.drops.get(reason, 0) + 1
        log.warning("recorder dropped a payload: %s", detail)
        return False

    def _channel(self, key: str, kind: type[Message]) -> int:
        channel = self._channels.get(key)
        if channel is None:
            schema = self._schemas.get(kind)
            if schema is None:
                data = json.dumps(codec.json_schema(kind)).encode()
                schema = self._writer.register_schema(codec.schema_name(kind), SCHEMA_ENCODING, data)
                self._schemas[kind] = schema
            stream = registry.stream_for(key)
            channel = self._writer.register_channel(
                registry.full_key(self.namespace, key), MESSAGE_ENCODING, schema,
                metadata={"pattern": stream.pattern, "type": codec.schema_name(kind)},
            )
            self._channels[key] = channel
        return channel

    def write(self, key: str, data: bytes, log_time_ns: int | None = None) -> bool:
        """Record ``data`` published on relative ``key``; False (and a counted drop) if refused."""
        if self._closed:
            return self._drop("closed", f"'{key}': recorder is closed")
        try:
            stream = registry.stream_for(key)
        except (registry.UnknownKey, ValueError) as e:
            return self._drop("unknown key", str(e))
        kind = stream.kind
        try:
            msg = codec.decode(data, kind, stream.max_bytes)
        except codec.DecodeError as e:
            return self._drop(f"{key}: {e.reason}", f"'{key}': {e}")
        if isinstance(msg, Clock):
            self._clock_ns = max(self._clock_ns, msg.stamp_ns)
        log_time = self._clock_ns if log_time_ns is None else log_time_ns
        self._writer.add_message(self._channel(key, kind), log_time=log_time, data=bytes(data),
                                 publish_time=msg.stamp_ns, sequence=self.written)
        self.written += 1
        self.counts[key] = self.counts.get(key, 0) + 1
        return True

    def flush(self) -> int:
        """Write the chunk in progress to the file (crash safety); return the file size in bytes.

        A recorder killed after this leaves a file from which every message written so far can
        be recovered (:func:`layers.transport.recording.read_recording`).
        """
        if self._closed:
            return self.path.stat().st_size
        self._writer.flush()
        return self._file.tell()

    def close(self) -> None:
        """Finish the file (summary, indexes) and close it; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


def record(bus, path: str | Path) -> tuple[Recorder, Callable[[], None]]:
    """Start recording ``bus`` into ``path``; returns the recorder and a function that stops it."""
    recorder = Recorder(path, bus.namespace)
    handle = recorder.attach(bus)

    def stop() -> None:
        handle.close()
        recorder.close()

    return recorder, stop


class RecordingError(PartsError):
    """An MCAP file is not a layers recording; names the file and the problem."""

    _parts = ("path", "problem")

    def __init__(self, path: Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path, self.problem = path, problem


MALFORMED = (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError, OSError, KeyError, IndexError)
"""What the mcap reader raises on a cut or corrupted file: its own McapError, but also, from
deeper down, struct.error (a record cut short), OSError (a seek before the start of a file
shorter than the footer), UnicodeDecodeError (a corrupted string), KeyError (a message of an
undeclared channel) ... Each is caught where the file is read and becomes a RecordingError or
the linear recovery; a RecordingError of ours (a ValueError) is re-raised as it is."""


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
    except RecordingError:
        raise
    except MALFORMED as e:
        log.warning("%s: no valid summary (%s); recovering what was written", path, str(e) or type(e).__name__)
        meta, rows = _read_linear(path)
        namespace = (meta or {}).get("namespace")
    namespace = _checked_namespace(path, namespace)
    rows.sort(key=lambda r: (r[0], r[1]))
    return namespace, [(t, _relative(path, namespace, topic), data) for t, _, topic, data in rows]


def part_path(path: str | Path, i: int) -> Path:
    """Part ``i`` of a split recording whose part 0 is ``path``: ``{stem}-{i:03d}{suffix}``."""
    path = Path(path)
    return path if i == 0 else path.with_name(f"{path.stem}-{i:03d}{path.suffix}")


def split_parts(path: str | Path) -> list[Path]:
    """``path`` and the parts of its split recording that follow it on disk (1, 2, ... up to the
    first one missing)."""
    parts = [Path(path)]
    while (nxt := part_path(path, len(parts))).is_file():
        parts.append(nxt)
    return parts


def read_recordings(paths) -> tuple[str, list[tuple[int, str, bytes]]]:
    """Several files read as one recording (:func:`read_recording` of each, merged in log-time
    order): the parts of a split recording. They must share a namespace."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("read_recordings: no file given")
    namespace, rows = read_recording(paths[0])
    for path in paths[1:]:
        other, more = read_recording(path)
        if other != namespace:
            raise RecordingError(path, f"namespace '{other}', but {paths[0]} has '{namespace}': not parts of one "
                                       "recording")
        rows += more
    rows.sort(key=lambda r: (r[0], r[1]))
    return namespace, rows


def _checked_namespace(path: Path, namespace: str | None) -> str:
    """The namespace of ``path``'s ``layers`` metadata record, which must be there and valid."""
    if namespace is None:
        raise RecordingError(path, f"no '{METADATA_NAME}' metadata record: not written by layers' Recorder")
    try:
        registry.check_namespace(namespace)
    except ValueError as e:
        raise RecordingError(path, f"metadata '{METADATA_NAME}': namespace: {e}") from None
    return namespace


def _relative(path: Path, namespace: str, topic: str) -> str:
    """The key of ``topic`` relative to ``namespace``, which must be a key of the registry."""
    try:
        key = registry.relative_key(namespace, topic)
        registry.stream_for(key)
    except ValueError as e:
        raise RecordingError(path, f"channel '{topic}': {e}") from None
    if not keyexpr.is_concrete(key):
        raise RecordingError(path, f"channel '{topic}': a topic must be a concrete key, not an expression")
    return key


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
    except MALFORMED:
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
    rows: list = []
    try:
        f = open(path, "rb")
    except OSError as e:
        raise RecordingError(path, f"cannot read: {e.strerror}") from None
    with f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except MALFORMED as e:
                log.warning("%s: stopped at an incomplete record after %d messages (%s)", path, len(rows),
                            str(e) or type(e).__name__)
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
    except MALFORMED:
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
    namespace = _checked_namespace(path, namespace)
    for channel in summary.channels.values():
        _check_channel(path, channel)
        _relative(path, namespace, channel.topic)
    stats = summary.statistics
    channels = tuple(sorted(
        (ChannelInfo(c.topic, summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                     stats.channel_message_counts.get(cid, 0))
         for cid, c in summary.channels.items()), key=lambda c: c.topic))
    return RecordingInfo(path, namespace, stats.message_start_time, stats.message_end_time,
                         stats.message_count, channels, indexed=True, run=run_metadata(path))
