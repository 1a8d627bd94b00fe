"""The ``recorder`` process: every key under the namespace into MCAP files (DESIGN.md, "Processes").

Zenoh's threads only append ``(key, payload)`` to a queue (bounded by ``queue_max``; a payload
arriving at a full queue is dropped and counted); the node's writer thread writes the queue with
:class:`layers.transport.recording.Recorder`, so a slow disk never stalls the bus. Drops (full
queue, payloads that do not decode or exceed their stream's size bound, unknown keys) are
counted per reason, in :attr:`drops` and in the process's diagnostics.

Crash safety: the chunk in progress is flushed to the file every ``flush_interval_s`` of wall
time and every ``flush_interval_s`` of simulated time (the recorded clock), whichever comes
first, so a recorder killed with SIGKILL leaves a file from which
:func:`layers.transport.recording.read_recording` recovers everything but the last interval
(and what was still queued), at any rate of the simulator.

Splitting: a new file is started when the current one reaches ``split_size_mb`` megabytes,
when ``split_duration_s`` seconds of simulated time (the clock; wall time if no clock is
recorded) have passed since it began, or on a ``split`` command (checked at each flush); the
next part begins with the next message. Part 0 is the path given; part ``i`` is
``{stem}-{i:03d}{suffix}``. The flags: ``--split-size MB`` or ``-b/--max-bag-size BYTES``,
``--split-duration S`` or ``-d/--max-bag-duration S`` (``ros2 bag record``'s spellings).

Control: the queryable ``{ns}/recorder/control`` takes a :class:`~layers.transport.messages.Control`
(:data:`COMMANDS`: ``status``, ``pause``, ``resume``, ``split``; ``layers record --control``
sends them) and replies with a :class:`~layers.transport.messages.ControlState`. Paused, payloads are discarded (counted in
``paused``), not queued.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import deque
from pathlib import Path
from typing import Sequence

from layers.transport import codec, keyexpr
from layers.transport.bus import Bus
from layers.transport.messages import Clock, Control, ControlState
from layers.transport.node import Node
from layers.transport.recording import Recorder, part_path

log = logging.getLogger(__name__)

COMMANDS = ("status", "pause", "resume", "split")
"""What the control queryable ``{ns}/recorder/control`` takes."""

FLUSH_INTERVAL_S = 0.5
QUEUE_MAX = 200_000


class RecorderNode(Node):
    """Records the keys matching ``include`` and none of ``exclude`` (relative key expressions).

    :meth:`start` declares and starts the writer thread; :meth:`close` finishes the file; ``run``
    is :class:`~layers.transport.node.Node`'s (start, wait for ``stop``, close), so the process
    is declared alive only once its subscriptions are.
    """

    name = "recorder"
    ordered_delivery = False
    """One subscription (in order by itself): zenoh-python's own callback thread is faster than
    the bus's ordered delivery (layers.transport.zenoh_bus)."""

    def __init__(
        self, path: str | Path, include: Sequence[str] = ("**",), exclude: Sequence[str] = (),
        split_size_mb: float | None = None, split_duration_s: float | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S, queue_max: int = QUEUE_MAX,
        run: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.run_info = dict(run or {})
        """Written into every part's ``layers`` metadata record (scenario, controller, seed ...)."""
        self.include = tuple(keyexpr.check(k) for k in (include or ("**",)))
        self.exclude = tuple(keyexpr.check(k) for k in exclude)
        for flag, value in (("--split-size", split_size_mb), ("--split-duration", split_duration_s)):
            if value is not None and value <= 0:
                raise ValueError(f"{flag}: expected a positive number, got {value:g}")
        if not self.path.parent.is_dir():
            raise ValueError(f"{self.path}: folder '{self.path.parent}' does not exist")
        self.split_size_bytes = None if split_size_mb is None else int(split_size_mb * 1e6)
        self.split_duration_ns = None if split_duration_s is None else int(split_duration_s * 1e9)
        self.flush_interval_s = flush_interval_s
        self.queue_max = queue_max
        self.parts: list[Path] = []
        self.written = 0
        self.paused_discarded = 0
        self.drops: dict[str, int] = {}
        self._queue: deque[tuple[str, bytes]] = deque()
        self._selected: dict[str, bool] = {}
        self._paused = False
        self._split_requested = False
        self._recorder: Recorder | None = None
        self._bus: Bus | None = None
        self._clock_ns: int | None = None
        self._part_clock0: int | None = None
        self._part_wall0 = 0.0
        self._lock = threading.Lock()

    # -- receiving (Zenoh's threads) ------------------------------------------------------------

    def _wanted(self, key: str) -> bool:
        wanted = self._selected.get(key)
        if wanted is None:
            wanted = not any(keyexpr.includes(p, key) for p in self.exclude)
            self._selected[key] = wanted
        return wanted

    def _on_payload(self, key: str, data: bytes) -> None:
        if not self._wanted(key):
            return
        if self._paused:
            self.paused_discarded += 1
        elif len(self._queue) >= self.queue_max:
            self._drop("queue full", key, "the recorder cannot keep up")
        else:
            self._queue.append((key, data))

    def _drop(self, reason: str, key: str, detail: str) -> None:
        with self._lock:
            self.drops[reason] = self.drops.get(reason, 0) + 1
        if self._bus is not None:   # the diagnostics label adds the key, which a recording's reason may start with
            self._bus.diagnostics.count_rejected(key, reason.removeprefix(f"{key}: "), f"{reason}: {detail}")

    # -- control (queryable) --------------------------------------------------------------------

    def _on_control(self, request: Control) -> ControlState:
        if request.command == "pause":
            self._paused = True
        elif request.command == "resume":
            self._paused = False
        elif request.command == "split":
            self._split_requested = True
        elif request.command not in COMMANDS:
            raise ValueError(f"'{request.command}' is a replay command; the recorder takes {', '.join(COMMANDS)}")
        return self.state()

    def state(self) -> ControlState:
        """Where the recorder is: state, current file, counters."""
        current = self.parts[-1] if self.parts else self.path
        return ControlState(
            stamp_ns=self._clock_ns or 0, process=self.name,
            state="paused" if self._paused else "recording",
            detail={"path": str(current), "part": max(0, len(self.parts) - 1), "written": self.written,
                    "queued": len(self._queue), "dropped": sum(self.drops.values()),
                    "paused_discarded": self.paused_discarded},
        )

    # -- writing (the node's thread) --------------------------------------------------------------

    def _open_part(self, namespace: str) -> Recorder:
        if self._recorder is not None:
            self._close_part()
        path = part_path(self.path, len(self.parts))
        rec = self._recorder = Recorder(path, namespace, run=self.run_info)
        self._part_drops: dict[str, int] = {}
        self.parts.append(path)
        self._part_clock0, self._part_wall0 = self._clock_ns, time.monotonic()
        log.info("recording to %s", path)
        return rec

    def _close_part(self) -> None:
        rec, self._recorder = self._recorder, None
        if rec is not None:
            rec.close()
            log.info("closed %s: %d messages", rec.path, rec.written)

    def _write(self, key: str, data: bytes) -> None:
        rec = self._recorder
        if rec is None:  # split: the next part begins with its first message
            rec = self._open_part(self._namespace)
        if rec.write(key, data):
            self.written += 1
            if key == "clock":
                self._clock_ns = max(self._clock_ns or 0, codec.decode(data, Clock).stamp_ns)
                if self._part_clock0 is None:
                    self._part_clock0 = self._clock_ns
            return
        for reason, n in rec.drops.items():  # the one reason whose count went up
            if n != self._part_drops.get(reason, 0):
                self._part_drops[reason] = n
                self._drop(reason, key, "not a valid message of its key")

    def _split_due(self, size: int) -> bool:
        if self._split_requested:
            return True
        if self.split_size_bytes is not None and size >= self.split_size_bytes:
            return True
        if self.split_duration_ns is not None:
            if self._part_clock0 is not None:  # then a clock has been seen
                return (self._clock_ns or 0) - self._part_clock0 >= self.split_duration_ns
            return (time.monotonic() - self._part_wall0) * 1e9 >= self.split_duration_ns
        return False

    def start(self, bus: Bus) -> None:
        """Open the first file, declare the control queryable and the subscriptions, start writing."""
        self._bus = bus
        self._namespace = bus.namespace
        self._open_part(bus.namespace)
        self._handles = [bus.queryable("recorder/control", Control, self._on_control)]
        self._handles += [bus.subscribe_raw(pattern, self._on_payload) for pattern in self.include]
        self._halt = threading.Event()
        self._thread: threading.Thread | None = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()

    def _write_loop(self) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        flushed_clock = self._clock_ns or 0
        interval_ns = int(self.flush_interval_s * 1e9)
        while not self._halt.is_set():
            if not self._drain(1000):
                self._halt.wait(0.005)
            clock = self._clock_ns or 0
            if time.monotonic() >= next_flush or clock - flushed_clock >= interval_ns:
                next_flush = time.monotonic() + self.flush_interval_s
                flushed_clock = clock
                if self._recorder is not None and self._split_due(self._recorder.flush()):
                    self._close_part()
                self._split_requested = False

    def close(self) -> None:
        """Undeclare, write what is queued, finish the file (its summary and indexes)."""
        for handle in reversed(getattr(self, "_handles", [])):
            handle.close()
        self._handles = []
        thread = getattr(self, "_thread", None)
        if thread is not None:
            self._halt.set()
            thread.join()
            self._thread = None
        self._drain(None)
        self._close_part()

    def _drain(self, limit: int | None) -> int:
        n = 0
        while self._queue and (limit is None or n < limit):
            key, data = self._queue.popleft()
            self._write(key, data)
            n += 1
        return n

    def summary(self) -> str:
        """One line for a person: files, messages written, drops by reason."""
        drops = ", ".join(f"{n} {r}" for r, n in sorted(self.drops.items())) or "none"
        files = ", ".join(str(p) for p in self.parts) or str(self.path)
        return f"recorded {self.written} messages to {files}; dropped: {drops}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The recorder's flags (``layers run recorder`` and ``layers record``)."""
    parser.add_argument("-o", "--out", "--output", dest="out", metavar="FILE.mcap",
                        help="file to write (default: recordings/record-TIME.mcap)")
    add_selection_arguments(parser)
    add_split_arguments(parser)
    parser.add_argument("--flush-interval", type=float, default=FLUSH_INTERVAL_S, metavar="S",
                        help="write buffered messages to disk every S wall seconds (default %(default)s)")
    parser.add_argument("--meta", action="append", type=meta_item, metavar="KEY=VALUE",
                        help="describe the run in the file's metadata (repeatable; launch writes scenario, "
                             "controller, seed, rate and minutes, which 'layers replay --check' reads)")


def add_split_arguments(parser: argparse.ArgumentParser) -> None:
    """When the recorder starts a new file (``ros2 bag record``'s ``-b`` and ``-d`` too)."""
    parser.add_argument("--split-size", type=float, metavar="MB", help="start a new file every MB megabytes")
    parser.add_argument("-b", "--max-bag-size", type=int, metavar="BYTES",
                        help="the same in bytes (as ros2 bag record -b)")
    parser.add_argument("-d", "--split-duration", "--max-bag-duration", dest="split_duration", type=float,
                        metavar="S", help="start a new file every S seconds of simulated time")


def split_size_from(args: argparse.Namespace) -> float | None:
    """``--split-size`` in MB, or ``--max-bag-size`` converted (giving both is an error)."""
    size, size_bytes = getattr(args, "split_size", None), getattr(args, "max_bag_size", None)
    if size is not None and size_bytes is not None:
        raise ValueError("--split-size and -b/--max-bag-size say the same; give one")
    return size_bytes / 1e6 if size_bytes is not None else size


def meta_item(text: str) -> tuple[str, str]:
    """``--meta KEY=VALUE``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or key.strip() == "namespace":
        raise argparse.ArgumentTypeError(f"'{text}': expected KEY=VALUE with a KEY other than 'namespace'")
    return key.strip(), value


def add_selection_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--include", action="append", metavar="PAT",
                        help="relative key expression to take (repeatable; default: everything, '**')")
    parser.add_argument("--exclude", action="append", metavar="PAT",
                        help="relative key expression to leave out (repeatable), e.g. 'diagnostics/*'")


def default_path(prefix: str = "record") -> Path:
    """``recordings/{prefix}-YYYYmmdd-HHMMSS.mcap`` (the folder is created)."""
    folder = Path("recordings")
    folder.mkdir(exist_ok=True)
    return folder / f"{prefix}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def make_node(args: argparse.Namespace) -> RecorderNode:
    path = Path(args.out) if args.out else default_path()
    return RecorderNode(path, include=args.include or ("**",), exclude=args.exclude or (),
                        split_size_mb=split_size_from(args), split_duration_s=args.split_duration,
                        flush_interval_s=args.flush_interval, run=dict(getattr(args, "meta", None) or ()))
