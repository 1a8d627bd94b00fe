"""Read ``[[rules]]`` into checked :class:`Rule` objects (seed 001, section V: {M, S, S', F, Op, P}).

Each rule is a table::

    [[rules]]
    name = "drive: stuck at the origin"   # optional, shown in reports and errors
    matrix = "T"                          # M: T, O or R
    action = "goto_*"                     # which action's matrix: a name, glob or list ("*": all)
    from = "*"                            # S  (T only): origin state pattern
    to = "*"                              # S' (T only): target pattern over the categories of F
    features = ["location"]               # F  (T only): the feature group the rule defines
    op = "stuck"                          # Op
    p = "p_stuck"                         # P: a number, a name in [params] or an expression

O rules use ``state`` (the state s' observed in), ``source`` (one observation source, the
sub-space F) and ``obs`` (the pattern over that source's categories); R rules use ``state``.

==============  ========  ==================  ==========================================
op              matrices  parameters          effect on the matched entries
==============  ========  ==================  ==========================================
``set``         T O R     ``value``           entry := value
                          or ``values``       ``{category = number}``: those entries (F of one feature, O)
``add``         T O R     ``value``           entry += value
``scale``       T O R     ``factor``          entry *= factor
``move``        T O       ``p``               row := (1 - p) row + p · uniform(targets)
``normalise``   T O       -                   row := row / sum(row)
``copy``        T O R     ``from_action``,    row (or R entry) := the same row of another
                          ``from_state``      action and/or state, as it is at this point
``stuck``       T         ``p``               p(stuck) at the origin's location (section V)
``reach``       T         ``p``, ``phi``,     p(g) at the goal, max(0, p(g) - phi(d)) at the
                          ``goal``            nodes before it on the shortest path (section V)
==============  ========  ==================  ==========================================

``phi = {k = 0.2, power = 1}`` is phi(d) = k d^power, with d the path length (metres) from a
node to the goal. ``goal`` defaults to the action's ``params.target``.

Numbers may be given as strings: a name in ``[params]`` or an expression over them
(:mod:`layers.kb.expression`). Probabilities (set, move, stuck, reach, ``values``) must lie in
[0, 1], ``add`` in [-1, 1] and ``factor`` be >= 0 for T and O; R takes any finite number.
Wildcards: ``action = "*"`` applies a rule to the whole model, ``from = "*"`` with ``to = "*"``
to each matched action's whole matrix, a single ``from`` to a row, a single ``to`` to a column.
``action`` also takes ``"!name"`` (every action but that one). A pattern that matches nothing
is an error.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import MappingProxyType
from typing import Mapping, Sequence

from layers.kb import pattern
from layers.suggest import suggest
from layers.kb.expression import ExpressionError, evaluate
from layers.kb.scenario import Action, Feature, NavGraph, Rule, Source, State, Where

OPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "set": ("TOR", ("value", "values")),
    "add": ("TOR", ("value",)),
    "scale": ("TOR", ("factor",)),
    "move": ("TO", ("p",)),
    "normalise": ("TO", ()),
    "copy": ("TOR", ("from_action", "from_state")),
    "stuck": ("T", ("p",)),
    "reach": ("T", ("p", "phi", "goal")),
}
COMMON = ("name", "note", "matrix", "action", "op")
SHAPE = {"T": ("from", "to", "features"), "O": ("state", "obs", "source"), "R": ("state",)}
WHOLE_ROW = ("normalise", "copy", "stuck", "reach")


def _number(w: Where, key: str, value: object, params: Mapping[str, float], lo: float, hi: float, what: str) -> float:
    if isinstance(value, str):
        if value in params:
            value = params[value]
        else:
            try:
                value = evaluate(value, params.__getitem__, params)
            except ExpressionError as e:
                raise w.error(f"{e} (expected a number, a name in [params] or an expression over them)", key) from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise w.error(f"{value!r} is not a finite number ({what})", key)
    if not lo <= value <= hi:
        raise w.error(f"{value:g} is outside [{lo:g}, {hi:g}] ({what})", key)
    return float(value)


def _values(w: Where, spec: dict, matrix: str, space: tuple[str, ...], features, sources, params) -> Mapping[str, float]:
    """``values = {category = number}`` of a set rule over one feature or one source."""
    if matrix == "R" or len(space) != 1:
        raise w.error("values = {...} needs a rule over one feature (T) or one source (O); use value", "values")
    if "value" in spec or any(k in spec and spec[k] != "*" for k in ("to", "obs")):
        raise w.error("give either values = {category = number} or value with a target pattern, not both", "values")
    table = spec["values"]
    named = features if matrix == "T" else sources
    cats = next(x.categories for x in named if x.name == space[0])
    if not isinstance(table, dict) or not table:
        raise w.error("expected values = {category = number, ...}", "values")
    out = {}
    for c, v in table.items():
        if c not in cats:
            raise w.error(f"category '{c}' is not a category of '{space[0]}'{suggest(c, cats)}", "values", c)
        out[c] = _number(Where(w.path, (*w.key, "values")), c, v, params, 0.0, 1.0, "a probability")
    return MappingProxyType(out)


def load_rules(
    path: Path,
    value: object,
    features: Sequence[Feature],
    states: Sequence[State],
    actions: Sequence[Action],
    sources: Sequence[Source],
    params: Mapping[str, float],
    navigation: NavGraph | None,
) -> tuple[Rule, ...]:
    if not isinstance(value, list):
        raise Where(path, ("rules",)).error("expected an array of tables: [[rules]]")
    fnames = [f.name for f in features]
    anames = [a.name for a in actions]
    out = []
    for i, spec in enumerate(value):
        w = Where(path, ("rules", i))
        if not isinstance(spec, dict):
            raise w.error("expected a table")
        matrix = spec.get("matrix")
        if matrix not in SHAPE:
            raise w.error(f"matrix = {matrix!r}: expected 'T', 'O' or 'R'{suggest(str(matrix), SHAPE)}", "matrix")
        op = spec.get("op")
        if op not in OPS:
            raise w.error(f"unknown operation {op!r}{suggest(str(op), OPS)}; expected one of {list(OPS)}", "op")
        matrices, op_keys = OPS[op]
        if matrix not in matrices:
            raise w.error(f"operation '{op}' does not apply to matrix {matrix} (only {', '.join(matrices)})", "op")
        allowed = COMMON + SHAPE[matrix] + op_keys
        for k in spec:
            if k not in allowed:
                raise w.error(f"unknown key '{k}' for a {matrix} rule with op '{op}'{suggest(k, allowed)}", k)
        acts = pattern.actions(spec.get("action", "*"), anames, w, ("action",))
        origin_key = "from" if matrix == "T" else "state"
        origin = pattern.states(spec.get(origin_key, "*"), features, states, w, (origin_key,))
        target: dict[str, frozenset[str] | str] = {}
        space: tuple[str, ...] = ()
        if matrix == "T":
            fs = spec.get("features")
            fs = [fs] if isinstance(fs, str) else fs
            if not isinstance(fs, list) or not fs:
                raise w.error("expected features = [names]: the feature group F this rule defines", "features")
            for f in fs:
                if f not in fnames:
                    raise w.error(f"'{f}' is not a feature{suggest(str(f), fnames)}", "features")
            space = tuple(f for f in fnames if f in fs)
            group = [f for f in features if f.name in space]
            target = pattern.target(spec.get("to", "*"), group, states, fnames, w, ("to",))
        elif matrix == "O":
            sname = spec.get("source")
            src = next((s for s in sources if s.name == sname), None)
            if src is None:
                raise w.error(f"'{sname}' is not an observation source{suggest(str(sname), [s.name for s in sources])}", "source")
            space = (src.name,)
            target = {src.name: pattern.categories(spec.get("obs", "*"), src.categories, f"source '{src.name}'", w, ("obs",))}
        if op in WHOLE_ROW and any(k in spec and spec[k] != "*" for k in ("to", "obs")):
            raise w.error(f"operation '{op}' acts on whole rows: leave out the target pattern or make it '*'",
                          "to" if "to" in spec else "obs")
        prob = matrix != "R"
        p: dict[str, object] = {}
        if op == "set" and "values" in spec:
            p["values"] = _values(w, spec, matrix, space, features, sources, params)
        elif op in ("set", "add"):
            if "value" not in spec:
                raise w.error(f"operation '{op}' needs value = number" + (" or values = {category = number}" if op == "set" else ""), "value")
            lo = (-1.0 if op == "add" else 0.0) if prob else -math.inf
            p["value"] = _number(w, "value", spec["value"], params, lo, 1.0 if prob else math.inf,
                                 "a probability" if prob and op == "set" else "a change of probability" if prob else "a reward")
        elif op == "scale":
            if "factor" not in spec:
                raise w.error("operation 'scale' needs factor = number", "factor")
            p["factor"] = _number(w, "factor", spec["factor"], params, 0.0 if prob else -math.inf, math.inf, "a factor")
        elif op in ("move", "stuck", "reach"):
            if "p" not in spec:
                raise w.error(f"operation '{op}' needs p = probability", "p")
            p["p"] = _number(w, "p", spec["p"], params, 0.0, 1.0, "a probability")
        elif op == "copy":
            if "from_action" not in spec and "from_state" not in spec:
                raise w.error("operation 'copy' needs from_action and/or from_state", "op")
            if "from_action" in spec:
                a = spec["from_action"]
                if a not in anames:
                    raise w.error(f"'{a}' is not an action{suggest(str(a), anames)}", "from_action")
                p["from_action"] = a
            if "from_state" in spec:
                s = spec["from_state"]
                if s not in [x.name for x in states]:
                    raise w.error(f"'{s}' is not a state{suggest(str(s), [x.name for x in states])}", "from_state")
                p["from_state"] = s
        if op in ("stuck", "reach"):
            if navigation is None:
                raise w.error(f"operation '{op}' needs a [navigation] graph", "op")
            if space != (navigation.feature,):
                raise w.error(f"operation '{op}' needs features = ['{navigation.feature}'] (the navigation feature)", "features")
        if op == "reach" and navigation is not None:
            phi = spec.get("phi", {"k": 0.0})
            if not isinstance(phi, dict) or set(phi) - {"k", "power"}:
                raise w.error("expected phi = {k = number, power = number}", "phi")
            p["phi_k"] = _number(w, "phi", phi.get("k", 0.0), params, 0.0, math.inf, "phi's k")
            p["phi_power"] = _number(w, "phi", phi.get("power", 1.0), params, 1e-9, math.inf, "phi's power")
            nodes = [n.name for n in navigation.nodes]
            goals = {}
            for a in acts:
                goal = spec.get("goal", next(x for x in actions if x.name == a).params.get("target"))
                if goal is None:
                    raise w.error(f"no goal: give goal = \"node\" or params.target in action '{a}'", "goal")
                if goal not in nodes:
                    raise w.error(f"goal '{goal}' (action '{a}') is not a navigation node{suggest(str(goal), nodes)}",
                                  "goal" if "goal" in spec else "action")
                goals[a] = goal
            p["goals"] = MappingProxyType(goals)
        name = spec.get("name", "")
        out.append(Rule(i, str(name), matrix, op, acts, origin, MappingProxyType(target), space,
                        MappingProxyType(p), w))
    return tuple(out)
