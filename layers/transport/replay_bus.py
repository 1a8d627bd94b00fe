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
from pathlib import Path
from typing import Iterator, Sequence, TypeVar

from layers.transport import codec, keyexpr, registry
from layers.transport.bus import MemoryBroker, MemoryBus
from layers.transport.messages import Message
from layers.transport.recording import read_recording

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)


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
