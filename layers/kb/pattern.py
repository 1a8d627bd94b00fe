"""Category and state patterns: the wildcards of kb files (seed 001, section V).

A *category constraint* on one feature (or observation source) is

- ``"*"``: every category;
- ``"name"``: that category; ``"!name"``: every category but that one;
- a list of names: their union.

A *state pattern* (S, the origin of a rule) is

- ``"*"``: every state (with a ``to`` of ``"*"``: the whole matrix of each action);
- a state name or a glob on state names (``"wait_*"``), or a list of them;
- a table ``{feature = constraint, ..., name = "glob"}``: the states that lie *within* the
  constraint, i.e. whose category set of each named feature is a subset of it. A merged
  state with ``dialogue = ["cup_A", "cup_B"]`` is matched by ``dialogue = ["cup_A", "cup_B"]``
  or ``"!absent"``, not by ``dialogue = "cup_A"``.

A *target pattern* (S', over the categories of the rule's feature group F) is ``"*"``, a state
name (that state's categories of F), or a table ``{feature = constraint | "="}`` over features
of F, where ``"="`` means "the origin's own categories" (the feature keeps its value) and a
feature of F left out matches every category.
"""

from __future__ import annotations

import fnmatch
from typing import Sequence

from layers.kb.errors import Key, KbError
from layers.suggest import suggest
from layers.kb.scenario import Feature, State, Where

KEEP = "="


def categories(value: object, names: Sequence[str], what: str, where: Where, key: Key) -> frozenset[str]:
    """Resolve a category constraint over ``names`` (the categories of ``what``)."""
    items = value if isinstance(value, list) else [value]
    if not items:
        raise where.error(f"empty list: expected at least one category of {what}", *key)
    out: set[str] = set()
    for item in items:
        if not isinstance(item, str):
            raise where.error(f"{item!r} is not a category name of {what} (expected a string)", *key)
        if item == "*":
            out.update(names)
            continue
        negate = item.startswith("!")
        name = item[1:] if negate else item
        if name not in names:
            raise where.error(f"category '{name}' is not a category of {what}{suggest(name, names)}", *key)
        if negate:
            if len(items) > 1:
                raise where.error(f"'!{name}' cannot be combined with other names in a list", *key)
            out.update(c for c in names if c != name)
        else:
            out.add(name)
    if not out:
        raise where.error(f"{value!r} matches no category of {what}", *key)
    return frozenset(out)


def _feature(name: str, features: Sequence[Feature], where: Where, key: Key) -> Feature:
    for f in features:
        if f.name == name:
            return f
    raise where.error(f"'{name}' is not a feature{suggest(name, [f.name for f in features])}", *key)


def states(
    value: object, features: Sequence[Feature], all_states: Sequence[State], where: Where, key: Key
) -> tuple[str, ...]:
    """Resolve a state pattern to the names of the states it matches (in scenario order)."""
    names = [s.name for s in all_states]
    if isinstance(value, dict):
        glob = value.get("name", "*")
        if not isinstance(glob, str):
            raise where.error("'name' must be a glob string", *key, "name")
        keep = [s for s in all_states if fnmatch.fnmatchcase(s.name, glob)]
        for fname, constraint in value.items():
            if fname == "name":
                continue
            f = _feature(fname, features, where, (*key, fname))
            allowed = categories(constraint, f.categories, f"feature '{f.name}'", where, (*key, fname))
            i = [g.name for g in features].index(fname)
            keep = [s for s in keep if set(s.categories[i]) <= allowed]
        if not keep:
            raise where.error(f"pattern {value!r} matches no state", *key)
        return tuple(s.name for s in keep)
    items = value if isinstance(value, list) else [value]
    picked: set[str] = set()
    for item in items:
        if not isinstance(item, str):
            raise where.error(f"{item!r} is not a state pattern (expected a name, a glob or a table)", *key)
        hits = [n for n in names if fnmatch.fnmatchcase(n, item)]
        if not hits:
            raise where.error(f"pattern '{item}' matches no state{suggest(item, names)}", *key)
        picked.update(hits)
    return tuple(n for n in names if n in picked)


def target(
    value: object,
    group: Sequence[Feature],
    all_states: Sequence[State],
    feature_names: Sequence[str],
    where: Where,
    key: Key,
) -> dict[str, frozenset[str] | str]:
    """Resolve a target pattern over the feature group F: feature -> categories or KEEP."""
    if value == "*" or value is None:
        return {f.name: frozenset(f.categories) for f in group}
    if isinstance(value, str):
        state = next((s for s in all_states if s.name == value), None)
        if state is None:
            raise where.error(
                f"'{value}' is neither '*' nor a state name{suggest(value, [s.name for s in all_states])}", *key
            )
        return {f.name: frozenset(state.categories[list(feature_names).index(f.name)]) for f in group}
    if not isinstance(value, dict):
        raise where.error(f"{value!r} is not a target pattern (expected '*', a state name or a table)", *key)
    out: dict[str, frozenset[str] | str] = {f.name: frozenset(f.categories) for f in group}
    for fname, constraint in value.items():
        f = next((g for g in group if g.name == fname), None)
        if f is None:
            raise where.error(
                f"feature '{fname}' is not in this rule's features {[g.name for g in group]}"
                f"{suggest(fname, [g.name for g in group])}",
                *key,
                fname,
            )
        out[fname] = KEEP if constraint == KEEP else categories(
            constraint, f.categories, f"feature '{f.name}'", where, (*key, fname)
        )
    return out


def actions(value: object, names: Sequence[str], where: Where, key: Key) -> tuple[str, ...]:
    """Resolve an action pattern (name, glob, "!glob" for all others, or a list) to action names."""
    items = value if isinstance(value, list) else [value]
    picked: set[str] = set()
    for item in items:
        if not isinstance(item, str):
            raise where.error(f"{item!r} is not an action pattern (expected a name or a glob)", *key)
        glob = item[1:] if item.startswith("!") else item
        hits = [n for n in names if fnmatch.fnmatchcase(n, glob)]
        if not hits:
            raise where.error(f"pattern '{glob}' matches no action{suggest(glob, names)}", *key)
        if item.startswith("!"):
            hits = [n for n in names if n not in hits]
        picked.update(hits)
    return tuple(n for n in names if n in picked)


def check_names(kind: str, names: Sequence[str], where: Where, key: Key) -> None:
    """Names are identifiers (Cassandra-safe): a letter, then letters, digits or '_'."""
    for n in names:
        if not (isinstance(n, str) and n[:1].isalpha() and n.replace("_", "a").isalnum() and n.isascii()):
            raise KbError(where.path, (*where.key, *key), f"{kind} name {n!r} must be a letter followed by letters, digits or '_'")
