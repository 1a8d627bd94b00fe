"""Read a scenario directory ``kb/{scenario}/*.toml`` into a validated :class:`Scenario`.

Every ``*.toml`` file directly in the directory is read; each top-level table belongs to one
file (a table defined in two files is an error). Known tables:

==============  ========  =============================================================
table           required  contents
==============  ========  =============================================================
``scenario``    yes       ``name``, ``discount``, ``initial`` ({state = p} or "uniform")
``features``    yes       ``feature = [categories]`` (eq. 1)
``states``      yes       ``state = {feature = constraint, ...}`` for every feature (eq. 2)
``coverage``    no        ``exclude = [{feature = constraint, ...}]``: combinations no state covers
``actions``     yes       ``action = {program = "...", params = {...}}``
``sources``     yes       ``source = {categories = [...], feature = "..."}``
``params``      no        ``name = number | "expression"``, usable in rules (shared with the simulator)
``rules``       yes       ``[[rules]]``: model rules, see :mod:`layers.kb.rules`
``regions``     no        region cells per location category (eqs. 3-4)
``navigation``  no        ``nodes``, ``edges``: the topological graph of the Goto rules
``hmm``         no        ``[hmm.NAME]``: dialogue / activity HMMs (eq. 5)
``hierarchy``   no        the H-POMDP action hierarchy (seed 000, 3.1), see :mod:`layers.kb.hierarchy`
``programs``    no        reserved (Flexible Programs, another issue): kept raw, not interpreted
``world``       no        reserved (the simulated world: people, recognisers; sim/worlds.py): kept raw
==============  ========  =============================================================

``speech_sphinx`` (optional) is reserved too: the PocketSphinx speech backend's phrases,
acoustics and calibration, kept raw and read by ``sim.sphinx.config_for``.

A top-level table close to a known name is taken for a typo (error with a suggestion); any
other unknown table is kept raw in ``Scenario.reserved`` with a warning. Probabilities in the
HMM tables may be expressions over ``[params]``, like rule numbers.

Errors are :class:`~layers.kb.errors.KbError` with file, line and key, e.g.
``kb/waiter/scenario.toml:50: [states.wait_nocup.location] category 'wiat' is not a category
of feature 'location'; did you mean 'wait'?``
"""

from __future__ import annotations

import logging
import math
import re
import tomllib
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np

from layers.clock import TICK_S
from layers.kb import pattern
from layers.kb.errors import KbError
from layers.suggest import suggest
from layers.kb.expression import ExpressionError, evaluate
from layers.kb.hierarchy import parse as parse_hierarchy
from layers.kb.rule import load_rules
from layers.kb.scenario import (
    Action, ActSource, Cell, Edge, Feature, Hmm, Holding, NavGraph, Node, Regions, Scenario, Source, State, Where,
)
from layers.kb.space import check_partition
from layers.pomdp.hierarchy import Hierarchy

log = logging.getLogger(__name__)

TOLERANCE = 1e-6
KNOWN = ("scenario", "features", "states", "coverage", "actions", "sources", "params", "rules",
         "regions", "navigation", "hmm", "holding", "hierarchy", "programs", "world", "speech_sphinx")
REQUIRED = ("scenario", "features", "states", "actions", "sources", "rules")
RESERVED = ("programs", "world", "speech_sphinx")


def _read(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise KbError(path, None, f"cannot read: {e.strerror}") from None
    except UnicodeDecodeError as e:
        line = e.object[:e.start].count(b"\n") + 1
        raise KbError(path, None, f"not UTF-8 text: byte 0x{e.object[e.start]:02x} at offset {e.start}, "
                      "expected a TOML file in UTF-8", line=line) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(e))
        where: int | None = int(m.group(1)) if m else None
        problem = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(e))
        if m:
            problem += f" (column {m.group(2)})"
        raise KbError(path, None, f"TOML syntax error: {problem}", line=where) from None


def _keys(where: Where, table: dict, allowed: tuple[str, ...]) -> None:
    for k in table:
        if k not in allowed:
            raise where.error(f"unknown key '{k}'{suggest(k, allowed)}; expected one of {list(allowed)}", k)


def _table(where: Where, value: object, what: str) -> dict:
    if not isinstance(value, dict):
        raise where.error(f"expected a table of {what}, got {type(value).__name__}")
    return value


def _number(where: Where, value: object, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise where.error(f"{value!r} is not a finite number ({what})")
    if not lo <= value <= hi:
        raise where.error(f"{value:g} is outside [{lo:g}, {hi:g}] ({what})")
    return float(value)


def _distribution(where: Where, value: object, names: tuple[str, ...], what: str,
                  params: Mapping[str, float] = MappingProxyType({})) -> np.ndarray:
    """{name = p} over ``names``: a probability vector that sums to 1 (missing names are 0).

    A probability may be an expression (a string) over ``params``.
    """
    row = np.zeros(len(names))
    for k, p in _table(where, value, f"{what} probabilities").items():
        if k not in names:
            raise where.error(f"'{k}' is not one of the {what}{suggest(k, names)}", k)
        kw = Where(where.path, (*where.key, k))
        if isinstance(p, str):
            try:
                p = evaluate(p, params.__getitem__, params)
            except ExpressionError as e:
                raise kw.error(str(e)) from None
        row[names.index(k)] = _number(kw, p, "a probability", 0.0, 1.0)
    if abs(row.sum() - 1.0) > TOLERANCE:
        raise where.error(f"probabilities sum to {row.sum():.9g}, expected 1")
    return row


def load(root: Path | str) -> Scenario:
    """Load and validate ``kb/{scenario}/`` (a directory of TOML files)."""
    root = Path(root)
    if not root.is_dir():
        raise KbError(root, None, "not a directory: expected kb/{scenario}/ with *.toml files")
    sections: dict[str, tuple[object, Path]] = {}
    files = sorted(root.glob("*.toml"))
    if not files:
        raise KbError(root, None, "no *.toml files in this directory")
    for path in files:
        for name, value in _read(path).items():
            if name in sections:
                raise KbError(path, (name,), f"table already defined in {sections[name][1].name}")
            if name not in KNOWN and suggest(name, KNOWN):
                raise KbError(path, (name,), f"unknown table '{name}'{suggest(name, KNOWN)}")
            sections[name] = (value, path)
    for name in REQUIRED:
        if name not in sections:
            raise KbError(root, None, f"no [{name}] table in any of {[f.name for f in files]}")

    def at(name: str) -> tuple[dict, Where]:
        value, path = sections[name]
        where = Where(path, (name,))
        return _table(where, value, name), where

    head, w = at("scenario")
    _keys(w, head, ("name", "discount", "initial", "description"))
    name = head.get("name", root.name)
    discount = _number(Where(w.path, ("scenario", "discount")), head.get("discount", 0.95), "a discount", 0.0, 1.0)

    features = _features(*at("features"))
    states = _states(*at("states"), features)
    excluded = _coverage(*(at("coverage") if "coverage" in sections else ({}, Where(root, ("coverage",)))), features)
    check_partition(features, states, excluded, sections["states"][1])
    actions = _actions(*at("actions"))
    sources = _sources(*at("sources"), features)
    params = _params(*at("params")) if "params" in sections else MappingProxyType({})
    initial = _initial(Where(w.path, ("scenario", "initial")), head.get("initial", "uniform"), states)
    regions = _regions(*at("regions"), features) if "regions" in sections else None
    navigation = _navigation(*at("navigation"), features) if "navigation" in sections else None
    hmms = _hmms(*at("hmm"), features, sources, actions, params) if "hmm" in sections else {}
    holding = _holding(*at("holding"), features) if "holding" in sections else None
    value, path = sections["rules"]
    rules = load_rules(path, value, features, states, actions, sources, params, navigation)
    hierarchy = None
    if "hierarchy" in sections:
        value, path = sections["hierarchy"]
        hierarchy = parse_hierarchy(value, Where(path, ("hierarchy",)), [a.name for a in actions], _solver_names(),
                                    [st.name for st in states])
    reserved: dict[str, Any] = {}
    for k, (v, p) in sections.items():
        if k not in KNOWN or k in RESERVED:
            if k not in RESERVED:
                log.warning("%s: table [%s] is not part of the kb format; kept raw", p, k)
            reserved[k] = MappingProxyType(v) if isinstance(v, dict) else v
    return Scenario(
        name=str(name), root=root, discount=discount, initial=MappingProxyType(initial),
        features=features, states=states, excluded=excluded, actions=actions, sources=sources,
        params=params, rules=rules, regions=regions, navigation=navigation,
        hmms=MappingProxyType(hmms), holding=holding, hierarchy=hierarchy, reserved=MappingProxyType(reserved),
        files=MappingProxyType({k: p for k, (_, p) in sections.items()}),
    )


def _solver_names() -> tuple[str, ...]:
    from layers.pomdp.solvers import SOLVERS  # the solvers a subtask may name

    return tuple(SOLVERS)


def load_hierarchy(path: Path | str, actions: Sequence[str], states: Sequence[str] | None = None) -> Hierarchy:
    """Read a file holding one ``[hierarchy]`` table (:mod:`layers.kb.hierarchy`) for a model whose
    primitive actions are ``actions`` and states ``states`` (e.g. the hierarchy beside a Cassandra
    ``.POMDP`` file)."""
    path = Path(path)
    if not path.is_file():
        raise KbError(path, None, "no such hierarchy file (expected a TOML file with a [hierarchy] table)")
    data = _read(path)
    for name in data:
        if name != "hierarchy":
            raise KbError(path, (name,), f"unknown table '{name}'; a hierarchy file holds one [hierarchy] table")
    if "hierarchy" not in data:
        raise KbError(path, None, "no [hierarchy] table")
    return parse_hierarchy(data["hierarchy"], Where(path, ("hierarchy",)), actions, _solver_names(), states)


def _features(table: dict, w: Where) -> tuple[Feature, ...]:
    out = []
    pattern.check_names("feature", list(table), w, ())
    for name, cats in table.items():
        fw = Where(w.path, ("features", name))
        if not isinstance(cats, list) or not cats:
            raise fw.error("expected a non-empty list of category names")
        pattern.check_names("category", cats, fw, ())
        if len(set(cats)) != len(cats):
            dup = next(c for c in cats if cats.count(c) > 1)
            raise fw.error(f"category '{dup}' appears twice")
        out.append(Feature(name, tuple(cats)))
    if not out:
        raise w.error("no features: expected feature = [categories]")
    return tuple(out)


def _states(table: dict, w: Where, features: tuple[Feature, ...]) -> tuple[State, ...]:
    out = []
    pattern.check_names("state", list(table), w, ())
    for name, spec in table.items():
        sw = Where(w.path, ("states", name))
        spec = _table(sw, spec, "feature = categories")
        for k in spec:
            if k not in [f.name for f in features]:
                raise sw.error(f"'{k}' is not a feature{suggest(k, [f.name for f in features])}", k)
        cats = []
        for f in features:
            if f.name not in spec or spec[f.name] == []:
                raise sw.error(
                    f"no category of feature '{f.name}' (every state needs at least one category of each feature)"
                )
            got = pattern.categories(spec[f.name], f.categories, f"feature '{f.name}'", sw, (f.name,))
            cats.append(tuple(c for c in f.categories if c in got))
        out.append(State(name, tuple(cats), sw))
    if not out:
        raise w.error("no states")
    return tuple(out)


def _coverage(table: dict, w: Where, features: tuple[Feature, ...]) -> tuple[tuple[tuple[str, ...], ...], ...]:
    _keys(w, table, ("exclude",))
    boxes = []
    for i, spec in enumerate(table.get("exclude", [])):
        ew = Where(w.path, ("coverage", "exclude", i))
        spec = _table(ew, spec, "feature = categories")
        for k in spec:
            if k not in [f.name for f in features]:
                raise ew.error(f"'{k}' is not a feature{suggest(k, [f.name for f in features])}", k)
        box = []
        for f in features:
            got = pattern.categories(spec.get(f.name, "*"), f.categories, f"feature '{f.name}'", ew, (f.name,))
            box.append(tuple(c for c in f.categories if c in got))
        boxes.append(tuple(box))
    return tuple(boxes)


def _actions(table: dict, w: Where) -> tuple[Action, ...]:
    out = []
    pattern.check_names("action", list(table), w, ())
    for name, spec in table.items():
        aw = Where(w.path, ("actions", name))
        spec = _table(aw, spec, "program and params")
        _keys(aw, spec, ("program", "params", "description"))
        program = spec.get("program")
        if not isinstance(program, str) or not program:
            raise aw.error("expected program = \"NAME\" (the Flexible Program that executes this action)", "program")
        params = _table(Where(aw.path, (*aw.key, "params")), spec.get("params", {}), "program parameters")
        out.append(Action(name, program, MappingProxyType(dict(params)), aw))
    if not out:
        raise w.error("no actions")
    return tuple(out)


def _sources(table: dict, w: Where, features: tuple[Feature, ...]) -> tuple[Source, ...]:
    out = []
    pattern.check_names("source", list(table), w, ())
    for name, spec in table.items():
        sw = Where(w.path, ("sources", name))
        spec = _table(sw, spec, "categories and feature")
        _keys(sw, spec, ("categories", "feature", "description"))
        cats = spec.get("categories")
        if not isinstance(cats, list) or not cats:
            raise sw.error("expected categories = [names] (at least one)", "categories")
        pattern.check_names("category", cats, sw, ("categories",))
        if len(set(cats)) != len(cats):
            raise sw.error("a category appears twice", "categories")
        feature = spec.get("feature")
        if feature is not None and feature not in [f.name for f in features]:
            raise sw.error(f"'{feature}' is not a feature{suggest(feature, [f.name for f in features])}", "feature")
        out.append(Source(name, tuple(cats), feature, sw))
    if not out:
        raise w.error("no observation sources")
    return tuple(out)


def _params(table: dict, w: Where) -> MappingProxyType:
    """Numbers, or expressions (strings) over other parameters, in any order; no cycles."""
    pattern.check_names("parameter", list(table), w, ())
    done: dict[str, float] = {}
    busy: list[str] = []

    def value(name: str) -> float:
        if name in done:
            return done[name]
        pw = Where(w.path, ("params", name))
        if name in busy:
            raise pw.error(f"parameters refer to each other in a cycle: {' -> '.join(busy[busy.index(name):] + [name])}")
        raw = table[name]
        busy.append(name)
        if isinstance(raw, str):
            try:
                v = evaluate(raw, value, table)
            except ExpressionError as e:
                raise pw.error(str(e)) from None
        else:
            v = _number(pw, raw, "a parameter (a number or an expression string)")
        busy.pop()
        done[name] = v
        return v

    return MappingProxyType({k: value(k) for k in table})


def _initial(w: Where, value: object, states: tuple[State, ...]) -> dict[str, float]:
    names = tuple(s.name for s in states)
    if value == "uniform":
        return {n: 1.0 / len(names) for n in names}
    row = _distribution(w, value, names, "states")
    return {n: float(p) for n, p in zip(names, row)}


def _regions(table: dict, w: Where, features: tuple[Feature, ...]) -> Regions:
    _keys(w, table, ("feature", "outside", "elsewhere", "cells"))
    fname = table.get("feature", "location")
    f = next((g for g in features if g.name == fname), None)
    if f is None:
        raise w.error(f"'{fname}' is not a feature{suggest(fname, [g.name for g in features])}", "feature")
    outside = table.get("outside", "renormalise")
    if outside not in ("elsewhere", "renormalise"):
        raise w.error(f"outside = {outside!r}: expected 'elsewhere' or 'renormalise'{suggest(str(outside), ['elsewhere', 'renormalise'])}", "outside")
    elsewhere = table.get("elsewhere", "elsewhere" if outside == "elsewhere" else None)
    if outside == "elsewhere" and elsewhere not in f.categories:
        raise w.error(f"category '{elsewhere}' is not a category of feature '{f.name}'{suggest(str(elsewhere), f.categories)}", "elsewhere")
    cells = []
    for i, spec in enumerate(table.get("cells", [])):
        cw = Where(w.path, ("regions", "cells", i))
        spec = _table(cw, spec, "category, x = [min, max], y = [min, max]")
        _keys(cw, spec, ("category", "x", "y"))
        cat = spec.get("category")
        if cat not in f.categories or cat == elsewhere:
            raise cw.error(f"category '{cat}' is not a category of feature '{f.name}'{suggest(str(cat), f.categories)}", "category")
        bounds = []
        for axis in ("x", "y"):
            v = spec.get(axis)
            aw = Where(cw.path, (*cw.key, axis))
            if not isinstance(v, list) or len(v) != 2:
                raise aw.error("expected [min, max] in metres")
            lo, hi = (_number(aw, x, "a coordinate in metres") for x in v)
            if not lo < hi:
                raise aw.error(f"min {lo:g} >= max {hi:g}: a region cell needs min < max")
            bounds += [lo, hi]
        cells.append(Cell(cat, *bounds))
    if not cells:
        raise w.error("no cells: expected cells = [{category, x = [min, max], y = [min, max]}, ...]", "cells")
    missing = [c for c in f.categories if c != elsewhere and c not in {x.category for x in cells}]
    if missing:
        raise w.error(f"categories {missing} of feature '{f.name}' have no cell", "cells")
    return Regions(f.name, tuple(cells), outside, elsewhere, w)


def _navigation(table: dict, w: Where, features: tuple[Feature, ...]) -> NavGraph:
    _keys(w, table, ("feature", "nodes", "edges"))
    fname = table.get("feature", "location")
    f = next((g for g in features if g.name == fname), None)
    if f is None:
        raise w.error(f"'{fname}' is not a feature{suggest(fname, [g.name for g in features])}", "feature")
    nodes = []
    node_table = _table(Where(w.path, ("navigation", "nodes")), table.get("nodes", {}), "nodes")
    pattern.check_names("node", list(node_table), w, ("nodes",))
    for name, spec in node_table.items():
        nw = Where(w.path, ("navigation", "nodes", name))
        spec = _table(nw, spec, "x, y, category")
        _keys(nw, spec, ("x", "y", "category"))
        cat = spec.get("category", name)
        if cat not in f.categories:
            raise nw.error(f"category '{cat}' is not a category of feature '{f.name}'{suggest(str(cat), f.categories)}", "category")
        nodes.append(Node(name, _number(nw, spec.get("x"), "x in metres"), _number(nw, spec.get("y"), "y in metres"), cat))
    if not nodes:
        raise w.error("no nodes", "nodes")
    by_name = {n.name: n for n in nodes}
    edges = []
    for i, spec in enumerate(table.get("edges", [])):
        ew = Where(w.path, ("navigation", "edges", i))
        spec = _table(ew, spec, "a, b, length")
        _keys(ew, spec, ("a", "b", "length"))
        ends = []
        for k in ("a", "b"):
            n = spec.get(k)
            if n not in by_name:
                raise ew.error(f"'{n}' is not a node{suggest(str(n), list(by_name))}", k)
            ends.append(by_name[n])
        if ends[0].name == ends[1].name:
            raise ew.error("an edge needs two different nodes")
        default = math.hypot(ends[0].x_m - ends[1].x_m, ends[0].y_m - ends[1].y_m)
        length = _number(Where(ew.path, (*ew.key, "length")), spec.get("length", default), "a length in metres", 0.0)
        if not length > 0:
            raise ew.error("length must be positive", "length")
        edges.append(Edge(ends[0].name, ends[1].name, length))
    return NavGraph(f.name, tuple(nodes), tuple(edges), w)


HOLDING_NUMBERS = {"cup_mass_kg": (1e-6, math.inf), "force_sigma_n": (1e-9, math.inf), "tare_n": (-math.inf, math.inf),
                   "slip": (0.0, 1.0), "pickup": (0.0, 1.0), "attempt_success": (0.0, 1.0), "reliability": (0.5, 1.0)}
"""``[holding]`` numbers and their ranges (the fields of layers.filter.holding.HoldingModel)."""


HOLDING_ATTEMPTS = ("grasp", "place")
"""``[holding]`` keys listing the programs whose outcome is a grasp / place attempt's (layers.filter.holding.ATTEMPTS)."""


def _holding(table: dict, w: Where, features: tuple[Feature, ...]) -> Holding:
    """``[holding]``: ``feature``, its ``held`` and ``empty`` categories, sensor-model numbers
    (``cup_mass_kg`` required), and the programs that attempt a ``grasp`` or a ``place``."""
    _keys(w, table, ("feature", "held", "empty", "description", *HOLDING_NUMBERS, *HOLDING_ATTEMPTS))
    for k in ("feature", "held", "empty"):
        if not isinstance(table.get(k), str):
            raise w.error(f"'{k}' must be a name (a string), got {table.get(k)!r}", k)
    names = [f.name for f in features]
    f = next((g for g in features if g.name == table["feature"]), None)
    if f is None:
        raise w.error(f"'{table['feature']}' is not a feature{suggest(table['feature'], names)}", "feature")
    for k in ("held", "empty"):
        if table[k] not in f.categories:
            raise w.error(f"'{table[k]}' is not a category of feature '{f.name}'{suggest(table[k], f.categories)}", k)
    if table["held"] == table["empty"] or len(f.categories) != 2:
        raise w.error(f"held and empty must be the two categories of '{f.name}' ({list(f.categories)})", "empty")
    if "cup_mass_kg" not in table:
        raise w.error("'cup_mass_kg' is required: the mass of what is held, in kg", "cup_mass_kg")
    params = {k: _number(Where(w.path, (*w.key, k)), table[k], k, *HOLDING_NUMBERS[k])
              for k in HOLDING_NUMBERS if k in table}
    attempts: dict[str, str] = {}
    for kind in HOLDING_ATTEMPTS:
        programs = table.get(kind, [])
        if not isinstance(programs, list) or not all(isinstance(p, str) for p in programs):
            raise w.error(f"'{kind}' must be a list of program names, got {programs!r}", kind)
        for p in programs:
            if attempts.setdefault(p, kind) != kind:
                raise w.error(f"program '{p}' is listed under both grasp and place", kind)
    return Holding(f.name, table["held"], table["empty"], MappingProxyType(params), w, MappingProxyType(attempts))


def _hmm_rows(tw: Where, rows: dict, f, S, params, base: np.ndarray) -> np.ndarray:
    """``base`` with the rows ``{s: {s' = p}}`` of ``rows`` put in (a state not given keeps its row)."""
    T = base.copy()
    for st, row in rows.items():
        if st not in S:
            raise tw.error(f"'{st}' is not a category of feature '{f.name}'{suggest(st, S)}", st)
        T[S.index(st)] = _distribution(Where(tw.path, (*tw.key, st)), row, S, f"categories of '{f.name}'", params)
    return T


def _hmm_observation(ow: Where, obs: dict, f, src, S, params) -> np.ndarray:
    """O[s, m] from ``{s: {m = p}}``: a row for every category of the feature."""
    O = np.zeros((len(S), len(src.categories)))
    for st in S:
        if st not in obs:
            raise ow.error(f"no observation row for '{st}' (every category of '{f.name}' needs one)")
    for st, row in obs.items():
        if st not in S:
            raise ow.error(f"'{st}' is not a category of feature '{f.name}'{suggest(st, S)}", st)
        O[S.index(st)] = _distribution(Where(ow.path, (*ow.key, st)), row, src.categories,
                                       f"categories of source '{src.name}'", params)
    return O


def _act_sources(aw: Where, spec, utts: tuple[str, ...]) -> tuple[ActSource, ...]:
    """hmm.toml's ``acts``: one table or a list of tables ``{skill, param, rename?}``."""
    tables = [spec] if isinstance(spec, dict) else spec
    if not isinstance(tables, list):
        raise aw.error("expected acts = { skill = \"SkillName\", param = \"parameter\" } or a list of them: "
                       "the skills whose goals say the robot's acts, and the goal parameter that names them")
    out = []
    for i, at in enumerate(tables):
        iw = Where(aw.path, (*aw.key, i)) if isinstance(spec, list) else aw
        at = _table(iw, at, "skill, param and maybe rename")
        _keys(iw, at, ("skill", "param", "rename"))
        if not all(isinstance(at.get(k), str) and at.get(k) for k in ("skill", "param")):
            raise iw.error("expected { skill = \"SkillName\", param = \"parameter\" }: the skill whose "
                           "goals say the robot's acts, and the goal parameter that names them")
        rw = Where(iw.path, (*iw.key, "rename"))
        rename = _table(rw, at.get("rename", {}), "parameter value = act")
        for v, u in rename.items():
            if u not in utts:
                raise rw.error(f"'{u}' is not an utterance{suggest(str(u), utts)}", v)
        out.append(ActSource(at["skill"], at["param"], MappingProxyType(dict(rename))))
    skills = [a.skill for a in out]
    if len(set(skills)) != len(skills):
        raise aw.error(f"skill listed twice: {skills}")
    return tuple(out)


def _hmms(table: dict, w: Where, features, sources, actions, params) -> dict[str, Hmm]:
    out = {}
    for name, spec in table.items():
        hw = Where(w.path, ("hmm", name))
        spec = _table(hw, spec, "an HMM")
        _keys(hw, spec, ("feature", "source", "utterances", "actions", "acts", "transition", "observation",
                         "answer", "answer_s", "given", "initial", "step_s", "description"))
        fname, sname = spec.get("feature"), spec.get("source")
        f = next((g for g in features if g.name == fname), None)
        if f is None:
            raise hw.error(f"'{fname}' is not a feature{suggest(str(fname), [g.name for g in features])}", "feature")
        src = next((s for s in sources if s.name == sname), None)
        if src is None:
            raise hw.error(f"'{sname}' is not an observation source{suggest(str(sname), [s.name for s in sources])}", "source")
        utts = spec.get("utterances")
        if not isinstance(utts, list) or not utts:
            raise hw.error("expected utterances = [names] (the first is the idle utterance)", "utterances")
        pattern.check_names("utterance", utts, hw, ("utterances",))
        utts = tuple(utts)
        amap = _table(Where(hw.path, (*hw.key, "actions")), spec.get("actions", {}), "action = utterance")
        for a, u in amap.items():
            if a not in [x.name for x in actions]:
                raise hw.error(f"'{a}' is not an action{suggest(a, [x.name for x in actions])}", "actions", a)
            if u not in utts:
                raise hw.error(f"'{u}' is not an utterance{suggest(str(u), utts)}", "actions", a)
        acts = _act_sources(Where(hw.path, (*hw.key, "acts")), spec.get("acts", []), utts)
        given = spec.get("given")
        given_f = None
        if given is not None:
            given_f = next((g for g in features if g.name == given), None)
            if given_f is None or given == fname:
                raise hw.error(f"'{given}' is not another feature{suggest(str(given), [g.name for g in features])}",
                               "given")
        S = f.categories
        trans = _table(Where(hw.path, (*hw.key, "transition")), spec.get("transition", {}), "utterance = rows")
        T = np.zeros((len(utts), len(S), len(S)))
        pending = {}
        when: dict[str, dict[int, tuple[Where, dict]]] = {}   # given category -> utterance -> rows
        for u in trans:
            if u not in utts:
                raise hw.error(f"'{u}' is not an utterance{suggest(u, utts)}", "transition", u)
        for k, u in enumerate(utts):
            rows = trans.get(u, {})
            if isinstance(rows, str):
                if rows not in utts or rows == u:
                    raise hw.error(f"'{rows}' is not another utterance{suggest(rows, utts)}", "transition", u)
                pending[k] = utts.index(rows)
                continue
            tw = Where(hw.path, (*hw.key, "transition", u))
            rows = dict(_table(tw, rows, "state = {state' = p}"))
            cond = rows.pop("when", None)
            T[k] = _hmm_rows(tw, rows, f, S, params, np.eye(len(S)))   # rows not given: the state persists
            if cond is not None:
                ww = Where(tw.path, (*tw.key, "when"))
                if given_f is None:
                    raise ww.error("rows 'when' a category of another feature need given = \"FEATURE\"")
                for c, crow in _table(ww, cond, f"{given_f.name} category = rows").items():
                    if c not in given_f.categories:
                        raise ww.error(f"'{c}' is not a category of feature '{given_f.name}'"
                                       f"{suggest(c, given_f.categories)}", c)
                    when.setdefault(c, {})[k] = (Where(ww.path, (*ww.key, c)), _table(Where(ww.path, (*ww.key, c)),
                                                                                        crow, "state = {state' = p}"))
        for k, src_k in pending.items():
            if src_k in pending:
                raise hw.error(f"'{utts[k]}' refers to '{utts[src_k]}', which refers on again", "transition", utts[k])
            T[k] = T[src_k]
        T_given = {}
        for c, by_u in when.items():
            Tc = T.copy()
            for k, (cw, crow) in by_u.items():
                Tc[k] = _hmm_rows(cw, crow, f, S, params, T[k])
            Tc.setflags(write=False)
            T_given[c] = Tc
        O = _hmm_observation(Where(hw.path, (*hw.key, "observation")), _table(
            Where(hw.path, (*hw.key, "observation")), spec.get("observation", {}), "state = {observation = p}"),
            f, src, S, params)
        answers = {}
        anw = Where(hw.path, (*hw.key, "answer"))
        for u, obs in _table(anw, spec.get("answer", {}), "utterance = {state = {observation = p}}").items():
            if u not in utts:
                raise anw.error(f"'{u}' is not an utterance{suggest(u, utts)}", u)
            uw = Where(anw.path, (*anw.key, u))
            answers[u] = _hmm_observation(uw, _table(uw, obs, "state = {observation = p}"), f, src, S, params)
            answers[u].setflags(write=False)
        answer_s = _number(Where(hw.path, (*hw.key, "answer_s")), spec.get("answer_s", 3.0),
                           "seconds an answer may take", 0.0)
        init = spec.get("initial", "uniform")
        iw = Where(hw.path, (*hw.key, "initial"))
        b0 = np.full(len(S), 1.0 / len(S)) if init == "uniform" else _distribution(iw, init, S, f"categories of '{f.name}'", params)
        step = _number(Where(hw.path, (*hw.key, "step_s")), spec.get("step_s", TICK_S), "seconds per step", 0.0)
        for arr in (T, O, b0):
            arr.setflags(write=False)
        out[name] = Hmm(name, f.name, src.name, S, utts, src.categories, T, O, b0,
                        MappingProxyType(dict(amap)), step, hw, acts, MappingProxyType(answers), answer_s, given,
                        MappingProxyType(T_given))
    for name, h in out.items():
        if h.given is not None:
            other = [g for g in out.values() if g.feature == h.given]
            if not other:
                raise h.where.error(f"given = '{h.given}', but no HMM filters feature '{h.given}'", "given")
            if other[0].given is not None:
                raise h.where.error(f"given = '{h.given}', whose HMM is itself given another feature: only one "
                                    "level is supported", "given")
            if other[0].step_s != h.step_s:
                raise h.where.error(f"step_s {h.step_s:g} differs from that of the HMM of '{h.given}' "
                                    f"({other[0].step_s:g}); filtered jointly, they step together", "step_s")
    return out
