"""The ``[hierarchy]`` table: an H-POMDP action hierarchy (seed 000, sections 3.1-3.3) in TOML.

The same table serves a kb scenario (``kb/{scenario}/hierarchy.toml``, or any of its files) and
a Cassandra ``.POMDP`` model (a file of its own beside it, by default ``NAME.hierarchy.toml``
for ``NAME.pomdp``, read by :func:`layers.kb.loader.load_hierarchy`)::

    [hierarchy]
    root = "act"              # optional: the task nobody lists as a child
    solver = "exact"          # optional: default solver of every subtask (layers solve --help)
    precision = 1e-3          # optional: default precision of every subtask
    abstraction = true        # optional: minimise each subtask before solving it (section 3.5)
    description = "..."       # optional

    [hierarchy.tasks]         # one entry per abstract action (task), in any order
    act = { children = ["produce", "repair"] }
    produce = { children = ["manufacture", "examine"], solver = "sarsop", precision = 1e-2 }
    repair = { children = ["replace_failed", "replace_both"], description = "..." }
    # optional, below the root: the states where a task's job is done (names or * ? patterns),
    # absorbing with reward 0 in its subtask (layers.pomdp.hierarchy, an extension of seed 000)
    # e.g. get = { children = [...], done = ["ride_*", "delivered"] }

A child is the name of another task or of a primitive action of the model. The checks and their
messages are :func:`layers.pomdp.hierarchy.build`'s; here they gain the file, the line and the
``hierarchy.`` prefix of the key, e.g. ``kb/models/taxi.hierarchy.toml:12:
[hierarchy.tasks.put.children.1] 'putdwn' is neither a task nor an action of the model; did
you mean 'putdown'?``
"""

from __future__ import annotations

import math
from typing import Sequence

from layers.suggest import suggest
from layers.kb.scenario import Where
from layers.pomdp.hierarchy import Hierarchy, HierarchyError, Task, build

TOP_KEYS = ("root", "solver", "precision", "abstraction", "description", "tasks")
TASK_KEYS = ("children", "solver", "precision", "description", "done")


def _keys(where: Where, table: dict, allowed: tuple[str, ...]) -> None:
    for k in table:
        if k not in allowed:
            raise where.error(f"unknown key '{k}'{suggest(k, allowed)}; expected one of {list(allowed)}", k)


def _string(where: Where, value: object, what: str) -> str:
    if not isinstance(value, str) or not value:
        raise where.error(f"expected {what} (a non-empty string), got {value!r}")
    return value


def _precision(where: Where, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise where.error(f"{value!r}, expected a number > 0 (the solver's precision)")
    return float(value)


def parse(table: object, where: Where, actions: Sequence[str], solvers: Sequence[str],
          states: Sequence[str] | None = None) -> Hierarchy:
    """The hierarchy of a ``[hierarchy]`` table (at ``where``) over the model's ``actions`` (and
    ``states``, which ``done`` patterns are checked against when given).

    ``solvers`` are the names a ``solver`` may take. Raises :class:`~layers.kb.errors.KbError`.
    """
    if not isinstance(table, dict):
        raise where.error(f"expected a table, got {type(table).__name__}")
    _keys(where, table, TOP_KEYS)
    at = lambda *key: Where(where.path, (*where.key, *key))  # noqa: E731
    tasks_table = table.get("tasks")
    if not isinstance(tasks_table, dict) or not tasks_table:
        raise at("tasks").error("expected [hierarchy.tasks] with one entry per abstract action: "
                                "name = { children = [...] }")
    tasks = []
    for name, spec in tasks_table.items():
        tw = at("tasks", name)
        if not isinstance(spec, dict):
            raise tw.error(f"expected {{ children = [names] }}, got {type(spec).__name__}")
        _keys(tw, spec, TASK_KEYS)
        children = spec.get("children")
        if not isinstance(children, list) or not all(isinstance(c, str) for c in children):
            raise at("tasks", name, "children").error("expected a list of names of actions and tasks")
        done = spec.get("done", [])
        if not isinstance(done, list) or not all(isinstance(d, str) and d for d in done):
            raise at("tasks", name, "done").error(f"{done!r}, expected a list of state names or patterns "
                                                  "(* and ?) where the task's job is done")
        tasks.append(Task(
            name, tuple(children), done=tuple(done),
            solver=_string(at("tasks", name, "solver"), spec["solver"], "a solver name") if "solver" in spec else None,
            precision=_precision(at("tasks", name, "precision"), spec["precision"]) if "precision" in spec else None,
            description=str(spec.get("description", "")),
        ))
    abstraction = table.get("abstraction", True)
    if not isinstance(abstraction, bool):
        raise at("abstraction").error(f"{abstraction!r}, expected true or false")
    try:
        return build(
            tasks, actions,
            root=_string(at("root"), table["root"], "the root task's name") if "root" in table else None,
            solver=_string(at("solver"), table["solver"], "a solver name") if "solver" in table else None,
            precision=_precision(at("precision"), table["precision"]) if "precision" in table else None,
            abstraction=abstraction, solvers=solvers, description=str(table.get("description", "")),
            states=states,
        )
    except HierarchyError as exc:
        raise at(*exc.key).error(exc.problem) from None
