"""The processes ``layers run NAME`` can start: which factory builds each, and which run flags it takes.

:data:`PROCESSES` is the one place that says what each process of DESIGN.md is: its node's
factory (``"module:function"``, imported only when the process is started, so ``layers --help``
does not load PyBullet) and the run flags it takes (:mod:`layers.runtime.vocabulary`: scenario,
controller, seed, rate, minutes, world, speech_backend). The module's ``add_arguments(parser)``,
if it has one, adds the node's *own* flags (``--gui``, ``--policy`` ...). ``layers run NAME`` builds its parser
from these (:func:`parser`), and ``layers launch`` passes each child exactly the run flags it
takes (:func:`run_argv`), so no one reads another module's parser.

Extra processes (tests, experiments) come from the environment variable ``LAYERS_NODES``:
``"name=module:factory,other=module:factory"``; such a module lists the run flags it takes in
``RUN_FLAGS`` (a tuple of names). Child processes of ``layers launch`` inherit the variable.
A process whose module cannot be imported fails with :class:`NodeUnavailable` (one line).
"""

from __future__ import annotations

import argparse
import importlib
import os
from dataclasses import dataclass
from types import ModuleType
from typing import Callable, Mapping

from layers.runtime.vocabulary import RUN_FLAGS, add_run_flags
from layers.suggest import suggest

RAW = argparse.RawDescriptionHelpFormatter
ENV = "LAYERS_NODES"


@dataclass(frozen=True)
class Process:
    """A process: its node's factory and the run flags it takes."""

    name: str
    factory: str
    run_flags: tuple[str, ...]
    description: str = ""
    example: str = ""
    """Flags of a typical ``layers run NAME`` (its help's example, beside the router's endpoint)."""


PROCESSES: dict[str, Process] = {p.name: p for p in (
    Process("sim", "sim.node:make_node", ("scenario", "seed", "rate", "minutes", "world"),
            "the PyBullet world; owns simulated time", "--scenario waiter --seed 3 --rate max --minutes 2"),
    Process("speech", "sim.recognizer_node:make_speech_node", ("scenario", "seed", "world", "speech_backend"),
            "the speech recogniser: n-best lists", "--seed 3 --speech-backend sphinx"),
    Process("activity", "sim.recognizer_node:make_activity_node", ("scenario", "seed", "world"),
            "the activity recogniser: distributions over activities", "--seed 3"),
    Process("filter", "layers.filter.node:make_node", ("scenario", "controller"),
            "feature filters fused into the belief (20 Hz)", "--controller fpomdp"),
    Process("reasoner", "layers.reasoner.node:make_node", ("scenario", "controller"),
            "answers reasoner/decide from the policy", "--controller pomdp"),
    Process("sequencer", "layers.sequencer.node:make_node", ("scenario", "controller"),
            "runs each decision's Flexible Program", "--controller fpomdp"),
    Process("recorder", "layers.runtime.recorder_node:make_node", (),
            "every key under the namespace into MCAP", "--out run.mcap --split-duration 600"),
    Process("viz", "layers.viz.node:make_node", ("scenario",),
            "the run in Foxglove's schemas (viz/map, viz/scene, viz/tf, viz/log)", "--scenario waiter"),
)}
"""Process name -> :class:`Process` (DESIGN.md, "Processes"; ``router`` is not a node)."""

NODES: Mapping[str, str] = {name: p.factory for name, p in PROCESSES.items()}


class NodeUnavailable(ValueError):
    """A process cannot be started: unknown name, or its module is not installed/written yet."""


def processes() -> dict[str, Process]:
    """:data:`PROCESSES` plus the ones of ``$LAYERS_NODES``."""
    table = dict(PROCESSES)
    for entry in filter(None, (e.strip() for e in os.environ.get(ENV, "").split(","))):
        name, sep, path = entry.partition("=")
        if not sep or ":" not in path:
            raise NodeUnavailable(f"${ENV}: entry '{entry}' is not of the form name=module:factory")
        table[name.strip()] = Process(name.strip(), path.strip(), ())
    return table


def process(name: str) -> Process:
    table = processes()
    if name not in table:
        raise NodeUnavailable(f"unknown process '{name}'{suggest(name, table)} (processes: {', '.join(sorted(table))})")
    return table[name]


def load_module(name: str) -> ModuleType:
    """The module of process ``name``; :class:`NodeUnavailable` if it cannot be imported."""
    module = process(name).factory.partition(":")[0]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        missing = e.name or module
        if missing == module or module.startswith(missing + "."):
            raise NodeUnavailable(
                f"process '{name}' is not available: {module} is not installed/written yet") from None
        raise NodeUnavailable(f"process '{name}' is not available: importing {module} needs "
                              f"'{missing}', which is not installed") from None


def run_flags(name: str) -> tuple[str, ...]:
    """The run flags process ``name`` takes (an extra process: its module's ``RUN_FLAGS``)."""
    p = process(name)
    if name in PROCESSES:
        return p.run_flags
    flags = tuple(getattr(load_module(name), "RUN_FLAGS", ()))
    unknown = [f for f in flags if f not in RUN_FLAGS]
    if unknown:
        raise NodeUnavailable(f"process '{name}': RUN_FLAGS names {unknown}, which are not run flags "
                              f"({', '.join(RUN_FLAGS)})")
    return flags


def factory(name: str) -> Callable[[argparse.Namespace], object]:
    """The factory of process ``name``."""
    module_name, _, attr = process(name).factory.partition(":")
    make = getattr(load_module(name), attr, None)
    if make is None:
        raise NodeUnavailable(f"process '{name}' is not available: {module_name} has no '{attr}' yet")
    return make


def available(name: str) -> bool:
    """True if process ``name`` can be started (its module imports and has its factory)."""
    try:
        factory(name)
    except NodeUnavailable:
        return False
    return True


def parser(name: str) -> argparse.ArgumentParser:
    """The parser of ``layers run NAME``: the run flags it takes, its own flags, the transport flags."""
    from layers.transport import zenoh_bus

    example = f" {process(name).example}" if process(name).example else ""
    p = argparse.ArgumentParser(prog=f"layers run {name}", formatter_class=argparse.RawDescriptionHelpFormatter,
                                description=f"Run process '{name}' on a Zenoh bus until SIGINT/SIGTERM"
                                + (f": {process(name).description}." if process(name).description else "."),
                                epilog=f"example (a router first: layers router):\n"
                                       f"  layers run {name}{example} --connect tcp/127.0.0.1:7447")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages (and Zenoh's at info)")
    add_run_flags(p, run_flags(name))
    add = getattr(load_module(name), "add_arguments", None)
    if add is not None:
        add(p)
    zenoh_bus.add_arguments(p)
    return p


def run_argv(name: str, values: Mapping[str, object]) -> list[str]:
    """``--flag text`` for each run flag process ``name`` takes that ``values`` (name -> parsed
    value) gives; a value of None is left out unless it means something (``--rate max``)."""
    out: list[str] = []
    for flag in run_flags(name):
        if flag in values:
            text = RUN_FLAGS[flag].text(values[flag])
            if text is not None:
                out += [RUN_FLAGS[flag].flag, text]
    return out


def make_node(name: str, args: argparse.Namespace):
    """Build the node of process ``name`` from its parsed flags."""
    return factory(name)(args)
