"""The processes ``layers run NAME`` can start, imported only when started.

:data:`NODES` maps each process of DESIGN.md to ``"module:factory"``. The factory takes the
parsed :class:`argparse.Namespace` and returns a :class:`~layers.transport.process.Node`; the
same module's ``add_arguments(parser)``, if it has one, adds the node's own flags (``--scenario``,
``--controller``, ``--rate`` ...); a module that serves several processes may give one of them
flags of its own with ``add_{name}_arguments(parser)``, used instead. Modules are imported
lazily, so ``layers --help`` does not load PyBullet, and a process whose module is not written
yet fails with :class:`NodeUnavailable` (one line), not a traceback.

Extra processes (tests, experiments) come from the environment variable ``LAYERS_NODES``:
``"name=module:factory,other=module:factory"``. Child processes of ``layers launch`` inherit
it, so a test can launch a node that exists only in the test suite.
"""

from __future__ import annotations

import argparse
import importlib
import os
from types import ModuleType
from typing import Callable

from layers.suggest import suggest

NODES: dict[str, str] = {
    "sim": "sim.node:make_node",
    "speech": "sim.recognizer_node:make_speech_node",
    "activity": "sim.recognizer_node:make_activity_node",
    "filter": "layers.filter.node:make_node",
    "reasoner": "layers.reasoner.node:make_node",
    "sequencer": "layers.sequencer.node:make_node",
    "recorder": "layers.runtime.recorder:make_node",
}
"""Process name -> ``module:factory`` (DESIGN.md, "Processes"; ``router`` is not a node)."""

ENV = "LAYERS_NODES"


class NodeUnavailable(ValueError):
    """A process cannot be started: unknown name, or its module is not installed/written yet."""


def nodes() -> dict[str, str]:
    """:data:`NODES` plus the ones of ``$LAYERS_NODES``."""
    table = dict(NODES)
    for entry in filter(None, (e.strip() for e in os.environ.get(ENV, "").split(","))):
        name, sep, path = entry.partition("=")
        if not sep or ":" not in path:
            raise NodeUnavailable(f"${ENV}: entry '{entry}' is not of the form name=module:factory")
        table[name.strip()] = path.strip()
    return table


def _split(name: str) -> tuple[str, str]:
    table = nodes()
    if name not in table:
        hint = suggest(name, table)
        raise NodeUnavailable(f"unknown process '{name}'{hint} (processes: {', '.join(sorted(table))})")
    module, _, factory = table[name].partition(":")
    return module, factory


def load_module(name: str) -> ModuleType:
    """The module of process ``name``; :class:`NodeUnavailable` if it cannot be imported."""
    module, _ = _split(name)
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        missing = e.name or module
        if missing == module or module.startswith(missing + "."):
            raise NodeUnavailable(
                f"process '{name}' is not available: {module} is not installed/written yet") from None
        raise NodeUnavailable(f"process '{name}' is not available: importing {module} needs "
                              f"'{missing}', which is not installed") from None


def factory(name: str) -> Callable[[argparse.Namespace], object]:
    """The factory of process ``name``."""
    module_name, attr = _split(name)
    module = load_module(name)
    make = getattr(module, attr, None)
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


def add_node_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    """Add process ``name``'s own flags to ``parser`` (its module's ``add_arguments``, if any)."""
    module = load_module(name)
    add = getattr(module, f"add_{name}_arguments", None) or getattr(module, "add_arguments", None)
    if add is not None:
        add(parser)


def make_node(name: str, args: argparse.Namespace):
    """Build the node of process ``name`` from its parsed flags."""
    return factory(name)(args)
