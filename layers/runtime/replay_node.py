"""The ``replay`` process: republish a recording on a live bus, with its simulated timing.

The recording is one file or several played as one, merged in log-time order (the parts of a
split recording: ``layers replay run.mcap`` plays ``run-001.mcap`` ... with it, as ``ros2 bag
play`` plays every file of a bag; :func:`recording_files`).

Message ``i`` (log time ``t_i``, simulated) is published at wall time
``w_0 + (t_i - t_first) / rate`` (``rate`` = simulated seconds per wall second; ``None`` = as
fast as possible, in order), where ``w_0`` moves forward by the time spent paused. The recorded
clock is republished like any other key; a recording without a clock (or with ``clock``
excluded) gets one: a :class:`~layers.transport.messages.Clock` at the log time of each message
that is at least :data:`CLOCK_PERIOD_NS` after the previous one.

``--start S`` skips the first S simulated seconds, ``--duration S`` stops S seconds later,
``--remap FROM=TO`` renames relative keys starting with ``FROM`` (the result must be a key of
the registry), ``--loop`` starts again at the end (``ros2 bag play``'s ``-r``, ``-l``,
``--start-offset``, ``--playback-duration``, ``-p`` and ``OLD:=NEW`` are taken too). The queryable
``{ns}/replay/control`` takes :data:`COMMANDS`: ``status``, ``pause``, ``resume`` and ``step``
(play ``count`` messages while paused); ``layers replay --control`` sends them.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path
from typing import Sequence

from layers.clock import TICK_NS
from layers.runtime.vocabulary import parse_rate
from layers.transport import keyexpr, registry
from layers.transport.bus import Bus, Handle
from layers.transport.messages import Clock, Control, ControlState
from layers.transport.node import Node
from layers.transport.recording import read_recordings, split_parts

log = logging.getLogger(__name__)

COMMANDS = ("status", "pause", "resume", "step")
"""What the control queryable ``{ns}/replay/control`` takes."""

CLOCK_PERIOD_NS = TICK_NS
"""Period of the clock made up for recordings without one (the simulator's tick)."""


def parse_remap(text: str) -> tuple[str, str]:
    """``--remap FROM=TO``, or ``FROM:=TO`` as ``ros2 bag play --remap`` spells it."""
    source, sep, target = text.partition(":=") if ":=" in text else text.partition("=")
    if not sep or not source or not target:
        raise argparse.ArgumentTypeError(f"'{text}' is not of the form FROM=TO or FROM:=TO (relative keys)")
    return source, target


class ReplayNode(Node):
    """Publishes the selected messages of ``path`` on the bus it runs on."""

    name = "replay"

    def __init__(
        self, path: str | Path | Sequence[str | Path], rate: float | None = 1.0, loop: bool = False, start_s: float = 0.0,
        duration_s: float | None = None, include: Sequence[str] = ("**",), exclude: Sequence[str] = (),
        remap: Sequence[tuple[str, str]] = (), paused: bool = False,
    ) -> None:
        self.paths = [Path(path)] if isinstance(path, (str, Path)) else [Path(p) for p in path]
        self.path = self.paths[0]
        self.rate = rate
        self.loop = loop
        self.namespace, rows = read_recordings(self.paths)
        include = tuple(keyexpr.check(k) for k in (include or ("**",)))
        exclude = tuple(keyexpr.check(k) for k in exclude)
        self.remap = tuple(remap)
        first = rows[0][0] if rows else 0
        begin = first + int(start_s * 1e9)
        end = None if duration_s is None else begin + int(duration_s * 1e9)
        self.rows: list[tuple[int, str, bytes]] = []
        for t, key, data in rows:
            if t < begin or (end is not None and t > end):
                continue
            if not any(keyexpr.includes(p, key) for p in include) or any(keyexpr.includes(p, key) for p in exclude):
                continue
            self.rows.append((t, self._renamed(key), data))
        self.make_clock = not any(key == "clock" for _, key, _ in self.rows)
        self.played = 0
        self.loops = 0
        self._paused = paused
        self._steps = 0
        self._now_ns = 0
        self._wake = threading.Event()
        self._handle: Handle | None = None

    def _renamed(self, key: str) -> str:
        for source, target in self.remap:
            if key == source or key.startswith(source + "/"):
                renamed = target + key[len(source):]
                try:
                    stream = registry.stream_for(renamed)
                except (registry.UnknownKey, keyexpr.KeyExprError) as e:
                    raise ValueError(f"--remap {source}={target}: '{key}' becomes '{renamed}': {e}") from None
                if stream.kind is not registry.type_for(key):
                    raise ValueError(f"--remap {source}={target}: '{renamed}' carries {stream.kind.__name__}, "
                                     f"but '{key}' carries {registry.type_for(key).__name__}")
                return renamed
        return key

    def _on_control(self, request: Control) -> ControlState:
        if request.command == "pause":
            self._paused = True
        elif request.command == "resume":
            self._paused = False
        elif request.command == "step":
            self._paused = True
            self._steps += request.count
        elif request.command not in COMMANDS:
            raise ValueError(f"'{request.command}' is a recorder command; replay takes {', '.join(COMMANDS)}")
        self._wake.set()
        return self.state()

    def state(self) -> ControlState:
        return ControlState(
            stamp_ns=self._now_ns, process=self.name,
            state="paused" if self._paused else ("finished" if self.played >= len(self.rows) else "playing"),
            detail={"path": ",".join(map(str, self.paths)), "played": self.played, "total": len(self.rows),
                    "loops": self.loops, "rate": self.rate or 0.0},
        )

    def start(self, bus: Bus) -> None:
        """Declare the control queryable (before the process says it is alive, so that a query
        sent once ``replay`` is alive finds it)."""
        self._handle = bus.queryable("replay/control", Control, self._on_control)

    def close(self) -> None:
        handle, self._handle = self._handle, None
        if handle is not None:
            handle.close()

    def run(self, bus: Bus, stop: threading.Event) -> None:
        """Start, play (and loop) until done or ``stop``, close."""
        self.start(bus)
        try:
            while not stop.is_set():
                self._play_once(bus, stop)
                if not self.loop or not self.rows:
                    break
                self.loops += 1
        finally:
            self.close()

    def _play_once(self, bus: Bus, stop: threading.Event) -> None:
        if not self.rows:
            return
        t_first = self.rows[0][0]
        wall0 = time.monotonic()
        last_clock: int | None = None
        for i, (t, key, data) in enumerate(self.rows):
            if stop.is_set():
                return
            if self._paused:
                paused_at = time.monotonic()
                while self._paused and self._steps == 0 and not stop.is_set():
                    self._wake.wait(0.05)
                    self._wake.clear()
                if stop.is_set():
                    return
                if self._steps:
                    self._steps -= 1
                else:
                    wall0 += time.monotonic() - paused_at
            elif self.rate is not None:
                delay = wall0 + (t - t_first) / 1e9 / self.rate - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    return
            self._now_ns = t
            if self.make_clock and (last_clock is None or t - last_clock >= CLOCK_PERIOD_NS):
                bus.publish("clock", Clock(stamp_ns=t, rate=self.rate or 0.0))
                last_clock = t
            bus.publish_raw(key, data)
            self.played = i + 1

    def summary(self) -> str:
        span = (self.rows[-1][0] - self.rows[0][0]) / 1e9 if self.rows else 0.0
        return (f"replayed {self.played} of {len(self.rows)} messages ({span:.1f} s simulated) from "
                f"{', '.join(map(str, self.paths))}"
                + (f", {self.loops} loops" if self.loops else ""))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from layers.runtime.recorder_node import add_selection_arguments

    parser.add_argument("file", metavar="FILE.mcap", nargs="*",
                        help="a recording of layers' recorder (one file with the parts of its split recording, "
                             "FILE-001.mcap ..., if there are any; or several files, played as one)")
    parser.add_argument("-r", "--rate", type=parse_rate, default=1.0, metavar="R|max",
                        help="simulated seconds per wall second, or 'max' (default 1)")
    parser.add_argument("-l", "--loop", action="store_true", help="start again at the end")
    parser.add_argument("--start", "--start-offset", dest="start", type=float, default=0.0, metavar="S",
                        help="skip the first S simulated seconds")
    parser.add_argument("--duration", "--playback-duration", dest="duration", type=float, default=None,
                        metavar="S", help="play S simulated seconds")
    add_selection_arguments(parser)
    parser.add_argument("--remap", type=parse_remap, action="append", default=[], metavar="FROM=TO",
                        help="publish relative keys starting with FROM under TO instead (repeatable; "
                             "FROM:=TO also)")
    parser.add_argument("-p", "--paused", "--start-paused", dest="paused", action="store_true",
                        help="start paused (then: layers replay --control resume|step)")


def recording_files(files: Sequence[str | Path]) -> list[Path]:
    """The files of the recording named on the command line: one file and the parts of its split
    recording that follow it on disk, or the files given."""
    if not files:
        raise ValueError("replay: FILE.mcap is required (or --control CMD, for a replay that runs)")
    paths = split_parts(files[0]) if len(files) == 1 else [Path(f) for f in files]
    if len(paths) > 1:
        log.info("replaying %d files as one recording: %s", len(paths), ", ".join(map(str, paths)))
    return paths


def make_node(args: argparse.Namespace) -> ReplayNode:
    return ReplayNode(recording_files(args.file), rate=args.rate, loop=args.loop, start_s=args.start, duration_s=args.duration,
                      include=args.include or ("**",), exclude=args.exclude or (), remap=args.remap,
                      paused=args.paused)
