"""The bus every node talks to, its diagnostics counters, and the in-memory bus.

A node receives a :class:`Bus` and cannot tell which one it has (DESIGN.md, "The tree"):
:class:`MemoryBus` here, ``ZenohBus`` (distributed) and ``ReplayBus`` (an MCAP file). Keys
passed to a bus are relative to its namespace (``filter/belief``, not ``robot/filter/belief``)
and must be keys of :mod:`layers.transport.registry`, which fixes each key's message type.

Every message goes through the codec, even in memory, so a payload that fails to decode or
validate is handled the same everywhere: the receiving bus counts it in its
:class:`DiagnosticCounters` under its reason, logs it, and drops it; the callback never sees it
and the bus keeps running. A payload longer than its stream's bound
(:attr:`~layers.transport.registry.Stream.max_bytes`) is refused so before it is parsed
(reason ``{Type}.$: payload too large``): a ``huge`` corruption, or a hostile publisher, then
costs a subscriber only the bytes it was handed.

:class:`MemoryBus` runs in one thread, in simulated time. Delivery is through one FIFO queue
per :class:`MemoryBroker`: :meth:`MemoryBus.publish` appends, then drains the queue unless a
drain is already running further up the stack. A callback that publishes therefore never
recurses: its message is delivered after the current one has reached all its subscribers
(breadth first), in publication order, to subscribers in declaration order. One seed, one
result. Latched keys (registry QoS) keep their last payload; a new subscription receives it
through the same queue, as on ZenohBus.
"""

from __future__ import annotations

import functools
import logging
import threading
from collections import deque
from typing import Any, Callable, Protocol, TypeVar

from layers.transport import codec, keyexpr, registry
from layers.transport.link_faults import stamp_of
from layers.transport.messages import Diagnostics, Message

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

MAX_REASONS = 64
"""Distinct rejection reasons counted per process; further ones are counted under 'other'."""


class QueryTimeout(TimeoutError):
    """A query got no reply in time (no queryable, or it did not answer)."""

    def __init__(self, key: str, timeout_s: float) -> None:
        super().__init__(f"query '{key}' got no reply within {timeout_s:g} s (is its queryable running?)")
        self.key = key


class QueryError(RuntimeError):
    """A queryable answered with an error, or its reply did not decode."""


class QueryFailed(Exception):
    """Internal: the replier refused the request; carries the error text to send back."""


class Handle:
    """A declaration (subscription, queryable, liveliness token); :meth:`close` undeclares it."""

    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare: Callable[[], None] | None = undeclare

    def close(self) -> None:
        if self._undeclare is not None:
            undeclare, self._undeclare = self._undeclare, None
            undeclare()

    @property
    def closed(self) -> bool:
        return self._undeclare is None


class Bus(Protocol):
    """What nodes use. Keys are relative to :attr:`namespace`.

    Callbacks of one bus never run concurrently (ZenohBus calls them from Zenoh's threads, one
    at a time, under one lock), so node state needs no locks of its own.
    """

    namespace: str
    process: str
    diagnostics: "DiagnosticCounters"

    def publish(self, key: str, msg: Message) -> None: ...

    def publish_raw(self, key: str, data: bytes) -> None: ...

    def subscribe(self, key: str, kind: type[M], callback: Callable[[M], None]) -> Handle: ...

    def subscribe_raw(self, key: str, callback: Callable[[str, bytes], None]) -> Handle: ...

    def query(self, key: str, request: Message, reply_type: type[R], timeout_s: float) -> R: ...

    def queryable(self, key: str, request_type: type[M], handler: Callable[[M], Message]) -> Handle: ...

    def declare_alive(self, process: str | None = None) -> Handle: ...

    def alive(self) -> set[str]: ...

    def watch_alive(self, callback: Callable[[str, bool], None]) -> Handle: ...

    def close(self) -> None: ...


class DiagnosticCounters:
    """Per-process counts of received, rejected (by reason) and published messages, and latency.

    Thread-safe (Zenoh calls back from its own threads). :meth:`snapshot` gives the
    :class:`~layers.transport.messages.Diagnostics` message to publish on
    ``diagnostics/{process}``.
    """

    def __init__(self, process: str) -> None:
        self.process = process
        self._lock = threading.Lock()
        self._received: dict[str, int] = {}
        self._published: dict[str, int] = {}
        self._rejected: dict[str, int] = {}
        self._last_rejection = ""
        self._latency_n = 0
        self._latency_sum_ns = 0
        self._latency_max_ns = 0

    def count_received(self, key: str) -> None:
        with self._lock:
            self._received[key] = self._received.get(key, 0) + 1

    def count_published(self, key: str) -> None:
        with self._lock:
            self._published[key] = self._published.get(key, 0) + 1

    def count_rejected(self, key: str, reason: str, message: str) -> None:
        """Count one rejected payload on ``key`` under ``reason`` (short, without values)."""
        with self._lock:
            label = f"{key}: {reason}"
            if label not in self._rejected and len(self._rejected) >= MAX_REASONS:
                label = "other"
            self._rejected[label] = self._rejected.get(label, 0) + 1
            self._last_rejection = f"{key}: {message}"

    def count_latency(self, latency_ns: int) -> None:
        with self._lock:
            latency_ns = max(0, int(latency_ns))
            self._latency_n += 1
            self._latency_sum_ns += latency_ns
            self._latency_max_ns = max(self._latency_max_ns, latency_ns)

    @property
    def received(self) -> dict[str, int]:
        with self._lock:
            return dict(self._received)

    @property
    def published(self) -> dict[str, int]:
        with self._lock:
            return dict(self._published)

    @property
    def rejected(self) -> dict[str, int]:
        with self._lock:
            return dict(self._rejected)

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self._rejected.values())

    def snapshot(self, stamp_ns: int) -> Diagnostics:
        """The counters so far, as a message stamped ``stamp_ns`` (simulated time)."""
        with self._lock:
            mean = self._latency_sum_ns / self._latency_n if self._latency_n else 0.0
            return Diagnostics(
                stamp_ns=stamp_ns, process=self.process, received=dict(self._received),
                published=dict(self._published), rejected=dict(self._rejected),
                last_rejection=self._last_rejection, latency_samples=self._latency_n,
                latency_mean_ns=mean, latency_max_ns=self._latency_max_ns,
            )


def publish_diagnostics(bus: Bus, stamp_ns: int) -> None:
    """Publish ``bus``'s counters on ``diagnostics/{process}``."""
    bus.publish(f"diagnostics/{bus.process}", bus.diagnostics.snapshot(stamp_ns))


def check_publish(key: str, msg: Message | None) -> registry.Stream:
    """The stream of concrete ``key``; raise if ``msg`` is not its type (None: raw bytes)."""
    stream = _publish_stream(key) if type(key) is str else _publish_stream.__wrapped__(key)
    if msg is not None and type(msg) is not stream.kind:
        raise TypeError(f"key '{key}' carries {stream.kind.__name__}, got {type(msg).__name__}")
    return stream


@functools.lru_cache(maxsize=4096)
def _publish_stream(key: str) -> registry.Stream:
    """The key checks of :func:`check_publish`, once per key (errors are raised, never cached)."""
    keyexpr.check(key)
    if not keyexpr.is_concrete(key):
        raise keyexpr.KeyExprError(f"cannot publish on '{key}': a key to publish on has no wildcards")
    stream = registry.stream_for(key)
    if stream.reply is not None:
        raise TypeError(f"key '{key}' is a queryable: call query(), not publish()")
    return stream


def check_kind(key: str, kind: type[Message], *, reply: bool = False) -> registry.Stream:
    """The stream of ``key``; raise if its (request or reply) type is not ``kind``."""
    stream = registry.stream_for(key)
    expected = stream.reply if reply else stream.kind
    if expected is not kind:
        what = "replies with" if reply else "carries"
        name = expected.__name__ if expected else "nothing (it is not a queryable)"
        raise TypeError(f"key '{key}' {what} {name}, not {kind.__name__}")
    return stream


def receiver(
    counters: DiagnosticCounters, kind: type[M], callback: Callable[[M], None], strict: bool, max_bytes: int
) -> Callable[[str, bytes], None]:
    """A raw callback ``(rel_key, data)`` that counts, decodes as ``kind`` (refusing what is
    longer than ``max_bytes``, its stream's bound, unread), rejects garbage, and calls back: the
    one place where payloads enter a typed subscriber, on every bus.

    An exception raised by ``callback`` is logged and counted under reason 'callback error';
    with ``strict`` it is re-raised (MemoryBus tests should fail loudly on a node's bug).
    """

    def on_payload(key: str, data: bytes) -> None:
        counters.count_received(key)
        try:
            msg = codec.decode(data, kind, max_bytes)
        except codec.DecodeError as e:
            counters.count_rejected(key, e.reason, str(e))
            log.warning("rejected payload on '%s': %s", key, e)
            return
        try:
            callback(msg)
        except Exception as e:
            counters.count_rejected(key, f"callback error: {type(e).__name__}", repr(e))
            log.exception("callback for '%s' raised", key)
            if strict:
                raise

    return on_payload


class _Subscription:
    __slots__ = ("pattern", "deliver", "active")

    def __init__(self, pattern: str, deliver: Callable[[str, bytes], None]) -> None:
        self.pattern = pattern
        self.deliver = deliver
        self.active = True


class MemoryBroker:
    """The in-memory network that :class:`MemoryBus` sessions share (what the router is to Zenoh).

    Holds subscriptions and queryables in declaration order, the last sample of each latched
    key, liveliness tokens, and the FIFO queue of pending deliveries. Not thread-safe: one
    thread drives everything.
    """

    def __init__(self) -> None:
        self._subs: list[_Subscription] = []
        self._queryables: list[tuple[str, Callable[[str, bytes], bytes]]] = []
        self._latched: dict[str, bytes] = {}
        self._queue: deque[tuple[str, bytes, _Subscription | None]] = deque()
        self._draining = False
        self._tokens: dict[str, int] = {}
        self._watchers: list[Callable[[str, bool], None]] = []
        self._routes: dict[str, list[_Subscription]] = {}   # key -> matching subscriptions, in order
        self.delivered = 0
        """Deliveries made so far (for tests and benchmarks)."""

    def put(self, full: str, data: bytes, latched: bool) -> None:
        if latched:
            self._latched[full] = data
        self._queue.append((full, data, None))
        self.drain()

    def subscribe(self, pattern: str, deliver: Callable[[str, bytes], None]) -> Callable[[], None]:
        """Add a subscription; queue the last value of each latched key it matches (then drain)."""
        sub = _Subscription(pattern, deliver)
        self._subs.append(sub)
        self._routes.clear()
        for full, data in self._latched.items():
            if keyexpr.includes(pattern, full):
                self._queue.append((full, data, sub))
        self.drain()

        def undeclare() -> None:
            sub.active = False
            self._subs.remove(sub)
            self._routes.clear()

        return undeclare

    def drain(self) -> None:
        """Deliver queued samples until the queue is empty (no-op if a drain is running)."""
        if self._draining:
            return
        self._draining = True
        try:
            while self._queue:
                full, data, target = self._queue.popleft()
                if target is not None:
                    subs = [target] if keyexpr.includes(target.pattern, full) else []
                else:
                    routed = self._routes.get(full)
                    if routed is None:
                        routed = self._routes[full] = [s for s in self._subs if keyexpr.includes(s.pattern, full)]
                    subs = routed
                for sub in subs:
                    if sub.active:     # undeclared by an earlier callback of this sample
                        self.delivered += 1
                        sub.deliver(full, data)
        finally:
            self._draining = False

    def declare_queryable(self, pattern: str, answer: Callable[[str, bytes], bytes]) -> Callable[[], None]:
        entry = (pattern, answer)
        self._queryables.append(entry)
        return lambda: self._queryables.remove(entry)

    def get(self, full: str, data: bytes) -> bytes | None:
        """The reply of the first queryable matching ``full``, or None if there is none."""
        for pattern, answer in list(self._queryables):
            if keyexpr.intersects(pattern, full):
                try:
                    return answer(full, data)
                finally:
                    self.drain()
        return None

    def declare_token(self, name: str) -> Callable[[], None]:
        self._tokens[name] = self._tokens.get(name, 0) + 1
        if self._tokens[name] == 1:
            self._notify(name, True)

        def undeclare() -> None:
            self._tokens[name] -= 1
            if self._tokens[name] == 0:
                del self._tokens[name]
                self._notify(name, False)

        return undeclare

    def tokens(self) -> set[str]:
        return set(self._tokens)

    def watch(self, callback: Callable[[str, bool], None]) -> Callable[[], None]:
        self._watchers.append(callback)
        for name in sorted(self._tokens):
            callback(name, True)
        return lambda: self._watchers.remove(callback)

    def _notify(self, name: str, alive: bool) -> None:
        for watcher in list(self._watchers):
            watcher(name, alive)


class SessionBase:
    """What every bus does the same way: its keys under the namespace, its handles, ``with``.

    Subclasses set ``namespace``, ``process``, ``_closed`` and ``_handles`` and define ``close``.
    """

    namespace: str
    process: str
    _closed: bool
    _handles: list[Handle]

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError

    def _full(self, key: str) -> str:
        if self._closed:
            raise RuntimeError(f"bus of process '{self.process}' is closed")
        return registry.full_key(self.namespace, key)

    def _rel(self, full: str) -> str:
        return registry.relative_key(self.namespace, full)

    def _keep(self, undeclare: Callable[[], None]) -> Handle:
        handle = Handle(undeclare)
        self._handles.append(handle)
        return handle

    faults = None
    """A :class:`~layers.transport.fault_injector.FaultInjector` once one is attached: every
    publication then goes through it (fault injection); None: straight to the wire."""

    diagnostics: DiagnosticCounters

    def publish(self, key: str, msg: Message) -> None:
        """Check ``msg`` against ``key``'s stream, encode, count and send it. A message longer
        than the stream's bound, which every receiver would refuse, raises
        :class:`~layers.transport.codec.EncodeError` (as one that would not decode does)."""
        stream = check_publish(key, msg)
        data = codec.encode(msg)
        if len(data) > stream.max_bytes:
            raise codec.EncodeError(codec.too_large(type(msg), len(data), stream.max_bytes))
        self.diagnostics.count_published(key)
        self._send(key, data, msg.stamp_ns)

    def publish_raw(self, key: str, data: bytes) -> None:
        """Publish bytes as they are (replay, tools), with the key's QoS (latched like its stream)."""
        check_publish(key, None)
        self.diagnostics.count_published(key)
        self._send(key, bytes(data), None)

    def _send(self, key: str, data: bytes, stamp_ns: int | None) -> None:
        """Put ``data`` (already counted as published) on the wire, through the faults if any."""
        if self.faults is None:
            self._wire(key, data)
        else:
            if stamp_ns is None:
                stamp_ns = stamp_of(data)
            self.faults.send(key, stamp_ns, data, self._wire)

    def _wire(self, key: str, data: bytes) -> None:
        """Put ``data`` on ``key`` as it is (the subclass's network)."""
        raise NotImplementedError


class MemoryBus(SessionBase):
    """A :class:`Bus` in one thread, deterministic, in simulated time.

    ``MemoryBus()`` makes its own :class:`MemoryBroker`; :meth:`peer` opens another session on
    the same broker (one per node, each with its own process name and counters), as separate
    processes would share a Zenoh router. A query is answered synchronously by the first
    matching queryable; with none, :class:`QueryTimeout` is raised at once (nothing can answer
    later in one thread). Latency is not measured (delivery is synchronous).
    """

    def __init__(
        self, namespace: str = registry.DEFAULT_NAMESPACE, process: str = "main",
        broker: MemoryBroker | None = None, strict: bool = True,
    ) -> None:
        self.namespace = registry.check_namespace(namespace)
        self.process = registry.check_process(process)
        self.broker = broker if broker is not None else MemoryBroker()
        self.diagnostics = DiagnosticCounters(process)
        self.strict = strict
        self._handles: list[Handle] = []
        self._closed = False

    def peer(self, process: str) -> "MemoryBus":
        """Another session on the same broker and namespace, for process ``process``."""
        return MemoryBus(self.namespace, process, self.broker, self.strict)


    def _wire(self, key: str, data: bytes) -> None:
        self.broker.put(self._full(key), data, check_publish(key, None).qos.latched)

    def subscribe(self, key: str, kind: type[M], callback: Callable[[M], None]) -> Handle:
        stream = check_kind(key, kind)
        return self.subscribe_raw(key, receiver(self.diagnostics, kind, callback, self.strict, stream.max_bytes), count=False)

    def subscribe_raw(self, key: str, callback: Callable[[str, bytes], None], *, count: bool = True) -> Handle:
        """Call ``callback(rel_key, data)`` for every payload on keys matching ``key``."""
        pattern = self._full(keyexpr.check(key))

        def deliver(full: str, data: bytes) -> None:
            rel = self._rel(full)
            if count:
                self.diagnostics.count_received(rel)
            callback(rel, data)

        return self._keep(self.broker.subscribe(pattern, deliver))

    def query(self, key: str, request: Message, reply_type: type[R], timeout_s: float) -> R:
        check_kind(key, type(request))
        check_kind(key, reply_type, reply=True)
        data = codec.encode(request)
        self.diagnostics.count_published(key)
        try:
            reply = self.broker.get(self._full(key), data)
        except QueryFailed as e:
            raise QueryError(f"query '{key}': {e}") from None
        if reply is None:
            raise QueryTimeout(key, timeout_s)
        return decode_reply(self.diagnostics, key, reply, reply_type)

    def queryable(self, key: str, request_type: type[M], handler: Callable[[M], Message]) -> Handle:
        stream = check_kind(key, request_type)

        def answer(full: str, data: bytes) -> bytes:
            return answer_query(self.diagnostics, self._rel(full), data, stream, handler)

        return self._keep(self.broker.declare_queryable(self._full(key), answer))

    def declare_alive(self, process: str | None = None) -> Handle:
        """Declare ``alive/{process}`` (default: this bus's process) until closed."""
        name = registry.check_process(process or self.process)
        self._full(f"{registry.ALIVE}/{name}")
        return self._keep(self.broker.declare_token(name))

    def alive(self) -> set[str]:
        return self.broker.tokens()

    def watch_alive(self, callback: Callable[[str, bool], None]) -> Handle:
        """``callback(process, True)`` for each present and appearing token, False when gone."""
        return self._keep(self.broker.watch(callback))

    def close(self) -> None:
        """Undeclare everything this session declared; idempotent."""
        if self._closed:
            return
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
        self._closed = True


def answer_query(
    counters: DiagnosticCounters, key: str, data: bytes, stream: registry.Stream,
    handler: Callable[[Any], Message],
) -> bytes:
    """Decode a request, run ``handler``, encode its reply; :class:`QueryFailed` on any error."""
    counters.count_received(key)
    try:
        request = codec.decode(data, stream.kind, stream.max_bytes)
    except codec.DecodeError as e:
        counters.count_rejected(key, e.reason, str(e))
        log.warning("rejected query on '%s': %s", key, e)
        raise QueryFailed(f"rejected request: {e}") from None
    try:
        reply = handler(request)
        if stream.reply is not None and type(reply) is not stream.reply:
            raise TypeError(f"handler returned {type(reply).__name__}, expected {stream.reply.__name__}")
        data = codec.encode(reply)
    except Exception as e:
        counters.count_rejected(key, f"handler error: {type(e).__name__}", repr(e))
        log.exception("queryable '%s' failed", key)
        raise QueryFailed(f"queryable failed: {type(e).__name__}: {e}") from None
    counters.count_published(key)
    return data


def decode_reply(counters: DiagnosticCounters, key: str, data: bytes, reply_type: type[R]) -> R:
    counters.count_received(key)
    try:
        return codec.decode(data, reply_type, registry.stream_for(key).max_bytes)
    except codec.DecodeError as e:
        counters.count_rejected(key, e.reason, str(e))
        raise QueryError(f"query '{key}': reply rejected: {e}") from None
