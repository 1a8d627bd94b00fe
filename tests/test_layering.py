"""Imports go one way: the core never reaches the transport, Zenoh, MCAP, the simulator or the CLI.

The core is every module of ``layers/pomdp``, ``kb``, ``filter``, ``sequencer``, ``reasoner`` and
``control`` but the ``node.py`` files, which wire a core to a bus; of our other modules it may use
only the ground floor (``layers/suggest.py``, ``clock.py``, ``controllers.py``, ``errors.py``), never a ring above
it (runtime, experiment, faults, viz). The imports are read with
:mod:`ast` (nothing is imported) and followed through our own modules, so a core module that
imports a helper which imports the transport is caught with the chain that leads there.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CORE = ("pomdp", "kb", "filter", "sequencer", "reasoner", "control")
FORBIDDEN = ("zenoh", "mcap", "sim", "layers.transport", "layers.cli")
"""Module prefixes the core must not reach; the CLI is also every ``commands`` module (below)."""
GROUND_FLOOR = ("layers.suggest", "layers.clock", "layers.controllers", "layers.errors")
"""Our modules outside the core that the core may use: they import nothing of ours but each other."""
PER_TICK = ("filter", "sequencer", "reasoner/controller.py")
"""Cores that run once a tick on simulated time: no wall clock, no global random state, no thread,
no file system or child process."""
NO_CLOCK = ("time", "datetime", "random", "threading", "os", "subprocess")


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """Every module ``path`` imports, absolute: ``from a import b`` is ``a.b`` when that is one of our
    modules, else ``a``."""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            submodules = {f"{module}.{a.name}" for a in node.names if source(f"{module}.{a.name}")}
            names.update(submodules if len(submodules) == len(node.names) else {module, *submodules})
    return names


def source(name: str) -> Path | None:
    """The file of one of our modules, or None for a third-party module or a name in a module."""
    stem = REPO.joinpath(*name.split("."))
    for path in (stem.with_suffix(".py"), stem / "__init__.py"):
        if path.is_file():
            return path
    return None


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def forbidden(name: str) -> bool:
    """A module of the outer rings, or one of ours above the core (runtime, experiment, faults, viz)."""
    if within(name, FORBIDDEN) or name.split(".")[-1] == "commands":
        return True
    ours = tuple(f"layers.{c}" for c in CORE)
    return name.startswith("layers.") and not within(name, ours + GROUND_FLOOR)


def core_modules() -> list[Path]:
    return [p for c in CORE for p in sorted((REPO / "layers" / c).rglob("*.py")) if p.name != "node.py"]


def leaks(start: Path) -> list[str]:
    """Each chain of imports from ``start`` that ends in a forbidden module, as ``a -> b -> c``."""
    found, seen, todo = [], {start}, [(start, [module_name(start)])]
    while todo:
        path, chain = todo.pop()
        for name in sorted(imports(path)):
            if forbidden(name):
                found.append(" -> ".join(chain + [name]))
                continue
            target = source(name) if name.startswith("layers") else None
            if target is not None and target not in seen:
                seen.add(target)
                todo.append((target, chain + [name]))
    return found


def test_the_core_is_every_module_of_its_packages_but_node_py():
    names = {module_name(p) for p in core_modules()}
    assert {"layers.pomdp.model", "layers.kb.loader", "layers.filter.fusion", "layers.control.skills",
            "layers.reasoner.controller", "layers.sequencer.executive"} <= names
    assert not {n for n in names if n.endswith(".node")}


def test_no_core_module_reaches_transport_zenoh_mcap_the_simulator_or_the_cli():
    found = [chain for path in core_modules() for chain in leaks(path)]
    assert found == []


def test_the_reader_follows_our_imports_and_catches_a_leak_two_steps_away(tmp_path, monkeypatch):
    """The check itself can fail: a core module whose helper imports the transport is reported."""
    pkg = tmp_path / "layers"
    (pkg / "filter").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "filter" / "__init__.py").write_text("")
    (pkg / "filter" / "fusion.py").write_text("from . import helper\nimport numpy\n")
    (pkg / "filter" / "helper.py").write_text("from layers.transport.bus import Bus\n")
    (pkg / "sequencer").mkdir()
    (pkg / "sequencer" / "commands.py").write_text("")
    (pkg / "filter" / "tidy.py").write_text("from layers.sequencer import commands\n")
    (pkg / "filter" / "upward.py").write_text("from layers.experiment.score import Score\nfrom layers import clock\n")
    monkeypatch.setitem(globals(), "REPO", tmp_path)
    assert leaks(pkg / "filter" / "fusion.py") == [
        "layers.filter.fusion -> layers.filter.helper -> layers.transport.bus"]
    assert leaks(pkg / "filter" / "tidy.py") == ["layers.filter.tidy -> layers.sequencer.commands"]
    assert leaks(pkg / "filter" / "upward.py") == ["layers.filter.upward -> layers.experiment.score"]


def test_the_per_tick_cores_read_no_clock_and_do_no_io():
    """Behaviour runs on simulated time read from messages (DESIGN.md, "Time")."""
    paths = []
    for place in PER_TICK:
        root = REPO / "layers" / place
        paths += [root] if root.is_file() else [p for p in sorted(root.rglob("*.py")) if p.name != "node.py"]
    bad = {module_name(p): sorted(n for n in imports(p) if n.split(".")[0] in NO_CLOCK) for p in paths}
    assert {m: b for m, b in bad.items() if b} == {}


def cycles(modules: list[Path]) -> list[list[str]]:
    """The import cycles among ``modules`` (strongly connected sets of more than one), each sorted."""
    graph = {module_name(p): {module_name(t) for n in imports(p) if (t := source(n)) in modules} for p in modules}
    order, low, stack, found = {}, {}, [], []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        order[v] = low[v] = len(order)
        stack.append(v)
        for w in graph[v]:
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in order:
            visit(v)
    return found


def test_the_core_has_no_import_cycle():
    assert cycles(core_modules()) == []


def test_a_cycle_is_found(tmp_path, monkeypatch):
    pkg = tmp_path / "layers" / "sequencer"
    pkg.mkdir(parents=True)
    (pkg / "program.py").write_text("from layers.sequencer.condition import Condition\n")
    (pkg / "condition.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                      "    from layers.sequencer.program import Context\n")
    (pkg / "loader.py").write_text("from layers.sequencer import condition, program\n")
    monkeypatch.setitem(globals(), "REPO", tmp_path)
    assert cycles(sorted(pkg.glob("*.py"))) == [["layers.sequencer.condition", "layers.sequencer.program"]]


def test_layers_and_sim_have_no_import_cycle():
    """Beyond the core: the runtime, the transport, the experiments, the simulator (function-level
    imports count too, as they are still a dependency)."""
    everything = sorted(p for d in ("layers", "sim") for p in (REPO / d).rglob("*.py") if "scenarios" not in p.parts)
    assert cycles(everything) == []
