"""Test-only nodes, registered through ``$LAYERS_NODES`` (see layers/runtime/registry.py)."""

from __future__ import annotations

import argparse
import threading
import time

from layers.transport.bus import Bus
from layers.transport.messages import Clock, Decision, Executed

TICK_NS = 50_000_000
RUN_FLAGS = ("minutes", "rate")
"""The run flags these nodes take (layers/runtime/processes.py)."""


class Ticker:
    """A stand-in simulator: a clock at 20 Hz of simulated time, paced at ``rate``, a decision and
    an executed action every simulated second; returns after ``minutes`` (or raises after
    ``crash_after_s`` wall seconds)."""

    def __init__(self, name: str, minutes: float, rate: float, crash_after_s: float | None) -> None:
        self.name = name
        self.minutes = minutes
        self.rate = rate
        self.crash_after_s = crash_after_s

    def run(self, bus: Bus, stop: threading.Event) -> None:
        t0 = time.monotonic()
        ticks = int(self.minutes * 60e9 / TICK_NS)
        for i in range(1, ticks + 1):
            if stop.is_set():
                return
            if self.crash_after_s is not None and time.monotonic() - t0 > self.crash_after_s:
                raise RuntimeError("crashing on purpose")
            now = i * TICK_NS
            bus.publish("clock", Clock(stamp_ns=now, rate=self.rate))
            if now % 1_000_000_000 == 0:
                bus.publish("reasoner/decision", Decision(stamp_ns=now, action="serve", value=1.0,
                                                          belief_stamp_ns=now))
                bus.publish("sequencer/executed", Executed(stamp_ns=now, action="serve", start_ns=now - TICK_NS,
                                                           end_ns=now, outcome="succeeded"))
            delay = t0 + now / 1e9 / self.rate - time.monotonic()
            if delay > 0:
                stop.wait(delay)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--crash-after", type=float, default=None)
    parser.add_argument("--idle", action="store_true", help="do nothing until stopped")


class Idle:
    def __init__(self, name: str) -> None:
        self.name = name

    def run(self, bus: Bus, stop: threading.Event) -> None:
        stop.wait()


def make_ticker(args: argparse.Namespace):
    if args.idle:
        return Idle("ticker")
    return Ticker("ticker", args.minutes or 0.05, args.rate or 1000.0, args.crash_after)


def make_crasher(args: argparse.Namespace):
    return Ticker("crasher", 10.0, 1.0, 0.3)
