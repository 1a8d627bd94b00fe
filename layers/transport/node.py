"""What every process's behaviour is: a node on a bus.

A node declares what it consumes and produces in :meth:`Node.start` and never blocks there;
everything it does afterwards happens in its callbacks, on simulated time read from messages.
That is what lets one node run unchanged

- alone in a process (:meth:`Node.run`: start, wait for the stop signal, close),
- with every other node in one thread on a ``MemoryBus`` (start them all, then step the driver),
- on a ``ReplayBus`` fed from a recording.

A :class:`Driver` is a node that makes time advance (the simulator; replay): :meth:`Driver.step`
does one tick and says whether there are more. Its :meth:`Driver.run` paces the ticks itself.
"""

from __future__ import annotations

import threading

from layers.transport.bus import Bus


def started(bus: Bus | None, node: str) -> Bus:
    """The bus a node was started on (a callback runs only after :meth:`Node.start`)."""
    if bus is None:
        raise RuntimeError(f"{node}: not started on a bus")
    return bus


class Node:
    """A process's behaviour: subclasses set ``name`` and implement :meth:`start` (and :meth:`close`)."""

    name: str = "node"

    def start(self, bus: Bus) -> None:
        """Declare subscriptions, queryables and publishers on ``bus``; must not block."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what :meth:`start` declared (handles close with the bus too)."""

    def run(self, bus: Bus, stop: threading.Event) -> None:
        """What ``layers run NAME`` does: start, serve until ``stop`` is set, close."""
        self.start(bus)
        try:
            stop.wait()
        finally:
            self.close()


class Driver(Node):
    """A node that advances simulated time, one :meth:`step` at a time. Its :meth:`run` calls
    :meth:`start` first (a process declares it alive once that has returned)."""

    def step(self) -> bool:
        """Do one tick; return False when there is nothing more to do (e.g. the run's duration is up)."""
        raise NotImplementedError

    def run(self, bus: Bus, stop: threading.Event) -> None:
        """Step until done or stopped. Subclasses that pace themselves to a rate override this."""
        self.start(bus)
        try:
            while not stop.is_set() and self.step():
                pass
        finally:
            self.close()
