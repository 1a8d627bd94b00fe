"""The distributed :class:`~layers.transport.bus.Bus`, over Eclipse Zenoh 1.x.

Network rules (DESIGN.md): multicast scouting is always off and every default endpoint is on
the loopback: clients and peers connect to ``tcp/127.0.0.1:7447`` unless told otherwise, peers
listen on ``tcp/127.0.0.1:0`` (Zenoh's own default is every interface) and a router listens on
``tcp/127.0.0.1:7447``. A ``--zenoh-config FILE.json5`` is read first; flags override it;
multicast scouting is switched off after both.

Keys: every key is ``{namespace}/{relative key}``; types and QoS come from
:mod:`layers.transport.registry` (reliability, congestion control BLOCK or DROP, priority).
Latched streams (clock, features, belief, sequencer status): a late joiner receives the last
sample. The bus that publishes a latched key keeps its last payload and answers queries on
that key (a queryable on the key itself, Zenoh's classic publication-cache pattern); a
subscription intersecting latched keys queries them once when it is declared (remote
sessions only; this bus's own values are delivered directly), before :meth:`ZenohBus.subscribe`
returns, and skips a cached value when a live sample on that key has already arrived.
(zenoh.ext's advanced publisher/subscriber do this too, but in 1.10.2 an advanced subscriber
on a wildcard lost samples of plain publishers of the same session in 5-8 of 8 loopback
trials, so they are not used.)

Callbacks, in order: zenoh-python runs each subscriber's Python callback on a thread of its
own, so a process would see messages on different keys in either order (a skill goal and the
status published after it), and a run would depend on thread scheduling. Here Zenoh's network
thread only queues each sample (``indirect=False`` callbacks that do nothing else), and one
delivery thread per bus runs every subscriber and liveliness callback in the order the samples
arrived: one publisher's messages of one priority keep their order end to end. That costs a
second GIL acquisition per sample; a bus opened with ``ordered=False`` keeps zenoh-python's own
thread per subscriber (the recorder does: it has one subscription, which is in order anyway,
and takes about 1.7x more messages per second so). The delivery
thread holds one re-entrant lock around each callback, as do queryable handlers, so a node's
callbacks never run concurrently (as on MemoryBus); a callback may block (the sequencer's
query to the reasoner), delaying only this process's later callbacks. A query whose key
matches a queryable declared on the same bus is answered in the calling thread, so a callback
may query its own process without deadlock.

Latency: each payload carries its wall-clock send time (8 bytes, little-endian ns) as the
Zenoh attachment; a receiver counts ``now - sent`` in its diagnostics (meaningful on one host,
or hosts with synchronised clocks).
"""

from __future__ import annotations

import ipaddress
import json
import os
import logging
import queue
import re
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any, Callable, Literal, Sequence, TypeVar

import zenoh

from layers.transport import access, codec, keyexpr, registry
from layers.transport.bus import (
    DiagnosticCounters, Handle, QueryError, QueryFailed, QueryTimeout, answer_query, check_kind,
    check_publish, decode_reply, receiver, SessionBase,
)
from layers.transport.messages import Message

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

Mode = Literal["client", "peer", "router"]
DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[^\]]*\]|[^:/]+):(?P<port>\d+)")
_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME, "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW, "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA, "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}
_LATCHED = tuple(s.pattern for s in registry.STREAMS if s.qos.latched)
LATCH_TIMEOUT_S = 1.0
"""Wall time a new subscription waits for the last values of latched keys."""


class ConfigError(ValueError):
    """A transport setting is invalid; names the setting and what was expected."""


class SessionError(ConnectionError):
    """A Zenoh session could not be opened; names the process, the endpoints and the cause."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (for tests; another process may take it later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> bool:
    """Wait until something accepts TCP connections on 127.0.0.1:``port`` (a router that is up);
    False after ``timeout_s`` or as soon as ``alive()`` says the waited-for process is gone."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def is_loopback(endpoint: str) -> bool:
    """True if ``endpoint`` (``tcp/127.0.0.1:7447``) is on the loopback interface."""
    m = _ENDPOINT.match(endpoint)
    if not m:
        return False
    host = m.group("host").strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_endpoints(setting: str, endpoints: Sequence[str]) -> list[str]:
    endpoints = list(endpoints)
    for e in endpoints:
        if not _ENDPOINT.match(e):
            raise ConfigError(f"{setting}: endpoint '{e}' is not of the form 'tcp/127.0.0.1:7447'")
        if not is_loopback(e):
            log.warning("%s: endpoint '%s' is not on the loopback interface", setting, e)
    return endpoints


def zenoh_config(
    mode: Mode | None = None, connect: Sequence[str] | None = None, listen: Sequence[str] | None = None,
    config_file: str | Path | None = None, process: str | None = None,
) -> zenoh.Config:
    """A Zenoh configuration following the network rules (see the module docstring).

    Arguments of None mean: from ``config_file`` if it sets them, else the defaults (mode
    ``client``; loopback endpoints for the mode). File names in ``config_file`` are relative to
    its folder; with a user/password dictionary, a session of ``process`` authenticates as the
    user ``process`` (:mod:`layers.transport.access`).
    """
    path = None
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ConfigError(f"--zenoh-config: file '{path}' does not exist")
        try:
            config = zenoh.Config.from_json5(path.read_text())
        except zenoh.ZError as e:
            raise ConfigError(f"{path}: not a valid Zenoh configuration: {e}") from None
        access.resolve_paths(config, path.parent)
    else:
        config = zenoh.Config()
    defaults = zenoh.Config()
    if mode is None:
        mode = json.loads(config.get_json("mode")) or "client"
    if mode not in ("client", "peer", "router"):
        raise ConfigError(f"mode: '{mode}' is not one of 'client', 'peer', 'router'")
    config.insert_json5("mode", json.dumps(mode))
    if path is not None:
        try:
            access.apply_credentials(config, mode, process, path)
        except access.AccessError as e:
            raise ConfigError(str(e)) from None
    if listen is None and config.get_json("listen/endpoints") == defaults.get_json("listen/endpoints"):
        listen = [DEFAULT_ENDPOINT] if mode == "router" else ["tcp/127.0.0.1:0"] if mode == "peer" else []
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(_check_endpoints("listen", listen)))
    if connect is None and config.get_json("connect/endpoints") == defaults.get_json("connect/endpoints"):
        connect = [] if mode == "router" else [DEFAULT_ENDPOINT]
    if connect is not None:
        config.insert_json5("connect/endpoints", json.dumps(_check_endpoints("connect", connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def open_router(listen: Sequence[str] | None = (DEFAULT_ENDPOINT,), config_file: str | Path | None = None) -> zenoh.Session:
    """A Zenoh session in router mode (what ``zenohd`` would be); close it when done.
    ``listen`` None: the endpoints of ``config_file``, else :data:`DEFAULT_ENDPOINT`."""
    return zenoh.open(zenoh_config("router", connect=[], listen=listen, config_file=config_file))


def run_router(
    listen: Sequence[str] | None = (DEFAULT_ENDPOINT,), config_file: str | Path | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Run a router (the ``router`` process) until ``stop`` is set or Ctrl-C."""
    stop = stop or threading.Event()
    with open_router(listen, config_file) as session:
        log.info("router %s listening on %s", session.info.zid(), ", ".join(listen or ["the configured endpoints"]))
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            log.info("router interrupted")


_STAMP = struct.Struct("<q")


def _attachment() -> bytes:
    return _STAMP.pack(time.time_ns())


def _sent_ns(sample: zenoh.Sample) -> int | None:
    att = sample.attachment
    if att is None:
        return None
    raw = att.to_bytes()
    return _STAMP.unpack(raw)[0] if len(raw) == 8 else None


class ZenohBus(SessionBase):
    """A :class:`~layers.transport.bus.Bus` over one Zenoh session; use it as a context manager.

    ``ZenohBus(process="filter", mode="client", connect=["tcp/127.0.0.1:7447"])`` opens the
    session; :meth:`close` (or leaving the ``with`` block) undeclares everything and closes it.
    """

    def __init__(
        self, process: str, namespace: str = registry.DEFAULT_NAMESPACE, mode: Mode | None = None,
        connect: Sequence[str] | None = None, listen: Sequence[str] | None = None,
        config_file: str | Path | None = None, config: zenoh.Config | None = None, ordered: bool = True,
    ) -> None:
        self.namespace = registry.check_namespace(namespace)
        self.ordered = ordered
        self.process = registry.check_process(process)
        self.diagnostics = DiagnosticCounters(process)
        self._lock = threading.RLock()
        self._pub_lock = threading.Lock()
        self._handles: list[Handle] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._latest: dict[str, bytes] = {}
        self._local_queryables: list[tuple[str, Callable[[str, bytes], bytes]]] = []
        self._closed = False
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._delivery: threading.Thread | None = None
        if config is None:
            config = zenoh_config(mode, connect, listen, config_file, process=self.process)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as e:
            where = config.get_json("connect/endpoints")
            raise SessionError(
                f"process '{process}': cannot open a Zenoh {json.loads(config.get_json('mode'))} session "
                f"(connect {where}): {str(e).split(' at ')[0].strip()}; is the router running (layers run router)?"
            ) from None


    # -- publish / subscribe ----------------------------------------------------------------------

    def _publisher(self, key: str, stream: registry.Stream):
        pub = self._publishers.get(key)       # declared once per key; the lock is for the first time
        if pub is not None:
            return pub
        with self._pub_lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self._declare_publisher(key, stream)
            return pub

    def _declare_publisher(self, key: str, stream: registry.Stream):
        """A publisher with the stream's QoS; for a latched key, also its cache queryable."""
        q = stream.qos
        options: dict[str, Any] = dict(
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK if q.block else zenoh.CongestionControl.DROP,
            priority=_PRIORITY[q.priority],
            reliability=zenoh.Reliability.RELIABLE if q.reliable else zenoh.Reliability.BEST_EFFORT,
        )
        full = self._full(key)
        if q.latched:
            self._handles.append(Handle(self.session.declare_queryable(
                full, lambda query: self._answer_latched(key, full, query), complete=True,
                allowed_origin=zenoh.Locality.REMOTE,
            ).undeclare))
        return self.session.declare_publisher(full, **options)

    def _answer_latched(self, key: str, full: str, query: zenoh.Query) -> None:
        data = self._latest.get(key)
        if data is not None and not self._closed:
            query.reply(full, data, encoding=zenoh.Encoding.APPLICATION_JSON, attachment=_attachment())

    def _wire(self, key: str, data: bytes) -> None:
        stream = check_publish(key, None)
        publisher = self._publisher(key, stream)
        if stream.qos.latched:
            self._latest[key] = data
        publisher.put(data, attachment=_attachment())

    def subscribe(self, key: str, kind: type[M], callback: Callable[[M], None]) -> Handle:
        stream = check_kind(key, kind)
        return self._subscribe(key, receiver(self.diagnostics, kind, callback, strict=False, max_bytes=stream.max_bytes))

    def subscribe_raw(self, key: str, callback: Callable[[str, bytes], None]) -> Handle:
        """Call ``callback(rel_key, data)`` for every payload on keys matching ``key``."""
        keyexpr.check(key)

        def counted(rel: str, data: bytes) -> None:
            self.diagnostics.count_received(rel)
            callback(rel, data)

        return self._subscribe(key, counted)

    def tap(self, key: str, callback: Callable[[str, bytes, int | None, int], None]) -> Handle:
        """Call ``callback(rel_key, data, sent_ns, received_ns)`` for every payload on keys
        matching ``key``: the wall time (``time.time_ns``) its publisher sent it (the
        attachment; None without one) and the time it reached this process. For benchmarks
        that follow a tick through the processes (benchmarks/tick.py); zenoh-python's own
        callback thread, not the bus's ordered delivery, so that the receive time is Zenoh's."""
        keyexpr.check(key)
        full = self._full(key)

        def on_sample(sample: zenoh.Sample) -> None:
            received = time.time_ns()
            if self._closed or sample.kind != zenoh.SampleKind.PUT:
                return
            try:
                callback(self._rel(str(sample.key_expr)), sample.payload.to_bytes(), _sent_ns(sample), received)
            except Exception:
                log.exception("tap '%s' failed", full)

        return self._keep(self.session.declare_subscriber(full, on_sample).undeclare)

    # -- delivery ------------------------------------------------------------------------------------

    def _queued(self, callback: Callable[[zenoh.Sample], None]):
        """A Zenoh handler that queues each sample for the delivery thread (module docstring);
        unordered, ``callback`` itself (zenoh-python runs it on a thread of its own)."""
        if not self.ordered:
            return callback
        with self._pub_lock:
            if self._delivery is None:
                self._delivery = threading.Thread(target=self._deliver_all, name=f"zenoh-delivery-{self.process}",
                                                  daemon=True)
                self._delivery.start()

        def enqueue(sample: zenoh.Sample) -> None:
            if not self._closed:
                self._inbox.put((callback, sample))

        return zenoh.handlers.Callback(enqueue, indirect=False)

    def _deliver_all(self) -> None:
        while True:
            item = self._inbox.get()
            if item is None or self._closed:
                return
            callback, sample = item
            callback(sample)

    def _subscribe(self, key: str, deliver: Callable[[str, bytes], None]) -> Handle:
        full = self._full(key)
        live: set[str] = set()

        def on_sample(sample: zenoh.Sample) -> None:
            if self._closed or sample.kind != zenoh.SampleKind.PUT:
                return
            sent = _sent_ns(sample)
            if sent is not None:
                self.diagnostics.count_latency(time.time_ns() - sent)
            try:
                rel = self._rel(str(sample.key_expr))
                with self._lock:
                    live.add(rel)
                    deliver(rel, sample.payload.to_bytes())
            except Exception:
                log.exception("subscriber '%s' failed", full)

        sub = self.session.declare_subscriber(full, self._queued(on_sample))
        handle = self._keep(sub.undeclare)
        with self._lock:
            for rel, data in self._latched_values(full):
                if rel not in live:
                    live.add(rel)
                    deliver(rel, data)
        return handle

    def _latched_values(self, full: str) -> list[tuple[str, bytes]]:
        """The last value of every latched key matching ``full``: this bus's own, then remote ones."""
        values = {rel: data for rel, data in self._latest.items()
                  if keyexpr.includes(full, self._full(rel))}
        for pattern in _LATCHED:
            target = self._full(pattern)
            if pattern in values or not keyexpr.intersects(target, full):
                continue
            replies = self.session.get(
                target, timeout=LATCH_TIMEOUT_S, allowed_destination=zenoh.Locality.REMOTE,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for reply in replies:
                if reply.ok is not None and keyexpr.includes(full, str(reply.ok.key_expr)):
                    values.setdefault(self._rel(str(reply.ok.key_expr)), reply.ok.payload.to_bytes())
        return sorted(values.items())

    # -- query / queryable ---------------------------------------------------------------------------

    def query(self, key: str, request: Message, reply_type: type[R], timeout_s: float) -> R:
        stream = check_kind(key, type(request))
        check_kind(key, reply_type, reply=True)
        full = self._full(key)
        data = codec.encode(request)
        self.diagnostics.count_published(key)
        for pattern, answer in list(self._local_queryables):
            if keyexpr.intersects(pattern, full):
                try:
                    with self._lock:
                        reply = answer(full, data)
                except QueryFailed as e:
                    raise QueryError(f"query '{key}': {e}") from None
                return decode_reply(self.diagnostics, key, reply, reply_type)
        replies = self.session.get(
            full, payload=data, encoding=zenoh.Encoding.APPLICATION_JSON, timeout=timeout_s,
            congestion_control=zenoh.CongestionControl.BLOCK, priority=_PRIORITY[stream.qos.priority],
            target=zenoh.QueryTarget.BEST_MATCHING,
        )
        for answered in replies:
            if answered.ok is not None:
                return decode_reply(self.diagnostics, key, answered.ok.payload.to_bytes(), reply_type)
            err = answered.err
            text = err.payload.to_bytes().decode("utf-8", "replace") if err is not None else "a reply with neither value nor error"
            raise QueryError(f"query '{key}': {text}")
        raise QueryTimeout(key, timeout_s)

    def queryable(self, key: str, request_type: type[M], handler: Callable[[M], Message]) -> Handle:
        stream = check_kind(key, request_type)
        full = self._full(key)

        def answer(query_key: str, data: bytes) -> bytes:
            return answer_query(self.diagnostics, self._rel(query_key), data, stream, handler)

        def on_query(query: zenoh.Query) -> None:
            if self._closed:
                return
            reply_key = full if keyexpr.is_concrete(full) else str(query.key_expr)
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                with self._lock:
                    data = answer(str(query.key_expr), payload)
            except QueryFailed as e:
                query.reply_err(str(e).encode())
            except Exception as e:
                log.exception("queryable '%s' failed", full)
                query.reply_err(f"queryable failed: {e}".encode())
            else:
                query.reply(reply_key, data, encoding=zenoh.Encoding.APPLICATION_JSON, attachment=_attachment())

        qbl = self.session.declare_queryable(full, on_query)
        entry = (full, answer)
        self._local_queryables.append(entry)

        def undeclare() -> None:
            self._local_queryables.remove(entry)
            qbl.undeclare()

        return self._keep(undeclare)

    # -- liveliness -------------------------------------------------------------------------------

    def declare_alive(self, process: str | None = None) -> Handle:
        """Declare the liveliness token ``{ns}/alive/{process}`` until closed."""
        name = registry.check_process(process or self.process)
        token = self.session.liveliness().declare_token(self._full(f"{registry.ALIVE}/{name}"))
        return self._keep(token.undeclare)

    def alive(self, timeout_s: float = 1.0) -> set[str]:
        """The processes whose liveliness token is present now."""
        prefix = self._full(registry.ALIVE)
        names = set()
        for reply in self.session.liveliness().get(f"{prefix}/*", timeout=timeout_s):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix) + 1:])
        return names

    def watch_alive(self, callback: Callable[[str, bool], None]) -> Handle:
        """``callback(process, True)`` for present and appearing tokens, False when one goes.

        Only changes are reported: Zenoh may deliver a token twice (once from history, once
        live) when it appears while the watch is being declared.
        """
        prefix = self._full(registry.ALIVE)
        present: set[str] = set()

        def on_sample(sample: zenoh.Sample) -> None:
            if self._closed:
                return
            name = str(sample.key_expr)[len(prefix) + 1:]
            alive = sample.kind == zenoh.SampleKind.PUT
            try:
                with self._lock:
                    if alive == (name in present):
                        return
                    (present.add if alive else present.discard)(name)
                    callback(name, alive)
            except Exception:
                log.exception("liveliness callback failed")

        sub = self.session.liveliness().declare_subscriber(f"{prefix}/*", self._queued(on_sample), history=True)
        return self._keep(sub.undeclare)

    # -- lifecycle ------------------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent.

        Callbacks (which may publish) are kept out by the bus lock; a publisher that another
        thread is using at this very moment refuses to be undeclared ("Already borrowed"), which
        is harmless here because closing the session undeclares it anyway."""
        if self._closed:
            return
        self._closed = True
        self._inbox.put(None)                  # the delivery thread ends after the callback it runs
        if self._delivery is not None and self._delivery is not threading.current_thread():
            self._delivery.join(timeout=2.0)
        with self._lock:
            try:
                for handle in reversed(self._handles):
                    try:
                        handle.close()
                    except (zenoh.ZError, RuntimeError) as e:
                        log.debug("undeclare failed during close: %s", e)
                for pub in self._publishers.values():
                    try:
                        pub.undeclare()
                    except (zenoh.ZError, RuntimeError) as e:
                        log.debug("undeclare failed during close: %s", e)
            finally:
                self._handles.clear()
                self._publishers.clear()
                self.session.close()


ZError = zenoh.ZError
"""What Zenoh raises (for callers that must not import zenoh)."""
_zenoh_log_configured = False


def configure_log(verbose: bool) -> None:
    """Send Zenoh's log to stdout: level ``info`` with ``verbose``, else only if ``RUST_LOG`` is set.

    (Zenoh's Python API can only send its log to stdout, ``zenoh.init_log_from_env_or``, not to
    Python's ``logging``.)"""
    global _zenoh_log_configured
    if _zenoh_log_configured:
        return
    _zenoh_log_configured = True
    if verbose:
        zenoh.init_log_from_env_or("info")
    elif os.environ.get("RUST_LOG"):
        zenoh.try_init_log_from_env()


def add_arguments(parser, default_mode: Mode | None = None) -> None:
    """Add the transport flags every process shares (DESIGN.md, "Processes") to ``parser``."""
    g = parser.add_argument_group("transport")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default: loopback only)")
    g.add_argument("--zenoh-config", metavar="FILE.json5", help="Zenoh configuration file, read first")
    g.add_argument("--namespace", default=registry.DEFAULT_NAMESPACE, help="key prefix (default: %(default)s)")
    g.add_argument("--mode", choices=("client", "peer", "router"), default=default_mode,
                   help="Zenoh session mode (default: from --zenoh-config, else client)")


def open_bus(args, process: str, ordered: bool = True) -> ZenohBus:
    """A :class:`ZenohBus` for ``process`` from the flags of :func:`add_arguments`."""
    return ZenohBus(process, namespace=args.namespace, mode=args.mode, connect=args.connect,
                    listen=args.listen, config_file=args.zenoh_config, ordered=ordered)


def wait_for(predicate: Callable[[], bool], timeout_s: float = 5.0, poll_s: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` of wall time passes (for tests and tools)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True
