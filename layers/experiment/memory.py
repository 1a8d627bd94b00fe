"""The whole system in one process on ``MemoryBus``: one seed, one result, no wall clock.

:func:`run` builds every process of a run exactly as ``layers launch`` does (the same process
registry, the same flags: scenario, controller, seed, world, minutes), starts each node on its
own ``MemoryBus`` session with its liveliness token, the simulator last, and steps the simulator
until its simulated minutes are done. Delivery on ``MemoryBus`` is synchronous and in order, so
a tick is complete (recognisers, filter, sequencer and reasoner have answered it) when
:meth:`~sim.node.SimNode.step` returns: the distributed run at ``--rate max`` does the same
(the simulator waits for the tick's belief and sequencer status). A tap on the bus fills a
:class:`~layers.experiment.trace.Trace` with the keys asked for.

This module builds nodes and drives them; it does no I/O of its own (the nodes' factories load
the scenario and the policy).
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from layers.controllers import controller
from layers.experiment.trace import SCORING_KEYS, Trace
from layers.runtime import processes
from layers.transport.bus import MemoryBus

log = logging.getLogger(__name__)

PROCESSES = ("filter", "reasoner", "sequencer", "speech", "activity", "sim")
"""Started in this order (the simulator last), as ``layers launch`` starts them."""


@dataclass(frozen=True)
class RunSpec:
    """One run: which scenario, controller, seed, world, for how long (the run flags of
    :mod:`layers.runtime.vocabulary`; the rate is ``max``)."""

    scenario: str = "waiter"
    controller: str = "fpomdp"
    seed: int = 0
    minutes: float = 3.0
    world: str | None = None
    speech_backend: str | None = None

    def values(self) -> dict[str, object]:
        """The run flags' values, as ``layers launch`` hands them to its processes."""
        return {"scenario": self.scenario, "controller": self.controller, "seed": self.seed, "rate": None,
                "minutes": self.minutes, "world": self.world, "speech_backend": self.speech_backend}


@dataclass
class Result:
    """What a run produced: its trace and each process's diagnostic counters."""

    spec: RunSpec
    trace: Trace
    ticks: int = 0
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)


def processes_of(controller_name: str) -> tuple[str, ...]:
    """The processes of a run under ``controller_name`` (the fsm controller has no reasoner)."""
    run_by = controller(controller_name)
    return tuple(p for p in PROCESSES if not (p == "reasoner" and not run_by.reasoner))


def build_node(name: str, values: dict[str, object]):
    """Process ``name``'s node from the run flags it takes among ``values``, as launch builds it."""
    args: argparse.Namespace = processes.parser(name).parse_args(processes.run_argv(name, values))
    return processes.make_node(name, args)


def run(spec: RunSpec, keys: Iterable[str] = SCORING_KEYS,
        progress: Callable[[int, Trace], None] | None = None, every_ticks: int = 200,
        record: Path | None = None) -> Result:
    """Run ``spec`` on a ``MemoryBus``; the trace of ``keys``. ``progress(tick, trace)`` every
    ``every_ticks`` ticks; ``record``: also write every message to this MCAP file (the recorder
    process's node, with the run's description in its metadata, as ``layers launch --record``)."""
    values = spec.values()
    nodes = [build_node(name, values) for name in processes_of(spec.controller)]
    if record is not None:
        from layers.runtime.recorder_node import RecorderNode

        meta = {"scenario": spec.scenario, "controller": spec.controller, "seed": str(spec.seed), "rate": "max",
                "minutes": str(spec.minutes), "bus": "memory", **({"world": spec.world} if spec.world else {}),
                **({"speech_backend": spec.speech_backend} if spec.speech_backend else {})}
        nodes.insert(0, RecorderNode(Path(record), run=meta))
        nodes.insert(1, build_node("viz", values))   # the recording opens in Foxglove as it is
    bus = MemoryBus(process="experiment")
    trace = Trace(run={"scenario": spec.scenario, "controller": spec.controller, "seed": str(spec.seed),
                       "minutes": str(spec.minutes), "world": spec.world or ""})
    handles = [bus.subscribe_raw(k, trace.add_raw) for k in keys]
    sessions = []
    try:
        for node in nodes:
            session = bus.peer(node.name)
            sessions.append(session)
            session.declare_alive()
            node.start(session)
        sim = nodes[-1]
        ticks = 0
        while sim.step():
            ticks += 1
            if progress is not None and ticks % every_ticks == 0:
                progress(ticks, trace)
        ticks += 1
    finally:
        for node in reversed(nodes):
            node.close()
        for s in sessions:
            s.close()
        for h in handles:
            h.close()
        bus.close()
    rejected = {s.process: dict(s.diagnostics.rejected) for s in sessions if s.diagnostics.rejected}
    return Result(spec, trace, ticks, rejected)
