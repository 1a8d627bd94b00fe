"""One node as one OS process: bus, liveliness, diagnostics, signals (DESIGN.md, "Processes").

A node is any object with a ``name`` and ``run(bus, stop)``, usually a
:class:`layers.transport.node.Node`. ``run`` declares
the node's subscriptions and queryables on ``bus``, then blocks until ``stop`` is set or its own
job is done (the simulator reaching its duration), and undeclares what it declared. A node never
touches Zenoh: the same node runs on ZenohBus, MemoryBus and ReplayBus.

:func:`run_process` is what ``layers run NAME`` does with a node:

1. open a :class:`~layers.transport.zenoh_bus.ZenohBus` from the shared transport flags and
   attach a :class:`~layers.transport.fault_injector.FaultInjector` to it (fault injection:
   ``layers inject``, ``layers launch --faults``);
2. install SIGINT/SIGTERM handlers that set ``stop``;
3. :func:`serve` the node: declare ``{ns}/alive/{process}``, run the node in a worker thread,
   publish ``{ns}/diagnostics/{process}`` every :data:`DIAGNOSTICS_PERIOD_S` of wall time
   (stamped with wall-clock nanoseconds: diagnostics are about the process, not the robot);
4. close the session on every exit path. After a signal the node has :data:`GRACE_S` to
   return; then the session is closed regardless, so the process exits within a second.

Zenoh's own log goes to stdout at level ``info`` with ``-v``
(:func:`layers.transport.zenoh_bus.configure_log`); this module does not import Zenoh itself.
"""

from __future__ import annotations

import ctypes
import faulthandler
import logging
import os
import signal
import sys
import threading
import time
from typing import Any

from layers.transport import zenoh_bus
from layers.transport.bus import Bus, publish_diagnostics
from layers.transport.fault_injector import FaultInjector
from layers.transport.node import Driver, Node

log = logging.getLogger(__name__)

DIAGNOSTICS_PERIOD_S = 1.0
"""Wall seconds between two diagnostics messages of a process."""

GRACE_S = 0.6
"""Wall seconds a node has to return after ``stop`` is set before its session is closed."""

PARENT_ENV = "LAYERS_PARENT_PID"
"""Set by ``layers launch`` in its children: the pid whose death must stop them."""
_PR_SET_PDEATHSIG = 1


class NodeFailed(RuntimeError):
    """The node's ``run`` raised; the message names the process and the error."""


EXIT_DEADLINE_S = 3.0
"""After SIGINT/SIGTERM, a process that has not exited by then exits at once (status 1)."""


def die_with_parent() -> None:
    """If started by ``layers launch`` (:data:`PARENT_ENV`), get SIGTERM when it dies, even by
    SIGKILL (Linux ``prctl(PR_SET_PDEATHSIG)``; elsewhere nothing happens)."""
    parent = os.environ.get(PARENT_ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    except (OSError, AttributeError, ValueError) as e:
        log.debug("prctl(PR_SET_PDEATHSIG) unavailable: %s", e)
        return
    if str(os.getppid()) != parent:  # launch died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def serve(node: Node, bus: Bus, stop: threading.Event, process: str | None = None,
          diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S, grace_s: float = GRACE_S) -> bool:
    """Run ``node`` on an open ``bus`` until it returns or ``stop`` is set (then ``grace_s`` more).

    Declares the liveliness token and publishes diagnostics meanwhile; undeclares the token
    before returning (the bus stays open: its owner closes it). For a
    :class:`~layers.transport.node.Node` that keeps the default ``run`` (start, wait, close), and
    for a :class:`~layers.transport.node.Driver` (whose ``run`` starts it, then ticks), the token
    is declared once :meth:`~layers.transport.node.Node.start` has returned, so a process that is
    alive has declared its subscriptions (the simulator its skill goals' before its first tick);
    for any other node that starts itself in its ``run`` (one that overrides ``start``: replay,
    whose ``start`` declares its control queryable), likewise once ``start`` has returned; for
    a node that does neither, before ``run``.
    True if the node returned by itself or after ``stop``; False if it was still running after
    the grace period. Raises :class:`NodeFailed` if the node raised.
    """
    process = process or bus.process
    errors: list[BaseException] = []
    done = threading.Event()
    ready = threading.Event()
    two_phase = isinstance(node, Node) and type(node).run is Node.run

    def target() -> None:
        try:
            if two_phase:
                try:
                    node.start(bus)
                    ready.set()
                    stop.wait()
                finally:
                    node.close()
            elif isinstance(node, Driver) or (isinstance(node, Node) and type(node).start is not Node.start):
                # its run starts it first: alive once start has returned
                start = node.start

                def start_then_ready(b: Bus) -> None:
                    start(b)
                    ready.set()

                setattr(node, "start", start_then_ready)
                node.run(bus, stop)
            else:
                ready.set()
                node.run(bus, stop)
        except BaseException as e:  # reported to the caller, which exits non-zero
            errors.append(e)
            log.exception("process '%s': node raised", process)
        finally:
            done.set()

    worker = threading.Thread(target=target, name=f"node-{process}", daemon=True)
    worker.start()
    token = None
    try:
        while not (ready.is_set() or done.is_set() or stop.is_set()):
            ready.wait(0.05)
        if ready.is_set() and not done.is_set():
            token = bus.declare_alive(process)
        next_diag = time.monotonic() + diagnostics_period_s
        while not done.is_set() and not stop.is_set():
            now = time.monotonic()
            if now >= next_diag:
                _publish_diagnostics(bus)
                next_diag = now + diagnostics_period_s
            # wake on stop, on the node's end (polled) and for the next diagnostics
            stop.wait(min(0.05, max(0.0, next_diag - now)))
        finished = done.wait(grace_s)
        if not finished:
            log.warning("process '%s': node did not return %.1f s after stop; closing its session",
                        process, grace_s)
        _publish_diagnostics(bus)
        return finished
    finally:
        if token is not None:
            token.close()
        if errors:
            e = errors[0]
            raise NodeFailed(f"process '{process}': {type(e).__name__}: {e}") from e


def _publish_diagnostics(bus: Bus) -> None:
    try:
        publish_diagnostics(bus, time.time_ns())
    except (zenoh_bus.ZError, RuntimeError) as e:
        log.debug("diagnostics not published: %s", e)


class Signals:
    """Context manager: SIGINT and SIGTERM set ``stop`` (main thread only).

    With ``restore`` the previous handlers come back on exit; without, the handlers stay, so a
    signal that arrives while the process is exiting (launch stopping a node that is finishing
    by itself) does not kill it half-way through the interpreter's shutdown.
    """

    def __init__(self, stop: threading.Event, restore: bool = True,
                 deadline_s: float | None = EXIT_DEADLINE_S) -> None:
        self.stop = stop
        self.restore = restore
        self.deadline_s = deadline_s
        self._old: dict[int, Any] = {}
        self._deadline: threading.Timer | None = None
        self.signalled_at: float | None = None
        """``time.monotonic()`` of the first signal, if one came."""

    def _handler(self, signum: int, _frame) -> None:
        log.info("received %s; stopping", signal.Signals(signum).name)
        if self.signalled_at is None:
            self.signalled_at = time.monotonic()
        self.stop.set()
        if self._deadline is None and self.deadline_s is not None:
            # a shutdown that hangs (a session closing while its router is already gone, as when
            # launch is SIGKILLed with everything it started) must not outlive the signal for long
            self._deadline = threading.Timer(self.deadline_s, _overdue, args=(self.deadline_s,))
            self._deadline.daemon = True
            self._deadline.start()

    def __enter__(self) -> "Signals":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.restore:
            for sig, old in self._old.items():
                signal.signal(sig, old)


def _overdue(deadline_s: float) -> None:
    """The stop deadline passed: say where every thread is (to the process's log), exit 1."""
    sys.stderr.write(f"process {os.getpid()}: not stopped {deadline_s:g} s after the signal; its threads:\n")
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    sys.stderr.flush()
    os._exit(1)


def run_process(node: Node, args, process: str | None = None, stop: threading.Event | None = None,
                restore_signals: bool = False) -> int:
    """Run ``node`` as this OS process on a ZenohBus from ``args``' transport flags; exit status.

    ``args`` carries the flags of :func:`layers.transport.zenoh_bus.add_arguments` (and
    ``verbose``). 0 when the node returned by itself or after SIGINT/SIGTERM; 1 if it raised or
    did not return within :data:`GRACE_S`. The signal handlers stay installed unless
    ``restore_signals`` (this is the end of the process). Raises
    :class:`~layers.transport.zenoh_bus.SessionError` if the session cannot be opened.
    """
    process = process or node.name
    die_with_parent()
    zenoh_bus.configure_log(bool(getattr(args, "verbose", False)))
    stop = stop or threading.Event()
    with Signals(stop, restore_signals) as signals:
        bus = zenoh_bus.open_bus(args, process, ordered=getattr(node, "ordered_delivery", True))
        served = None
        try:
            FaultInjector(bus).attach()   # before the node publishes: the active faults are latched
            log.info("process '%s' running (namespace '%s')", process, bus.namespace)
            finished = serve(node, bus, stop, process)
            served = time.monotonic()
        except NodeFailed as e:
            log.error("%s", e)
            return 1
        finally:
            bus.close()
    _log_stop(process, signals.signalled_at, served, time.monotonic())
    return 0 if finished else 1


SLOW_STOP_S = 1.0
"""A stop that takes longer than this (signal to closed session) is logged as a warning with its
phases, so that a process killed by ``layers launch`` for being slow says where the time went."""


def _log_stop(process: str, signalled: float | None, served: float | None, closed: float) -> None:
    if signalled is None or served is None:
        log.info("process '%s' stopped", process)
        return
    total = closed - signalled
    level = logging.WARNING if total > SLOW_STOP_S else logging.INFO
    log.log(level, "process '%s' stopped %.2f s after the signal (the node %.2f s, closing the session %.2f s)",
            process, total, served - signalled, closed - served)
