"""Record every message under a namespace into an MCAP file.

One channel per key (topic ``{ns}/{key}``, message encoding ``json``), one schema per message
type (schema encoding ``jsonschema``, the type's JSON Schema from :func:`codec.json_schema`),
zstd-compressed chunks; the file opens in Foxglove and the ``mcap`` CLI. A metadata record
``layers`` holds the namespace and what describes the run (``run``: for a launch, its scenario,
controller, seed, rate and minutes), which ``layers replay --check`` and ``layers info`` read.

Times: ``log_time`` is simulated time, the latest ``{ns}/clock`` stamp the recorder has seen
(never decreasing), so log-time order is arrival order, and ``sequence`` numbers messages in
arrival order to break ties; ``publish_time`` is the message's own ``stamp_ns``.

Only valid messages are written (every one validates against its channel's schema): a payload
that does not decode, or whose key is not in the registry, is counted in :attr:`Recorder.drops`
under its reason and skipped.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import BinaryIO, Callable, Mapping

from mcap.writer import CompressionType, Writer

from layers.transport import codec, registry
from layers.transport.messages import Clock, Message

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

    def attach(self, bus) -> object:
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
                schema = self._writer.register_schema(kind.__name__, SCHEMA_ENCODING, data)
                self._schemas[kind] = schema
            stream = registry.stream_for(key)
            channel = self._writer.register_channel(
                registry.full_key(self.namespace, key), MESSAGE_ENCODING, schema,
                metadata={"pattern": stream.pattern, "type": kind.__name__},
            )
            self._channels[key] = channel
        return channel

    def write(self, key: str, data: bytes, log_time_ns: int | None = None) -> bool:
        """Record ``data`` published on relative ``key``; False (and a counted drop) if refused."""
        if self._closed:
            return self._drop("closed", f"'{key}': recorder is closed")
        try:
            kind = registry.type_for(key)
        except (registry.UnknownKey, ValueError) as e:
            return self._drop("unknown key", str(e))
        try:
            msg = codec.decode(data, kind)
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
        be recovered (:func:`layers.transport.replay.read_recording`).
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
